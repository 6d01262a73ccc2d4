"""Recover a bag whose writer died: rewrite its complete messages into a valid, indexed MCAP and
regenerate ``metadata.yaml``.

A :class:`~swarm_interfaces.bag.BagWriter` killed with SIGKILL (or a recorder that lost its
machine) leaves an MCAP file without summary, index or footer, and no ``metadata.yaml``:
``rosbags`` and ``mcap``'s seeking reader refuse it, ``ros2 bag info`` cannot open the folder.
Every chunk the writer flushed before it died is complete on disk (it flushes every
``flush_period_s``, 0.5 s by default), so the loss is at most that long.

:func:`recover_bag` streams the torn file record by record up to its torn tail, keeps every
schema, channel (with its QoS and type hash exactly as recorded), metadata record and complete
message, and writes them with :class:`~swarm_interfaces.bag.BagWriter` into a new file: summary,
chunk indexes, statistics, footer and a ``metadata.yaml`` counted from what was recovered.

In place (the default) the new file is built beside the bag and swapped in at the end; the torn
original is kept next to it as ``<name>.mcap.torn``. Nothing is left half-written: a failure
removes the new file and leaves the bag as it was.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from mcap.records import Channel, Message, Metadata, Schema

from swarm_interfaces.bag import (
    METADATA_FILE,
    BagWriter,
    _McapFile,
    _normalize_profiles,
)

TORN_SUFFIX = ".torn"
"""Suffix of the torn original kept in the bag folder after an in-place recovery."""


class RecoveryError(ValueError):
    """The bag cannot be recovered (not a bag, several files, no complete message...)."""


@dataclass(frozen=True)
class Recovery:
    """What :func:`recover_bag` did."""

    bag_dir: Path
    """The bag that now holds the recovered messages."""
    intact: bool
    """True when the bag needed nothing (indexed file and ``metadata.yaml`` present)."""
    message_count: int = 0
    counts: dict[str, int] = field(default_factory=dict)
    """Messages recovered per topic (every recorded topic is listed)."""
    first_ns: int | None = None
    last_ns: int | None = None
    """Log times [ns] of the first and last recovered message."""
    torn_file: Path | None = None
    """Where the torn original was kept (in-place recovery)."""
    problem: str | None = None
    """Why the file needed recovering (e.g. no footer)."""
    tail: str | None = None
    """How the stream of the torn file ended (the error at its torn tail), if it did."""


def _single_mcap(bag: Path) -> Path:
    if bag.is_file():
        return bag
    if not bag.is_dir():
        raise RecoveryError(f"{bag}: no such bag folder or file")
    files = sorted(p for p in bag.glob("*.mcap") if p.is_file())
    if not files:
        raise RecoveryError(f"{bag}: not a bag (no .mcap file)")
    if len(files) > 1:
        names = ", ".join(p.name for p in files)
        raise RecoveryError(f"{bag}: holds {len(files)} .mcap files ({names}); give one of them")
    return files[0]


def recover_bag(bag: Path | str, out: Path | str | None = None) -> Recovery:
    """Rewrite the complete messages of a torn bag into a valid, indexed one.

    Parameters
    ----------
    bag : a bag folder (holding one ``.mcap`` file) or the ``.mcap`` file itself.
    out : a new bag folder to write instead of recovering in place (must not exist or be
        empty); the original is then left untouched.

    Raises
    ------
    RecoveryError
        When ``bag`` is not a bag, holds several MCAP files, or has no complete message.
    """
    bag = Path(bag)
    source = _single_mcap(bag)
    bag_dir = source.parent
    try:
        probe = _McapFile(source)
    except ValueError as exc:
        raise RecoveryError(f"{source}: {exc}") from None
    if out is None and probe.indexed and (bag_dir / METADATA_FILE).is_file():
        return Recovery(bag_dir=bag_dir, intact=True)
    if out is None:
        staging_root = bag_dir.parent / f".{bag_dir.name}.recovering"
        if staging_root.exists():
            shutil.rmtree(staging_root)  # an earlier recovery that did not finish
        target = staging_root / bag_dir.name
    else:
        staging_root = None
        target = Path(out)
    try:
        result = _rewrite(probe, target)
    except BaseException:
        shutil.rmtree(staging_root if staging_root is not None else target, ignore_errors=True)
        raise
    if staging_root is None:
        return result
    torn = source.with_name(source.name + TORN_SUFFIX)
    if torn.exists():
        torn = source.with_name(f"{source.name}.{probe.path.stat().st_mtime_ns}{TORN_SUFFIX}")
    source.rename(torn)
    for item in target.iterdir():
        item.replace(bag_dir / item.name)
    shutil.rmtree(staging_root)
    return Recovery(
        bag_dir=bag_dir,
        intact=False,
        message_count=result.message_count,
        counts=result.counts,
        first_ns=result.first_ns,
        last_ns=result.last_ns,
        torn_file=torn,
        problem=result.problem,
        tail=result.tail,
    )


def _custom_data(record: dict[str, str] | None) -> dict[str, str]:
    """``custom_data`` of the ``rosbag2`` metadata record the writer put at the file's start."""
    if not record or "serialized_metadata" not in record:
        return {}
    try:
        doc = yaml.safe_load(record["serialized_metadata"]) or {}
    except yaml.YAMLError:
        return {}
    custom = doc.get("custom_data") or {}
    return {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {}


def _rewrite(probe: _McapFile, target: Path) -> Recovery:
    schemas: dict[int, Schema] = {}
    topics: dict[int, str] = {}
    metadata: dict[str, dict[str, str]] = {}
    pending: list[Channel] = []
    writer: BagWriter | None = None
    first = last = None
    count = 0

    def open_writer() -> BagWriter:
        return BagWriter(
            target,
            custom_data=_custom_data(metadata.pop("rosbag2", None)),
            metadata_records=metadata,
            background_flush=False,
            flush_period_s=3600.0,
        )

    def add(channel: Channel) -> None:
        schema = schemas.get(channel.schema_id)
        if schema is None:
            raise RecoveryError(f"{probe.path}: channel {channel.topic} has no schema record")
        qos_text = channel.metadata.get("offered_qos_profiles", "")
        qos = _normalize_profiles(yaml.safe_load(qos_text) or None) if qos_text else None
        writer.add_topic(
            channel.topic,
            schema.name,
            qos,
            definition=schema.data.decode("utf-8"),
            type_hash=channel.metadata.get("topic_type_hash", ""),
        )
        topics[channel.id] = channel.topic

    for record in probe._stream_records():
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Metadata):
            if writer is None:
                metadata.setdefault(record.name, dict(record.metadata))
        elif isinstance(record, Channel):
            if writer is None:
                pending.append(record)
            else:
                add(record)
        elif isinstance(record, Message):
            if writer is None:
                writer = open_writer()
                for channel in pending:
                    add(channel)
            topic = topics.get(record.channel_id)
            if topic is None:
                continue  # a message whose channel record was lost: it cannot be typed
            writer.write(topic, record.data, record.log_time, record.publish_time)
            count += 1
            first = record.log_time if first is None else min(first, record.log_time)
            last = record.log_time if last is None else max(last, record.log_time)
    if writer is None:
        raise RecoveryError(f"{probe.path}: no complete message to recover")
    counts = writer.message_counts
    writer.close()
    return Recovery(
        bag_dir=target,
        intact=False,
        message_count=count,
        counts=counts,
        first_ns=first,
        last_ns=last,
        problem=probe.problem,
        tail=probe.tail_error,
    )
