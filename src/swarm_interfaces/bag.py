"""rosbag2-compatible MCAP bag writing and reading without the rosbag2 C++ stack.

A bag written by :class:`BagWriter` is a directory holding one MCAP file and a
``metadata.yaml``, laid out the way rosbag2 (ROS 2 Jazzy, metadata version 9,
``mcap`` storage plugin) lays them out, so that ``ros2 bag info/play``, the
``rosbags`` library, ``mcap-ros2-support`` and Foxglove can all read it:

* MCAP header profile ``ros2``; channel message encoding ``cdr``;
* one schema per message type, named ``pkg/msg/Type``, encoding ``ros2msg``,
  holding the complete message definition (see :func:`message_definition`);
* channel metadata ``offered_qos_profiles`` (YAML text, see
  :func:`qos_profiles_yaml`) and ``topic_type_hash`` (``RIHS01_...``);
* an MCAP metadata record named ``rosbag2`` whose ``serialized_metadata`` holds
  the bag metadata (rosbag2 reads it to learn the metadata version when it is
  given a bare ``.mcap`` file);
* ``metadata.yaml`` written atomically on :meth:`BagWriter.close`.

Crash safety: the MCAP is chunked, and the writer closes the open chunk and
flushes the file every ``flush_period_s`` of wall time (on :meth:`BagWriter.write`
and from a small background thread while writes are idle), so a writer killed
with SIGKILL loses at most about ``flush_period_s`` of messages.  Such a file has
no summary, footer or ``metadata.yaml``; :class:`BagReader` detects this and
streams every complete chunk instead of raising.
"""

from __future__ import annotations

import heapq
import importlib
import io
import json
import os
import re
import sys
import threading
import time
import weakref
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from functools import cache
from pathlib import Path, PurePath
from typing import Any

import numpy as np
import yaml
from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from swarm_interfaces.bag_chunks import (
    MAGIC,
    ChunkWriter,
    TopicColumns,
    has_message_indexes,
    read_channels,
)

__all__ = [
    "BAG_STORAGE_FILE",
    "METADATA_FILE",
    "BagMessage",
    "BagReader",
    "BagWriter",
    "TopicColumns",
    "default_qos_profile",
    "message_class",
    "message_definition",
    "normalize_msg_type",
    "qos_profile_dict",
    "qos_profiles_yaml",
    "storage_file_name",
    "type_description_hash",
]

BAG_STORAGE_FILE = "bag_0.mcap"
"""Fallback MCAP file name; :func:`storage_file_name` gives the rosbag2 name ``<dir>_0.mcap``."""

METADATA_FILE = "metadata.yaml"
METADATA_VERSION = 9
ROS_DISTRO_DEFAULT = "jazzy"

_DELIMITER = "=" * 80 + "\n"
_MAX_DEPENDENCY_DEPTH = 50

# Builtin field types of the .msg format; they are never dependencies.
_BUILTIN_TYPES = frozenset(
    {
        "bool",
        "byte",
        "char",
        "float32",
        "float64",
        "int8",
        "uint8",
        "int16",
        "uint16",
        "int32",
        "uint32",
        "int64",
        "uint64",
        "string",
        "wstring",
    }
)
_NAME = r"[A-Za-z][A-Za-z0-9_]*"
_MSG_TYPE_RE = re.compile(rf"^({_NAME})/(?:({_NAME})/)?({_NAME})$")


# --------------------------------------------------------------------------------------
# Message types, definitions and hashes
# --------------------------------------------------------------------------------------


def normalize_msg_type(msg_type: str) -> str:
    """Return the canonical ``pkg/msg/Type`` form of a message type name.

    Parameters
    ----------
    msg_type : str
        ``'pkg/msg/Type'`` or ``'pkg/Type'``.

    Returns
    -------
    str
        ``'pkg/msg/Type'``.

    Raises
    ------
    ValueError
        If the name is not of either form.
    """
    match = _MSG_TYPE_RE.match(msg_type.strip())
    if match is None:
        raise ValueError(f"not a ROS message type name: {msg_type!r}")
    pkg, namespace, name = match.groups()
    return f"{pkg}/{namespace or 'msg'}/{name}"


