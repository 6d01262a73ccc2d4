"""Drone-side messages <-> the adapter's numpy images, in the frames a bridge names.

Reading: ``nav_msgs/Odometry`` (pose in the world frame; twist in the body frame, or in the
world frame with ``twist: world``) or ``geometry_msgs/PoseStamped`` (no velocity: the node
estimates it). Writing: ``geometry_msgs/TwistStamped`` (world), ``Twist`` (body, heading
frame), ``PoseStamped``, and Crazyswarm2's ``cmd_vel_legacy`` (``Twist``). The stand-in drones
use the reverse directions. No rclpy here, only message types.
"""

from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry

from drone_bridge.adapter import DroneCommand, DroneState
from drone_bridge.config import OdometryIn, SetpointOut
from drone_bridge.frames import (
    attitude,
    body_vector,
    quat_to_matrix,
    world_vector,
    yaw_of,
    yaw_quaternion,
)
from swarm_interfaces.conversions import MalformedMessageError, time_msg, time_ns
from swarm_interfaces.state import POSITION_LIMIT_M, RATE_LIMIT_RAD_S, SPEED_LIMIT_M_S


def _vec(v) -> np.ndarray:
    return np.array([v.x, v.y, v.z], dtype=float)


def _quat(q) -> np.ndarray:
    return np.array([q.x, q.y, q.z, q.w], dtype=float)


def _set_vec(target, v) -> None:
    target.x, target.y, target.z = float(v[0]), float(v[1]), float(v[2])


def _set_quat(target, q) -> None:
    target.x, target.y, target.z, target.w = (float(c) for c in q)


def _checked(name: str, v: np.ndarray, limit: float) -> np.ndarray:
    if not np.all(np.isfinite(v)):
        raise MalformedMessageError(f"non-finite {name}")
    if np.any(np.abs(v) > limit):
        raise MalformedMessageError(f"{name} beyond physical limits")
    return v


# -- odometry in ---------------------------------------------------------------------------------
def odometry_from_msg(msg, cfg: OdometryIn, received_s: float) -> DroneState:
    """The drone's odometry in ENU/FLU; :class:`MalformedMessageError` for what the adapter
    rejects (non-finite or out-of-range values, a zero quaternion, another ``frame_id``).
    A pose message gives zero velocity and rates (the node estimates them)."""
    if cfg.frame_id is not None and msg.header.frame_id != cfg.frame_id:
        raise MalformedMessageError(f"frame_id {msg.header.frame_id!r}, expected {cfg.frame_id!r}")
    pose = msg.pose.pose if cfg.message == "odometry" else msg.pose
    p = _checked("position", _vec(pose.position), POSITION_LIMIT_M)
    q = _checked("orientation", _quat(pose.orientation), 2.0)
    if not 0.5 < np.linalg.norm(q) < 1.5:
        raise MalformedMessageError("orientation is not a unit quaternion")
    q_enu = attitude(q / np.linalg.norm(q), (cfg.frame, "enu"), (cfg.body, "flu"))
    v_world = np.zeros(3)
    rates = np.zeros(3)
    if cfg.message == "odometry":
        tw = msg.twist.twist
        lin = _checked("velocity", _vec(tw.linear), SPEED_LIMIT_M_S)
        ang = _checked("rates", _vec(tw.angular), RATE_LIMIT_RAD_S)
        r = quat_to_matrix(q_enu)
        if cfg.twist == "body":
            v_world = r @ body_vector(lin, cfg.body, "flu")
            rates = body_vector(ang, cfg.body, "flu")
        else:
            v_world = world_vector(lin, cfg.frame, "enu")
            rates = r.T @ world_vector(ang, cfg.frame, "enu")
    return DroneState(
        stamp_s=time_ns(msg.header.stamp) / 1e9,
        received_s=received_s,
        position=world_vector(p, cfg.frame, "enu"),
        orientation=q_enu,
        velocity=v_world,
        body_rates=rates,
    )


