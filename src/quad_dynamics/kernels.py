"""Compiled RK4 integrator of eq (1) (numba), with the pure-numpy reference as fallback.

:func:`integrate` advances every vehicle over one control step in fixed RK4 sub-steps with
ground contact after each sub-step, exactly as :meth:`QuadrotorDynamics.step` documents. Two
backends compute it:

* ``numpy`` — :func:`integrate_numpy`, array expressions over the vehicle axis (the reference);
* ``numba`` — :func:`integrate_numba`, the same arithmetic as a compiled loop over vehicles; it
  removes numpy's per-call overhead, which dominates for few vehicles (one UAV: ~1.6 ms per
  control step in numpy, a few µs compiled).

A large team's integration runs on several threads: from
:data:`MIN_VEHICLES_PER_THREAD` vehicles per thread, blocks of consecutive rows at once, each the
same single-thread kernel, so the numbers do not depend on the thread count.

The backend is chosen once per process: ``SWARM_BACKEND=numpy`` or ``numba`` (default ``numba``
when it imports). Both give the same numbers to rounding (``tests/test_kernels.py``); a ROS
lockstep run and an in-process run on one machine use the same backend, so they agree exactly.
"""

from __future__ import annotations

import math
import os

import numpy as np

from swarm_interfaces import aot
from swarm_interfaces.backend import BACKEND


def derivative_numpy(state, inputs, p):
    """Right-hand side of eq (1); ``p`` holds the ``(N, ·)`` parameter arrays (see below)."""
    phi, theta, psi = state[:, 3], state[:, 4], state[:, 5]
    cphi, sphi = np.cos(phi), np.sin(phi)
    cth, sth = np.cos(theta), np.sin(theta)
    cpsi, spsi = np.cos(psi), np.sin(psi)
    thrust_acc = inputs[:, 0] * p["inv_mass"]
    out = np.empty_like(state)
    out[:, 0:3] = state[:, 6:9]
    out[:, 3:6] = state[:, 9:12]
    out[:, 6] = (spsi * sphi + cpsi * sth * cphi) * thrust_acc
    out[:, 7] = (spsi * sth * cphi - cpsi * sphi) * thrust_acc
    out[:, 8] = cth * cphi * thrust_acc - p["gravity"]
    out[:, 6:9] += (p["force"] - p["drag_linear"] * state[:, 6:9]) * p["inv_mass"][:, None]
    out[:, 9:12] = (inputs[:, 1:4] + p["torque"] - p["drag_angular"] * state[:, 9:12]) * p[
        "inv_inertia"
    ]
    return out


def ground_contact_numpy(state, before, inputs, p):
    below = state[:, 2] <= 0.0
    if not np.any(below):
        return
    lift = (np.cos(state[:, 3]) * np.cos(state[:, 4]) * inputs[:, 0] + p["force"][:, 2]) * p[
        "inv_mass"
    ] - p["gravity"]
    resting = below & (lift <= 0.0)
    state[below, 2] = 0.0
    state[below, 8] = np.maximum(state[below, 8], 0.0)
    if np.any(resting):
        state[resting, 0:2] = before[resting, 0:2]
        state[resting, 5] = before[resting, 5]
        state[resting, 3:5] = 0.0
        state[resting, 6:12] = 0.0


def integrate_numpy(state, inputs, p, substeps, h):
    x = state
    for _ in range(substeps):
        k1 = derivative_numpy(x, inputs, p)
        k2 = derivative_numpy(x + (0.5 * h) * k1, inputs, p)
        k3 = derivative_numpy(x + (0.5 * h) * k2, inputs, p)
        k4 = derivative_numpy(x + h * k3, inputs, p)
        x_next = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        ground_contact_numpy(x_next, x, inputs, p)
        x = x_next
    return x


def _derivative_row(x, u, inv_mass, gravity, force, torque, drag_lin, drag_ang, inv_inertia, out):
    cphi, sphi = math.cos(x[3]), math.sin(x[3])
    cth, sth = math.cos(x[4]), math.sin(x[4])
    cpsi, spsi = math.cos(x[5]), math.sin(x[5])
    thrust_acc = u[0] * inv_mass
    for j in range(3):
        out[j] = x[6 + j]
        out[3 + j] = x[9 + j]
    out[6] = (spsi * sphi + cpsi * sth * cphi) * thrust_acc
    out[7] = (spsi * sth * cphi - cpsi * sphi) * thrust_acc
    out[8] = cth * cphi * thrust_acc - gravity
    for j in range(3):
        out[6 + j] += (force[j] - drag_lin[j] * x[6 + j]) * inv_mass
        out[9 + j] = (u[1 + j] + torque[j] - drag_ang[j] * x[9 + j]) * inv_inertia[j]


