"""MCAP chunks written and read in bulk: the stack's own MCAP writer, and reading an indexed
file's messages a chunk at a time through its message indexes.

Writing (:class:`ChunkWriter`): a message is one ``struct`` call and two appends to the open
chunk. Reading (:func:`read_channels`): a chunk holds the records of about a megabyte of
messages; after it the writer puts one Message Index record per channel: ``(log_time,
offset)`` of each of the channel's messages in the chunk's uncompressed records. With those, a
chunk's messages of the wanted channels are found with numpy, not by walking every record in
Python: the log time comes from the index, the record's length and publish time from fixed
offsets in its header (opcode u8, length u64, channel_id u16, sequence u32, log_time u64,
publish_time u64, then the data), all the messages of a chunk at once. The ``mcap`` library's
reader builds a record object per message; its writer spent about 7 µs a message (2.7 µs
here, with :class:`~swarm_interfaces.bag.BagWriter`'s own checks).

Only files whose every chunk has message indexes are read this way (:func:`has_message_indexes`;
this writer and rosbag2's write them); others go through the ``mcap`` library's reader. The
record layouts are the MCAP specification's (mcap.dev/spec).
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

import numpy as np

MAGIC = b"\x89MCAP0\r\n"
"""The first and last bytes of an MCAP file."""
_OP = {
    "header": 0x01,
    "footer": 0x02,
    "schema": 0x03,
    "channel": 0x04,
    "message": 0x05,
    "chunk": 0x06,
    "message_index": 0x07,
    "chunk_index": 0x08,
    "statistics": 0x0B,
    "metadata": 0x0C,
    "metadata_index": 0x0D,
    "summary_offset": 0x0E,
    "data_end": 0x0F,
}
"""Record opcodes."""
_RECORD_HEAD = struct.Struct("<BQ")
"""Every record's opcode and length (of what follows)."""
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
"""A Message record before its data: opcode, record length, channel_id, sequence, log_time,
publish_time."""
_LENGTH_AT, _PUBLISH_AT = 1, _MESSAGE_HEAD.size - 8
_MESSAGE_FIELDS = _MESSAGE_HEAD.size - _RECORD_HEAD.size
"""Bytes of a Message record's length that are not its data."""
_U64 = struct.Struct("<Q")


@dataclass
class TopicColumns:
    """One topic's messages, sorted by log time (equal times in file order).

    ``rows``: the data as an ``(n, size)`` uint8 array when every message has the same size
    (the per-step topics), else None and ``items`` holds each message's bytes.
    ``file_position``: where each message is in the file (the chunk's ordinal times 2**40 plus
    the record's offset in it): sorting on it gives the file's order."""

    log_time_ns: np.ndarray
    publish_time_ns: np.ndarray
    rows: np.ndarray | None
    items: list[bytes] | None = None
    file_position: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.log_time_ns)

    def data(self, i: int) -> bytes:
        """The CDR bytes of message ``i``."""
        return self.rows[i].tobytes() if self.rows is not None else self.items[i]


def has_message_indexes(chunk_indexes) -> bool:
    """Every chunk names the message index of its channels (an empty chunk needs none)."""
    return all(c.message_index_offsets or c.uncompressed_size == 0 for c in chunk_indexes)


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise ValueError(f"unknown chunk compression {compression!r}")


def _chunk_records(f, chunk_index) -> bytes:
    """The uncompressed records of the chunk that ``chunk_index`` points at."""
    f.seek(chunk_index.chunk_start_offset)
    raw = f.read(chunk_index.chunk_length)
    if len(raw) != chunk_index.chunk_length or raw[0] != _OP["chunk"]:
        raise ValueError(f"no chunk at offset {chunk_index.chunk_start_offset}")
    at = _RECORD_HEAD.size + 8 + 8  # message start and end times
    (size,) = _U64.unpack_from(raw, at)
    at += 8 + 4  # uncompressed size, crc
    (name_length,) = struct.unpack_from("<I", raw, at)
    compression = raw[at + 4 : at + 4 + name_length].decode()
    at += 4 + name_length
    (length,) = _U64.unpack_from(raw, at)
    records = _decompress(compression, raw[at + 8 : at + 8 + length], size)
    if len(records) != size:
        raise ValueError(f"chunk at offset {chunk_index.chunk_start_offset}: size differs")
    return records


def _message_index(f, offset: int) -> tuple[np.ndarray, np.ndarray]:
    """``(log_times, offsets)`` of one Message Index record at file offset ``offset``."""
    f.seek(offset)
    head = f.read(_RECORD_HEAD.size + 2 + 4)  # channel_id, the pairs' byte length
    if len(head) != _RECORD_HEAD.size + 6 or head[0] != _OP["message_index"]:
        raise ValueError(f"no message index at offset {offset}")
    (size,) = struct.unpack_from("<I", head, _RECORD_HEAD.size + 2)
    pairs = np.frombuffer(f.read(size), dtype="<u8").reshape(-1, 2)
    return pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64)


def _at(buf: np.ndarray, offsets: np.ndarray, width: int) -> np.ndarray:
    """``width`` bytes at each offset of ``buf`` as an ``(n, width)`` array."""
    return buf[offsets[:, None] + np.arange(width)]


