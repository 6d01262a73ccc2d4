"""Compiled (numba) quaternion conversions for many vehicles, the same arithmetic as the row
path of :mod:`swarm_interfaces.state`.

Up to :data:`~swarm_interfaces.state.ROW_PATH_MAX_ROWS` vehicles the conversions run row by row
with :mod:`math`; above, they ran as numpy expressions, whose vectorised ``sin``/``arctan2``
(SVML on AVX-512) may differ from libm in the last bit, and which cost 0.25 ms a step for 100
vehicles. These loops do each row's arithmetic in the row path's order with the C library's
functions, so every team size gets the row path's bits. They load only where a team of more
than 32 is converted (the in-process simulator), on the numba backend.
"""

from __future__ import annotations

import math

import numpy as np

from swarm_interfaces import aot
from swarm_interfaces.backend import BACKEND


def euler_to_quaternion_rows(euler, out):
    for i in range(euler.shape[0]):
        hr, hp, hy = 0.5 * euler[i, 0], 0.5 * euler[i, 1], 0.5 * euler[i, 2]
        cr, sr = math.cos(hr), math.sin(hr)
        cp, sp = math.cos(hp), math.sin(hp)
        cy, sy = math.cos(hy), math.sin(hy)
        out[i, 0] = sr * cp * cy - cr * sp * sy
        out[i, 1] = cr * sp * cy + sr * cp * sy
        out[i, 2] = cr * cp * sy - sr * sp * cy
        out[i, 3] = cr * cp * cy + sr * sp * sy


def quaternion_to_euler_rows(q, out):
    for i in range(q.shape[0]):
        qx, qy, qz, qw = q[i, 0], q[i, 1], q[i, 2], q[i, 3]
        norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        if norm == 0.0:
            out[i, 0] = out[i, 1] = out[i, 2] = np.nan
            continue
        x, y, z, w = qx / norm, qy / norm, qz / norm, qw / norm
        out[i, 0] = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        s = 2.0 * (w * y - z * x)
        if s > 1.0:
            s = 1.0
        elif s < -1.0:
            s = -1.0
        out[i, 1] = math.asin(s)  # NaN passes through
        out[i, 2] = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quaternion_to_yaw_rows(q, out):
    for i in range(q.shape[0]):
        out[i] = _quaternion_yaw(q[i, 0], q[i, 1], q[i, 2], q[i, 3])


def _quaternion_yaw(qx, qy, qz, qw):
    if qx == 0.0 and qy == 0.0 and qz == 0.0 and qw == 0.0:
        qw = 1.0  # unset reads as heading 0
    norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if norm == 0.0:
        return np.nan
    x, y, z, w = qx / norm, qy / norm, qz / norm, qw / norm
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def yaw_to_quaternion_rows(yaw, out):
    for i in range(yaw.shape[0]):
        cy, sy = math.cos(0.5 * yaw[i]), math.sin(0.5 * yaw[i])
        out[i, 0] = 0.0 * cy - 0.0 * sy
        out[i, 1] = 0.0 * cy + 0.0 * sy
        out[i, 2] = sy - 0.0 * cy
        out[i, 3] = cy + 0.0 * sy


def yaw_through_quaternion_rows(yaw, out):
    """ψ after yaw -> quaternion -> yaw (the two kernels above in one pass, the same
    operations): what a setpoint's heading is once it has crossed the wire."""
    for i in range(yaw.shape[0]):
        cy, sy = math.cos(0.5 * yaw[i]), math.sin(0.5 * yaw[i])
        out[i] = _quaternion_yaw(
            0.0 * cy - 0.0 * sy, 0.0 * cy + 0.0 * sy, sy - 0.0 * cy, cy + 0.0 * sy
        )


_NAMES = (
    "euler_to_quaternion_rows",
    "quaternion_to_euler_rows",
    "quaternion_to_yaw_rows",
    "yaw_to_quaternion_rows",
    "yaw_through_quaternion_rows",
)
if BACKEND == "numba" and not aot.bind("swarm_interfaces", globals(), _NAMES):
    import numba

    _jit = numba.njit(cache=True)
    _quaternion_yaw = _jit(_quaternion_yaw)
    euler_to_quaternion_rows = _jit(euler_to_quaternion_rows)
    quaternion_to_euler_rows = _jit(quaternion_to_euler_rows)
    quaternion_to_yaw_rows = _jit(quaternion_to_yaw_rows)
    yaw_to_quaternion_rows = _jit(yaw_to_quaternion_rows)
    yaw_through_quaternion_rows = _jit(yaw_through_quaternion_rows)
COMPILED = BACKEND == "numba"


def warm_up() -> None:
    """Compile (or load from numba's cache) every conversion on scratch rows."""
    if not COMPILED:
        return
    q = np.array([[0.0, 0.0, 0.0, 1.0]])
    euler_to_quaternion_rows(np.zeros((1, 3)), np.empty((1, 4)))
    quaternion_to_euler_rows(q, np.empty((1, 3)))
    quaternion_to_yaw_rows(q, np.empty(1))
    yaw_to_quaternion_rows(np.zeros(1), np.empty((1, 4)))
    yaw_through_quaternion_rows(np.zeros(1), np.empty(1))