def _share_dirs() -> list[Path]:
    """Candidate ``share`` directories: AMENT_PREFIX_PATH entries, then ``sys.prefix``."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    out: list[Path] = []
    for prefix in prefixes:
        share = Path(prefix) / "share"
        if share not in out:
            out.append(share)
    return out


def _interface_file(msg_type: str, suffix: str) -> Path:
    """Locate ``<prefix>/share/<pkg>/<ns>/<Type><suffix>`` for a message type."""
    pkg, namespace, name = normalize_msg_type(msg_type).split("/")
    tried = []
    for share in _share_dirs():
        candidate = share / pkg / namespace / f"{name}{suffix}"
        if candidate.is_file():
            return candidate
        tried.append(str(candidate))
    raise FileNotFoundError(f"no {suffix} file for {msg_type!r}; looked in: {', '.join(tried)}")


@cache
def _msg_text(msg_type: str) -> str:
    # Bytes are decoded without newline translation: rosbag2 stores the file verbatim.
    return _interface_file(msg_type, ".msg").read_bytes().decode("utf-8")


def _field_dependencies(text: str, package: str) -> list[str]:
    """Return the sorted, de-duplicated non-builtin field types of a ``.msg`` text.

    Only the first token of each non-comment line is a type. Array suffixes
    (``[]``, ``[N]``, ``[<=N]``) and string bounds (``string<=N``) are stripped.
    Bare names refer to the same package, except ``Header`` which means
    ``std_msgs/Header`` unless the package defines its own ``Header``.
    Returned names have the ``pkg/Type`` form used in rosbag2 delimiters.
    """
    deps: set[str] = set()
    for raw_line in text.splitlines():
        line = raw_line.split("#", 1)[0].strip()
        if not line:
            continue
        token = line.split(None, 1)[0]
        base = token.split("[", 1)[0].split("<=", 1)[0]
        if not base or base in _BUILTIN_TYPES:
            continue
        parts = base.split("/")
        if len(parts) == 1:
            if base == "Header" and not _has_msg(f"{package}/msg/Header"):
                dep = "std_msgs/Header"
            else:
                dep = f"{package}/{base}"
        elif len(parts) == 2:
            dep = base
        elif len(parts) == 3:
            dep = f"{parts[0]}/{parts[2]}"
        else:
            raise ValueError(f"cannot parse field type {token!r} in line {raw_line!r}")
        deps.add(dep)
    return sorted(deps)


def _has_msg(msg_type: str) -> bool:
    try:
        _interface_file(msg_type, ".msg")
    except FileNotFoundError:
        return False
    return True


@cache
def message_definition(msg_type: str) -> str:
    """Return the rosbag2 ``ros2msg`` schema text for a message type.

    The text is the root ``.msg`` file verbatim; then, walking the field types
    depth first (each file's dependencies in sorted order, each type emitted
    once), for every dependency: ``"\\n"``, a line of 80 ``=``, a line
    ``MSG: pkg/Type`` and that type's ``.msg`` text. This is the concatenation
    rosbag2's ``LocalMessageDefinitionSource::get_full_text`` produces. Results
    are cached.

    Parameters
    ----------
    msg_type : str
        ``'pkg/msg/Type'`` (or ``'pkg/Type'``).

    Returns
    -------
    str
        The complete message definition.

    Raises
    ------
    FileNotFoundError
        If the ``.msg`` file of the type or of a dependency is not installed.
    RecursionError
        If dependencies nest deeper than 50 levels (a cycle).
    """
    root = normalize_msg_type(msg_type)
    seen: set[str] = set()

    def expand(type_name: str, depth: int) -> str:
        if depth <= 0:
            raise RecursionError(f"dependency depth exceeded while resolving {root!r}")
        text = _msg_text(type_name)
        package = type_name.split("/", 1)[0]
        parts = [text]
        for dep in _field_dependencies(text, package):
            if dep in seen:
                continue
            seen.add(dep)
            parts.append("\n" + _DELIMITER + f"MSG: {dep}\n")
            parts.append(expand(normalize_msg_type(dep), depth - 1))
        return "".join(parts)

    return expand(root, _MAX_DEPENDENCY_DEPTH)


@cache
def type_description_hash(msg_type: str) -> str:
    """Return the ``RIHS01_...`` type hash of a message type.

    Read from the ``<Type>.json`` type description installed next to the
    ``.msg`` file (its ``type_hashes`` list).

    Parameters
    ----------
    msg_type : str
        ``'pkg/msg/Type'`` (or ``'pkg/Type'``).

    Returns
    -------
    str
        E.g. ``'RIHS01_3cc97dc7...'``.

    Raises
    ------
    FileNotFoundError
        If the JSON file is not installed.
    KeyError
        If the JSON has no hash for the type.
    """
    name = normalize_msg_type(msg_type)
    doc = json.loads(_interface_file(name, ".json").read_text(encoding="utf-8"))
    for entry in doc.get("type_hashes", []):
        if entry.get("type_name") == name:
            return str(entry["hash_string"])
    raise KeyError(f"no type hash for {name!r} in its type description JSON")


@cache
def message_class(msg_type: str) -> type:
    """Import and return the Python message class of a message type.

    Parameters
    ----------
    msg_type : str
        ``'pkg/msg/Type'`` (or ``'pkg/Type'``).

    Returns
    -------
    type
        E.g. ``nav_msgs.msg.Odometry``.
    """
    name = normalize_msg_type(msg_type)
    try:
        from rosidl_runtime_py.utilities import get_message  # type: ignore[import-not-found]
    except ImportError:
        pkg, namespace, type_name = name.split("/")
        return getattr(importlib.import_module(f"{pkg}.{namespace}"), type_name)
    return get_message(name)


# --------------------------------------------------------------------------------------
# QoS profiles
# --------------------------------------------------------------------------------------

# rmw enum values (identical in rclpy) -> rmw_qos_*_policy_to_str() names.
_HISTORY = {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"}
_RELIABILITY = {
    0: "system_default",
    1: "reliable",
    2: "best_effort",
    3: "unknown",
    4: "best_available",
}
_DURABILITY = {
    0: "system_default",
    1: "transient_local",
    2: "volatile",
    3: "unknown",
    4: "best_available",
}
_LIVELINESS = {
    0: "system_default",
    1: "automatic",
    3: "manual_by_topic",
    4: "unknown",
    5: "best_available",
}
_POLICIES = {
    "history": _HISTORY,
    "reliability": _RELIABILITY,
    "durability": _DURABILITY,
    "liveliness": _LIVELINESS,
}
_DURATIONS = ("deadline", "lifespan", "liveliness_lease_duration")
_QOS_KEYS = (
    "history",
    "depth",
    "reliability",
    "durability",
    "deadline",
    "lifespan",
    "liveliness",
    "liveliness_lease_duration",
    "avoid_ros_namespace_conventions",
)
_NS_PER_S = 1_000_000_000


def default_qos_profile(depth: int = 10) -> dict[str, Any]:
    """Return the dict of rclpy's ``QoSProfile(depth=depth)`` (reliable, volatile, keep_last).

    Parameters
    ----------
    depth : int
        History depth.

    Returns
    -------
    dict
        A profile mapping in the rosbag2 layout (see :func:`qos_profiles_yaml`).
    """
    zero = {"sec": 0, "nsec": 0}
    return {
        "history": "keep_last",
        "depth": int(depth),
        "reliability": "reliable",
        "durability": "volatile",
        "deadline": dict(zero),
        "lifespan": dict(zero),
        "liveliness": "system_default",
        "liveliness_lease_duration": dict(zero),
        "avoid_ros_namespace_conventions": False,
    }


def _policy_name(key: str, value: Any) -> str:
    table = _POLICIES[key]
    if isinstance(value, str):
        name = value.strip().lower()
        if name not in table.values():
            raise ValueError(f"unknown {key} policy {value!r}; expected one of {table.values()}")
        return name
    if isinstance(value, bool):
        raise ValueError(f"invalid {key} policy {value!r}")
    try:
        return table[int(value)]
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"unknown {key} policy {value!r}") from None


def _duration(key: str, value: Any) -> dict[str, int]:
    if isinstance(value, Mapping):
        return {"sec": int(value["sec"]), "nsec": int(value["nsec"])}
    nanoseconds = getattr(value, "nanoseconds", value)  # rclpy Duration or int ns
    if isinstance(nanoseconds, bool) or not isinstance(nanoseconds, int):
        raise ValueError(f"invalid {key} duration {value!r}")
    sec, nsec = divmod(nanoseconds, _NS_PER_S)
    return {"sec": sec, "nsec": nsec}


def qos_profile_dict(profile: Any) -> dict[str, Any]:
    """Convert an ``rclpy.qos.QoSProfile`` into the rosbag2 (metadata v9) profile mapping.

    Policies become the rmw string names rosbag2 Jazzy writes (``keep_last``,
    ``reliable``, ``best_effort``, ``transient_local``, ``volatile``,
    ``automatic``, ``system_default``, ``best_available``, ``unknown``...);
    durations become ``{sec, nsec}`` (``rclpy.duration.Infinite`` maps to
    ``{sec: 9223372036, nsec: 854775807}``, i.e. ``RMW_DURATION_INFINITE``).

    Parameters
    ----------
    profile : rclpy.qos.QoSProfile
        The profile (any object with the same attributes works).

    Returns
    -------
    dict
        Keys ``history, depth, reliability, durability, deadline, lifespan,
        liveliness, liveliness_lease_duration, avoid_ros_namespace_conventions``.
    """
    return _normalize_profile({key: getattr(profile, key) for key in _QOS_KEYS})


def _normalize_profile(profile: Mapping[str, Any]) -> dict[str, Any]:
    unknown = set(profile) - set(_QOS_KEYS)
    if unknown:
        raise ValueError(f"unknown QoS profile keys: {sorted(unknown)}")
    merged = {**default_qos_profile(), **profile}
    out: dict[str, Any] = {}
    for key in _QOS_KEYS:
        value = merged[key]
        if key in _POLICIES:
            out[key] = _policy_name(key, value)
        elif key in _DURATIONS:
            out[key] = _duration(key, value)
        elif key == "depth":
            out[key] = int(value)
        else:
            out[key] = bool(value)
    return out


def _normalize_profiles(profiles: Iterable[Any] | None) -> list[dict[str, Any]]:
    if profiles is None:
        return []
    if isinstance(profiles, Mapping) or hasattr(profiles, "reliability"):
        profiles = [profiles]
    return [
        _normalize_profile(p) if isinstance(p, Mapping) else qos_profile_dict(p) for p in profiles
    ]


def qos_profiles_yaml(profiles: list[dict]) -> str:
    """Serialize offered QoS profiles the way rosbag2 Jazzy stores them in MCAP channels.

    The result is a YAML block sequence of mappings with the keys in rosbag2's
    order, e.g.::

        - history: keep_last
          depth: 10
          reliability: reliable
          durability: volatile
          deadline:
            sec: 0
            nsec: 0
          ...
          avoid_ros_namespace_conventions: false

    without a trailing newline (``YAML::Dump`` output); an empty list gives ``[]``.

    Parameters
    ----------
    profiles : list of dict
        Profile mappings; missing keys take the values of :func:`default_qos_profile`.
        Policies may be rmw names, rmw/rclpy integers or rclpy enums; durations may
        be ``{sec, nsec}``, integer nanoseconds or ``rclpy.duration.Duration``.
        ``rclpy.qos.QoSProfile`` objects are accepted too.

    Returns
    -------
    str
        The YAML text.
    """
    return _dump_yaml(_normalize_profiles(profiles)).rstrip("\n")


def _dump_yaml(data: Any) -> str:
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False, allow_unicode=True)


# --------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------


def storage_file_name(bag_dir: Path | str) -> str:
    """Return the rosbag2 MCAP file name for a bag directory: ``<dir name>_0.mcap``.

    Parameters
    ----------
    bag_dir : Path or str
        The bag directory.

    Returns
    -------
    str
        The file name (:data:`BAG_STORAGE_FILE` if the directory has no name).
    """
    name = Path(bag_dir).resolve().name
    return f"{name}_0.mcap" if name else BAG_STORAGE_FILE


_COMPRESSION = {"zstd": "zstd", "lz4": "lz4", "none": "", "": ""}
"""``compression`` argument -> the chunks' compression name in the file."""
LIBRARY = "swarm_interfaces.bag"
"""The MCAP header's ``library``: the stack's own writer (``bag_chunks.ChunkWriter``)."""