def read_channels(path, chunk_indexes, channel_ids: set[int]) -> dict[int, TopicColumns]:
    """Every message of the channels ``channel_ids`` in the indexed MCAP file at ``path``
    (``chunk_indexes``: its summary's), per channel. ValueError on a chunk or index that is
    not where its index says."""
    pieces: dict[int, list[tuple]] = {c: [] for c in channel_ids}
    chunks = sorted(chunk_indexes, key=lambda c: c.chunk_start_offset)
    with open(path, "rb") as f:
        for ordinal, chunk in enumerate(chunks):
            wanted = [c for c in chunk.message_index_offsets if c in channel_ids]
            if not wanted:
                continue
            records = _chunk_records(f, chunk)
            buf = np.frombuffer(records, dtype=np.uint8)
            for channel in wanted:
                log, offsets = _message_index(f, chunk.message_index_offsets[channel])
                if not len(log):
                    continue
                order = np.argsort(offsets, kind="stable")
                log, offsets = log[order], offsets[order]
                if offsets.max() + _MESSAGE_HEAD.size > len(buf):
                    raise ValueError(f"message index of channel {channel} points past its chunk")
                length = _at(buf, offsets + _LENGTH_AT, 8).view("<u8").ravel().astype(np.int64)
                publish = _at(buf, offsets + _PUBLISH_AT, 8).view("<u8").ravel().astype(np.int64)
                sizes = length - _MESSAGE_FIELDS
                starts = offsets + _MESSAGE_HEAD.size
                if np.any(sizes < 0) or np.any(starts + sizes > len(buf)):
                    raise ValueError(f"a message of channel {channel} runs past its chunk")
                if np.all(sizes == sizes[0]):
                    data = _at(buf, starts, int(sizes[0]))
                else:
                    data = [records[s : s + z] for s, z in zip(starts, sizes, strict=True)]
                pieces[channel].append((log, publish, data, (ordinal << 40) + offsets))
    return {c: _joined(p) for c, p in pieces.items()}


def _joined(pieces: list[tuple]) -> TopicColumns:
    if not pieces:
        empty = np.zeros(0, dtype=np.int64)
        return TopicColumns(empty, empty, np.zeros((0, 0), dtype=np.uint8), None, empty)
    log = np.concatenate([p[0] for p in pieces])
    order = np.argsort(log, kind="stable")  # file order kept for equal times
    log = log[order]
    publish = np.concatenate([p[1] for p in pieces])[order]
    position = np.concatenate([p[3] for p in pieces])[order]
    arrays = [p[2] for p in pieces if isinstance(p[2], np.ndarray)]
    if len(arrays) == len(pieces) and len({a.shape[1] for a in arrays}) == 1:
        return TopicColumns(log, publish, np.concatenate(arrays)[order], None, position)
    items = []
    for piece in pieces:
        data = piece[2]
        items += [row.tobytes() for row in data] if isinstance(data, np.ndarray) else data
    return TopicColumns(log, publish, None, [items[i] for i in order], position)


# -- writing ---------------------------------------------------------------------------------


def _string(text: str) -> bytes:
    raw = text.encode("utf-8")
    return struct.pack("<I", len(raw)) + raw


def _map(values: dict[str, str]) -> bytes:
    body = b"".join(_string(k) + _string(v) for k, v in sorted(values.items()))
    return struct.pack("<I", len(body)) + body


def _record(name: str, body: bytes) -> bytes:
    return _RECORD_HEAD.pack(_OP[name], len(body)) + body