def _integrate_rows(
    state, inputs, inv_mass, gravity, force, torque, drag_lin, drag_ang, inv_inertia, substeps, h
):
    n = state.shape[0]
    out = state.copy()
    k1 = np.empty(12)
    k2 = np.empty(12)
    k3 = np.empty(12)
    k4 = np.empty(12)
    tmp = np.empty(12)
    x = np.empty(12)
    for i in range(n):
        # This vehicle's rows, taken once (not in each of the 4 x substeps derivative calls).
        u, f_i, t_i = inputs[i], force[i], torque[i]
        dl_i, da_i, ii_i = drag_lin[i], drag_ang[i], inv_inertia[i]
        m_i, g_i = inv_mass[i], gravity[i]
        for j in range(12):
            x[j] = out[i, j]
        for _ in range(substeps):
            _derivative_row(x, u, m_i, g_i, f_i, t_i, dl_i, da_i, ii_i, k1)
            for j in range(12):
                tmp[j] = x[j] + (0.5 * h) * k1[j]
            _derivative_row(tmp, u, m_i, g_i, f_i, t_i, dl_i, da_i, ii_i, k2)
            for j in range(12):
                tmp[j] = x[j] + (0.5 * h) * k2[j]
            _derivative_row(tmp, u, m_i, g_i, f_i, t_i, dl_i, da_i, ii_i, k3)
            for j in range(12):
                tmp[j] = x[j] + h * k3[j]
            _derivative_row(tmp, u, m_i, g_i, f_i, t_i, dl_i, da_i, ii_i, k4)
            for j in range(12):
                tmp[j] = x[j] + (h / 6.0) * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
            if tmp[2] <= 0.0:
                lift = (math.cos(tmp[3]) * math.cos(tmp[4]) * u[0] + f_i[2]) * m_i - g_i
                tmp[2] = 0.0
                tmp[8] = max(tmp[8], 0.0)
                if lift <= 0.0:
                    tmp[0] = x[0]
                    tmp[1] = x[1]
                    tmp[5] = x[5]
                    tmp[3] = 0.0
                    tmp[4] = 0.0
                    for j in range(6, 12):
                        tmp[j] = 0.0
            for j in range(12):
                x[j] = tmp[j]
        for j in range(12):
            out[i, j] = x[j]
    return out


def _odometry_rows(state, position, orientation, linear_velocity, angular_velocity):
    """Per vehicle: the odometry of ``state`` (same arithmetic as
    :func:`quad_dynamics.model.odometry_numpy`): quaternion of the Z-Y-X angles, velocity
    rotated into the body frame (Rᵀ v), Euler rates -> body rates."""
    for i in range(state.shape[0]):
        phi, theta, psi = state[i, 3], state[i, 4], state[i, 5]
        cr, sr = math.cos(phi), math.sin(phi)
        cp, sp = math.cos(theta), math.sin(theta)
        cy, sy = math.cos(psi), math.sin(psi)
        r00, r01, r02 = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
        r10, r11, r12 = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
        r20, r21, r22 = -sp, cp * sr, cp * cr
        vx, vy, vz = state[i, 6], state[i, 7], state[i, 8]
        linear_velocity[i, 0] = r00 * vx + r10 * vy + r20 * vz
        linear_velocity[i, 1] = r01 * vx + r11 * vy + r21 * vz
        linear_velocity[i, 2] = r02 * vx + r12 * vy + r22 * vz
        hcr, hsr = math.cos(0.5 * phi), math.sin(0.5 * phi)
        hcp, hsp = math.cos(0.5 * theta), math.sin(0.5 * theta)
        hcy, hsy = math.cos(0.5 * psi), math.sin(0.5 * psi)
        orientation[i, 0] = hsr * hcp * hcy - hcr * hsp * hsy
        orientation[i, 1] = hcr * hsp * hcy + hsr * hcp * hsy
        orientation[i, 2] = hcr * hcp * hsy - hsr * hsp * hcy
        orientation[i, 3] = hcr * hcp * hcy + hsr * hsp * hsy
        dr, dp, dy = state[i, 9], state[i, 10], state[i, 11]
        angular_velocity[i, 0] = dr - sp * dy
        angular_velocity[i, 1] = cr * dp + sr * cp * dy
        angular_velocity[i, 2] = -sr * dp + cr * cp * dy
        for j in range(3):
            position[i, j] = state[i, j]


def _produced_rows(commanded, arm, yaw_k, f_max, loss, out):
    """Per vehicle: ``U`` the rotors produce for the commanded ``U`` (eq 2 inverted, clipped to
    [0, F_max], times ``1 - γ``, mixed again); same arithmetic as ``produced_inputs``."""
    for i in range(commanded.shape[0]):
        u1, u2, u3, u4 = commanded[i, 0], commanded[i, 1], commanded[i, 2], commanded[i, 3]
        front = 0.25 * (u1 + u4 / yaw_k[i])
        side = 0.25 * (u1 - u4 / yaw_k[i])
        pitch = 0.5 * u3 / arm[i]
        roll = 0.5 * u2 / arm[i]
        f = (front + pitch, front - pitch, side + roll, side - roll)
        g = [0.0, 0.0, 0.0, 0.0]
        for j in range(4):
            g[j] = min(max(f[j], 0.0), f_max[i]) * (1.0 - loss[i, j])
        out[i, 0] = g[0] + g[1] + g[2] + g[3]
        out[i, 1] = arm[i] * (g[2] - g[3])
        out[i, 2] = arm[i] * (g[0] - g[1])
        out[i, 3] = yaw_k[i] * (g[0] + g[1] - g[2] - g[3])


