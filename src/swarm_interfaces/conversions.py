"""Message <-> numpy conversions: the only floor-1 code that touches ROS message types.

Each ``*_to_msg`` writes one vehicle row of a :mod:`swarm_interfaces.state` image into a message,
each ``msg_to_*`` reads it back as an image with one row; float64 fields are copied, so a value
crosses ROS unchanged. Readers raise :class:`MalformedMessageError` on wrong sizes; finiteness is
checked by the caller (``image.row_problem()``) so that it can count rejections.

Time is integer nanoseconds on the wire and ``ns / 1e9`` seconds in the core, computed the same
way on both sides of the wire (:func:`ns_to_s`), so the ROS and in-process runs agree bit for bit.
"""

from __future__ import annotations

import functools
import math
import struct
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Transform, Twist, WrenchStamped
from nav_msgs.msg import Odometry as OdometryMsg
from rosgraph_msgs.msg import Clock
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from swarm_interfaces import cdr
from swarm_interfaces.state import (
    Odometry,
    Setpoint,
    SwarmState,
    Wrench,
    quaternion_of_yaw,
    yaw_of_quaternion,
    yaw_to_quaternion,
)
from swarm_interfaces.topics import WORLD_FRAME, base_link

NS_PER_S = 1_000_000_000


class MalformedMessageError(ValueError):
    """A message whose structure (array sizes, missing points) does not fit the contract."""


def ns_to_s(ns: int) -> float:
    return ns / 1e9


def s_to_ns(t: float) -> int:
    return int(round(float(t) * NS_PER_S))


def time_msg(ns: int) -> Time:
    ns = int(ns)
    return Time(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)


def time_ns(stamp: Time) -> int:
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def clock_msg(ns: int) -> Clock:
    return Clock(clock=time_msg(ns))


# -- odometry --------------------------------------------------------------------------------
def odometry_to_msg(odom: Odometry, row: int, uav: str, stamp_ns: int) -> OdometryMsg:
    msg = OdometryMsg()
    msg.header.stamp = time_msg(stamp_ns)
    msg.header.frame_id = WORLD_FRAME
    msg.child_frame_id = base_link(uav)
    p, q = odom.position[row], odom.orientation[row]
    v, w = odom.linear_velocity[row], odom.angular_velocity[row]
    pose = msg.pose.pose
    pose.position.x, pose.position.y, pose.position.z = float(p[0]), float(p[1]), float(p[2])
    o = pose.orientation
    o.x, o.y, o.z, o.w = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    tw = msg.twist.twist
    tw.linear.x, tw.linear.y, tw.linear.z = float(v[0]), float(v[1]), float(v[2])
    tw.angular.x, tw.angular.y, tw.angular.z = float(w[0]), float(w[1]), float(w[2])
    return msg


def msg_to_odometry(msg: OdometryMsg) -> Odometry:
    pose, tw = msg.pose.pose, msg.twist.twist
    return Odometry(
        stamp=ns_to_s(time_ns(msg.header.stamp)),
        position=np.array([[pose.position.x, pose.position.y, pose.position.z]]),
        orientation=np.array(
            [[pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w]]
        ),
        linear_velocity=np.array([[tw.linear.x, tw.linear.y, tw.linear.z]]),
        angular_velocity=np.array([[tw.angular.x, tw.angular.y, tw.angular.z]]),
    )


def odometry_to_cdr(odom: Odometry, row: int, uav: str, stamp_ns: int) -> bytes:
    """The CDR bytes of :func:`odometry_to_msg`'s message (what the nodes publish), those of
    :func:`~swarm_interfaces.cdr.odometry_bytes`."""
    return _layout(cdr.odometry_layout, WORLD_FRAME, base_link(uav)).pack(
        stamp_ns,
        *odom.position[row].tolist(),
        *odom.orientation[row].tolist(),
        *odom.linear_velocity[row].tolist(),
        *odom.angular_velocity[row].tolist(),
    )


def cdr_to_odometry(data: bytes, uav: str | None = None) -> tuple[int, Odometry]:
    """``(stamp_ns, one-row image)`` of a ``nav_msgs/Odometry``'s CDR bytes; the same numbers
    as :func:`msg_to_odometry` of the deserialized message. With ``uav`` its frames must be
    the stack's (``world``, ``<uav>/base_link``), else :class:`MalformedMessageError`."""
    fast = None if uav is None else _layout(cdr.odometry_layout, WORLD_FRAME, base_link(uav))
    got = None if fast is None else fast.read(data)
    if got is not None:
        stamp, values = got
        pose, twist = values[:7], values[7:]
    else:
        stamp, pose, twist = _read(cdr.read_odometry, data)
        if uav is not None:
            _check_frames(data, (WORLD_FRAME, base_link(uav)))
    return stamp, Odometry(
        stamp=ns_to_s(stamp),
        position=np.array([pose[:3]]),
        orientation=np.array([pose[3:]]),
        linear_velocity=np.array([twist[:3]]),
        angular_velocity=np.array([twist[3:]]),
    )


