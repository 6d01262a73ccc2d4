"""Plain-numpy images of the messages exchanged between nodes.

Every array has a leading vehicle axis ``N`` so one code path serves one UAV in a ROS node and a
thousand UAVs in the in-process simulator. The fields map one-to-one onto the ROS messages of
:mod:`swarm_interfaces.conversions`, so a value that travels through ROS (float64 in CDR, exact)
arrives bit-identical to the value the in-process simulator hands over directly. That is what lets
the lockstep ROS run reproduce the in-process run to float precision.

Frames follow REP-103: world frame ``world`` is ENU (x east, y north, z up), metres; body frame
FLU (x forward, y left, z up). Attitude is the Z-Y-X Euler sequence of the source's eq (1):
roll φ about x, pitch θ about y, yaw ψ about z, ``R = Rz(ψ) Ry(θ) Rx(φ)`` (body to world).
Quaternions are stored ``(x, y, z, w)`` as in ``geometry_msgs/Quaternion``.

This module imports neither rclpy nor any message type.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

import numpy as np

from swarm_interfaces import aot
from swarm_interfaces.backend import BACKEND
from swarm_interfaces.lazy import lazy_module

_kernels = lazy_module("swarm_interfaces.kernels")

__all__ = [
    "Odometry",
    "SwarmState",
    "Setpoint",
    "Wrench",
    "euler_to_quaternion",
    "quaternion_to_euler",
    "yaw_of_quaternion",
    "quaternion_of_yaw",
    "rotation_matrix",
    "euler_rates_to_body_rates",
    "body_rates_to_euler_rates",
]


POSITION_LIMIT_M = 1e6
"""Largest coordinate a sample may carry [m]: positions are local metres around the mission's
origin (mission files are held to the same bound)."""
SPEED_LIMIT_M_S = 1e3
"""Largest velocity component [m/s] a sample may carry (a quadrotor does not reach 100)."""
RATE_LIMIT_RAD_S = 1e3
"""Largest body rate or yaw rate [rad/s]."""
ACCEL_LIMIT_M_S2 = 1e4
"""Largest feed-forward acceleration component [m/s²]."""
WRENCH_LIMIT = 1e6
"""Largest thrust [N] or torque [N m] a command may ask for (the rotors saturate far below)."""


def _row_problem(
    bounded: tuple[tuple[list, float], ...], quaternion: list | None = None
) -> str | None:
    """Why one vehicle's sample is not usable, in one pass over its numbers as plain floats:
    ``"non-finite"`` (a value, or a quaternion norm off 1 by 1e-3), ``"beyond physical
    limits"`` (a value beyond its bound, inclusive), or None. Finiteness as ``is_finite``
    judges it (``tests/test_node_boundary.py``), at a third of numpy's cost on one row: every
    node checks every sample it reads."""
    values = [v for part, _ in bounded for v in part]
    if quaternion is not None:
        values += quaternion
    if not all(map(math.isfinite, values)):
        return "non-finite"
    if quaternion is not None:
        x, y, z, w = quaternion
        if not abs(math.sqrt(x * x + y * y + z * z + w * w) - 1.0) < 1e-3:
            return "non-finite"
    for part, limit in bounded:
        if part and max(map(abs, part)) > limit:
            return "beyond physical limits"
    return None


ROW_PATH_MAX_ROWS = 32
"""Up to this many vehicles the quaternion conversions compute row by row with :mod:`math`.

On a few rows numpy's per-call cost dominates (``quaternion_to_euler`` took 100 µs for 3 vehicles,
the row path 10 µs). The row path does each vehicle's arithmetic in the same order as the numba
kernels (``quad_controller.kernels``), with libm's transcendental functions, so one vehicle in a ROS
node and the same vehicle among a few in the in-process simulator get the same bits. Above this
many rows the same arithmetic runs compiled (:mod:`swarm_interfaces.kernels`, numba backend),
bit for bit; on the numpy backend it runs as numpy expressions, whose vectorised
``sin``/``arctan2`` (SVML on AVX-512 builds) may differ from libm in the last bit.

A process that runs compiled kernels anyway (:func:`_runs_compiled`) converts every count of
rows compiled: the same bits, 1 µs for 3 rows against the row path's 8 µs (a formation
controller converts its team's odometry every step). One that runs none (the clock, the
recorder, the leader's reference) keeps the row path, so numba stays out of it."""


