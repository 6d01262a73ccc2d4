"""Fast reading and writing of the per-step message types straight from their CDR bytes.

A bag of a 200 s, 3-UAV mission holds 200,000 odometry, setpoint and command messages;
deserializing each into its rclpy message class costs ~250 µs, reading the few fields the
analysis needs with ``struct`` ~5 µs. The layout is plain CDR (little endian, XCDR1): primitives
aligned to their size relative to the start of the payload (after the 4-byte encapsulation
header), strings and sequences as a uint32 length then the elements. Checked against rclpy's
deserialization in ``tests/test_bag.py``.
"""

from __future__ import annotations

import re
import struct

import numpy as np

_U32 = struct.Struct("<I")
_TIME = struct.Struct("<iI")
_F64X3 = struct.Struct("<3d")
_F64X7 = struct.Struct("<7d")
_HEAD = 4  # encapsulation header


def _align(offset: int, size: int) -> int:
    rel = offset - _HEAD
    return offset + (-rel % size)


def _skip_string(data: bytes, offset: int) -> int:
    offset = _align(offset, 4)
    (length,) = _U32.unpack_from(data, offset)
    return offset + 4 + length


def _header(data: bytes) -> tuple[int, int]:
    """``(stamp_ns, offset after the header)``."""
    if len(data) < 12 or data[1] != 1:  # CDR little endian
        raise ValueError("not little-endian CDR")
    sec, nanosec = _TIME.unpack_from(data, _HEAD)
    return sec * 1_000_000_000 + nanosec, _skip_string(data, _HEAD + 8)


def _read_string(data: bytes, offset: int) -> tuple[str, int]:
    offset = _align(offset, 4)
    (length,) = _U32.unpack_from(data, offset)
    end = offset + 4 + length
    if length == 0 or end > len(data):
        raise ValueError(f"string of {length} bytes")
    return data[offset + 4 : end - 1].decode("utf-8", "replace"), end


def frame_ids(data: bytes, child: bool = False) -> tuple[str, ...]:
    """``(header.frame_id,)`` of a stamped message, with ``child_frame_id`` after it for
    ``nav_msgs/Odometry`` (``child=True``)."""
    _header(data)
    frame, offset = _read_string(data, _HEAD + 8)
    return (frame, _read_string(data, offset)[0]) if child else (frame,)


def odometry_pose(data: bytes) -> tuple[int, tuple, tuple]:
    """``nav_msgs/Odometry`` -> ``(stamp_ns, position (3), orientation (x, y, z, w))``."""
    stamp, pose, _ = read_odometry(data)
    return stamp, pose[:3], pose[3:]


def wrench(data: bytes) -> tuple[int, tuple]:
    """``geometry_msgs/WrenchStamped`` -> ``(stamp_ns, (U1, U2, U3, U4))``: force.z, torque."""
    stamp, (_fx, _fy, fz, tx, ty, tz) = read_wrench(data)
    return stamp, (fz, tx, ty, tz)


def setpoint_position(data: bytes) -> tuple[int, tuple | None]:
    """``trajectory_msgs/MultiDOFJointTrajectory`` -> ``(stamp_ns, translation of the first
    transform of the first point)`` (None when there is none)."""
    stamp, offset = _header(data)
    offset = _align(offset, 4)
    (names,) = _U32.unpack_from(data, offset)
    offset += 4
    for _ in range(names):
        offset = _skip_string(data, offset)
    offset = _align(offset, 4)
    (points,) = _U32.unpack_from(data, offset)
    if points == 0:
        return stamp, None
    offset = _align(offset + 4, 4)
    (transforms,) = _U32.unpack_from(data, offset)
    if transforms == 0:
        return stamp, None
    return stamp, _F64X3.unpack_from(data, _align(offset + 4, 8))


# -- whole messages (the nodes' per-step inputs) ---------------------------------------------
_D6_READ = struct.Struct("<6d")
_SEQ_LIMIT = 1 << 16
"""Longest sequence a per-step message may declare (a garbled length fails here, not later)."""


def _sequence_length(data: bytes, offset: int) -> tuple[int, int]:
    offset = _align(offset, 4)
    (count,) = _U32.unpack_from(data, offset)
    if count > _SEQ_LIMIT:
        raise ValueError(f"sequence of {count} elements")
    return count, offset + 4