@functools.cache
def _layout(make, *strings: str) -> cdr.FramedLayout:
    """The :class:`~swarm_interfaces.cdr.FramedLayout` of a topic's messages (one per topic)."""
    return make(*strings)


def _check_frames(data: bytes, expected: tuple[str, ...]) -> None:
    """A message from another frame (``map``, NED, another UAV's body) is not the stack's
    and is not converted silently: its numbers would be read in the wrong frame."""
    got = _read(lambda d: cdr.frame_ids(d, child=len(expected) > 1), data)
    for what, g, e in zip(("frame_id", "child_frame_id"), got, expected, strict=False):
        if g != e:
            raise MalformedMessageError(f"{what} {g!r}, expected {e!r}")


def _read(reader, data: bytes):
    try:
        return reader(data)
    except (ValueError, struct.error, IndexError) as exc:
        raise MalformedMessageError(f"unreadable CDR ({exc})") from None


# -- setpoint --------------------------------------------------------------------------------
def setpoint_to_msg(sp: Setpoint, row: int, uav: str, stamp_ns: int) -> MultiDOFJointTrajectory:
    """One-point trajectory: transform = position + yaw quaternion, velocity (angular.z = ψ̇_r),
    acceleration (feed-forward); ``joint_names = [uav]``; frame ``world``."""
    msg = MultiDOFJointTrajectory()
    msg.header.stamp = time_msg(stamp_ns)
    msg.header.frame_id = WORLD_FRAME
    msg.joint_names = [uav]
    point = MultiDOFJointTrajectoryPoint()
    tf = Transform()
    p = sp.position[row]
    tf.translation.x, tf.translation.y, tf.translation.z = float(p[0]), float(p[1]), float(p[2])
    q = yaw_to_quaternion(sp.yaw[row])
    tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w = (float(c) for c in q)
    vel, acc = Twist(), Twist()
    v, a = sp.velocity[row], sp.acceleration[row]
    vel.linear.x, vel.linear.y, vel.linear.z = float(v[0]), float(v[1]), float(v[2])
    vel.angular.z = float(sp.yaw_rate[row])
    acc.linear.x, acc.linear.y, acc.linear.z = float(a[0]), float(a[1]), float(a[2])
    point.transforms = [tf]
    point.velocities = [vel]
    point.accelerations = [acc]
    msg.points = [point]
    return msg


def msg_to_setpoint(msg: MultiDOFJointTrajectory) -> Setpoint:
    if len(msg.points) != 1:
        raise MalformedMessageError(f"setpoint must carry exactly 1 point (got {len(msg.points)})")
    point = msg.points[0]
    if len(point.transforms) != 1 or len(point.velocities) > 1 or len(point.accelerations) > 1:
        raise MalformedMessageError(
            "setpoint point must carry 1 transform and at most 1 velocity and 1 acceleration"
            f" (got {len(point.transforms)}, {len(point.velocities)}, {len(point.accelerations)})"
        )
    tf = point.transforms[0]
    r = tf.rotation
    yaw = yaw_of_quaternion(r.x, r.y, r.z, r.w)
    vel = point.velocities[0] if point.velocities else Twist()
    acc = point.accelerations[0] if point.accelerations else Twist()
    return Setpoint(
        stamp=ns_to_s(time_ns(msg.header.stamp)),
        position=np.array([[tf.translation.x, tf.translation.y, tf.translation.z]]),
        velocity=np.array([[vel.linear.x, vel.linear.y, vel.linear.z]]),
        acceleration=np.array([[acc.linear.x, acc.linear.y, acc.linear.z]]),
        yaw=np.array([yaw]),
        yaw_rate=np.array([vel.angular.z]),
    )


def setpoint_to_cdr(sp: Setpoint, row: int, uav: str, stamp_ns: int) -> bytes:
    """The CDR bytes of :func:`setpoint_to_msg`'s message (what the nodes publish), those of
    :func:`~swarm_interfaces.cdr.setpoint_bytes`: one transform, one velocity (the yaw rate its
    angular z), one acceleration."""
    yaw = float(sp.yaw[row])
    quaternion = quaternion_of_yaw(yaw) if math.isfinite(yaw) else yaw_to_quaternion(yaw).tolist()
    return _layout(cdr.setpoint_layout, WORLD_FRAME, uav).pack(
        stamp_ns,
        *sp.position[row].tolist(),
        *quaternion,
        1,
        *sp.velocity[row].tolist(),
        0.0,
        0.0,
        float(sp.yaw_rate[row]),
        1,
        *sp.acceleration[row].tolist(),
        0.0,
        0.0,
        0.0,
    )


