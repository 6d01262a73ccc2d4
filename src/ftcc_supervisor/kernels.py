"""Compiled update of the rotor fault estimator (eq 19-21) (numba), with the numpy code of
:class:`~ftcc_supervisor.fdd.RotorFaultEstimator` as the reference.

:func:`update_rows` does what one ``RotorFaultEstimator.update(odom_k, U^c_{k-1})`` does, as a
loop over vehicles on raw arrays, updating the estimator's state arrays in place:

1. the previous sample's position p [m], world velocity v [m/s], Euler angles (φ, θ, ψ) [rad],
   Euler rates (φ̇, θ̇, ψ̇) [rad/s] and body z axis n [-] against this sample's give the inputs
   the rotors produced over the step, ``U1 = n̂ · (m Δv + m g Δt ẑ + k ∘ Δp) / Δt`` [N] and
   ``U2..U4 = (J ∘ Δ(φ̇, θ̇, ψ̇) + d ∘ wrap(Δ(φ, θ, ψ))) / Δt`` [N m], and ``F = M⁻¹ U`` [N];
2. the commanded rotor forces ``sat(F^c) = clip(M⁻¹ U^c, 0, F_max)`` [N];
3. the recursive least squares with forgetting λ [-]: ``Σ F F^c`` [N²] and ``Σ (F^c)²`` [N²],
   ``γ̂^raw = 1 - Σ F F^c / Σ (F^c)²`` [-] (1 - 1 = 0 while nothing is known);
4. the common mode (mean of the two smallest γ̂^raw, NaN sorting last as in ``np.sort``)
   removed, γ̂ clipped to [0, 1] [-];
5. the detection timers: ``above_since`` [s] (NaN while γ̂ < threshold), ``faulty`` and
   ``detected_at_s`` [s] once γ̂ stayed above the threshold for ``confirm_s`` (minus 1e-9 s).

The arithmetic is that of the numpy code, operation for operation (no fast-math, no fused
multiply-add), so both backends give the same numbers bit for bit where numpy rounds like
libm. Where numpy's SIMD functions round differently from libm in the last bit, the values
are handed in, computed by numpy: the Euler angles (``arctan2``/``arcsin`` of the quaternion;
:meth:`Odometry.euler` caches them, the controller needs them anyway) and ``tan θ``. Two
things remain build-dependent, and ``tests/test_fdd_kernels.py`` checks them before it asks
for bit-identity (agreement to 1e-12 is asserted everywhere): sin and cos, computed here by
libm, and the order of ``np.einsum("nij,nj->ni")`` in the world velocity, which numpy's SIMD
loop sums as ``(R_i0 v_0 + R_i2 v_2) + R_i1 v_1``.

The backend is the process-wide :data:`quad_dynamics.kernels.BACKEND` (``SWARM_BACKEND``);
the kernel is compiled only when it is ``numba``.
"""

from __future__ import annotations

import math

import numpy as np

from quad_dynamics.kernels import BACKEND
from swarm_interfaces import aot

__all__ = ["BACKEND", "PARAMETER_COLUMNS", "SETTING_NAMES", "available", "update_rows"]

PARAMETER_COLUMNS = (
    "mass_kg",  # m [kg]
    "weight_impulse_n_s",  # m g Δt [N s]
    "drag_x_n_s_m",  # k1 [N s/m]
    "drag_y_n_s_m",  # k2 [N s/m]
    "drag_z_n_s_m",  # k3 [N s/m]
    "inertia_xx_kg_m2",  # Jxx [kg m²]
    "inertia_yy_kg_m2",  # Jyy [kg m²]
    "inertia_zz_kg_m2",  # Jzz [kg m²]
    "drag_roll_n_m_s",  # L k4 [N m s]
    "drag_pitch_n_m_s",  # L k5 [N m s]
    "drag_yaw_n_m_s",  # k6 [N m s]
    "arm_length_m",  # L [m]
    "yaw_moment_per_thrust_m",  # K_yaw [N m / N]
    "rotor_thrust_max_n",  # F_max [N]
)
"""Columns of the ``(N, 14)`` parameter array :func:`update_rows` takes."""