def read_odometry(data: bytes) -> tuple[int, tuple, tuple]:
    """``nav_msgs/Odometry`` -> ``(stamp_ns, pose (x, y, z, qx, qy, qz, qw), twist (vx, vy,
    vz, wx, wy, wz))``; the covariances are skipped. Raises ValueError (or struct.error) on
    bytes that are not one."""
    stamp, offset = _header(data)
    offset = _align(_skip_string(data, offset), 8)  # child_frame_id, then the pose
    pose = _F64X7.unpack_from(data, offset)
    twist = _D6_READ.unpack_from(data, offset + 8 * (7 + 36))
    return stamp, pose, twist


def read_wrench(data: bytes) -> tuple[int, tuple]:
    """``geometry_msgs/WrenchStamped`` -> ``(stamp_ns, (fx, fy, fz, tx, ty, tz))``."""
    stamp, offset = _header(data)
    return stamp, _D6_READ.unpack_from(data, _align(offset, 8))


def read_trajectory(data: bytes) -> tuple[int, list[tuple[list, list, list]]]:
    """``trajectory_msgs/MultiDOFJointTrajectory`` -> ``(stamp_ns, points)``, each point
    ``(transforms, velocities, accelerations)``: lists of 7-tuples (translation, rotation
    x, y, z, w) and 6-tuples (linear, angular)."""
    stamp, offset = _header(data)
    names, offset = _sequence_length(data, offset)
    for _ in range(names):
        offset = _skip_string(data, offset)
    count, offset = _sequence_length(data, offset)
    points = []
    for _ in range(count):
        point = []
        for fmt in (_F64X7, _D6_READ, _D6_READ):
            n, offset = _sequence_length(data, offset)
            if n:
                offset = _align(offset, 8)
            values = []
            for _ in range(n):
                values.append(fmt.unpack_from(data, offset))
                offset += fmt.size
            point.append(values)
        offset = _align(offset, 4) + 8  # time_from_start
        points.append(tuple(point))
    if offset > len(data):
        raise ValueError("message shorter than its sequences")
    return stamp, points


# -- writing --------------------------------------------------------------------------------
_ENCAPSULATION = b"\x00\x01\x00\x00"
_ZERO36 = bytes(8 * 36)
_D6 = struct.Struct("<6d")
_D7 = struct.Struct("<7d")


def _pad(buf: bytearray, size: int, fill: bytes = b"\x00") -> None:
    buf += fill * (-(len(buf) - _HEAD) % size)


_ZERO_PADS = (b"", b"\x00\x00\x00", b"\x00\x00", b"\x00")
"""Zero padding after a payload of length ``4k + i``, by ``i``, to the next multiple of 4."""


def _string(buf: bytearray, text: str, fill: bytes = b"\x00") -> None:
    raw = text.encode()
    if fill == b"\x00":
        buf += _ZERO_PADS[(len(buf) - _HEAD) % 4]
    else:
        _pad(buf, 4, fill)
    buf += _U32.pack(len(raw) + 1)
    buf += raw
    buf += b"\x00"


def _start(stamp_ns: int, frame_id: str, fill: bytes = b"\x00") -> bytearray:
    buf = bytearray(_ENCAPSULATION)
    buf += _TIME.pack(stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)
    _string(buf, frame_id, fill)
    return buf


def clock_bytes(stamp_ns: int) -> bytes:
    """``rosgraph_msgs/Clock``."""
    return _ENCAPSULATION + _TIME.pack(stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)


def odometry_bytes(stamp_ns, frame_id, child_frame_id, position, orientation, linear, angular):
    """``nav_msgs/Odometry`` with zero covariances (what ``odometry_to_msg`` builds)."""
    buf = _start(stamp_ns, frame_id)
    _string(buf, child_frame_id)
    _pad(buf, 8)
    buf += _D7.pack(*position, *orientation)
    buf += _ZERO36
    buf += _D6.pack(*linear, *angular)
    buf += _ZERO36
    return bytes(buf)


def setpoint_bytes(stamp_ns, frame_id, joint, position, rotation, velocity, yaw_rate, accel):
    """One-point ``trajectory_msgs/MultiDOFJointTrajectory`` (what ``setpoint_to_msg``
    builds)."""
    buf = _start(stamp_ns, frame_id)
    _pad(buf, 4)
    buf += _U32.pack(1)
    _string(buf, joint)
    _pad(buf, 4)
    buf += _U32.pack(1)  # points
    for count, values in (
        (1, (*position, *rotation)),
        (1, (*velocity, 0.0, 0.0, yaw_rate)),
        (1, (*accel, 0.0, 0.0, 0.0)),
    ):
        _pad(buf, 4)
        buf += _U32.pack(count)
        _pad(buf, 8)
        buf += struct.pack(f"<{len(values)}d", *values)
    _pad(buf, 4)
    buf += _TIME.pack(0, 0)  # time_from_start
    return bytes(buf)