def cdr_to_setpoint(
    data: bytes, check_frame: bool = False, joint: str | None = None
) -> tuple[int, Setpoint]:
    """``(stamp_ns, one-row image)`` of a setpoint's CDR bytes; the same numbers, and the same
    :class:`MalformedMessageError` for a wrong shape, as :func:`msg_to_setpoint`; with
    ``check_frame`` also for a frame other than ``world``. ``joint``: the joint name the topic's
    writers use (the UAV's), read at a fixed offset (a setpoint with another name, or none, is
    read all the same, the general way)."""
    fast = None if joint is None else _layout(cdr.setpoint_layout, WORLD_FRAME, joint)
    got = None if fast is None else fast.read(data)
    if got is not None and got[1][7] == 1 and got[1][14] == 1:
        stamp, v = got
        # one array, each field a one-row view of it (no node writes into a sample)
        values = np.array(v)
        return stamp, Setpoint(
            stamp=ns_to_s(stamp),
            position=values[None, 0:3],
            velocity=values[None, 8:11],
            acceleration=values[None, 15:18],
            yaw=np.array([yaw_of_quaternion(*v[3:7])]),
            yaw_rate=values[13:14],
        )
    stamp, points = _read(cdr.read_trajectory, data)
    if len(points) != 1:
        raise MalformedMessageError(f"setpoint must carry exactly 1 point (got {len(points)})")
    transforms, velocities, accelerations = points[0]
    if len(transforms) != 1 or len(velocities) > 1 or len(accelerations) > 1:
        raise MalformedMessageError(
            "setpoint point must carry 1 transform and at most 1 velocity and 1 acceleration"
            f" (got {len(transforms)}, {len(velocities)}, {len(accelerations)})"
        )
    if check_frame:
        _check_frames(data, (WORLD_FRAME,))
    tf = transforms[0]
    vel = velocities[0] if velocities else _ZERO_TWIST
    acc = accelerations[0] if accelerations else _ZERO_TWIST
    return stamp, Setpoint(
        stamp=ns_to_s(stamp),
        position=np.array([tf[:3]]),
        velocity=np.array([vel[:3]]),
        acceleration=np.array([acc[:3]]),
        yaw=np.array([yaw_of_quaternion(*tf[3:])]),
        yaw_rate=np.array([vel[5]]),
    )


_ZERO_TWIST = (0.0,) * 6


# -- command ---------------------------------------------------------------------------------
def wrench_to_msg(inputs: np.ndarray, row: int, uav: str, stamp_ns: int) -> WrenchStamped:
    """``U1`` -> force.z [N]; ``U2, U3, U4`` -> torque.x/y/z [N m]; frame ``<uav>/base_link``."""
    msg = WrenchStamped()
    msg.header.stamp = time_msg(stamp_ns)
    msg.header.frame_id = base_link(uav)
    u = inputs[row]
    msg.wrench.force.z = float(u[0])
    msg.wrench.torque.x, msg.wrench.torque.y, msg.wrench.torque.z = (
        float(u[1]),
        float(u[2]),
        float(u[3]),
    )
    return msg


def msg_to_wrench(msg: WrenchStamped) -> Wrench:
    w = msg.wrench
    return Wrench(
        stamp=ns_to_s(time_ns(msg.header.stamp)),
        inputs=np.array([[w.force.z, w.torque.x, w.torque.y, w.torque.z]]),
    )


def wrench_to_cdr(inputs: np.ndarray, row: int, uav: str, stamp_ns: int) -> bytes:
    """The CDR bytes of :func:`wrench_to_msg`'s message (what the controllers publish), those
    of :func:`~swarm_interfaces.cdr.wrench_bytes`."""
    u1, u2, u3, u4 = inputs[row].tolist()
    return _layout(cdr.wrench_layout, base_link(uav)).pack(stamp_ns, 0.0, 0.0, u1, u2, u3, u4)


def cdr_to_wrench(data: bytes, uav: str | None = None) -> tuple[int, Wrench]:
    """``(stamp_ns, one-row image)`` of a ``geometry_msgs/WrenchStamped``'s CDR bytes; with
    ``uav`` its frame must be ``<uav>/base_link``, else :class:`MalformedMessageError`."""
    got = None if uav is None else _layout(cdr.wrench_layout, base_link(uav)).read(data)
    if got is not None:
        stamp, (_fx, _fy, fz, tx, ty, tz) = got
    else:
        stamp, (_fx, _fy, fz, tx, ty, tz) = _read(cdr.read_wrench, data)
        if uav is not None:
            _check_frames(data, (base_link(uav),))
    return stamp, Wrench(stamp=ns_to_s(stamp), inputs=np.array([[fz, tx, ty, tz]]))


# -- events and diagnostics ------------------------------------------------------------------
LEVELS = {"ok": DiagnosticStatus.OK, "warn": DiagnosticStatus.WARN, "error": DiagnosticStatus.ERROR}


WARNING_EVENTS = ("fault.", "ftcc.")
"""Events of these kinds are warnings (level WARN) unless told otherwise."""


def event_msg(
    stamp_ns: int, source: str, kind: str, message: str = "", level: str | None = None, **values
) -> DiagnosticArray:
    """An event on ``/swarm/events``: one status with ``name = kind``, ``hardware_id = source``,
    ``message`` human text and ``values`` key/value strings (floats written with ``repr``);
    ``level`` defaults to ``warn`` for faults and reconfigurations after them, else ``ok``."""
    return _diagnostic_array(stamp_ns, [_event_status(source, kind, message, level, values)])