SETTING_NAMES = (
    "dt_s",  # Δt, control period [s]
    "forgetting",  # λ = exp(-Δt / time_constant_s) [-]
    "ground_clearance_m",  # [m]
    "max_tilt_rad",  # [rad]
    "min_command_n",  # [N]
    "detect_threshold",  # [-]
    "confirm_s",  # confirm_s - 1e-9, the tolerance of the numpy test included [s]
)
"""Entries of the ``(7,)`` settings array :func:`update_rows` takes."""

_TWO_PI = 2 * np.pi  # as ``_wrap`` of the numpy code computes it


def _wrap(angle):
    """Angle difference [rad] wrapped to [-π, π) exactly as ``fdd._wrap`` (floor modulo).

    The modulo (``fmod``, a third of the kernel's time) is skipped where it would return its
    argument unchanged: the result is the same bits (a -0 argument gives -π either way).
    """
    shifted = angle + np.pi
    if 0.0 <= shifted < _TWO_PI:
        return shifted - np.pi
    return shifted % _TWO_PI - np.pi


def _before(a, b):
    """``a`` sorts before ``b`` in ``np.sort`` (NaN last)."""
    return a < b or (b != b and a == a)


def _rows_of(array, rows, columns):
    return array.shape[0] == rows and array.shape[1] == columns