def odometry_to_msg(state: DroneState, cfg: OdometryIn, stamp_ns: int, frame_id: str, child: str):
    """The drone's own message for ``state`` (ENU/FLU) in the frames of ``cfg`` (stand-ins)."""
    q = attitude(state.orientation, ("enu", cfg.frame), ("flu", cfg.body))
    p = world_vector(state.position, "enu", cfg.frame)
    if cfg.message == "pose":
        msg = PoseStamped()
        msg.header.stamp, msg.header.frame_id = time_msg(stamp_ns), frame_id
        _set_vec(msg.pose.position, p)
        _set_quat(msg.pose.orientation, q)
        return msg
    msg = Odometry()
    msg.header.stamp, msg.header.frame_id = time_msg(stamp_ns), frame_id
    msg.child_frame_id = child
    _set_vec(msg.pose.pose.position, p)
    _set_quat(msg.pose.pose.orientation, q)
    r = quat_to_matrix(state.orientation)
    if cfg.twist == "body":
        _set_vec(msg.twist.twist.linear, body_vector(r.T @ state.velocity, "flu", cfg.body))
        _set_vec(msg.twist.twist.angular, body_vector(state.body_rates, "flu", cfg.body))
    else:
        _set_vec(msg.twist.twist.linear, world_vector(state.velocity, "enu", cfg.frame))
        _set_vec(msg.twist.twist.angular, world_vector(r @ state.body_rates, "enu", cfg.frame))
    return msg


# -- setpoints out -------------------------------------------------------------------------------
def _yaw_rate_in(rate_enu: float, frame: str) -> float:
    """A yaw rate about ENU up, about the frame's z axis (NED's points down)."""
    return rate_enu if frame in ("enu", "flu") else -rate_enu


def command_to_msg(cmd: DroneCommand, cfg: SetpointOut, stamp_ns: int, drone_yaw: float):
    """The drone's message for ``cmd`` (``drone_yaw``: its heading in ENU [rad], for body-frame
    velocities)."""
    if cfg.message == "twist_stamped":
        msg = TwistStamped()
        msg.header.stamp, msg.header.frame_id = time_msg(stamp_ns), cfg.frame_id
        _set_vec(msg.twist.linear, world_vector(cmd.velocity, "enu", cfg.frame))
        msg.twist.angular.z = _yaw_rate_in(cmd.yaw_rate, cfg.frame)
        return msg
    if cfg.message == "twist":  # body frame, level: the velocity in the heading frame
        c, s = math.cos(drone_yaw), math.sin(drone_yaw)
        v = cmd.velocity
        v_flu = np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]])
        msg = Twist()
        _set_vec(msg.linear, body_vector(v_flu, "flu", cfg.body))
        msg.angular.z = _yaw_rate_in(cmd.yaw_rate, cfg.body)
        return msg
    if cfg.message == "pose_stamped":
        msg = PoseStamped()
        msg.header.stamp, msg.header.frame_id = time_msg(stamp_ns), cfg.frame_id
        _set_vec(msg.pose.position, world_vector(cmd.position, "enu", cfg.frame))
        q = attitude(yaw_quaternion(cmd.yaw), ("enu", cfg.frame), ("flu", cfg.body))
        _set_quat(msg.pose.orientation, q)
        return msg
    msg = Twist()  # legacy_attitude (Crazyswarm2 cmd_vel_legacy)
    msg.linear.y = math.degrees(cmd.roll)
    msg.linear.x = math.degrees(cmd.pitch)
    msg.linear.z = float(cmd.thrust)
    msg.angular.z = math.degrees(cmd.yaw_rate)
    return msg


def command_from_msg(msg, cfg: SetpointOut, drone_yaw: float) -> DroneCommand:
    """The reverse of :func:`command_to_msg` (what a stand-in drone reads)."""
    if cfg.message == "twist_stamped":
        return DroneCommand(
            "velocity",
            velocity=world_vector(_vec(msg.twist.linear), cfg.frame, "enu"),
            yaw_rate=_yaw_rate_in(msg.twist.angular.z, cfg.frame),
        )
    if cfg.message == "twist":
        v_flu = body_vector(_vec(msg.linear), cfg.body, "flu")
        c, s = math.cos(drone_yaw), math.sin(drone_yaw)
        v = np.array([c * v_flu[0] - s * v_flu[1], s * v_flu[0] + c * v_flu[1], v_flu[2]])
        return DroneCommand("velocity", velocity=v, yaw_rate=_yaw_rate_in(msg.angular.z, cfg.body))
    if cfg.message == "pose_stamped":
        q = attitude(_quat(msg.pose.orientation), (cfg.frame, "enu"), (cfg.body, "flu"))
        return DroneCommand(
            "pose",
            position=world_vector(_vec(msg.pose.position), cfg.frame, "enu"),
            yaw=yaw_of(q),
        )
    return DroneCommand(
        "attitude",
        roll=math.radians(msg.linear.y),
        pitch=math.radians(msg.linear.x),
        thrust=float(msg.linear.z),
        yaw_rate=math.radians(msg.angular.z),
    )


__all__ = ["command_from_msg", "command_to_msg", "odometry_from_msg", "odometry_to_msg"]