def event_to_cdr(
    stamp_ns: int, source: str, kind: str, message: str = "", level: str | None = None, **values
) -> bytes:
    """The CDR bytes of :func:`event_msg`'s message."""
    status = _event_status(source, kind, message, level, values)
    return cdr.diagnostic_array_bytes(stamp_ns, WORLD_FRAME, [status])


def _event_status(source: str, kind: str, message: str, level: str | None, values: dict):
    """``(level octet, name, message, hardware_id, values)`` of an event's status."""
    if level is None:
        level = "warn" if kind.startswith(WARNING_EVENTS) else "ok"
    pairs = [(k, repr(float(v)) if isinstance(v, float) else str(v)) for k, v in values.items()]
    return _LEVEL_OCTETS[level], kind, message, source, pairs


_LEVEL_OCTETS = {name: int.from_bytes(octet, "little") for name, octet in LEVELS.items()}


def _diagnostic_array(stamp_ns: int, statuses) -> DiagnosticArray:
    """``diagnostic_msgs/DiagnosticArray`` of the statuses
    :func:`~swarm_interfaces.cdr.diagnostic_array_bytes` takes (the same message)."""
    msg = DiagnosticArray()
    msg.header.stamp = time_msg(stamp_ns)
    msg.header.frame_id = WORLD_FRAME
    msg.status = [
        DiagnosticStatus(
            level=level.to_bytes(1, "little"),
            name=name,
            message=text,
            hardware_id=hardware_id,
            values=[KeyValue(key=k, value=v) for k, v in pairs],
        )
        for level, name, text, hardware_id, pairs in statuses
    ]
    return msg


def event_fields(msg: DiagnosticArray) -> list[dict]:
    """The events of a ``/swarm/events`` message as plain dicts."""
    out = []
    for status in msg.status:
        out.append(
            {
                "stamp_ns": time_ns(msg.header.stamp),
                "kind": status.name,
                "source": status.hardware_id,
                "message": status.message,
                "level": int.from_bytes(status.level, "little")
                if isinstance(status.level, bytes)
                else int(status.level),
                "values": {kv.key: kv.value for kv in status.values},
            }
        )
    return out


def diagnostics_msg(
    stamp_ns: int, node: str, counters: dict[str, int], message: str = ""
) -> DiagnosticArray:
    """``/diagnostics`` status of one node: its counters (e.g. rejected inputs per topic)."""
    level = "warn" if any(v for k, v in counters.items() if k.startswith("rejected")) else "ok"
    return event_msg(stamp_ns, node, f"{node}: health", message, level, **counters)


# -- faults -----------------------------------------------------------------------------------
FAULT_HEADER = ("stamp_ns", "gamma", "gamma_rotor1", "gamma_rotor2", "gamma_rotor3", "gamma_rotor4")


def fault_msg(stamp_ns: int, fault_factor: float, rotor_estimates) -> object:
    """``/uavN/fault`` as ``std_msgs/Float64MultiArray``: ``[stamp_ns, γ_j, γ̂_1..γ̂_4]``:
    eq (21)'s γ_j (the largest estimate among the rotors the UAV has flagged, 0 while none is)
    and each rotor's estimate."""
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    msg = Float64MultiArray()
    msg.layout.dim = [
        MultiArrayDimension(label=label, size=n, stride=k) for label, n, k in _FAULT_DIMS
    ]
    msg.data = _fault_values(stamp_ns, fault_factor, rotor_estimates)
    return msg


def fault_to_cdr(stamp_ns: int, fault_factor: float, rotor_estimates) -> bytes:
    """The CDR bytes of :func:`fault_msg`'s message."""
    return _FAULT_HEAD + _FAULT_VALUES.pack(*_fault_values(stamp_ns, fault_factor, rotor_estimates))


def _fault_values(stamp_ns: int, fault_factor: float, rotor_estimates) -> list[float]:
    return [float(stamp_ns), float(fault_factor), *(float(g) for g in rotor_estimates)]


_FAULT_DIMS = [(",".join(FAULT_HEADER), len(FAULT_HEADER), 1)]
_FAULT_HEAD = cdr.float64_array_head(_FAULT_DIMS, 0, len(FAULT_HEADER))
_FAULT_VALUES = struct.Struct(f"<{len(FAULT_HEADER)}d")


def msg_to_fault(msg) -> tuple[int, float, np.ndarray]:
    """``(stamp_ns, γ_j, γ̂ (4,))``; raises :class:`MalformedMessageError`."""
    data = np.asarray(msg.data, dtype=float)
    if data.shape != (len(FAULT_HEADER),) or not np.all(np.isfinite(data)):
        raise MalformedMessageError(f"fault: expected {len(FAULT_HEADER)} finite values")
    if not np.all((data[1:] >= 0.0) & (data[1:] <= 1.0)):
        raise MalformedMessageError("fault: fault factors must lie in [0, 1]")
    return int(data[0]), float(data[1]), data[2:].copy()


def health_msg(stamp_ns: int, uav: str, mode: str, fault_factor: float, estimates, flagged):
    """``/uavN/health``: one status, ``name = "<uav>: health"``, level OK (nominal), WARN
    (degraded) or ERROR (landing, landed, terminated), message the mode, values γ_j and each
    rotor's estimate and flag."""
    args, values = _health_event(uav, mode, fault_factor, estimates, flagged)
    return event_msg(stamp_ns, *args, **values)


