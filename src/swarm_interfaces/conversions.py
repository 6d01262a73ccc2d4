"""Message <-> numpy conversions: the only floor-1 code that touches ROS message types.

Each ``*_to_msg`` writes one vehicle row of a :mod:`swarm_interfaces.state` image into a message,
each ``msg_to_*`` reads it back as an image with one row; float64 fields are copied, so a value
crosses ROS unchanged. Readers raise :class:`MalformedMessageError` on wrong sizes; finiteness is
checked by the caller (``image.is_finite()``) so that it can count rejections.

Time is integer nanoseconds on the wire and ``ns / 1e9`` seconds in the core, computed the same
way on both sides of the wire (:func:`ns_to_s`), so the ROS and in-process runs agree bit for bit.
"""

from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Transform, Twist, WrenchStamped
from nav_msgs.msg import Odometry as OdometryMsg
from rosgraph_msgs.msg import Clock
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from swarm_interfaces.state import (
    Odometry,
    Setpoint,
    Wrench,
    quaternion_to_yaw,
    yaw_to_quaternion,
)
from swarm_interfaces.topics import WORLD_FRAME, base_link

NS_PER_S = 1_000_000_000


class MalformedMessageError(ValueError):
    """A message whose structure (array sizes, missing points) does not fit the contract."""


def ns_to_s(ns: int) -> float:
    return ns / 1e9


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
    yaw = float(quaternion_to_yaw(np.array([r.x, r.y, r.z, r.w])))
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


# -- events and diagnostics ------------------------------------------------------------------
LEVELS = {"ok": DiagnosticStatus.OK, "warn": DiagnosticStatus.WARN, "error": DiagnosticStatus.ERROR}


def event_msg(
    stamp_ns: int, source: str, kind: str, message: str = "", level: str = "ok", **values
) -> DiagnosticArray:
    """An event on ``/swarm/events``: one status with ``name = kind``, ``hardware_id = source``,
    ``message`` human text and ``values`` key/value strings (floats written with ``repr``)."""
    msg = DiagnosticArray()
    msg.header.stamp = time_msg(stamp_ns)
    msg.header.frame_id = WORLD_FRAME
    status = DiagnosticStatus(level=LEVELS[level], name=kind, message=message, hardware_id=source)
    status.values = [
        KeyValue(key=k, value=repr(v) if isinstance(v, float) else str(v))
        for k, v in values.items()
    ]
    msg.status = [status]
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


# -- formation plans -------------------------------------------------------------------------
FORMATION_HEADER = ("stamp_ns", "version", "uav_count")


def formation_to_msg(
    graph: np.ndarray, slots: np.ndarray, version: int, stamp_ns: int, uavs: list[str]
):
    """A formation (r, H) as ``std_msgs/Float64MultiArray`` on ``/swarm/formation``.

    ``data_offset = 3``: ``data[0:3] = [stamp_ns, version, N]``; then one row per UAV m of
    ``N + 3`` values: column m of the adjacency matrix H (``H[n, m] = 1`` when m is controlled
    relative to n), then m's slot ``(x, y, z)`` in the formation frame [m].
    ``layout.dim[0].label`` lists the UAV names (``uav:uav0,uav1,...``).
    """
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    n = len(uavs)
    rows = np.concatenate([np.asarray(graph, dtype=float).T, np.asarray(slots, dtype=float)], 1)
    msg = Float64MultiArray()
    msg.layout.data_offset = len(FORMATION_HEADER)
    msg.layout.dim = [
        MultiArrayDimension(label="uav:" + ",".join(uavs), size=n, stride=n * (n + 3)),
        MultiArrayDimension(label="graph_column,slot_x,slot_y,slot_z", size=n + 3, stride=n + 3),
    ]
    msg.data = [float(stamp_ns), float(version), float(n)] + [float(v) for v in rows.ravel()]
    return msg


def msg_to_formation(msg) -> tuple[int, int, np.ndarray, np.ndarray, list[str]]:
    """``(stamp_ns, version, graph (N, N), slots (N, 3), uav names)``; raises
    :class:`MalformedMessageError` when the layout does not fit."""
    data = np.asarray(msg.data, dtype=float)
    if msg.layout.data_offset != len(FORMATION_HEADER) or len(msg.layout.dim) != 2 or len(data) < 3:
        raise MalformedMessageError("formation: unexpected layout")
    n = int(data[2])
    if n < 1 or len(data) != 3 + n * (n + 3) or not np.all(np.isfinite(data)):
        raise MalformedMessageError(f"formation: {len(data)} values do not fit {n} UAVs")
    label = msg.layout.dim[0].label
    names = label[4:].split(",") if label.startswith("uav:") else []
    rows = data[3:].reshape(n, n + 3)
    return int(data[0]), int(data[1]), rows[:, :n].T.copy(), rows[:, n:].copy(), names
