"""Compiled RK4 integrator of eq (1) (numba), with the pure-numpy reference as fallback.

:func:`integrate` advances every vehicle over one control step in fixed RK4 sub-steps with
ground contact after each sub-step, exactly as :meth:`QuadrotorDynamics.step` documents. Two
backends compute it:

* ``numpy`` — :func:`integrate_numpy`, array expressions over the vehicle axis (the reference);
* ``numba`` — :func:`integrate_numba`, the same arithmetic as a compiled loop over vehicles; it
  removes numpy's per-call overhead, which dominates for few vehicles (one UAV: ~1.6 ms per
  control step in numpy, a few µs compiled).

The backend is chosen once per process: ``SWARM_BACKEND=numpy`` or ``numba`` (default ``numba``
when it imports). Both give the same numbers to rounding (``tests/test_kernels.py``); a ROS
lockstep run and an in-process run on one machine use the same backend, so they agree exactly.
"""

from __future__ import annotations

import math
import os

import numpy as np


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
    for i in range(n):
        x = out[i].copy()
        u = inputs[i]
        for _ in range(substeps):
            _derivative_row(
                x,
                u,
                inv_mass[i],
                gravity[i],
                force[i],
                torque[i],
                drag_lin[i],
                drag_ang[i],
                inv_inertia[i],
                k1,
            )
            for j in range(12):
                tmp[j] = x[j] + (0.5 * h) * k1[j]
            _derivative_row(
                tmp,
                u,
                inv_mass[i],
                gravity[i],
                force[i],
                torque[i],
                drag_lin[i],
                drag_ang[i],
                inv_inertia[i],
                k2,
            )
            for j in range(12):
                tmp[j] = x[j] + (0.5 * h) * k2[j]
            _derivative_row(
                tmp,
                u,
                inv_mass[i],
                gravity[i],
                force[i],
                torque[i],
                drag_lin[i],
                drag_ang[i],
                inv_inertia[i],
                k3,
            )
            for j in range(12):
                tmp[j] = x[j] + h * k3[j]
            _derivative_row(
                tmp,
                u,
                inv_mass[i],
                gravity[i],
                force[i],
                torque[i],
                drag_lin[i],
                drag_ang[i],
                inv_inertia[i],
                k4,
            )
            for j in range(12):
                tmp[j] = x[j] + (h / 6.0) * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
            if tmp[2] <= 0.0:
                lift = (math.cos(tmp[3]) * math.cos(tmp[4]) * u[0] + force[i][2]) * inv_mass[
                    i
                ] - gravity[i]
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
        out[i] = x
    return out


def _select_backend() -> str:
    wanted = os.environ.get("SWARM_BACKEND", "numba")
    if wanted not in ("numba", "numpy"):
        raise ValueError(f"SWARM_BACKEND must be numba or numpy (got {wanted!r})")
    if wanted == "numba":
        try:
            import numba  # noqa: F401
        except ImportError:
            return "numpy"
    return wanted


BACKEND = _select_backend()
_COMPILED = None
if BACKEND == "numba":
    import numba

    _derivative_row = numba.njit(cache=True)(_derivative_row)
    _COMPILED = numba.njit(cache=True)(_integrate_rows)


def integrate_numba(state, inputs, p, substeps, h):
    if _COMPILED is None:
        raise RuntimeError("numba is not available")
    return _COMPILED(
        state,
        inputs,
        p["inv_mass"],
        p["gravity"],
        p["force"],
        p["torque"],
        p["drag_linear"],
        p["drag_angular"],
        p["inv_inertia"],
        substeps,
        h,
    )


def integrate(state, inputs, p, substeps, h, backend: str | None = None):
    """Advance ``(N, 12)`` states over ``substeps`` RK4 steps of ``h`` [s] with inputs held."""
    if (backend or BACKEND) == "numba":
        return integrate_numba(state, inputs, p, substeps, h)
    return integrate_numpy(state, inputs, p, substeps, h)