def _runs_compiled() -> bool:
    """Whether this process runs the compiled kernels already: the numba backend, and numba
    imported or the ahead-of-time build bound (:mod:`swarm_interfaces.aot`)."""
    return BACKEND == "numba" and ("numba" in sys.modules or bool(aot.kernels_mode()))


def _compiled_rows(a: np.ndarray, width: int) -> np.ndarray | None:
    """``a`` as contiguous rows ``(-1, width)`` for the compiled conversions, else None (the
    numpy backend, or not rows of ``width``)."""
    if BACKEND != "numba" or a.ndim == 0 or a.shape[-1] != width:
        return None
    return np.ascontiguousarray(a.reshape(-1, width), dtype=float)


def _compiled(kernel: str, a: np.ndarray, width: int, tail: tuple[int, ...]) -> np.ndarray | None:
    """The compiled conversion ``kernel`` (of :mod:`swarm_interfaces.kernels`) over ``a``'s rows
    of ``width``, shaped ``a.shape[:-1] + tail``; None where it does not apply."""
    big = _compiled_rows(a, width)
    if big is None:
        return None
    out = np.empty((len(big),) + tail)
    getattr(_kernels, kernel)(big, out)
    return out.reshape(a.shape[:-1] + tail)


def _rows(a: np.ndarray, width: int) -> np.ndarray | None:
    """``a`` as a list of rows ``(-1, width)`` when the row path applies, else None."""
    if a.ndim == 0 or a.shape[-1] != width or a.size > ROW_PATH_MAX_ROWS * width:
        return None
    if _runs_compiled():
        return None
    return a.reshape(-1, width)


def euler_to_quaternion(euler: np.ndarray) -> np.ndarray:
    """Z-Y-X Euler angles ``(..., 3)`` [rad] -> unit quaternion ``(..., 4)`` ``(x, y, z, w)``."""
    euler = np.asarray(euler, dtype=float)
    rows = _rows(euler, 3)
    if rows is None:
        out = _compiled("euler_to_quaternion_rows", euler, 3, (4,))
        return _euler_to_quaternion_numpy(euler) if out is None else out
    values = rows.tolist()
    if not all(math.isfinite(v) for row in values for v in row):
        return _euler_to_quaternion_numpy(euler)  # NaN, not math's ValueError, for inf
    out = []
    cos, sin = math.cos, math.sin
    for roll, pitch, yaw in values:
        hr, hp, hy = 0.5 * roll, 0.5 * pitch, 0.5 * yaw
        cr, sr = cos(hr), sin(hr)
        cp, sp = cos(hp), sin(hp)
        cy, sy = cos(hy), sin(hy)
        out.append(
            (
                sr * cp * cy - cr * sp * sy,
                cr * sp * cy + sr * cp * sy,
                cr * cp * sy - sr * sp * cy,
                cr * cp * cy + sr * sp * sy,
            )
        )
    return np.array(out, dtype=float).reshape(euler.shape[:-1] + (4,))


def _euler_to_quaternion_numpy(euler: np.ndarray) -> np.ndarray:
    half = 0.5 * euler
    cr, sr = np.cos(half[..., 0]), np.sin(half[..., 0])
    cp, sp = np.cos(half[..., 1]), np.sin(half[..., 1])
    cy, sy = np.cos(half[..., 2]), np.sin(half[..., 2])
    q = np.empty(half.shape[:-1] + (4,))
    q[..., 0] = sr * cp * cy - cr * sp * sy
    q[..., 1] = cr * sp * cy + sr * cp * sy
    q[..., 2] = cr * cp * sy - sr * sp * cy
    q[..., 3] = cr * cp * cy + sr * sp * sy
    return q