def _update_rows(
    has_prev,
    stamp,
    position,
    euler,
    tan_pitch,
    velocity_body,
    body_rates,
    commanded,
    params,
    settings,
    prev,
    sxy,
    sxx,
    gamma_raw,
    gamma,
    faulty,
    detected_at_s,
    above_since,
):
    """One estimator update for N vehicles, compiled; the state arrays are updated in place.

    Returns False (and changes nothing) if the array shapes do not match.

    Parameters
    ----------
    has_prev : whether ``prev`` holds a sample; if not, only ``prev`` is filled (first call).
    stamp : t_k, time of the odometry sample [s].
    position : ``(N, 3)`` world position p_k [m].
    euler : ``(N, 3)`` Euler angles (φ, θ, ψ)_k [rad] (``Odometry.euler()``).
    tan_pitch : ``(N,)`` tan θ_k [-] (``np.tan(euler[:, 1])``, numpy's rounding).
    velocity_body : ``(N, 3)`` body-frame velocity [m/s].
    body_rates : ``(N, 3)`` body rates (p, q, r) [rad/s].
    commanded : ``(N, 4)`` U^c_{k-1}: U1 [N], U2..U4 [N m] held over the step.
    params : ``(N, 14)`` airframe columns :data:`PARAMETER_COLUMNS`.
    settings : ``(7,)`` :data:`SETTING_NAMES`.
    prev : ``(N, 15)`` in/out, the previous sample: p [m], v (world) [m/s], (φ, θ, ψ) [rad],
        (φ̇, θ̇, ψ̇) [rad/s], body z axis [-].
    sxy, sxx : ``(N, 4)`` in/out, Σ F F^c and Σ (F^c)² [N²].
    gamma_raw, gamma : ``(N, 4)`` out, γ̂^raw and γ̂ [-].
    faulty : ``(N, 4)`` bool in/out.
    detected_at_s, above_since : ``(N, 4)`` in/out [s] (NaN: never / not above).
    """
    n = position.shape[0]
    if not (
        _rows_of(position, n, 3)
        and _rows_of(euler, n, 3)
        and tan_pitch.shape[0] == n
        and _rows_of(velocity_body, n, 3)
        and _rows_of(body_rates, n, 3)
        and _rows_of(commanded, n, 4)
        and _rows_of(params, n, len(PARAMETER_COLUMNS))
        and settings.shape[0] == len(SETTING_NAMES)
        and _rows_of(prev, n, 15)
        and _rows_of(sxy, n, 4)
        and _rows_of(sxx, n, 4)
        and _rows_of(gamma_raw, n, 4)
        and _rows_of(gamma, n, 4)
        and _rows_of(faulty, n, 4)
        and _rows_of(detected_at_s, n, 4)
        and _rows_of(above_since, n, 4)
    ):
        return False
    dt = settings[0]
    lam = settings[1]
    clearance = settings[2]
    max_tilt = settings[3]
    min_command = settings[4]
    threshold = settings[5]
    confirm = settings[6]
    produced = np.empty(4)
    asked = np.empty(4)
    order = np.empty(4)
    for i in range(n):
        cr, sr = math.cos(euler[i, 0]), math.sin(euler[i, 0])
        cp, sp = math.cos(euler[i, 1]), math.sin(euler[i, 1])
        cy, sy = math.cos(euler[i, 2]), math.sin(euler[i, 2])
        tp = tan_pitch[i]
        # R = Rz(ψ) Ry(θ) Rx(φ) (swarm_interfaces.state.rotation_matrix).
        r00 = cy * cp
        r01 = cy * sp * sr - sy * cr
        r02 = cy * sp * cr + sy * sr
        r10 = sy * cp
        r11 = sy * sp * sr + cy * cr
        r12 = sy * sp * cr - cy * sr
        r20 = -sp
        r21 = cp * sr
        r22 = cp * cr
        # World velocity [m/s], in the summation order of np.einsum (see module docstring).
        bu, bv, bw = velocity_body[i, 0], velocity_body[i, 1], velocity_body[i, 2]
        vx = (r00 * bu + r02 * bw) + r01 * bv
        vy = (r10 * bu + r12 * bw) + r11 * bv
        vz = (r20 * bu + r22 * bw) + r21 * bv
        # Euler rates [rad/s] (swarm_interfaces.state.body_rates_to_euler_rates).
        wp, wq, wr = body_rates[i, 0], body_rates[i, 1], body_rates[i, 2]
        dphi = wp + sr * tp * wq + cr * tp * wr
        dtheta = cr * wq - sr * wr
        dpsi = (sr * wq + cr * wr) / cp
        if has_prev:
            # 1. Inputs U1 [N], U2..U4 [N m] the motion shows, then F = M⁻¹ U [N].
            ax = prev[i, 12] + r02
            ay = prev[i, 13] + r12
            az = prev[i, 14] + r22
            norm = math.sqrt(ax * ax + ay * ay + az * az)
            ax = ax / norm
            ay = ay / norm
            az = az / norm
            m = params[i, 0]
            fx = m * (vx - prev[i, 3]) + params[i, 2] * (position[i, 0] - prev[i, 0])
            fy = m * (vy - prev[i, 4]) + params[i, 3] * (position[i, 1] - prev[i, 1])
            fz = m * (vz - prev[i, 5]) + params[i, 4] * (position[i, 2] - prev[i, 2])
            fz += params[i, 1]
            u1 = (fx * ax + fy * ay + fz * az) / dt
            u2 = (
                params[i, 5] * (dphi - prev[i, 9]) + params[i, 8] * _wrap(euler[i, 0] - prev[i, 6])
            ) / dt
            u3 = (
                params[i, 6] * (dtheta - prev[i, 10])
                + params[i, 9] * _wrap(euler[i, 1] - prev[i, 7])
            ) / dt
            u4 = (
                params[i, 7] * (dpsi - prev[i, 11])
                + params[i, 10] * _wrap(euler[i, 2] - prev[i, 8])
            ) / dt
            arm = params[i, 11]
            yaw_constant = params[i, 12]
            front_pair = 0.25 * (u1 + u4 / yaw_constant)
            side_pair = 0.25 * (u1 - u4 / yaw_constant)
            pitch = 0.5 * u3 / arm
            roll = 0.5 * u2 / arm
            produced[0] = front_pair + pitch
            produced[1] = front_pair - pitch
            produced[2] = side_pair + roll
            produced[3] = side_pair - roll
            # 2. sat(F^c) = clip(M⁻¹ U^c, 0, F_max) [N] (NaN stays NaN, -0 becomes 0).
            c1, c2, c3, c4 = commanded[i, 0], commanded[i, 1], commanded[i, 2], commanded[i, 3]
            front_pair = 0.25 * (c1 + c4 / yaw_constant)
            side_pair = 0.25 * (c1 - c4 / yaw_constant)
            pitch = 0.5 * c3 / arm
            roll = 0.5 * c2 / arm
            asked[0] = front_pair + pitch
            asked[1] = front_pair - pitch
            asked[2] = side_pair + roll
            asked[3] = side_pair - roll
            f_max = params[i, 13]
            for j in range(4):
                a = asked[j]
                if a == a:
                    if not a > 0.0:
                        a = 0.0
                    elif not a < f_max:
                        a = f_max
                asked[j] = a
            # 3. Least squares with forgetting, where the sample is informative.
            usable = (
                position[i, 2] > clearance
                and abs(euler[i, 0]) < max_tilt
                and abs(euler[i, 1]) < max_tilt
            )
            for j in range(4):
                if usable and asked[j] > min_command:
                    sxy[i, j] = lam * sxy[i, j] + asked[j] * produced[j]
                    sxx[i, j] = lam * sxx[i, j] + asked[j] * asked[j]
                if sxx[i, j] > 0:
                    gamma_raw[i, j] = 1.0 - sxy[i, j] / sxx[i, j]
                else:
                    gamma_raw[i, j] = 1.0 - 1.0
            # 4. Common mode: mean of the two smallest raw estimates (insertion sort, NaN last).
            for j in range(4):
                value = gamma_raw[i, j]
                k = j
                while k > 0 and _before(value, order[k - 1]):
                    order[k] = order[k - 1]
                    k -= 1
                order[k] = value
            common = (order[0] + order[1]) / 2.0
            for j in range(4):
                g = gamma_raw[i, j] - common
                if g == g:
                    if not g > 0.0:
                        g = 0.0
                    elif not g < 1.0:
                        g = 1.0
                gamma[i, j] = g
                # 5. Detection: γ̂ >= threshold for confirm_s.
                if g >= threshold:
                    if math.isnan(above_since[i, j]):
                        above_since[i, j] = stamp
                    if not faulty[i, j] and stamp - above_since[i, j] >= confirm:
                        detected_at_s[i, j] = stamp
                        faulty[i, j] = True
                else:
                    above_since[i, j] = np.nan
        prev[i, 0] = position[i, 0]
        prev[i, 1] = position[i, 1]
        prev[i, 2] = position[i, 2]
        prev[i, 3] = vx
        prev[i, 4] = vy
        prev[i, 5] = vz
        prev[i, 6] = euler[i, 0]
        prev[i, 7] = euler[i, 1]
        prev[i, 8] = euler[i, 2]
        prev[i, 9] = dphi
        prev[i, 10] = dtheta
        prev[i, 11] = dpsi
        prev[i, 12] = r02
        prev[i, 13] = r12
        prev[i, 14] = r22
    return True


_COMPILED = None
if BACKEND == "numba" and not aot.bind("ftcc_supervisor", globals(), ("_COMPILED",)):
    import numba

    # error_model="numpy": a division by zero gives inf/NaN as in numpy instead of raising.
    _wrap = numba.njit(cache=True, error_model="numpy")(_wrap)
    _before = numba.njit(cache=True)(_before)
    _rows_of = numba.njit(cache=True)(_rows_of)
    _COMPILED = numba.njit(cache=True, error_model="numpy")(_update_rows)


def available() -> bool:
    """Whether the compiled kernel exists (the process backend is ``numba``)."""
    return _COMPILED is not None


def _not_compiled(*args):
    raise RuntimeError("the compiled FDD kernel needs numba and SWARM_BACKEND=numba")


update_rows = _COMPILED if _COMPILED is not None else _not_compiled
"""The compiled :func:`_update_rows` (called directly: a Python wrapper would cost as much as
the kernel for a few vehicles)."""