class ChunkWriter:
    """An MCAP writer made for many small messages: a message costs one ``struct`` call and
    two appends to the open chunk (the ``mcap`` library's writer, which builds record objects,
    spent 1.6 s on the 217,000 messages of a 200 s ``fire`` bag; this one 0.6 s).

    The file: magic, header; schemas, channels and metadata records outside chunks, each
    written when it is registered (before any message of it, so a file cut short streams);
    chunks (zstd, lz4 or none) each followed by one message index per channel in it; at
    :meth:`finish` the data end, a summary (schemas, channels, statistics, chunk indexes,
    metadata indexes), its offsets, the footer (with the summary's CRC) and magic. The same
    methods as the ``mcap`` writer that :class:`~swarm_interfaces.bag.BagWriter` used."""

    def __init__(self, stream, chunk_size: int = 1 << 20, compression: str = "zstd"):
        if compression not in ("zstd", "lz4", ""):
            raise ValueError(f"unknown compression {compression!r}")
        self._stream = stream
        self._chunk_size = int(chunk_size)
        self._compression = compression
        self._compress = _compressor(compression)
        self._offset = 0
        self._schemas: list[bytes] = []
        self._channels: list[bytes] = []
        self._chunk_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._counts: dict[int, int] = {}
        self._message_count = 0
        self._times: tuple[int, int] | None = None
        self._chunk = bytearray()
        self._chunk_index: dict[int, list[int]] = {}
        """Channel -> ``[log_time, offset, log_time, offset, ...]`` in the open chunk."""

    def _write(self, data: bytes) -> int:
        at = self._offset
        self._stream.write(data)
        self._offset += len(data)
        return at

    def start(self, profile: str, library: str) -> None:
        self._write(MAGIC + _record("header", _string(profile) + _string(library)))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema_id = len(self._schemas) + 1  # 0: no schema
        body = struct.pack("<H", schema_id) + _string(name) + _string(encoding)
        record = _record("schema", body + struct.pack("<I", len(data)) + data)
        self._schemas.append(record)
        self._write(record)
        return schema_id

    def register_channel(
        self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str]
    ) -> int:
        channel_id = len(self._channels)
        body = struct.pack("<HH", channel_id, schema_id) + _string(topic)
        record = _record("channel", body + _string(message_encoding) + _map(metadata))
        self._channels.append(record)
        self._counts[channel_id] = 0
        self._write(record)
        return channel_id

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        record = _record("metadata", _string(name) + _map(data))
        at = self._write(record)
        index = struct.pack("<QQ", at, len(record)) + _string(name)
        self._metadata_indexes.append(_record("metadata_index", index))

    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int
    ) -> None:
        chunk = self._chunk
        at = len(chunk)
        chunk += _MESSAGE_HEAD.pack(
            _OP["message"],
            _MESSAGE_FIELDS + len(data),
            channel_id,
            sequence,
            log_time,
            publish_time,
        )
        chunk += data
        index = self._chunk_index.get(channel_id)
        if index is None:
            index = self._chunk_index[channel_id] = []
        index += (log_time, at)
        if at + len(data) >= self._chunk_size:
            self._finish_chunk()

    def _finish_chunk(self) -> None:
        if not self._chunk:
            return
        records = bytes(self._chunk)
        # each channel's index: its messages' (log time, offset) pairs, the times at even places
        times = [np.asarray(pairs[::2]) for pairs in self._chunk_index.values()]
        start = min(int(t.min()) for t in times)
        end = max(int(t.max()) for t in times)
        packed = self._compress(records)
        body = struct.pack("<QQQI", start, end, len(records), zlib.crc32(records))
        body += _string(self._compression) + struct.pack("<Q", len(packed)) + packed
        chunk_at = self._write(_record("chunk", body))
        chunk_length = self._offset - chunk_at
        offsets = b""
        for channel_id, index in sorted(self._chunk_index.items()):
            self._counts[channel_id] += len(index) // 2
            self._message_count += len(index) // 2
            pairs = np.asarray(index, dtype="<u8").tobytes()
            at = self._write(
                _record("message_index", struct.pack("<HI", channel_id, len(pairs)) + pairs)
            )
            offsets += struct.pack("<HQ", channel_id, at)
        index_length = self._offset - chunk_at - chunk_length
        self._chunk_indexes.append(
            _record(
                "chunk_index",
                struct.pack("<QQQQ", start, end, chunk_at, chunk_length)
                + struct.pack("<I", len(offsets))
                + offsets
                + struct.pack("<Q", index_length)
                + _string(self._compression)
                + struct.pack("<QQ", len(packed), len(records)),
            )
        )
        first, last = self._times or (start, end)
        self._times = (min(first, start), max(last, end))
        self._chunk = bytearray()
        self._chunk_index = {}

    def flush(self) -> None:
        """Close the open chunk (with its message indexes) and hand the file to the OS."""
        self._finish_chunk()
        self._stream.flush()

    def finish(self) -> None:
        """Close the open chunk; write the data end, the summary and the footer."""
        self._finish_chunk()
        self._write(_record("data_end", struct.pack("<I", 0)))  # 0: no data CRC
        summary_start = self._offset
        groups = []
        first, last = self._times or (0, 0)
        counts = b"".join(struct.pack("<HQ", c, n) for c, n in sorted(self._counts.items()))
        statistics = struct.pack(
            "<QHIIIIQQ",
            self._message_count,
            len(self._schemas),
            len(self._channels),
            0,  # attachments
            len(self._metadata_indexes),
            len(self._chunk_indexes),
            first,
            last,
        )
        summary = bytearray()
        for name, records in (
            ("schema", self._schemas),
            ("channel", self._channels),
            (
                "statistics",
                [_record("statistics", statistics + struct.pack("<I", len(counts)) + counts)],
            ),
            ("chunk_index", self._chunk_indexes),
            ("metadata_index", self._metadata_indexes),
        ):
            if records:
                group = b"".join(records)
                groups.append((_OP[name], summary_start + len(summary), len(group)))
                summary += group
        offsets_start = summary_start + len(summary)
        for opcode, at, length in groups:
            summary += _record("summary_offset", struct.pack("<BQQ", opcode, at, length))
        footer_head = _RECORD_HEAD.pack(_OP["footer"], 20) + struct.pack(
            "<QQ", summary_start, offsets_start
        )
        crc = zlib.crc32(bytes(summary) + footer_head)
        self._write(bytes(summary) + footer_head + struct.pack("<I", crc) + MAGIC)
        self._stream.flush()


def _compressor(compression: str):
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdCompressor().compress
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.compress
    return bytes