@dataclass
class _Topic:
    name: str
    msg_type: str
    type_hash: str
    qos: list[dict[str, Any]]
    channel_id: int
    count: int = 0


FLUSH_PERIOD_S = 0.5
"""The writer's default wall-clock flush period [s] (what a killed writer loses at most)."""


class BagWriter:
    """Write a rosbag2-compatible MCAP bag directory.

    Parameters
    ----------
    bag_dir : Path or str
        Bag directory to create. It may exist only if it is empty.
    flush_period_s : float
        Wall-time period after which the open chunk is closed and the file is
        flushed; bounds what a killed writer loses. ``<= 0`` flushes on every write.
    chunk_size : int
        Uncompressed chunk size (bytes) at which a chunk is closed regardless of time.
    custom_data : dict of str to str, optional
        ``custom_data`` mapping for ``metadata.yaml``.
    metadata_records : dict of str to (dict of str to str), optional
        Further MCAP metadata records (name -> string map), written at the start of the
        file so that a file cut short by a crash still has them (rosbag2 ignores them).
    compression : {'zstd', 'lz4', 'none'}
        Chunk compression.
    background_flush : bool
        Also flush from a daemon thread when writes pause, so that the last
        messages before an idle period reach the disk within ``flush_period_s``.

    Raises
    ------
    FileExistsError
        If ``bag_dir`` exists and is not an empty directory.

    Notes
    -----
    All methods are thread-safe. Flushing writes to the OS (page cache), which
    survives SIGKILL of the process; it does not ``fsync`` (power loss is not covered,
    except ``metadata.yaml`` which is fsynced on close).
    """

    def __init__(
        self,
        bag_dir: Path | str,
        *,
        flush_period_s: float = FLUSH_PERIOD_S,
        chunk_size: int = 1 << 20,
        custom_data: dict[str, str] | None = None,
        metadata_records: Mapping[str, Mapping[str, str]] | None = None,
        compression: str = "zstd",
        background_flush: bool = True,
    ) -> None:
        self._dir = Path(bag_dir)
        if self._dir.exists():
            if not self._dir.is_dir():
                raise FileExistsError(f"bag path exists and is not a directory: {self._dir}")
            if any(self._dir.iterdir()):
                raise FileExistsError(f"bag directory exists and is not empty: {self._dir}")
        if compression.lower() not in _COMPRESSION:
            raise ValueError(f"unknown compression {compression!r}")
        self._dir.mkdir(parents=True, exist_ok=True)
        self._file_name = storage_file_name(self._dir)
        self._path = self._dir / self._file_name
        self._flush_period_s = float(flush_period_s)
        self._custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self._ros_distro = os.environ.get("ROS_DISTRO") or ROS_DISTRO_DEFAULT
        self._lock = threading.RLock()
        self._topics: dict[str, _Topic] = {}
        self._schema_ids: dict[str, int] = {}
        self._message_count = 0
        self._start_ns: int | None = None
        self._end_ns: int | None = None
        self._flushed_count = 0
        self._flush_count = 0
        self._closed = False

        self._stream = open(self._path, "wb")  # closed in close()
        self._writer = ChunkWriter(
            self._stream,
            chunk_size=int(chunk_size),
            compression=_COMPRESSION[compression.lower()],
        )
        self._writer.start(profile="ros2", library=LIBRARY)
        # Lets rosbag2 parse the v9 QoS strings of a bare (e.g. truncated) .mcap file.
        self._writer.add_metadata("rosbag2", {"serialized_metadata": self._serialized_metadata()})
        for name, values in (metadata_records or {}).items():
            if name == "rosbag2":
                raise ValueError("metadata record 'rosbag2' is the writer's own")
            self._writer.add_metadata(str(name), {str(k): str(v) for k, v in values.items()})
        self._stream.flush()
        self._last_flush = time.monotonic()

        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if background_flush and self._flush_period_s > 0:
            self._thread = threading.Thread(
                target=_background_flush,
                args=(weakref.ref(self), self._stop, self._flush_period_s),
                name=f"BagWriter-flush:{self._dir.name}",
                daemon=True,
            )
            self._thread.start()

    # -- properties -------------------------------------------------------------------

    @property
    def bag_dir(self) -> Path:
        """Path: the bag directory."""
        return self._dir

    @property
    def storage_path(self) -> Path:
        """Path: the MCAP file inside the bag directory."""
        return self._path

    @property
    def message_counts(self) -> dict[str, int]:
        """dict of str to int: messages written per topic (every added topic is listed)."""
        with self._lock:
            return {name: t.count for name, t in self._topics.items()}

    @property
    def flushed_message_count(self) -> int:
        """int: messages known to be in the file (handed to the OS) as of the last flush."""
        with self._lock:
            return self._flushed_count

    @property
    def flush_count(self) -> int:
        """int: number of flushes that wrote at least one message."""
        with self._lock:
            return self._flush_count

    @property
    def closed(self) -> bool:
        """bool: whether :meth:`close` has run."""
        return self._closed

    # -- writing ----------------------------------------------------------------------

    def add_topic(
        self,
        name: str,
        msg_type: str,
        qos_profiles: list[dict] | None = None,
        *,
        definition: str | None = None,
        type_hash: str | None = None,
    ) -> None:
        """Register a topic (MCAP channel). Idempotent per topic name.

        Parameters
        ----------
        name : str
            Topic name, e.g. ``'/uav0/odom'``.
        msg_type : str
            ``'pkg/msg/Type'`` (``'pkg/Type'`` is accepted).
        qos_profiles : list of dict, optional
            Offered QoS profiles (dicts or ``rclpy.qos.QoSProfile``); defaults to
            ``[default_qos_profile()]``.
        definition, type_hash : str, optional
            The message definition and ``RIHS01_...`` hash to store, when they come from
            elsewhere (a bag being recovered) rather than from the installed interfaces.

        Raises
        ------
        ValueError
            If the topic exists with another type, or the type name is invalid.
        FileNotFoundError
            If the message definition or type hash is not installed.
        RuntimeError
            If the writer is closed.
        """
        msg_type = normalize_msg_type(msg_type)
        with self._lock:
            self._check_open()
            existing = self._topics.get(name)
            if existing is not None:
                if existing.msg_type != msg_type:
                    raise ValueError(
                        f"topic {name!r} already added with type {existing.msg_type!r}, "
                        f"not {msg_type!r}"
                    )
                return
            profiles = _normalize_profiles(
                [default_qos_profile()] if qos_profiles is None else qos_profiles
            )
            if type_hash is None:
                type_hash = type_description_hash(msg_type)
            schema_id = self._schema_ids.get(msg_type)
            if schema_id is None:
                if definition is None:
                    definition = message_definition(msg_type)
                schema_id = self._writer.register_schema(
                    name=msg_type, encoding="ros2msg", data=definition.encode("utf-8")
                )
                self._schema_ids[msg_type] = schema_id
            channel_id = self._writer.register_channel(
                topic=name,
                message_encoding="cdr",
                schema_id=schema_id,
                metadata={
                    "offered_qos_profiles": qos_profiles_yaml(profiles),
                    "topic_type_hash": type_hash,
                },
            )
            self._topics[name] = _Topic(name, msg_type, type_hash, profiles, channel_id)

    def write(
        self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None
    ) -> None:
        """Append one serialized message.

        Parameters
        ----------
        topic : str
            A topic registered with :meth:`add_topic`.
        data : bytes
            CDR bytes including the 4-byte encapsulation header, as returned by
            ``rclpy.serialization.serialize_message``.
        log_time_ns : int
            Receive/record time in nanoseconds (rosbag2 ``recv_timestamp``).
        publish_time_ns : int, optional
            Publish time in nanoseconds; defaults to ``log_time_ns``.

        Raises
        ------
        KeyError
            If the topic was not added.
        RuntimeError
            If the writer is closed.
        """
        log_time_ns = int(log_time_ns)
        if log_time_ns < 0:
            raise ValueError(f"log_time_ns must be >= 0, got {log_time_ns}")
        publish = log_time_ns if publish_time_ns is None else int(publish_time_ns)
        with self._lock:
            self._check_open()
            entry = self._topics.get(topic)
            if entry is None:
                raise KeyError(f"topic {topic!r} was not added to the bag")
            entry.count += 1
            # positional: a recorder writes every message of the run through here
            self._writer.add_message(
                entry.channel_id, log_time_ns, bytes(data), publish, entry.count
            )
            self._message_count += 1
            if self._end_ns is None:
                self._start_ns = self._end_ns = log_time_ns
            elif log_time_ns > self._end_ns:
                self._end_ns = log_time_ns
            elif log_time_ns < self._start_ns:
                self._start_ns = log_time_ns
            if time.monotonic() - self._last_flush >= self._flush_period_s:
                self._flush_locked()

    def write_message(self, topic: str, msg: Any, log_time_ns: int) -> None:
        """Serialize a ROS message with rclpy and :meth:`write` it (CDR bytes as they are).

        Parameters
        ----------
        topic : str
            A topic registered with :meth:`add_topic`.
        msg : object
            A ROS 2 Python message instance of the topic's type, or its CDR bytes.
        log_time_ns : int
            Record time in nanoseconds.
        """
        if not isinstance(msg, bytes):
            from rclpy.serialization import serialize_message

            msg = serialize_message(msg)
        self.write(topic, msg, log_time_ns)

    def flush(self) -> None:
        """Close the open chunk and flush the file now (no-op when nothing is pending)."""
        with self._lock:
            if not self._closed:
                self._flush_locked()

    def _flush_locked(self) -> None:
        self._last_flush = time.monotonic()
        if self._flushed_count == self._message_count:
            return
        self._writer.flush()  # finalizes the chunk (incl. schema/channel records) + flushes
        self._flushed_count = self._message_count
        self._flush_count += 1

    def _maybe_background_flush(self) -> None:
        with self._lock:
            if self._closed or self._flushed_count == self._message_count:
                return
            if time.monotonic() - self._last_flush >= self._flush_period_s:
                self._flush_locked()

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"BagWriter for {self._dir} is closed")

    # -- closing ----------------------------------------------------------------------

    def _metadata(self) -> dict[str, Any]:
        start = self._start_ns or 0
        duration = (self._end_ns - start) if self._end_ns is not None else 0
        return {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": self._message_count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": t.name,
                        "type": t.msg_type,
                        "serialization_format": "cdr",
                        # Metadata v9 (Jazzy) stores a YAML sequence here, not a string.
                        "offered_qos_profiles": [dict(p) for p in t.qos],
                        "type_description_hash": t.type_hash,
                    },
                    "message_count": t.count,
                }
                for t in self._topics.values()
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self._file_name],
            "files": [
                {
                    "path": self._file_name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": self._message_count,
                }
            ],
            "custom_data": dict(self._custom_data),
            "ros_distro": self._ros_distro,
        }

    def _serialized_metadata(self) -> str:
        return _dump_yaml(self._metadata())

    def close(self) -> Path:
        """Finish the MCAP (summary, indexes, footer) and write ``metadata.yaml``.

        ``metadata.yaml`` is written to a temporary file, fsynced and renamed into
        place. Calling ``close`` again does nothing.

        Returns
        -------
        Path
            The bag directory.
        """
        with self._lock:
            if self._closed:
                return self._dir
            self._closed = True
            self._stop.set()
            try:
                self._writer.add_metadata(
                    "rosbag2", {"serialized_metadata": self._serialized_metadata()}
                )
                self._writer.finish()
            finally:
                self._stream.close()
            self._flushed_count = self._message_count
            text = _dump_yaml({"rosbag2_bagfile_information": self._metadata()})
            tmp = self._dir / f".{METADATA_FILE}.tmp"
            with open(tmp, "w", encoding="utf-8") as fh:
                fh.write(text)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, self._dir / METADATA_FILE)
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        return self._dir

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return f"BagWriter({str(self._dir)!r}, {state}, {self._message_count} messages)"


