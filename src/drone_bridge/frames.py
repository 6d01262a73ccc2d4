"""Frame conventions of drones and their conversions (pure numpy).

The stack flies REP-103 frames: world ENU (x east, y north, z up), body FLU (x forward, y left,
z up). Autopilots speak others: PX4 and ArduPilot natively NED (x north, y east, z down) with an
FRD body (x forward, y right, z down); MAVROS converts to ENU/FLU for ROS. A drone's frames are
named in its bridge configuration and converted here, never guessed.

- ENU <-> NED: ``(x, y, z) -> (y, x, -z)``, the rotation ``M`` (π about (1, 1, 0)/√2), its own
  inverse.
- FLU <-> FRD: ``(x, y, z) -> (x, -y, -z)``, the rotation ``B`` (π about x), its own inverse.
- An attitude ``R`` (body to world) converts as ``R' = M R B``; a heading as ψ_NED = π/2 - ψ_ENU.

Quaternions are ``(x, y, z, w)`` as in ``geometry_msgs/Quaternion``.
"""

from __future__ import annotations

import math

import numpy as np

WORLD_FRAMES = ("enu", "ned")
BODY_FRAMES = ("flu", "frd")

_SQRT_HALF = math.sqrt(0.5)
Q_ENU_NED = np.array([_SQRT_HALF, _SQRT_HALF, 0.0, 0.0])
"""``M`` as a quaternion: π about (1, 1, 0)/√2."""
Q_FLU_FRD = np.array([1.0, 0.0, 0.0, 0.0])
"""``B`` as a quaternion: π about x."""


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of ``(x, y, z, w)`` quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (body to world) of a unit ``(x, y, z, w)`` quaternion."""
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def world_vector(v: np.ndarray, src: str, dst: str) -> np.ndarray:
    """A world-frame vector (position [m], velocity [m/s]) from frame ``src`` to ``dst``."""
    v = np.asarray(v, dtype=float)
    _check(src, dst, WORLD_FRAMES)
    return v.copy() if src == dst else np.array([v[1], v[0], -v[2]])


def body_vector(v: np.ndarray, src: str, dst: str) -> np.ndarray:
    """A body-frame vector (velocity [m/s], rate [rad/s]) from body frame ``src`` to ``dst``."""
    v = np.asarray(v, dtype=float)
    _check(src, dst, BODY_FRAMES)
    return v.copy() if src == dst else np.array([v[0], -v[1], -v[2]])


def attitude(q: np.ndarray, world: tuple[str, str], body: tuple[str, str]) -> np.ndarray:
    """The attitude quaternion ``q`` (body to world) of a body in frame ``body[0]`` relative to
    world ``world[0]``, expressed for body frame ``body[1]`` in world ``world[1]``; w >= 0."""
    q = np.asarray(q, dtype=float)
    _check(*world, WORLD_FRAMES)
    _check(*body, BODY_FRAMES)
    if world[0] != world[1]:
        q = quat_multiply(Q_ENU_NED, q)
    if body[0] != body[1]:
        q = quat_multiply(q, Q_FLU_FRD)
    q = q / np.linalg.norm(q)
    return -q if q[3] < 0 else q


def heading(yaw_rad: float, src: str, dst: str) -> float:
    """A heading [rad] from world frame ``src`` to ``dst`` (ψ_NED = π/2 - ψ_ENU), in (-π, π]."""
    _check(src, dst, WORLD_FRAMES)
    out = yaw_rad if src == dst else math.pi / 2 - yaw_rad
    return wrap_angle(out)


def wrap_angle(angle_rad: float) -> float:
    """``angle_rad`` in (-π, π]."""
    out = math.remainder(angle_rad, 2 * math.pi)
    return math.pi if out == -math.pi else out


def yaw_of(q: np.ndarray) -> float:
    """Heading [rad] of an ``(x, y, z, w)`` attitude: the angle of its body x axis in the world's
    horizontal plane (same frame as ``q``)."""
    r = quat_to_matrix(q)
    return math.atan2(r[1, 0], r[0, 0])


def yaw_quaternion(yaw_rad: float) -> np.ndarray:
    """``(x, y, z, w)`` of a rotation by ``yaw_rad`` about the world's z axis."""
    return np.array([0.0, 0.0, math.sin(yaw_rad / 2), math.cos(yaw_rad / 2)])


def up_tilt_rad(q: np.ndarray, world: str, body: str) -> float:
    """Angle [rad] between the body's up axis and the world's up axis of an attitude ``q`` given
    in frames ``world``/``body``: 0 for a level drone, π for one upside down."""
    r = quat_to_matrix(attitude(q, (world, "enu"), (body, "flu")))
    return math.acos(max(-1.0, min(1.0, r[2, 2])))


def _check(src: str, dst: str, allowed: tuple[str, ...]) -> None:
    for name in (src, dst):
        if name not in allowed:
            raise ValueError(f"unknown frame {name!r} (one of {', '.join(allowed)})")