def health_to_cdr(stamp_ns: int, uav: str, mode: str, fault_factor: float, estimates, flagged):
    """The CDR bytes of :func:`health_msg`'s message."""
    args, values = _health_event(uav, mode, fault_factor, estimates, flagged)
    return event_to_cdr(stamp_ns, *args, **values)


def _health_event(uav: str, mode: str, fault_factor: float, estimates, flagged) -> tuple:
    """:func:`event_msg`'s arguments after the stamp for a UAV's health: ``(source, kind,
    message, level)`` and the values."""
    level = "ok" if mode == "nominal" else "warn" if mode == "degraded" else "error"
    values = {"mode": mode, "gamma": float(fault_factor)}
    for i, (g, f) in enumerate(zip(estimates, flagged, strict=True)):
        values[f"rotor{i + 1}_gamma"] = float(g)
        values[f"rotor{i + 1}_faulty"] = bool(f)
    return (uav, f"{uav}: health", mode, level), values


# -- the swarm's state of a lockstep step ------------------------------------------------------
SWARM_STATE_FIELDS = "field:x,y,z,qx,qy,qz,qw,vx,vy,vz,wx,wy,wz,present"
"""``layout.dim[1].label`` of ``/swarm/state``: the 14 values of a UAV's row."""
_STATE_ROW = 14


def _state_dims(uavs) -> list[tuple[str, int, int]]:
    """``layout.dim`` of the team's ``/swarm/state`` as ``(label, size, stride)``."""
    n = len(uavs)
    return [
        ("uav:" + ",".join(uavs), n, n * _STATE_ROW),
        (SWARM_STATE_FIELDS, _STATE_ROW, _STATE_ROW),
    ]


@functools.cache
def _state_head(uavs: tuple[str, ...]) -> bytes:
    return cdr.float64_array_head(_state_dims(uavs), 1, 1 + len(uavs) * _STATE_ROW)


def swarm_state_to_cdr(stamp_ns: int, uavs: list[str], samples: dict[int, Odometry]) -> bytes:
    """Every UAV's odometry of one lockstep step as the CDR bytes of a
    ``std_msgs/Float64MultiArray`` on ``/swarm/state`` (``samples``: UAV index -> its one-row
    sample of the step; a UAV without one, lost, gets a row of zeros marked absent).

    ``layout.data_offset = 1``, ``data[0]`` = the step's stamp [ns]; then one row per UAV of
    ``uavs`` (``layout.dim[0].label = "uav:uav0,uav1,..."``) of 14 values: position ``x, y, z``
    [m] and orientation ``qx, qy, qz, qw`` in ``world``, linear velocity ``vx, vy, vz`` [m/s]
    and body rates ``wx, wy, wz`` [rad/s] in ``uavN/base_link`` (the ``/uavN/odom`` sample's
    numbers, bit for bit), and 1 when the sample is there (0: the UAV is lost)."""
    rows = np.zeros((len(uavs), _STATE_ROW))
    for i, s in samples.items():
        row = rows[i]
        row[0:3], row[3:7] = s.position[0], s.orientation[0]
        row[7:10], row[10:13] = s.linear_velocity[0], s.angular_velocity[0]
        row[13] = 1.0
    return _state_head(tuple(uavs)) + struct.pack("<d", float(stamp_ns)) + rows.tobytes()


def cdr_to_swarm_state(data: bytes, uavs: list[str]) -> tuple[int, SwarmState]:
    """``(stamp_ns, state)`` of ``/swarm/state`` CDR bytes for the team ``uavs`` (the numbers
    :func:`swarm_state_to_cdr` wrote); :class:`MalformedMessageError` when its layout is not
    that of this team's state."""
    n = len(uavs)
    head = _state_head(tuple(uavs))
    if len(data) == len(head) + 8 * (1 + n * _STATE_ROW) and data.startswith(head):
        values = np.frombuffer(data, "<f8", offset=len(head))  # as this team's clock writes it
    else:  # bytes of another writer (padding not zero) or not this team's state: the long way
        dims, data_offset, values = _read(cdr.read_float64_array, data)
        if data_offset != 1 or dims != _state_dims(uavs):
            raise MalformedMessageError("swarm state: not the layout of this team's state")
        if len(values) != 1 + n * _STATE_ROW:
            raise MalformedMessageError(f"swarm state: {len(values)} values for {n} UAVs")
    stamp = float(values[0])
    if not (math.isfinite(stamp) and stamp >= 0 and stamp == int(stamp)):
        raise MalformedMessageError(f"swarm state: stamp {stamp!r} is not a time")
    rows = values[1:].reshape(n, _STATE_ROW)
    flags = rows[:, 13]
    if not all(flag == 0.0 or flag == 1.0 for flag in flags.tolist()):
        raise MalformedMessageError("swarm state: present flags must be 0 or 1")
    stamp_ns = int(stamp)
    odometry = Odometry(
        ns_to_s(stamp_ns),
        np.ascontiguousarray(rows[:, 0:3]),
        np.ascontiguousarray(rows[:, 3:7]),
        np.ascontiguousarray(rows[:, 7:10]),
        np.ascontiguousarray(rows[:, 10:13]),
    )
    return stamp_ns, SwarmState(odometry, flags == 1)