class FramedLayout:
    """Where the numbers of a per-step message sit when its strings are the ones expected.

    The strings at the start of a stamped message (``frame_id``; Odometry's ``child_frame_id``;
    a setpoint's joint name and sequence lengths) decide where its numbers start, and each node
    knows which strings a topic's writers put there. Bytes that carry exactly these strings and
    lengths have their numbers at one fixed offset: a few comparisons and one ``struct`` call
    read them, where the general readers walk the strings (with the one-pass check of
    ``state._row_problem``, reading and checking an odometry sample went from 45 µs to 17 µs;
    ``docs/performance.md``). Padding bytes are not compared (rclpy's serializer leaves them
    uninitialised). :meth:`read` returns None for anything else (other strings, a short
    message): the caller then takes the general path, which reads every layout and names what
    is wrong.
    """

    def __init__(self, head, numbers: struct.Struct, tail: bytes = b""):
        """``head(fill)``: the message's bytes up to its numbers (any stamp), with padding bytes
        ``fill``; ``numbers``: the struct of what follows; ``tail``: the bytes after the numbers
        in every message :meth:`pack` writes (zero covariances)."""
        zeros, ones = head(b"\x00"), head(b"\xff")
        self._lead, self._after_stamp = bytes(zeros[:_HEAD]), bytes(zeros[_HEAD + 8 :])
        self._tail = tail
        same = [a == b for a, b in zip(zeros, ones, strict=True)]
        self.parts: list[tuple[int, bytes]] = []
        """``(offset, bytes)`` of every run of bytes that is not padding, after the stamp."""
        start = None
        for i in range(_HEAD + 8, len(zeros) + 1):
            inside = i < len(zeros) and same[i]
            if inside and start is None:
                start = i
            elif not inside and start is not None:
                self.parts.append((start, bytes(zeros[start:i])))
                start = None
        self.offset = len(zeros)
        self.numbers = numbers
        self.size = self.offset + numbers.size
        self.doubles = _double_offsets(numbers.format)
        """Byte offset (after :attr:`offset`) of each float64 of ``numbers``, in order."""

    def read_rows(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`read` of many messages of one size at once: ``rows`` ``(n, size)`` uint8.
        Returns ``(fits, stamps_ns, doubles)``: which rows have this layout, every row's stamp
        [ns] and the float64s of ``numbers`` (``(n, k)``, ints and padding left out); the
        numbers of a row that does not fit mean nothing."""
        n = len(rows)
        if rows.shape[1] < self.size:
            return np.zeros(n, bool), np.zeros(n, np.int64), np.zeros((n, len(self.doubles)))
        fits = rows[:, 1] == 1
        for offset, part in self.parts:
            expected = np.frombuffer(part, dtype=np.uint8)
            fits &= np.all(rows[:, offset : offset + len(part)] == expected, axis=1)
        head = np.ascontiguousarray(rows[:, _HEAD : _HEAD + 8])
        sec = head[:, :4].copy().view("<i4").ravel().astype(np.int64)
        nanosec = head[:, 4:].copy().view("<u4").ravel().astype(np.int64)
        at = self.offset + np.asarray(self.doubles)
        raw = rows[:, at[:, None] + np.arange(8)].reshape(n, -1)
        return fits, sec * 1_000_000_000 + nanosec, raw.copy().view("<f8")

    def pack(self, stamp_ns: int, *numbers) -> bytes:
        """The message with these strings, stamp [ns] and numbers (``numbers``' items in
        order, its pad bytes zero): byte for byte what the general writers
        (:func:`odometry_bytes`, :func:`setpoint_bytes`, :func:`wrench_bytes`) build, in under
        half their time (no padding worked out per message: an odometry 8.3 -> 3.6 µs)."""
        stamp = _TIME.pack(stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)
        return self._lead + stamp + self._after_stamp + self.numbers.pack(*numbers) + self._tail

    def read(self, data: bytes) -> tuple[int, tuple] | None:
        """``(stamp_ns, numbers)``, or None when ``data`` does not have this layout."""
        if len(data) < self.size or data[1] != 1:
            return None
        for offset, part in self.parts:
            if not data.startswith(part, offset):
                return None
        sec, nanosec = _TIME.unpack_from(data, _HEAD)
        return sec * 1_000_000_000 + nanosec, self.numbers.unpack_from(data, self.offset)


def stamped_rows(template: bytes, stamps_ns, slabs=()) -> np.ndarray:
    """Many messages of one layout at once, as an ``(n, len(template))`` uint8 array: each
    row ``template`` (a message whose stamp and numbers are zero, e.g. from
    :func:`odometry_bytes`) with row i's stamp ``stamps_ns[i]`` [ns], and for each
    ``(at, values)`` of ``slabs`` the float64s ``values[i]`` (``(n, k)``) in place from byte
    ``at`` on. Equal, byte for byte, to the messages built one by one with those numbers."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    n = len(stamps)
    rows = np.tile(np.frombuffer(template, dtype=np.uint8), (n, 1))
    head = np.empty(n, dtype=[("sec", "<i4"), ("nanosec", "<u4")])
    head["sec"], head["nanosec"] = stamps // 1_000_000_000, stamps % 1_000_000_000
    rows[:, _HEAD : _HEAD + 8] = head.view(np.uint8).reshape(n, 8)
    for at, values in slabs:
        values = np.ascontiguousarray(values, dtype="<f8").reshape(n, -1)
        rows[:, at : at + values.nbytes // max(n, 1)] = values.view(np.uint8).reshape(n, -1)
    return rows


def _double_offsets(fmt: str) -> list[int]:
    """Byte offsets of the float64s of a little-endian ``struct`` format of ``d``, ``I`` and
    ``x`` items (the per-step layouts' numbers; no alignment is implied by ``<``)."""
    offsets, at = [], 0
    for count, code in re.findall(r"(\d*)([dIx])", fmt.lstrip("<")):
        n = int(count or 1)
        size = {"d": 8, "I": 4, "x": 1}[code]
        if code == "d":
            offsets += [at + 8 * i for i in range(n)]
        at += n * size
    return offsets


def odometry_layout(frame_id: str, child_frame_id: str) -> FramedLayout:
    """``nav_msgs/Odometry`` in these frames: pose (7), covariance skipped, twist (6)."""

    def head(fill: bytes) -> bytearray:
        buf = _start(0, frame_id, fill)
        _string(buf, child_frame_id, fill)
        _pad(buf, 8, fill)
        return buf

    return FramedLayout(head, struct.Struct("<7d288x6d"), _ZERO36)


def setpoint_layout(frame_id: str, joint: str) -> FramedLayout:
    """One-point ``MultiDOFJointTrajectory`` with one joint named ``joint``: transform (7),
    velocity count, velocity (6), acceleration count, acceleration (6), then ``time_from_start``
    (skipped; the caller checks that both counts are 1)."""

    def head(fill: bytes) -> bytearray:
        buf = _start(0, frame_id, fill)
        _pad(buf, 4, fill)
        buf += _U32.pack(1)
        _string(buf, joint, fill)
        for count in (1, 1):  # points, transforms
            _pad(buf, 4, fill)
            buf += _U32.pack(count)
        _pad(buf, 8, fill)
        return buf

    return FramedLayout(head, struct.Struct("<7dI4x6dI4x6d8x"))


def wrench_layout(frame_id: str) -> FramedLayout:
    """``geometry_msgs/WrenchStamped`` in this frame: force (3), torque (3)."""

    def head(fill: bytes) -> bytearray:
        buf = _start(0, frame_id, fill)
        _pad(buf, 8, fill)
        return buf

    return FramedLayout(head, _D6_READ)


def wrench_bytes(stamp_ns, frame_id, inputs) -> bytes:
    """``geometry_msgs/WrenchStamped``: force.z = U1, torque = (U2, U3, U4)."""
    buf = _start(stamp_ns, frame_id)
    _pad(buf, 8)
    buf += _D6.pack(0.0, 0.0, inputs[0], inputs[1], inputs[2], inputs[3])
    return bytes(buf)


def _count(buf: bytearray, n: int) -> None:
    """A sequence's length (uint32, aligned to 4)."""
    _pad(buf, 4)
    buf += _U32.pack(n)


def diagnostic_array_bytes(stamp_ns: int, frame_id: str, statuses) -> bytes:
    """``diagnostic_msgs/DiagnosticArray``: ``statuses`` ``(level, name, message, hardware_id,
    values)`` with ``level`` the octet (0 OK, 1 WARN, 2 ERROR) and ``values`` ``(key, value)``
    string pairs."""
    buf = _start(stamp_ns, frame_id)
    _count(buf, len(statuses))
    for level, name, message, hardware_id, values in statuses:
        buf.append(level)
        _string(buf, name)
        _string(buf, message)
        _string(buf, hardware_id)
        _count(buf, len(values))
        for key, value in values:
            _string(buf, key)
            _string(buf, value)
    return bytes(buf)


def polygon_bytes(stamp_ns: int, frame_id: str, points) -> bytes:
    """``geometry_msgs/PolygonStamped``: ``points`` ``(x, y, z)`` [m], written as float32."""
    buf = _start(stamp_ns, frame_id)
    _count(buf, len(points))
    buf += struct.pack(f"<{3 * len(points)}f", *(v for p in points for v in p))
    return bytes(buf)


_MARKER_NUMBERS = struct.Struct("<10d4f")  # pose (position, orientation), scale, color RGBA
_MARKER_AFTER_POINTS = b"".join(
    (
        _U32.pack(0),  # colors
        _U32.pack(1) + b"\x00\x00\x00\x00",  # texture_resource ""
        bytes(8),  # texture.header.stamp
        (_U32.pack(1) + b"\x00\x00\x00\x00") * 2,  # texture.header.frame_id, texture.format
        _U32.pack(0) * 2,  # texture.data, uv_coordinates
    )
)
"""A marker's bytes from its colors to its text: every field of those left at its default. Each
item starts 4-aligned and is a multiple of 4 long, so they follow the points with no padding."""


def marker_array_bytes(markers) -> bytes:
    """``visualization_msgs/MarkerArray`` (Jazzy's ``Marker``, texture and mesh file included):
    ``markers`` ``(stamp_ns, frame_id, ns, id, type, action, pose, scale, color, points,
    text)`` with ``pose`` ``(x, y, z, qx, qy, qz, qw)``, ``scale`` ``(x, y, z)``, ``color``
    ``(r, g, b, a)`` (float32) and ``points`` ``(x, y, z)`` [m]; lifetime, colors, texture,
    UV coordinates and mesh empty."""
    buf = bytearray(_ENCAPSULATION)
    buf += _U32.pack(len(markers))
    for stamp_ns, frame_id, ns, ident, kind, action, pose, scale, color, points, text in markers:
        _pad(buf, 4)
        buf += _TIME.pack(stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)
        _string(buf, frame_id)
        _string(buf, ns)
        _pad(buf, 4)
        buf += struct.pack("<3i", ident, kind, action)
        _pad(buf, 8)
        buf += _MARKER_NUMBERS.pack(*pose, *scale, *color)
        buf += bytes(9)  # lifetime (0 s), frame_locked (false)
        _count(buf, len(points))
        if points:
            _pad(buf, 8)
            buf += struct.pack(f"<{3 * len(points)}d", *(v for p in points for v in p))
        _pad(buf, 4)
        buf += _MARKER_AFTER_POINTS
        _string(buf, text)
        _string(buf, "")  # mesh_resource
        _string(buf, "")  # mesh_file.filename
        _count(buf, 0)  # mesh_file.data
        buf.append(0)  # mesh_use_embedded_materials
    return bytes(buf)


def float64_array_head(dims: list[tuple[str, int, int]], data_offset: int, count: int) -> bytes:
    """The bytes of a ``std_msgs/Float64MultiArray`` up to its first value: the layout
    (``dims`` as ``(label, size, stride)``, ``data_offset``) and ``count`` values to follow
    (aligned to 8). A message is this head followed by the values' little-endian float64s."""
    buf = bytearray(_ENCAPSULATION)
    buf += _U32.pack(len(dims))
    for label, size, stride in dims:
        _string(buf, label)
        _pad(buf, 4)
        buf += _U32.pack(size) + _U32.pack(stride)
    _pad(buf, 4)
    buf += _U32.pack(data_offset)
    buf += _U32.pack(count)
    if count:
        _pad(buf, 8)
    return bytes(buf)


def read_float64_array(data: bytes) -> tuple[list[tuple[str, int, int]], int, np.ndarray]:
    """``(dims as (label, size, stride), data_offset, values)`` of a
    ``std_msgs/Float64MultiArray``; ValueError if it is not one."""
    if len(data) < 16 or data[1] != 1:
        raise ValueError("not little-endian CDR")
    (n_dims,) = _U32.unpack_from(data, _HEAD)
    if n_dims > 8:
        raise ValueError(f"{n_dims} layout dimensions")
    offset = _HEAD + 4
    dims = []
    for _ in range(n_dims):
        label, offset = _read_string(data, offset)
        offset = _align(offset, 4)
        size, stride = struct.unpack_from("<2I", data, offset)
        dims.append((label, size, stride))
        offset += 8
    offset = _align(offset, 4)
    data_offset, count = struct.unpack_from("<2I", data, offset)
    offset += 8
    if count:
        offset = _align(offset, 8)
    if offset + 8 * count != len(data):
        raise ValueError(f"{count} values in {len(data) - offset} bytes")
    return dims, data_offset, np.frombuffer(data, "<f8", count, offset).copy()
