"""Compiled LQR + SMC cascade (numba): the numbers of :meth:`LqrSmcController.compute`, fast.

The readable reference is the numpy code of :class:`~quad_controller.controller.LqrSmcController`
(array expressions over the vehicle axis, one method per block of section 4.1.2). For a handful
of vehicles almost all of its ~0.17 ms per call is numpy's per-call overhead on arrays of 1-3
elements; :func:`lqr_smc_rows` does the same arithmetic, in the same order, as one loop over
vehicles, compiled with ``numba.njit(cache=True)`` (a few µs per call).

Per vehicle ``i`` it computes, from the raw message arrays:

* attitude of the quaternion (``quaternion_to_euler``): ``(φ, θ, ψ)`` [rad];
* Euler rates of the body rates (``body_rates_to_euler_rates``): ``(φ̇, θ̇, ψ̇)`` [rad/s];
* world velocity ``v = R(φ, θ, ψ) v_body`` (``Odometry.world_velocity``) [m/s];
* U1 [N]: altitude law eq (6) + (8) over ``max(cos θ cos φ, cos(θ_max + 0.3))``, drag ``k3/m·ż``
  compensated, clipped at 0;
* the LQR outer loop, eq (9)-(11): ``a = a_r - g K [e, ė(, ∫e)] + (k/m) v`` per horizontal axis
  [m/s²], the integral ``∫e`` [m s] advanced by ``e·T`` and clamped;
* the exact inversion of eq (1) with the tilt limit: ``φ_r = asin(-f_ψy/|f|)``,
  ``θ_r = atan2(f_ψx, f_ψz)`` [rad];
* U2, U3, U4 [N m]: roll, pitch, yaw laws eq (12), (13), (7) + (8), rotational drag compensated;
  U4 limited so every rotor force of eq (2) stays in ``[0, F_max]`` (``yaw_within_authority``).

Agreement with the numpy path: the float operations are the same, in the same order, and
``np.maximum``/``np.minimum``/``np.clip`` (NaN propagates), ``np.remainder`` (``wrap_angle``)
and ``np.where`` have exact scalar images below. Arithmetic, ``sqrt``, ``sin`` and ``cos`` are
then bit-identical. ``tan``, ``arcsin`` and ``arctan2`` may not be: numpy evaluates them with its
own SIMD (SVML) code on AVX-512 machines, numba with the C library; the two differ by a few
units in the last place, which keeps the control inputs within 1e-12 of each other (4e-14 N m
seen). With numpy's SIMD dispatch switched off (``NPY_DISABLE_CPU_FEATURES``) the two paths are
bit-identical (``tests/test_controller_kernels.py``). Near gimbal lock (``|θ| → π/2``) the
Euler rates grow as ``1/cos θ`` and so does the absolute size of that last-place difference.

The backend is the process-wide :data:`quad_dynamics.kernels.BACKEND` (``SWARM_BACKEND``); this
module adds no switch of its own.
"""

from __future__ import annotations

import math

import numpy as np

from quad_dynamics.kernels import BACKEND
from swarm_interfaces import aot

# -- packed constants ---------------------------------------------------------------------------
# Per-vehicle airframe columns of the (N, PARAM_COUNT) parameter array (products and quotients
# are the ones the numpy path forms, so they carry the same bits).
MASS = 0  # m [kg]
GRAVITY = 1  # g [m/s²]
GRAVITY_MIN = 2  # 0.1·g, lower bound of the vertical specific force [m/s²]
DRAG_X_PER_MASS = 3  # k1/m [1/s]
DRAG_Y_PER_MASS = 4  # k2/m [1/s]
DRAG_Z_PER_MASS = 5  # k3/m [1/s]
INERTIA_XX = 6  # Jxx [kg m²]
INERTIA_YY = 7  # Jyy [kg m²]
INERTIA_ZZ = 8  # Jzz [kg m²]
ROLL_DRAG = 9  # L·k4 [N m s]
PITCH_DRAG = 10  # L·k5 [N m s]
YAW_DRAG = 11  # k6 [N m s]
ARM = 12  # L [m]
YAW_MOMENT = 13  # K_yaw [N m / N]
THRUST_MAX_TOTAL = 14  # 4·F_max [N]
PARAM_COUNT = 15

# Entries of the (GAIN_COUNT,) gain vector.
LQR_POSITION = 0  # g·K₁ [1/s²]
LQR_VELOCITY = 1  # g·K₂ [1/s]
LQR_INTEGRAL = 2  # g·K₃ [1/s³] (0 without an integral state)
HAS_INTEGRAL = 3  # 1.0 with an integral state, else 0.0
PERIOD = 4  # T, control period [s]
INTEGRAL_LIMIT = 5  # clamp of ∫e [m s]
MAX_TILT = 6  # θ_max [rad]
TAN_MAX_TILT = 7  # tan θ_max
TILT_COS_MIN = 8  # cos(θ_max + 0.3), floor of cos θ cos φ in U1
ALTITUDE = 9  # λz [1/s], kz [m/s²], ρz [m/s]
ROLL = 12  # λφ [1/s], kφ [rad/s²], ρφ [rad/s]
PITCH = 15  # λθ, kθ, ρθ
YAW = 18  # λψ, kψ, ρψ
GAIN_COUNT = 21