# -- formation plans -------------------------------------------------------------------------
FORMATION_HEADER = ("stamp_ns", "version", "uav_count", "leader_path_stamp_ns", "speed_factor")
FORMATION_COLUMNS = "graph_column,slot_x,slot_y,slot_z,active"
NO_LEADER_PATH = -1
"""``leader_path_stamp_ns`` of a plan whose leader flies the mission's own reference."""


def formation_to_msg(
    graph: np.ndarray,
    slots: np.ndarray,
    version: int,
    stamp_ns: int,
    uavs: list[str],
    leader_path_stamp_ns: int = NO_LEADER_PATH,
    active: np.ndarray | None = None,
    speed_factor: float = 1.0,
):
    """The plan of one planner tick as ``std_msgs/Float64MultiArray`` on ``/swarm/formation``:
    the formation (r, H) in force, which UAVs are still in the team, how fast the leader flies
    and which leader path goes with it.

    ``data_offset = 5``: ``data[0:5] = [stamp_ns, version, N, leader_path_stamp_ns,
    speed_factor]`` (the header stamp of the ``/swarm/leader_path`` message the leader flies, -1
    for the mission's own reference; the fraction of its planned speed the leader flies at);
    then one row per UAV m of ``N + 4`` values: column m of the adjacency matrix H (``H[n, m] =
    1`` when m is controlled relative to n), m's slot ``(x, y, z)`` in the formation frame [m],
    and 1 while m is in the team (0 once it has left it). ``layout.dim[0].label`` lists the UAV
    names (``uav:uav0,uav1,...``).
    """
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    msg = Float64MultiArray()
    msg.layout.data_offset = len(FORMATION_HEADER)
    msg.layout.dim = [
        MultiArrayDimension(label=label, size=size, stride=stride)
        for label, size, stride in _formation_dims(uavs)
    ]
    msg.data = _formation_values(
        graph, slots, version, stamp_ns, uavs, leader_path_stamp_ns, active, speed_factor
    )
    return msg


def _formation_dims(uavs) -> list[tuple[str, int, int]]:
    n = len(uavs)
    return [("uav:" + ",".join(uavs), n, n * (n + 4)), (FORMATION_COLUMNS, n + 4, n + 4)]


@functools.cache
def _formation_head(uavs: tuple[str, ...]) -> bytes:
    n = len(uavs)
    return cdr.float64_array_head(
        _formation_dims(uavs), len(FORMATION_HEADER), len(FORMATION_HEADER) + n * (n + 4)
    )


def _formation_values(
    graph, slots, version, stamp_ns, uavs, leader_path_stamp_ns, active, speed_factor
) -> list[float]:
    """``data`` of :func:`formation_to_msg`'s message (its arguments)."""
    n = len(uavs)
    flags = np.ones((n, 1)) if active is None else np.asarray(active, dtype=float).reshape(n, 1)
    rows = np.concatenate(
        [np.asarray(graph, dtype=float).T, np.asarray(slots, dtype=float), flags], 1
    )
    header = [
        float(stamp_ns),
        float(version),
        float(n),
        float(leader_path_stamp_ns),
        float(speed_factor),
    ]
    return header + rows.ravel().tolist()


def plan_to_cdr(formation, stamp_ns: int, uavs: list[str], leader_path_stamp_ns=NO_LEADER_PATH):
    """The CDR bytes of :func:`plan_to_msg`'s message."""
    values = _formation_values(*_plan_args(formation, stamp_ns, uavs, leader_path_stamp_ns))
    return _formation_head(tuple(uavs)) + struct.pack(f"<{len(values)}d", *values)


def plan_to_msg(formation, stamp_ns: int, uavs: list[str], leader_path_stamp_ns=NO_LEADER_PATH):
    """:func:`formation_to_msg` of a :class:`~formation_controller.graph.Formation`."""
    return formation_to_msg(*_plan_args(formation, stamp_ns, uavs, leader_path_stamp_ns))


def _plan_args(formation, stamp_ns: int, uavs: list[str], leader_path_stamp_ns: int) -> tuple:
    """:func:`formation_to_msg`'s arguments for a formation."""
    f = formation
    return (
        f.graph,
        f.slots,
        f.version,
        stamp_ns,
        uavs,
        leader_path_stamp_ns,
        f.active,
        f.speed_factor,
    )


@dataclass(frozen=True)
class PlanMessage:
    """A ``/swarm/formation`` message read back."""

    stamp_ns: int
    version: int
    graph: np.ndarray
    slots: np.ndarray
    uavs: list[str]
    leader_path_stamp_ns: int = NO_LEADER_PATH
    active: np.ndarray | None = None
    speed_factor: float = 1.0