def _background_flush(ref: weakref.ref, stop: threading.Event, period: float) -> None:
    """Flush a :class:`BagWriter` while its writes are idle; exits when it closes or dies."""
    while not stop.wait(period / 2.0):
        writer = ref()
        if writer is None:
            return
        try:
            writer._maybe_background_flush()
        except Exception:  # the file is unusable; write() will surface the error
            return
        finally:
            del writer


# --------------------------------------------------------------------------------------
# Reader
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BagMessage:
    """One serialized message read from a bag.

    Attributes
    ----------
    topic : str
        Topic name.
    msg_type : str
        ``'pkg/msg/Type'``.
    log_time_ns : int
        Record (receive) time, ns.
    publish_time_ns : int
        Publish time, ns.
    data : bytes
        CDR bytes (with encapsulation header).
    """

    topic: str
    msg_type: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


class _McapFile:
    """One MCAP file: indexed access when its summary is valid, streaming otherwise."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.indexed = False
        self.problem: str | None = None
        self.tail_error: str | None = None
        self.streamed_messages: int | None = None
        self._channels: dict[int, Channel] = {}
        self._schemas: dict[int, Schema] = {}
        self._counts: dict[int, int] | None = None
        self._chunk_indexes: list = []
        self.by_index = False
        """Indexed, and every chunk has message indexes: read through them (bag_chunks)."""
        self._probe()

    def _probe(self) -> None:
        with open(self.path, "rb") as f:
            size = f.seek(0, io.SEEK_END)
            f.seek(0)
            if size < 2 * len(MAGIC) or f.read(len(MAGIC)) != MAGIC:
                raise ValueError(f"{self.path} is not an MCAP file")
            f.seek(size - len(MAGIC))
            if f.read(len(MAGIC)) != MAGIC:
                self.problem = "no footer (file truncated, writer did not close)"
                return
            f.seek(0)
            try:
                summary = SeekingReader(f).get_summary()
            except Exception as exc:  # corrupt tail
                self.problem = f"unreadable summary ({type(exc).__name__}: {exc})"
                return
            if summary is None:
                self.problem = "no summary section (unindexed file)"
                return
            if summary.statistics is None or (
                summary.statistics.message_count and not summary.chunk_indexes
            ):
                self.problem = "summary lacks statistics or chunk indexes"
                return
            self.indexed = True
            self._chunk_indexes = list(summary.chunk_indexes)
            self.by_index = has_message_indexes(self._chunk_indexes)
            self._channels = dict(summary.channels)
            self._schemas = dict(summary.schemas)
            self._counts = dict(summary.statistics.channel_message_counts)

    def _stream_records(self) -> Iterator[Any]:
        """Yield records up to the first error, recording it in ``tail_error``."""
        with open(self.path, "rb") as f:
            try:
                yield from StreamReader(f, skip_magic=False).records
            except Exception as exc:  # torn tail: EOF inside a record, bad chunk, ...
                self.tail_error = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__

    def _scan(self) -> None:
        counts: dict[int, int] = {}
        for record in self._stream_records():
            if isinstance(record, Schema):
                self._schemas[record.id] = record
            elif isinstance(record, Channel):
                self._channels[record.id] = record
                counts.setdefault(record.id, 0)
            elif isinstance(record, Message) and record.channel_id in self._channels:
                counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
        self._counts = counts
        self.streamed_messages = sum(counts.values())

    def metadata_record(self, name: str) -> dict[str, str] | None:
        """The first MCAP metadata record called ``name`` (indexed or streamed)."""
        with open(self.path, "rb") as f:
            if self.indexed:
                for record in SeekingReader(f).iter_metadata():
                    if record.name == name:
                        return dict(record.metadata)
                return None
        for record in self._stream_records():  # the writer's records precede the messages
            if isinstance(record, Metadata) and record.name == name:
                return dict(record.metadata)
            if isinstance(record, Message):
                return None
        return None

    def _ensure_meta(self) -> None:
        if self._counts is None:
            self._scan()

    def _msg_type(self, channel: Channel) -> str:
        schema = self._schemas.get(channel.schema_id)
        return schema.name if schema is not None else ""

    def topics(self) -> dict[str, str]:
        self._ensure_meta()
        return {ch.topic: self._msg_type(ch) for _, ch in sorted(self._channels.items())}

    def message_counts(self) -> dict[str, int]:
        self._ensure_meta()
        assert self._counts is not None
        out: dict[str, int] = {}
        for cid, channel in sorted(self._channels.items()):
            out[channel.topic] = out.get(channel.topic, 0) + int(self._counts.get(cid, 0))
        return out

    def _channel_ids(self, topics: set[str] | None) -> dict[int, str] | None:
        """Channel id -> topic of the wanted topics; None when a topic has several channels
        (then the ``mcap`` reader merges them)."""
        ids = {
            cid: ch.topic
            for cid, ch in self._channels.items()
            if topics is None or ch.topic in topics
        }
        return ids if len(set(ids.values())) == len(ids) else None

    def columns(self, topics: set[str]) -> dict[str, TopicColumns]:
        """Each of ``topics``' messages in log-time order (a topic with none is absent)."""
        ids = self._channel_ids(topics) if self.by_index else None
        if ids is not None:
            found = read_channels(self.path, self._chunk_indexes, set(ids))
            return {ids[cid]: cols for cid, cols in found.items() if len(cols)}
        gathered: dict[str, list[BagMessage]] = {}
        for msg in self.messages(topics, log_time_order=True):
            gathered.setdefault(msg.topic, []).append(msg)
        return {
            topic: TopicColumns(
                np.array([m.log_time_ns for m in msgs], dtype=np.int64),
                np.array([m.publish_time_ns for m in msgs], dtype=np.int64),
                None,
                [m.data for m in msgs],
            )
            for topic, msgs in gathered.items()
        }

    def _indexed_messages(self, ids: dict[int, str], log_time_order: bool) -> Iterator[BagMessage]:
        """The messages of the channels ``ids`` read through the message indexes, in the
        order the ``mcap`` reader gives: by log time, equal times in file order (or in file
        order)."""
        found = [
            (ids[cid], self._msg_type(self._channels[cid]), cols)
            for cid, cols in read_channels(self.path, self._chunk_indexes, set(ids)).items()
            if len(cols)
        ]
        if not found:
            return
        position = np.concatenate([cols.file_position for _, _, cols in found])
        log = np.concatenate([cols.log_time_ns for _, _, cols in found])
        which = np.concatenate([np.full(len(c), k) for k, (_, _, c) in enumerate(found)])
        within = np.concatenate([np.arange(len(c)) for _, _, c in found])
        order = np.lexsort((position, log)) if log_time_order else np.argsort(position)
        for k, i in zip(which[order].tolist(), within[order].tolist(), strict=True):
            topic, msg_type, cols = found[k]
            yield BagMessage(
                topic=topic,
                msg_type=msg_type,
                log_time_ns=int(cols.log_time_ns[i]),
                publish_time_ns=int(cols.publish_time_ns[i]),
                data=cols.data(i),
            )

    def messages(
        self, topics: set[str] | None, log_time_order: bool = True
    ) -> Iterator[BagMessage]:
        ids = self._channel_ids(topics) if self.by_index else None
        if ids is not None:
            yield from self._indexed_messages(ids, log_time_order)
            return
        if self.indexed:
            with open(self.path, "rb") as f:
                reader = SeekingReader(f)
                for schema, channel, message in reader.iter_messages(
                    topics=None if topics is None else sorted(topics),
                    log_time_order=log_time_order,
                ):
                    yield BagMessage(
                        topic=channel.topic,
                        msg_type=schema.name if schema is not None else "",
                        log_time_ns=message.log_time,
                        publish_time_ns=message.publish_time,
                        data=bytes(message.data),
                    )
            return
        # Streaming fallback: collect complete messages, then order them by log time
        # (stable, so equal stamps keep file order).
        channels: dict[int, Channel] = {}
        schemas: dict[int, Schema] = {}
        found: list[BagMessage] = []
        for record in self._stream_records():
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None or (topics is not None and channel.topic not in topics):
                    continue
                schema = schemas.get(channel.schema_id)
                found.append(
                    BagMessage(
                        topic=channel.topic,
                        msg_type=schema.name if schema is not None else "",
                        log_time_ns=record.log_time,
                        publish_time_ns=record.publish_time,
                        data=bytes(record.data),
                    )
                )
        if topics is None:
            self.streamed_messages = len(found)
        if log_time_order:
            found.sort(key=lambda m: m.log_time_ns)
        yield from found