def pack_parameters(params) -> np.ndarray:
    """``(N, PARAM_COUNT)`` C-contiguous float64 array of :class:`AirframeArrays` ``params``."""
    p = params
    out = np.empty((len(p), PARAM_COUNT))
    out[:, MASS] = p.mass_kg
    out[:, GRAVITY] = p.gravity_m_s2
    out[:, GRAVITY_MIN] = 0.1 * p.gravity_m_s2
    out[:, DRAG_X_PER_MASS] = p.drag_x_n_s_m / p.mass_kg
    out[:, DRAG_Y_PER_MASS] = p.drag_y_n_s_m / p.mass_kg
    out[:, DRAG_Z_PER_MASS] = p.drag_z_n_s_m / p.mass_kg
    out[:, INERTIA_XX] = p.inertia_xx_kg_m2
    out[:, INERTIA_YY] = p.inertia_yy_kg_m2
    out[:, INERTIA_ZZ] = p.inertia_zz_kg_m2
    out[:, ROLL_DRAG] = p.arm_length_m * p.drag_roll_n_s
    out[:, PITCH_DRAG] = p.arm_length_m * p.drag_pitch_n_s
    out[:, YAW_DRAG] = p.drag_yaw_n_m_s
    out[:, ARM] = p.arm_length_m
    out[:, YAW_MOMENT] = p.yaw_moment_per_thrust_m
    out[:, THRUST_MAX_TOTAL] = 4.0 * p.rotor_thrust_max_n
    return out


def pack_gains(config, accel_gain, has_integral: bool, control_period_s: float) -> np.ndarray:
    """``(GAIN_COUNT,)`` float64 vector of a :class:`ControllerConfig` and the LQR gain ``g·K``.

    The trigonometric constants are evaluated with numpy, exactly as the numpy path does.
    """
    out = np.zeros(GAIN_COUNT)
    out[LQR_POSITION] = accel_gain[0]
    out[LQR_VELOCITY] = accel_gain[1]
    if has_integral:
        out[LQR_INTEGRAL] = accel_gain[2]
        out[HAS_INTEGRAL] = 1.0
    out[PERIOD] = control_period_s
    out[INTEGRAL_LIMIT] = config.integral_limit_m_s
    out[MAX_TILT] = config.max_tilt_rad
    out[TAN_MAX_TILT] = np.tan(config.max_tilt_rad)
    out[TILT_COS_MIN] = np.cos(config.max_tilt_rad + 0.3)
    for start, gains in (
        (ALTITUDE, config.altitude),
        (ROLL, config.roll),
        (PITCH, config.pitch),
        (YAW, config.yaw),
    ):
        out[start] = gains.slope
        out[start + 1] = gains.switching_gain
        out[start + 2] = gains.boundary_layer
    return out


# -- scalar images of the numpy primitives ------------------------------------------------------
def _maximum(a, b):
    """``np.maximum`` of two floats (a NaN propagates)."""
    if a != a or a >= b:
        return a
    return b


def _minimum(a, b):
    """``np.minimum`` of two floats (a NaN propagates)."""
    if a != a or a <= b:
        return a
    return b


def _clip(x, low, high):
    """``np.clip``: ``minimum(maximum(x, low), high)``."""
    return _minimum(_maximum(x, low), high)


def _wrap_angle(angle):
    """:func:`quad_controller.smc.wrap_angle`: ``(a + π) mod 2π - π`` [rad]. Python's float
    ``%`` (numba follows it) and ``np.remainder`` share the rule: ``fmod``, then the sign of
    the divisor."""
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def _sliding_acceleration(error, error_rate, reference_acc, gains, start):
    """:func:`quad_controller.smc.sliding_acceleration`: ``q̈_r + λė + k·sat(s/ρ)``,
    ``s = ė + λe``, with ``(λ, k, ρ) = gains[start:start + 3]``."""
    slope = gains[start]
    s = error_rate + slope * error
    return (
        reference_acc
        + slope * error_rate
        + gains[start + 1] * _clip(s / gains[start + 2], -1.0, 1.0)
    )