def msg_to_formation(msg) -> PlanMessage:
    """Raises :class:`MalformedMessageError` when the layout does not fit."""
    data = np.asarray(msg.data, dtype=float)
    head = len(FORMATION_HEADER)
    if msg.layout.data_offset != head or len(msg.layout.dim) != 2 or len(data) < head:
        raise MalformedMessageError("formation: unexpected layout")
    n = int(data[2]) if np.isfinite(data[2]) else 0
    if n < 1 or len(data) != head + n * (n + 4) or not np.all(np.isfinite(data)):
        raise MalformedMessageError(f"formation: {len(data)} values do not fit {n} UAVs")
    speed = float(data[4])
    if not 0.0 < speed <= 1.0:
        raise MalformedMessageError(f"formation: speed factor {speed!r} outside (0, 1]")
    label = msg.layout.dim[0].label
    names = label[4:].split(",") if label.startswith("uav:") else []
    rows = data[head:].reshape(n, n + 4)
    flags = rows[:, n + 3]
    if not np.all((flags == 0) | (flags == 1)):
        raise MalformedMessageError("formation: active flags must be 0 or 1")
    return PlanMessage(
        int(data[0]),
        int(data[1]),
        rows[:, :n].T.copy(),
        rows[:, n : n + 3].copy(),
        names,
        int(data[3]),
        flags.astype(bool),
        speed,
    )


# -- the leader's path, the fire front, detections, markers ----------------------------------
def path_to_msg(times_s, points, stamp_ns: int, time_offset_ns: int = 0):
    """The leader's timed path as ``nav_msgs/Path`` on ``/swarm/leader_path``: one pose per
    point, its stamp the time the leader is due there (``time_offset_ns`` + t [ns]: simulation
    time in lockstep, wall time in realtime), orientation the heading of the segment after it;
    ``header.stamp`` the planner tick that published it (what ``/swarm/formation`` refers to)."""
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path

    pts = np.asarray(points, dtype=float)
    heading = np.arctan2(np.diff(pts[:, 1]), np.diff(pts[:, 0]))
    heading = np.append(heading, heading[-1:] if len(heading) else [0.0])
    quat = yaw_to_quaternion(heading)
    msg = Path()
    msg.header.stamp = time_msg(stamp_ns)
    msg.header.frame_id = WORLD_FRAME
    poses = []
    for t, p, q in zip(times_s, pts, quat, strict=True):
        pose = PoseStamped()
        pose.header.stamp = time_msg(time_offset_ns + s_to_ns(t))
        pose.header.frame_id = WORLD_FRAME
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = (float(v) for v in p)
        o = pose.pose.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in q)
        poses.append(pose)
    msg.poses = poses
    return msg


def path_through_wire(times_s) -> np.ndarray:
    """Path times as the receiver of :func:`path_to_msg` reads them (whole nanoseconds)."""
    return np.array([ns_to_s(s_to_ns(t)) for t in times_s])