class BagReader:
    """Read a bag written by :class:`BagWriter` (or by rosbag2 with MCAP storage).

    Parameters
    ----------
    bag_dir : Path or str
        A bag directory (``metadata.yaml`` is read when present; otherwise every
        ``*.mcap`` in it is read) or the path of one ``.mcap`` file.

    Attributes
    ----------
    path : Path
        The path given.
    files : list of Path
        The MCAP files read.
    truncated : bool
        True when some file has no valid summary/index (typically a writer that
        was killed); its messages are then recovered by streaming.
    warning : str or None
        One-line description of the problem when ``truncated``.

    Raises
    ------
    FileNotFoundError
        If the path does not exist or a directory holds no MCAP file.
    """

    def __init__(self, bag_dir: Path | str) -> None:
        self.path = Path(bag_dir)
        self._metadata: dict | None = None
        if self.path.is_dir():
            meta_path = self.path / METADATA_FILE
            if meta_path.is_file():
                self._metadata = yaml.safe_load(meta_path.read_text(encoding="utf-8"))
            files = self._files_from_metadata(self.path)
            if files is None:
                files = sorted(self.path.glob("*.mcap"))
            if not files:
                raise FileNotFoundError(f"no .mcap file in bag directory {self.path}")
        elif self.path.is_file():
            files = [self.path]
            meta_path = self.path.parent / METADATA_FILE
            if meta_path.is_file():
                doc = yaml.safe_load(meta_path.read_text(encoding="utf-8"))
                listed = self._relative_paths(doc)
                if listed is not None and self.path.name in listed:
                    self._metadata = doc
        else:
            raise FileNotFoundError(f"no bag at {self.path}")
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise FileNotFoundError(f"bag files listed in metadata.yaml are missing: {missing}")
        self.files: list[Path] = files
        self._mcaps = [_McapFile(f) for f in files]
        bad = [m for m in self._mcaps if not m.indexed]
        self.truncated = bool(bad)
        self._warning_base = (
            "; ".join(f"{m.path.name}: {m.problem}" for m in bad)
            + "; recovering complete messages by streaming"
            if bad
            else None
        )

    @staticmethod
    def _relative_paths(doc: Any) -> list[str] | None:
        try:
            paths = doc["rosbag2_bagfile_information"]["relative_file_paths"]
        except (KeyError, TypeError):
            return None
        return [PurePath(p).name for p in paths] if paths else None

    def _files_from_metadata(self, directory: Path) -> list[Path] | None:
        names = self._relative_paths(self._metadata)
        return None if names is None else [directory / n for n in names]

    # -- properties -------------------------------------------------------------------

    @property
    def metadata(self) -> dict | None:
        """dict or None: the parsed ``metadata.yaml`` document, if the bag has one."""
        return self._metadata

    def metadata_record(self, name: str) -> dict[str, str] | None:
        """Return the MCAP metadata record ``name`` (see ``BagWriter(metadata_records=)``).

        Read from the summary of an indexed file, by streaming a truncated one.

        Returns
        -------
        dict of str to str or None
            The record's map, from the first file that has it; None when none has.
        """
        for m in self._mcaps:
            found = m.metadata_record(name)
            if found is not None:
                return found
        return None

    @property
    def warning(self) -> str | None:
        """str or None: one-line description of the truncation, when ``truncated``."""
        if self._warning_base is None:
            return None
        details = []
        for m in self._mcaps:
            if m.indexed:
                continue
            if m.streamed_messages is not None:
                details.append(f"{m.path.name}: {m.streamed_messages} complete messages")
            if m.tail_error:
                details.append(f"{m.path.name} stream ended with {m.tail_error}")
        line = self._warning_base + (f" ({'; '.join(details)})" if details else "")
        return " ".join(line.split())

    @property
    def topics(self) -> dict[str, str]:
        """dict of str to str: topic name -> ``pkg/msg/Type``, from the MCAP channels."""
        out: dict[str, str] = {}
        for m in self._mcaps:
            for name, msg_type in m.topics().items():
                out.setdefault(name, msg_type)
        return out

    def message_counts(self) -> dict[str, int]:
        """Return messages per topic as stored in the MCAP file(s).

        Uses the MCAP statistics record of indexed files and a streaming count of
        complete messages for truncated ones (not ``metadata.yaml``).

        Returns
        -------
        dict of str to int
            Topic name -> count (topics without messages map to 0).
        """
        out: dict[str, int] = {}
        for m in self._mcaps:
            for name, count in m.message_counts().items():
                out[name] = out.get(name, 0) + count
        return out

    def messages(
        self, topics: Iterable[str] | None = None, log_time_order: bool = True
    ) -> Iterator[BagMessage]:
        """Iterate over serialized messages in log-time order.

        Parameters
        ----------
        topics : iterable of str, optional
            Only these topics (default: all).
        log_time_order : bool
            False: in file order instead (much faster on large bags; for readers that sort
            by stamp themselves).

        Yields
        ------
        BagMessage
            The messages. For a truncated file every complete message (all chunks
            before the torn tail) is yielded; no exception is raised for the tail.
        """
        wanted = None if topics is None else {topics} if isinstance(topics, str) else set(topics)
        iterators = [m.messages(wanted, log_time_order) for m in self._mcaps]
        if len(iterators) == 1 or not log_time_order:
            for iterator in iterators:
                yield from iterator
        else:
            yield from heapq.merge(*iterators, key=lambda msg: msg.log_time_ns)

    def columns(self, topics: Iterable[str]) -> dict[str, TopicColumns]:
        """Each topic's messages as arrays (:class:`~swarm_interfaces.bag_chunks.TopicColumns`)
        in log-time order, equal times in file order; a topic without messages is absent.

        An indexed file is read through its message indexes, every message of a chunk at
        once (``bag_chunks``): the way to read the per-step topics of a long run. A
        truncated file's complete messages are streamed, as :meth:`messages` does.
        """
        wanted = {topics} if isinstance(topics, str) else set(topics)
        per_file = [m.columns(wanted) for m in self._mcaps]
        if len(per_file) == 1:
            return per_file[0]
        out: dict[str, TopicColumns] = {}
        for topic in wanted:
            parts = [f[topic] for f in per_file if topic in f]
            if not parts:
                continue
            log = np.concatenate([p.log_time_ns for p in parts])
            order = np.argsort(log, kind="stable")
            items = [p.data(i) for p in parts for i in range(len(p))]
            out[topic] = TopicColumns(
                log[order],
                np.concatenate([p.publish_time_ns for p in parts])[order],
                None,
                [items[i] for i in order],
            )
        return out

    def decoded(self, topics: Iterable[str] | None = None) -> Iterator[tuple[BagMessage, object]]:
        """Iterate over messages deserialized with rclpy into their Python classes.

        Parameters
        ----------
        topics : iterable of str, optional
            Only these topics (default: all).

        Yields
        ------
        tuple of (BagMessage, object)
            The raw message and the deserialized ROS message instance.
        """
        from rclpy.serialization import deserialize_message

        for msg in self.messages(topics):
            yield msg, deserialize_message(msg.data, message_class(msg.msg_type))

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc_info: object) -> None:
        return None

    def __repr__(self) -> str:
        flag = ", truncated" if self.truncated else ""
        return f"BagReader({str(self.path)!r}{flag})"