# -- the cascade, one vehicle per iteration -----------------------------------------------------
def lqr_smc_rows(
    position,
    orientation,
    linear_velocity,
    angular_velocity,
    setpoint_position,
    setpoint_velocity,
    setpoint_acceleration,
    setpoint_yaw,
    setpoint_yaw_rate,
    params,
    gains,
    integral,
    attitude_reference,
    inputs,
):
    """One sample of the LQR + SMC cascade for ``N`` vehicles, in place.

    Parameters
    ----------
    position : (N, 3) world position [m].
    orientation : (N, 4) body-to-world quaternion ``(x, y, z, w)`` (normalised here).
    linear_velocity : (N, 3) velocity in the body frame [m/s].
    angular_velocity : (N, 3) body rates ``(p, q, r)`` [rad/s].
    setpoint_position, setpoint_velocity, setpoint_acceleration : (N, 3) world frame
        [m, m/s, m/s²].
    setpoint_yaw : (N,) ψ_r [rad].  setpoint_yaw_rate : (N,) ψ̇_r [rad/s].
    params : (N, PARAM_COUNT) of :func:`pack_parameters`.
    gains : (GAIN_COUNT,) of :func:`pack_gains`.
    integral : (N, 2) LQR integral state ``∫e`` [m s], advanced in place (only with an
        integral weight).
    attitude_reference : (N, 3) written with ``(φ_r, θ_r, ψ_r)`` [rad].
    inputs : (N, 4) written with ``[U1 N, U2 N m, U3 N m, U4 N m]``.
    """
    n = params.shape[0]
    if (
        position.shape[0] != n
        or orientation.shape[0] != n
        or linear_velocity.shape[0] != n
        or angular_velocity.shape[0] != n
        or setpoint_position.shape[0] != n
        or setpoint_velocity.shape[0] != n
        or setpoint_acceleration.shape[0] != n
        or setpoint_yaw.shape[0] != n
        or setpoint_yaw_rate.shape[0] != n
        or integral.shape[0] != n
        or attitude_reference.shape[0] != n
        or inputs.shape[0] != n
    ):
        raise ValueError("every odometry and setpoint array needs one row per controlled vehicle")
    if (
        position.shape[1] != 3
        or orientation.shape[1] != 4
        or linear_velocity.shape[1] != 3
        or angular_velocity.shape[1] != 3
        or setpoint_position.shape[1] != 3
        or setpoint_velocity.shape[1] != 3
        or setpoint_acceleration.shape[1] != 3
        or integral.shape[1] != 2
        or attitude_reference.shape[1] != 3
        or inputs.shape[1] != 4
    ):
        raise ValueError("odometry/setpoint arrays have the wrong width")

    k_pos = gains[LQR_POSITION]
    k_vel = gains[LQR_VELOCITY]
    k_int = gains[LQR_INTEGRAL]
    has_integral = gains[HAS_INTEGRAL] != 0.0
    period = gains[PERIOD]
    int_limit = gains[INTEGRAL_LIMIT]
    max_tilt = gains[MAX_TILT]
    tan_max_tilt = gains[TAN_MAX_TILT]
    tilt_cos_min = gains[TILT_COS_MIN]

    for i in range(n):
        # Attitude (quaternion_to_euler): normalise, then Z-Y-X angles [rad].
        qx = orientation[i, 0]
        qy = orientation[i, 1]
        qz = orientation[i, 2]
        qw = orientation[i, 3]
        q_norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        x = qx / q_norm
        y = qy / q_norm
        z = qz / q_norm
        w = qw / q_norm
        phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        theta = math.asin(_clip(2.0 * (w * y - z * x), -1.0, 1.0))
        psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        cr = math.cos(phi)
        sr = math.sin(phi)
        cp = math.cos(theta)
        sp = math.sin(theta)
        cy = math.cos(psi)
        sy = math.sin(psi)

        # Euler rates of the body rates (body_rates_to_euler_rates) [rad/s].
        tp = math.tan(theta)
        wp = angular_velocity[i, 0]
        wq = angular_velocity[i, 1]
        wr = angular_velocity[i, 2]
        dphi = wp + sr * tp * wq + cr * tp * wr
        dtheta = cr * wq - sr * wr
        dpsi = (sr * wq + cr * wr) / cp

        # World velocity v = R v_body, R = Rz(ψ) Ry(θ) Rx(φ) (rotation_matrix) [m/s].
        bx = linear_velocity[i, 0]
        by = linear_velocity[i, 1]
        bz = linear_velocity[i, 2]
        vx = cy * cp * bx + (cy * sp * sr - sy * cr) * by + (cy * sp * cr + sy * sr) * bz
        vy = sy * cp * bx + (sy * sp * sr + cy * cr) * by + (sy * sp * cr - cy * sr) * bz
        vz = -sp * bx + cp * sr * by + cp * cr * bz

        # Altitude, eq (6) + (8): U1 [N].
        e_z = setpoint_position[i, 2] - position[i, 2]
        de_z = setpoint_velocity[i, 2] - vz
        vertical_acc = _sliding_acceleration(
            e_z, de_z, setpoint_acceleration[i, 2], gains, ALTITUDE
        )
        tilt_cos = _maximum(cp * cr, tilt_cos_min)
        mass = params[i, MASS]
        g = params[i, GRAVITY]
        thrust = mass * (g + vertical_acc + params[i, DRAG_Z_PER_MASS] * vz) / tilt_cos
        thrust = _maximum(thrust, 0.0)

        # Outer loop, eq (9)-(11): desired horizontal acceleration [m/s²].
        ex = position[i, 0] - setpoint_position[i, 0]
        ey = position[i, 1] - setpoint_position[i, 1]
        ex_rate = vx - setpoint_velocity[i, 0]
        ey_rate = vy - setpoint_velocity[i, 1]
        feedback_x = -(k_pos * ex + k_vel * ex_rate)
        feedback_y = -(k_pos * ey + k_vel * ey_rate)
        if has_integral:
            ix = _clip(integral[i, 0] + ex * period, -int_limit, int_limit)
            iy = _clip(integral[i, 1] + ey * period, -int_limit, int_limit)
            integral[i, 0] = ix
            integral[i, 1] = iy
            feedback_x = feedback_x - k_int * ix
            feedback_y = feedback_y - k_int * iy
        hx = setpoint_acceleration[i, 0] + feedback_x + params[i, DRAG_X_PER_MASS] * vx
        hy = setpoint_acceleration[i, 1] + feedback_y + params[i, DRAG_Y_PER_MASS] * vy

        # Exact inversion of eq (1) with the tilt limit: φ_r, θ_r [rad].
        fz = _maximum(g + setpoint_acceleration[i, 2], params[i, GRAVITY_MIN])
        max_h = fz * tan_max_tilt
        h_norm = math.sqrt(hx * hx + hy * hy)
        scale = _minimum(1.0, max_h / _maximum(h_norm, 1e-12))
        ax = hx * scale
        ay = hy * scale
        fx = cy * ax + sy * ay
        fy = -sy * ax + cy * ay
        f_norm = math.sqrt(fx * fx + fy * fy + fz * fz)
        roll_ref = _clip(math.asin(_clip(-fy / f_norm, -1.0, 1.0)), -max_tilt, max_tilt)
        pitch_ref = _clip(math.atan2(fx, fz), -max_tilt, max_tilt)

        # Inner loop, eq (12), (13), (7) + (8): U2, U3, U4 [N m].
        roll_acc = _sliding_acceleration(roll_ref - phi, -dphi, 0.0, gains, ROLL)
        pitch_acc = _sliding_acceleration(pitch_ref - theta, -dtheta, 0.0, gains, PITCH)
        yaw_acc = _sliding_acceleration(
            _wrap_angle(setpoint_yaw[i] - psi), setpoint_yaw_rate[i] - dpsi, 0.0, gains, YAW
        )
        u2 = params[i, INERTIA_XX] * roll_acc + params[i, ROLL_DRAG] * dphi
        u3 = params[i, INERTIA_YY] * pitch_acc + params[i, PITCH_DRAG] * dtheta
        u4 = params[i, INERTIA_ZZ] * yaw_acc + params[i, YAW_DRAG] * dpsi

        # Yaw within the rotor authority of eq (2): every F_i in [0, F_max].
        arm = params[i, ARM]
        k_yaw = params[i, YAW_MOMENT]
        thrust_max = params[i, THRUST_MAX_TOTAL]
        roll_share = 2.0 * abs(u2) / arm
        pitch_share = 2.0 * abs(u3) / arm
        low = _maximum(pitch_share - thrust, thrust + roll_share - thrust_max)
        high = _minimum(thrust - roll_share, thrust_max - thrust - pitch_share)
        if low <= high:
            u4 = _clip(u4 / k_yaw, low, high) * k_yaw
        else:
            u4 = 0.0 * k_yaw

        inputs[i, 0] = thrust
        inputs[i, 1] = u2
        inputs[i, 2] = u3
        inputs[i, 3] = u4
        attitude_reference[i, 0] = roll_ref
        attitude_reference[i, 1] = pitch_ref
        attitude_reference[i, 2] = setpoint_yaw[i]


COMPILED = None
""":func:`lqr_smc_rows` compiled by numba (``None`` with the numpy backend)."""
if BACKEND == "numba" and not aot.bind("quad_controller", globals(), ("COMPILED",)):
    import numba

    _maximum = numba.njit(cache=True)(_maximum)
    _minimum = numba.njit(cache=True)(_minimum)
    _clip = numba.njit(cache=True)(_clip)
    _wrap_angle = numba.njit(cache=True)(_wrap_angle)
    _sliding_acceleration = numba.njit(cache=True)(_sliding_acceleration)
    COMPILED = numba.njit(cache=True)(lqr_smc_rows)