def msg_to_path(msg, time_offset_ns: int = 0) -> tuple[int, np.ndarray, np.ndarray]:
    """``(stamp_ns, times [s] (K,), points (K, 3))``; raises :class:`MalformedMessageError` on
    fewer than two poses, non-finite or non-increasing times."""
    if len(msg.poses) < 2:
        raise MalformedMessageError(f"leader path: {len(msg.poses)} poses (need >= 2)")
    times = np.array([ns_to_s(time_ns(p.header.stamp) - time_offset_ns) for p in msg.poses])
    points = np.array(
        [[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in msg.poses]
    )
    if not np.all(np.isfinite(points)) or not np.all(np.diff(times) > 0):
        raise MalformedMessageError("leader path: non-finite points or times not increasing")
    if msg.header.frame_id != WORLD_FRAME:
        raise MalformedMessageError(
            f"leader path: frame_id {msg.header.frame_id!r}, expected {WORLD_FRAME!r}"
        )
    return time_ns(msg.header.stamp), times, points


def polygon_msg(points, stamp_ns: int, z: float = 0.0):
    """A fire front (counter-clockwise vertices (M, 2) [m]) as ``geometry_msgs/PolygonStamped``
    on the ground (``Point32``: float32)."""
    from geometry_msgs.msg import Point32, PolygonStamped

    msg = PolygonStamped()
    msg.header.stamp = time_msg(stamp_ns)
    msg.header.frame_id = WORLD_FRAME
    msg.polygon.points = [Point32(x=float(x), y=float(y), z=float(z)) for x, y in points]
    return msg


def polygon_to_cdr(points, stamp_ns: int, z: float = 0.0) -> bytes:
    """The CDR bytes of :func:`polygon_msg`'s message."""
    xyz = [(x, y, float(z)) for x, y in np.asarray(points, dtype=float).reshape(-1, 2).tolist()]
    return cdr.polygon_bytes(stamp_ns, WORLD_FRAME, xyz)


def msg_to_polygon(msg) -> tuple[int, np.ndarray]:
    pts = np.array([[p.x, p.y] for p in msg.polygon.points], dtype=float).reshape(-1, 2)
    return time_ns(msg.header.stamp), pts


def detections_msg(stamp_ns: int, detections: list[dict]) -> DiagnosticArray:
    """A tick's fire detections on ``/fire/detections``: one status per detection,
    ``hardware_id`` = the UAV whose sensor saw it, ``values`` = x, y [m] and whether the fire
    was really there (``genuine``, simulation truth)."""
    return _diagnostic_array(stamp_ns, _detection_statuses(detections))


def detections_to_cdr(stamp_ns: int, detections: list[dict]) -> bytes:
    """The CDR bytes of :func:`detections_msg`'s message."""
    return cdr.diagnostic_array_bytes(stamp_ns, WORLD_FRAME, _detection_statuses(detections))


def _detection_statuses(detections: list[dict]) -> list[tuple]:
    return [
        (
            _LEVEL_OCTETS["warn"],
            "fire.detection",
            d["message"],
            d["uav"],
            [
                ("x", repr(float(d["x"]))),
                ("y", repr(float(d["y"]))),
                ("genuine", str(bool(d["genuine"]))),
            ],
        )
        for d in detections
    ]


def markers_msg(
    stamp_ns: int,
    uavs: list[str],
    positions: np.ndarray,
    graph: np.ndarray | None,
    front: np.ndarray | None = None,
    path_points: np.ndarray | None = None,
):
    """``visualization_msgs/MarkerArray`` for RViz or Foxglove: a sphere per UAV (namespace
    ``uavs``), the formation's edges parent -> follower (``formation``), and, when given, the
    fire front (``fire_front``, red) and the leader's path (``leader_path``, blue). Markers
    not given this time keep their last state (same namespace and id)."""
    from geometry_msgs.msg import Point
    from std_msgs.msg import ColorRGBA
    from visualization_msgs.msg import Marker, MarkerArray

    out = []
    specs = _marker_specs(stamp_ns, uavs, positions, graph, front, path_points)
    for stamp, frame, ns, ident, kind, action, pose, scale, color, points, text in specs:
        m = Marker()
        m.header.stamp, m.header.frame_id = time_msg(stamp), frame
        m.ns, m.id, m.type, m.action = ns, ident, kind, action
        m.pose.position.x, m.pose.position.y, m.pose.position.z = pose[:3]
        m.pose.orientation.x, m.pose.orientation.y = pose[3], pose[4]
        m.pose.orientation.z, m.pose.orientation.w = pose[5], pose[6]
        m.scale.x, m.scale.y, m.scale.z = scale
        m.color = ColorRGBA(r=color[0], g=color[1], b=color[2], a=color[3])
        m.points = [Point(x=x, y=y, z=z) for x, y, z in points]
        m.text = text
        out.append(m)
    return MarkerArray(markers=out)


def markers_to_cdr(
    stamp_ns: int,
    uavs: list[str],
    positions: np.ndarray,
    graph: np.ndarray | None,
    front: np.ndarray | None = None,
    path_points: np.ndarray | None = None,
) -> bytes:
    """The CDR bytes of :func:`markers_msg`'s message (what the ground station publishes
    every tick: building and serializing the message objects took it 0.8 ms a tick)."""
    specs = _marker_specs(stamp_ns, uavs, positions, graph, front, path_points)
    return cdr.marker_array_bytes(specs)


_SPHERE, _LINE_STRIP, _LINE_LIST, _ADD = 2, 4, 5, 0  # visualization_msgs/Marker's constants


def _marker_specs(stamp_ns, uavs, positions, graph, front, path_points) -> list[tuple]:
    """The markers of :func:`markers_msg` as :func:`~swarm_interfaces.cdr.marker_array_bytes`
    takes them."""

    def marker(ns, ident, kind, rgb, scale, position=(0.0, 0.0, 0.0), points=(), text=""):
        pose = (*position, 0.0, 0.0, 0.0, 1.0)
        color = (*rgb, 1.0)
        spec = (stamp_ns, WORLD_FRAME, ns, ident, kind, _ADD, pose, (scale,) * 3, color)
        return (*spec, list(points), text)

    def xyz(rows) -> list[tuple[float, float, float]]:
        rows = np.asarray(rows, dtype=float)
        if rows.shape[-1] == 2:
            rows = np.concatenate([rows, np.zeros(rows.shape[:-1] + (1,))], -1)
        return [tuple(p) for p in rows.tolist()]

    where = xyz(positions[: len(uavs)])
    out = [
        marker(
            "uavs", i, _SPHERE, (0.1, 0.6, 0.1) if i else (0.9, 0.6, 0.0), 0.4, where[i], (), name
        )
        for i, name in enumerate(uavs)
    ]
    if graph is not None:
        edges = [
            p
            for parent, child in zip(*np.nonzero(graph), strict=True)
            for p in (where[parent], where[child])
        ]
        out.append(marker("formation", 0, _LINE_LIST, (0.2, 0.2, 0.2), 0.05, points=edges))
    if front is not None:
        ring = xyz(np.vstack([front, front[:1]]))
        out.append(marker("fire_front", 0, _LINE_STRIP, (0.9, 0.1, 0.0), 0.15, points=ring))
    if path_points is not None:
        out.append(
            marker("leader_path", 0, _LINE_STRIP, (0.1, 0.3, 0.9), 0.05, points=xyz(path_points))
        )
    return out