def quaternion_to_euler(q: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(..., 4)`` ``(x, y, z, w)`` -> Z-Y-X Euler angles ``(..., 3)`` [rad].

    Pitch is clipped to ``[-π/2, π/2]``; the quaternion need not be exactly normalised (it is
    normalised first).
    """
    q = np.asarray(q, dtype=float)
    rows = _rows(q, 4)
    if rows is None:
        out = _compiled("quaternion_to_euler_rows", q, 4, (3,))
        return _quaternion_to_euler_numpy(q) if out is None else out
    out = []
    atan2, asin, sqrt = math.atan2, math.asin, math.sqrt
    for qx, qy, qz, qw in rows.tolist():
        norm = sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        if norm == 0.0:  # numpy's 0/0 (zero, or squares below the smallest double)
            out.append((math.nan, math.nan, math.nan))
            continue
        x, y, z, w = qx / norm, qy / norm, qz / norm, qw / norm
        out.append(
            (
                atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)),
                asin(min(max(2.0 * (w * y - z * x), -1.0), 1.0)),  # NaN passes through
                atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)),
            )
        )
    return np.array(out, dtype=float).reshape(q.shape[:-1] + (3,))


def _quaternion_to_euler_numpy(q: np.ndarray) -> np.ndarray:
    q = q / np.sqrt(np.sum(q * q, axis=-1, keepdims=True))
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    euler = np.empty(q.shape[:-1] + (3,))
    euler[..., 0] = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    euler[..., 1] = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    euler[..., 2] = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return euler


def rotation_matrix(euler: np.ndarray) -> np.ndarray:
    """Body-to-world rotation ``R = Rz(ψ) Ry(θ) Rx(φ)``, shape ``(..., 3, 3)``."""
    euler = np.asarray(euler, dtype=float)
    cr, sr = np.cos(euler[..., 0]), np.sin(euler[..., 0])
    cp, sp = np.cos(euler[..., 1]), np.sin(euler[..., 1])
    cy, sy = np.cos(euler[..., 2]), np.sin(euler[..., 2])
    R = np.empty(euler.shape[:-1] + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def euler_rates_to_body_rates(euler: np.ndarray, euler_rates: np.ndarray) -> np.ndarray:
    """``(φ̇, θ̇, ψ̇)`` [rad/s] -> body angular velocity ``(p, q, r)`` [rad/s] (FLU)."""
    euler = np.asarray(euler, dtype=float)
    rates = np.asarray(euler_rates, dtype=float)
    cr, sr = np.cos(euler[..., 0]), np.sin(euler[..., 0])
    cp, sp = np.cos(euler[..., 1]), np.sin(euler[..., 1])
    dr, dp, dy = rates[..., 0], rates[..., 1], rates[..., 2]
    out = np.empty(rates.shape)
    out[..., 0] = dr - sp * dy
    out[..., 1] = cr * dp + sr * cp * dy
    out[..., 2] = -sr * dp + cr * cp * dy
    return out


def body_rates_to_euler_rates(euler: np.ndarray, body_rates: np.ndarray) -> np.ndarray:
    """Body angular velocity ``(p, q, r)`` [rad/s] -> ``(φ̇, θ̇, ψ̇)`` [rad/s] (inverse of above)."""
    euler = np.asarray(euler, dtype=float)
    w = np.asarray(body_rates, dtype=float)
    cr, sr = np.cos(euler[..., 0]), np.sin(euler[..., 0])
    cp, tp = np.cos(euler[..., 1]), np.tan(euler[..., 1])
    p, q, r = w[..., 0], w[..., 1], w[..., 2]
    out = np.empty(w.shape)
    out[..., 0] = p + sr * tp * q + cr * tp * r
    out[..., 1] = cr * q - sr * r
    out[..., 2] = (sr * q + cr * r) / cp
    return out


def yaw_to_quaternion(yaw: np.ndarray) -> np.ndarray:
    """Heading ψ [rad] ``(...)`` -> quaternion ``(..., 4)`` of a pure yaw rotation."""
    yaw = np.asarray(yaw, dtype=float)
    if BACKEND == "numba" and (yaw.size > ROW_PATH_MAX_ROWS or _runs_compiled()):
        out = np.empty((yaw.size, 4))
        _kernels.yaw_to_quaternion_rows(np.ascontiguousarray(yaw.ravel()), out)
        return out.reshape(yaw.shape + (4,))
    values = yaw.ravel().tolist()
    if len(values) > ROW_PATH_MAX_ROWS or not all(map(math.isfinite, values)):
        euler = np.zeros(yaw.shape + (3,))
        euler[..., 2] = yaw
        return _euler_to_quaternion_numpy(euler)  # NaN, not math's ValueError, for inf
    out = [quaternion_of_yaw(psi) for psi in values]
    return np.array(out, dtype=float).reshape(yaw.shape + (4,))


def quaternion_of_yaw(psi: float) -> tuple[float, float, float, float]:
    """:func:`yaw_to_quaternion` of one finite heading ψ [rad] (its row path, the kernel's
    arithmetic in the same order: the same bits), as ``(x, y, z, w)``."""
    # euler_to_quaternion at zero roll and pitch (cos 0 = 1, sin 0 = 0), term for term, so the
    # signs of the zero components are the same too.
    cy, sy = math.cos(0.5 * psi), math.sin(0.5 * psi)
    return (0.0 * cy - 0.0 * sy, 0.0 * cy + 0.0 * sy, sy - 0.0 * cy, cy + 0.0 * sy)


def quaternion_to_yaw(q: np.ndarray) -> np.ndarray:
    """Heading ψ [rad] of a quaternion ``(..., 4)``; the zero quaternion (unset) reads as 0."""
    q = np.asarray(q, dtype=float)
    rows = _rows(q, 4)
    if rows is None:
        out = _compiled("quaternion_to_yaw_rows", q, 4, ())
        if out is not None:
            return out
        unset = np.all(q == 0.0, axis=-1)
        safe = np.where(unset[..., None], np.array([0.0, 0.0, 0.0, 1.0]), q)
        return _quaternion_to_euler_numpy(safe)[..., 2]
    return np.array([yaw_of_quaternion(*row) for row in rows.tolist()], dtype=float).reshape(
        q.shape[:-1]
    )


def yaw_of_quaternion(qx: float, qy: float, qz: float, qw: float) -> float:
    """:func:`quaternion_to_yaw` of one quaternion given as floats (its row path, the kernel's
    arithmetic in the same order: the same bits); the zero quaternion reads as 0."""
    if qx == 0.0 and qy == 0.0 and qz == 0.0 and qw == 0.0:
        qw = 1.0
    norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if norm == 0.0:  # squares below the smallest double: numpy's 0/0
        return math.nan
    x, y, z, w = qx / norm, qy / norm, qz / norm, qw / norm
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def yaw_through_quaternion(yaw: np.ndarray) -> np.ndarray:
    """ψ after the round trip yaw -> quaternion -> yaw that a setpoint message imposes (compiled:
    one kernel for both, the same bits)."""
    yaw = np.asarray(yaw, dtype=float)
    if BACKEND == "numba" and (yaw.size > ROW_PATH_MAX_ROWS or _runs_compiled()):
        out = np.empty(yaw.size)
        _kernels.yaw_through_quaternion_rows(np.ascontiguousarray(yaw.ravel()), out)
        return out.reshape(yaw.shape)
    return quaternion_to_yaw(yaw_to_quaternion(yaw))


@dataclass
class Odometry:
    """Image of ``nav_msgs/Odometry`` for ``N`` vehicles.

    Attributes
    ----------
    stamp : float
        Time of the sample [s] (simulation time in lockstep).
    position : (N, 3) world-frame position [m].
    orientation : (N, 4) body-to-world quaternion ``(x, y, z, w)``.
    linear_velocity : (N, 3) velocity in the body frame [m/s] (``twist`` is in ``child_frame_id``).
    angular_velocity : (N, 3) body rates ``(p, q, r)`` [rad/s].
    """

    stamp: float
    position: np.ndarray
    orientation: np.ndarray
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray

    @classmethod
    def at_rest(cls, stamp: float, position: np.ndarray) -> Odometry:
        """Vehicles at rest, level, heading east, at ``position`` ``(N, 3)`` [m]."""
        position = np.atleast_2d(np.asarray(position, dtype=float)).copy()
        n = position.shape[0]
        orientation = np.zeros((n, 4))
        orientation[:, 3] = 1.0
        return cls(stamp, position, orientation, np.zeros((n, 3)), np.zeros((n, 3)))

    @property
    def count(self) -> int:
        return self.position.shape[0]

    def euler(self) -> np.ndarray:
        """Z-Y-X Euler angles ``(N, 3)`` [rad] (computed once per orientation array; the
        orientation is not modified in place anywhere)."""
        cached = self.__dict__.get("_euler")
        if cached is None or cached[0] is not self.orientation:
            cached = (self.orientation, quaternion_to_euler(self.orientation))
            self.__dict__["_euler"] = cached
        return cached[1].copy()

    def world_velocity(self) -> np.ndarray:
        """Velocity in the world frame ``(N, 3)`` [m/s]."""
        R = rotation_matrix(self.euler())
        v = self.linear_velocity
        return np.stack(
            [
                R[:, 0, 0] * v[:, 0] + R[:, 0, 1] * v[:, 1] + R[:, 0, 2] * v[:, 2],
                R[:, 1, 0] * v[:, 0] + R[:, 1, 1] * v[:, 1] + R[:, 1, 2] * v[:, 2],
                R[:, 2, 0] * v[:, 0] + R[:, 2, 1] * v[:, 1] + R[:, 2, 2] * v[:, 2],
            ],
            axis=-1,
        )

    def select(self, index) -> Odometry:
        """Rows ``index`` (an int keeps the vehicle axis)."""
        idx = [index] if isinstance(index, int | np.integer) else index
        return Odometry(
            self.stamp,
            self.position[idx],
            self.orientation[idx],
            self.linear_velocity[idx],
            self.angular_velocity[idx],
        )

    def row_problem(self) -> str | None:
        """Why this one-vehicle sample is not usable (``_row_problem``), or None: it is
        physically possible with coordinates within :data:`POSITION_LIMIT_M`, velocities within
        :data:`SPEED_LIMIT_M_S` and body rates within :data:`RATE_LIMIT_RAD_S` (a finite 1e300
        is garbage all the same)."""
        return _row_problem(
            (
                (self.position[0].tolist(), POSITION_LIMIT_M),
                (self.linear_velocity[0].tolist(), SPEED_LIMIT_M_S),
                (self.angular_velocity[0].tolist(), RATE_LIMIT_RAD_S),
            ),
            self.orientation[0].tolist(),
        )

    def is_finite(self) -> np.ndarray:
        """``(N,)`` bool: every field of the row is finite and the quaternion has a norm near 1."""
        fields = (self.position, self.orientation, self.linear_velocity, self.angular_velocity)
        # The rows that are not finite fail the norm test as well, so it needs no masking.
        ok = np.isfinite(np.concatenate(fields, axis=1)).all(axis=1)
        q = self.orientation
        with np.errstate(invalid="ignore", over="ignore"):
            norm = np.sqrt(np.einsum("ij,ij->i", q, q))
            return ok & (np.abs(norm - 1.0) < 1e-3)

    def rows_problem(self, rows: np.ndarray) -> str | None:
        """Why one of the rows ``rows`` (a bool mask) is not usable, or None: the verdict of
        :meth:`row_problem` on each of them, over all of them at once ("non-finite" before
        "beyond physical limits"). Up to :data:`ROW_PATH_MAX_ROWS` rows, row by row
        (``_row_problem``: 11 µs for a 3-UAV swarm state against numpy's 39 µs)."""
        if len(rows) <= ROW_PATH_MAX_ROWS:
            p, q, v, w = (
                a.tolist()
                for a in (
                    self.position,
                    self.orientation,
                    self.linear_velocity,
                    self.angular_velocity,
                )
            )
            verdicts = {
                _row_problem(
                    ((p[i], POSITION_LIMIT_M), (v[i], SPEED_LIMIT_M_S), (w[i], RATE_LIMIT_RAD_S)),
                    q[i],
                )
                for i in np.flatnonzero(rows).tolist()
            }
            for verdict in ("non-finite", "beyond physical limits"):
                if verdict in verdicts:
                    return verdict
            return None
        if not self.is_finite()[rows].all():
            return "non-finite"
        for part, limit in (
            (self.position, POSITION_LIMIT_M),
            (self.linear_velocity, SPEED_LIMIT_M_S),
            (self.angular_velocity, RATE_LIMIT_RAD_S),
        ):
            if (np.abs(part[rows]) > limit).any():
                return "beyond physical limits"
        return None


@dataclass
class SwarmState:
    """Image of one ``/swarm/state`` message: every UAV's odometry of one lockstep step.

    Attributes
    ----------
    odometry : :class:`Odometry` of every UAV, in the team's order, stamped with the step's
        time [s] (simulation time); rows not ``present`` are zeros.
    present : (N,) bool: the UAV's sample of the step is in the row (False: the UAV is lost).
    """

    odometry: Odometry
    present: np.ndarray

    @property
    def stamp(self) -> float:
        """The step's time [s]."""
        return self.odometry.stamp

    def row_problem(self) -> str | None:
        """Why a present row is not usable (:meth:`Odometry.rows_problem`), or None."""
        return self.odometry.rows_problem(self.present)


@dataclass
class Setpoint:
    """Image of the one point of the ``MultiDOFJointTrajectory`` on ``/uavN/setpoint``.

    Attributes
    ----------
    stamp : float
        Time the setpoint is for [s].
    position : (N, 3) desired world position [m].
    velocity : (N, 3) desired world velocity [m/s].
    acceleration : (N, 3) desired world acceleration (feed-forward) [m/s²].
    yaw : (N,) desired heading ψ_r [rad].
    yaw_rate : (N,) desired ψ̇_r [rad/s].
    """

    stamp: float
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    yaw: np.ndarray
    yaw_rate: np.ndarray

    @property
    def count(self) -> int:
        return self.position.shape[0]

    @classmethod
    def hold(cls, stamp: float, position: np.ndarray, yaw: np.ndarray | float = 0.0) -> Setpoint:
        position = np.atleast_2d(np.asarray(position, dtype=float))
        n = position.shape[0]
        return cls(
            stamp,
            position.copy(),
            np.zeros((n, 3)),
            np.zeros((n, 3)),
            np.broadcast_to(np.asarray(yaw, dtype=float), (n,)).copy(),
            np.zeros(n),
        )

    def through_wire(self) -> Setpoint:
        """The setpoint as a reader of ``/uavN/setpoint`` sees it: yaw travels as a quaternion
        (:func:`yaw_through_quaternion`), everything else unchanged."""
        return Setpoint(
            self.stamp,
            self.position,
            self.velocity,
            self.acceleration,
            yaw_through_quaternion(self.yaw),
            self.yaw_rate,
        )

    def select(self, index) -> Setpoint:
        idx = [index] if isinstance(index, int | np.integer) else index
        return Setpoint(
            self.stamp,
            self.position[idx],
            self.velocity[idx],
            self.acceleration[idx],
            self.yaw[idx],
            self.yaw_rate[idx],
        )

    def row_problem(self) -> str | None:
        """Why this one-vehicle setpoint is not usable (``_row_problem``), or None: the bounds
        of :meth:`Odometry.row_problem`, accelerations within :data:`ACCEL_LIMIT_M_S2`."""
        return _row_problem(
            (
                (self.position[0].tolist(), POSITION_LIMIT_M),
                (self.velocity[0].tolist(), SPEED_LIMIT_M_S),
                (self.acceleration[0].tolist(), ACCEL_LIMIT_M_S2),
                (np.ravel(self.yaw_rate).tolist(), RATE_LIMIT_RAD_S),
                (np.ravel(self.yaw).tolist(), math.inf),
            )
        )

    def is_finite(self) -> np.ndarray:
        fields = (self.position, self.velocity, self.acceleration)
        return (
            np.isfinite(np.concatenate(fields, axis=1)).all(axis=1)
            & np.isfinite(self.yaw)
            & np.isfinite(self.yaw_rate)
        )


@dataclass
class Wrench:
    """Image of ``geometry_msgs/WrenchStamped`` on ``/uavN/cmd``: the control inputs of eq (2).

    Attributes
    ----------
    stamp : float
        Time of the odometry sample the command answers [s].
    inputs : (N, 4) ``U1`` total thrust [N], ``U2`` roll torque, ``U3`` pitch torque,
        ``U4`` yaw torque [N m].
    """

    stamp: float
    inputs: np.ndarray

    @property
    def count(self) -> int:
        return self.inputs.shape[0]

    def row_problem(self) -> str | None:
        """Why this one-vehicle command is not usable (``_row_problem``), or None: it asks for
        at most :data:`WRENCH_LIMIT`."""
        return _row_problem(((self.inputs[0].tolist(), WRENCH_LIMIT),))

    def is_finite(self) -> np.ndarray:
        return np.all(np.isfinite(self.inputs), axis=1)