_COMPILED = None
_COMPILED_BLOCKS = None
"""The integration over blocks of rows on numba's threads (JIT only; None without it)."""
if BACKEND == "numba" and not aot.bind(
    "quad_dynamics", globals(), ("_COMPILED", "_odometry_rows", "_produced_rows")
):
    import numba

    _derivative_row = numba.njit(cache=True)(_derivative_row)
    _COMPILED = numba.njit(cache=True)(_integrate_rows)
    _odometry_rows = numba.njit(cache=True)(_odometry_rows)
    _produced_rows = numba.njit(cache=True)(_produced_rows)

    @numba.njit(cache=True, parallel=True)
    def _integrate_blocks(
        state,
        inputs,
        inv_mass,
        gravity,
        force,
        torque,
        drag_lin,
        drag_ang,
        inv_inertia,
        substeps,
        h,
        blocks,
    ):
        """:func:`_integrate_rows` over ``blocks`` blocks of consecutive rows at once."""
        n = state.shape[0]
        out = np.empty_like(state)
        for block in numba.prange(blocks):
            a, b = n * block // blocks, n * (block + 1) // blocks
            out[a:b] = _COMPILED(
                state[a:b],
                inputs[a:b],
                inv_mass[a:b],
                gravity[a:b],
                force[a:b],
                torque[a:b],
                drag_lin[a:b],
                drag_ang[a:b],
                inv_inertia[a:b],
                substeps,
                h,
            )
        return out

    _COMPILED_BLOCKS = _integrate_blocks


PARAMETER_NAMES = (
    "inv_mass",
    "gravity",
    "force",
    "torque",
    "drag_linear",
    "drag_angular",
    "inv_inertia",
)
"""The per-vehicle parameter arrays of :func:`integrate`, in the kernel's argument order."""

MIN_VEHICLES_PER_THREAD = 32
"""Fewest vehicles :func:`integrate_numba` gives each of its threads (each vehicle's rows are
independent, so the numbers are the same bit for bit). Two blocks of 32 already pay (timeit:
83 -> 53 µs per integration of 64 vehicles); smaller teams were not measured in a whole run,
and their physics is a small part of their step."""


def integrate_numba(state, inputs, p, substeps, h, threads: int = 1):
    """The compiled integration; with ``threads`` > 1, blocks of rows at once on up to that
    many of numba's threads (``parallel``), each with at least
    :data:`MIN_VEHICLES_PER_THREAD` vehicles."""
    if _COMPILED is None:
        raise RuntimeError("numba is not available")
    parameters = [p[name] for name in PARAMETER_NAMES]
    blocks = min(threads, state.shape[0] // MIN_VEHICLES_PER_THREAD)
    if blocks < 2 or _COMPILED_BLOCKS is None or not _threads_usable():
        return _COMPILED(state, inputs, *parameters, substeps, h)
    return _COMPILED_BLOCKS(state, inputs, *parameters, substeps, h, blocks)


_THREADS_PID: int | None = None
"""The process that started numba's threads. A child forked from it integrates on one thread:
GNU OpenMP (numba's threading layer where it is installed) is not fork-safe, and numba ends a
forked child that enters a parallel region ("Terminating: fork() called from a process already
using GNU OpenMP")."""


def _threads_usable() -> bool:
    global _THREADS_PID
    if _THREADS_PID is None:
        _THREADS_PID = os.getpid()
    return _THREADS_PID == os.getpid()


def integrate(state, inputs, p, substeps, h, backend: str | None = None, threads: int = 1):
    """Advance ``(N, 12)`` states over ``substeps`` RK4 steps of ``h`` [s] with inputs held;
    ``threads``: how many threads the compiled integration may use."""
    if (backend or BACKEND) == "numba":
        return integrate_numba(state, inputs, p, substeps, h, threads)
    return integrate_numpy(state, inputs, p, substeps, h)


def odometry_arrays(state: np.ndarray, backend: str | None = None) -> tuple | None:
    """``(position, orientation xyzw, body linear velocity, body angular velocity)`` of
    ``(N, 12)`` states, compiled; None on the numpy backend (the caller computes it)."""
    if (backend or BACKEND) != "numba":
        return None
    n = state.shape[0]
    out = (np.empty((n, 3)), np.empty((n, 4)), np.empty((n, 3)), np.empty((n, 3)))
    _odometry_rows(np.ascontiguousarray(state), *out)
    return out


def produced_inputs(commanded, arm, yaw_k, f_max, loss, backend: str | None = None):
    """Compiled ``produced_inputs`` (see :meth:`QuadrotorDynamics.produced_inputs`); None on
    the numpy backend."""
    if (backend or BACKEND) != "numba":
        return None
    out = np.empty((commanded.shape[0], 4))
    _produced_rows(commanded, arm, yaw_k, f_max, np.ascontiguousarray(loss, dtype=float), out)
    return out
