"""Quadrotor rigid-body model of eq (1)-(2), rotor saturation and faults (eq 19), ground contact.

State of each vehicle (12 values, leading vehicle axis ``N``)::

    [x, y, z, φ, θ, ψ, ẋ, ẏ, ż, φ̇, θ̇, ψ̇]      world ENU position [m], Z-Y-X Euler angles [rad],
                                               their time derivatives [m/s, rad/s]

Equations of motion (eq 1, with each angle damped by its own rate as DESIGN.md section 5 decides;
the text couples roll drag to θ̇ and pitch drag to φ̇)::

    ẍ = (sψ sφ + cψ sθ cφ) U1/m - k1/m ẋ + Fx/m
    ÿ = (sψ sθ cφ - cψ sφ) U1/m - k2/m ẏ + Fy/m
    z̈ = -g + cθ cφ U1/m       - k3/m ż + Fz/m
    φ̈ = U2/Jxx - L k4/Jxx φ̇ + τx/Jxx
    θ̈ = U3/Jyy - L k5/Jyy θ̇ + τy/Jyy
    ψ̈ = U4/Jzz - k6/Jzz ψ̇   + τz/Jzz

where ``(F, τ)`` is the external disturbance (wind gust) force [N] and torque [N m].

Rotors and mixing (eq 2): ``U = M F`` with rotor 1 and 2 on the pitch axis, 3 and 4 on the roll
axis::

    U1 = F1 + F2 + F3 + F4,   U2 = L (F3 - F4),   U3 = L (F1 - F2),   U4 = K_yaw (F1 + F2 - F3 - F4)

A commanded ``U`` is turned into rotor forces ``F = M⁻¹ U``, each clipped to ``[0, F_max]``,
then scaled by the rotor's remaining effectiveness (eq 19): ``F_i ← (1 - γ_i) F_i`` with
``γ_i = 0`` healthy and ``γ_i = 1`` a dead rotor. The array is called
``rotor_effectiveness_loss`` so nobody reads it as an efficiency.

Integration: classical RK4 in fixed sub-steps of ``1 / physics_rate_hz`` (default 1 kHz), inputs
held constant over one control step (zero-order hold).

Ground contact at ``z = 0``: after every sub-step a vehicle below the ground is put back on it
with no downward velocity; a vehicle on the ground whose vertical specific force does not lift it
rests where it was at the start of the sub-step: level, with zero velocity and rates (it sits
on its landing gear, friction holds it). Missions start on the
ground, as in the source.

This module imports neither rclpy nor any message type.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import numpy as np

from swarm_interfaces.airframe import DEFAULT_AIRFRAME, Airframe, AirframeArrays
from swarm_interfaces.lazy import lazy_module
from swarm_interfaces.state import (
    Odometry,
    euler_rates_to_body_rates,
    euler_to_quaternion,
    rotation_matrix,
)

kernels = lazy_module("quad_dynamics.kernels")
"""The compiled kernels, loaded on first use (:mod:`swarm_interfaces.lazy`)."""
conversion_kernels = lazy_module("swarm_interfaces.kernels")
"""The quaternion conversions' kernels (warmed up with this module's own)."""

STATE_SIZE = 12
POS, EUL, VEL, RATE = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)


def mixing_matrix(airframe: Airframe) -> np.ndarray:
    """The 4x4 matrix ``M`` of eq (2), ``U = M F``."""
    L, K = airframe.arm_length_m, airframe.yaw_moment_per_thrust_m
    return np.array(
        [
            [1.0, 1.0, 1.0, 1.0],
            [0.0, 0.0, L, -L],
            [L, -L, 0.0, 0.0],
            [K, K, -K, -K],
        ]
    )


def rotor_forces_from_inputs(inputs: np.ndarray, arm_length, yaw_constant) -> np.ndarray:
    """``F = M⁻¹ U`` in closed form: ``(N, 4)`` control inputs -> ``(N, 4)`` rotor forces [N]."""
    U1, U2, U3, U4 = inputs[:, 0], inputs[:, 1], inputs[:, 2], inputs[:, 3]
    front_pair = 0.25 * (U1 + U4 / yaw_constant)  # (F1 + F2) / 2
    side_pair = 0.25 * (U1 - U4 / yaw_constant)  # (F3 + F4) / 2
    pitch = 0.5 * U3 / arm_length  # (F1 - F2) / 2
    roll = 0.5 * U2 / arm_length  # (F3 - F4) / 2
    return np.stack([front_pair + pitch, front_pair - pitch, side_pair + roll, side_pair - roll], 1)


def inputs_from_rotor_forces(forces: np.ndarray, arm_length, yaw_constant) -> np.ndarray:
    """``U = M F``: ``(N, 4)`` rotor forces [N] -> ``(N, 4)`` control inputs ``U1..U4``."""
    F1, F2, F3, F4 = forces[:, 0], forces[:, 1], forces[:, 2], forces[:, 3]
    return np.stack(
        [
            F1 + F2 + F3 + F4,
            arm_length * (F3 - F4),
            arm_length * (F1 - F2),
            yaw_constant * (F1 + F2 - F3 - F4),
        ],
        1,
    )


class QuadrotorDynamics:
    """``N`` quadrotors of eq (1)-(2) integrated with RK4 in fixed sub-steps.

    Parameters
    ----------
    airframes : one :class:`Airframe` per vehicle (or one shared by ``count`` vehicles).
    initial_state : ``(N, 12)`` initial state (see module docstring); zeros when omitted.
    physics_rate_hz : sub-step rate of the integrator [Hz].
    count : number of vehicles when a single airframe is given.
    backend : ``"numba"`` or ``"numpy"`` integrator (default: :data:`kernels.BACKEND`).
    physics_threads : threads the compiled integrator may split the vehicles over (from
        :data:`kernels.MIN_VEHICLES_PER_THREAD` vehicles each; the same numbers bit for bit).
    """

    def __init__(
        self,
        airframes: Sequence[Airframe] | Airframe = DEFAULT_AIRFRAME,
        initial_state: np.ndarray | None = None,
        physics_rate_hz: float = 1000.0,
        count: int | None = None,
        backend: str | None = None,
        physics_threads: int = 1,
    ):
        if isinstance(airframes, Airframe):
            airframes = [airframes] * (count or 1)
        self.params = AirframeArrays(airframes)
        n = len(self.params)
        if physics_rate_hz <= 0:
            raise ValueError(f"physics_rate_hz must be > 0 (got {physics_rate_hz})")
        self.physics_rate_hz = float(physics_rate_hz)
        self.backend = backend or kernels.BACKEND
        if physics_threads < 1:
            raise ValueError(f"physics_threads must be >= 1 (got {physics_threads})")
        self.physics_threads = int(physics_threads)
        self.state = np.zeros((n, STATE_SIZE))
        if initial_state is not None:
            initial_state = np.asarray(initial_state, dtype=float)
            if initial_state.shape != (n, STATE_SIZE):
                raise ValueError(f"initial_state must have shape {(n, STATE_SIZE)}")
            self.state[:] = initial_state
        self.rotor_effectiveness_loss = np.zeros((n, 4))
        """γ of eq (19) per rotor: 0 healthy, 1 dead."""
        self.disturbance_force = np.zeros((n, 3))
        """External force in the world frame [N], held until changed."""
        self.disturbance_torque = np.zeros((n, 3))
        """External torque about the body axes [N m], held until changed."""
        self.applied_inputs = np.zeros((n, 4))
        """``U1..U4`` actually produced in the last step (after saturation and faults)."""
        p = self.params
        self._inv_mass = 1.0 / p.mass_kg
        self._inv_inertia = np.stack(
            [1.0 / p.inertia_xx_kg_m2, 1.0 / p.inertia_yy_kg_m2, 1.0 / p.inertia_zz_kg_m2], 1
        )
        self._drag_linear = np.stack([p.drag_x_n_s_m, p.drag_y_n_s_m, p.drag_z_n_s_m], 1)
        self._drag_angular = np.stack(
            [p.arm_length_m * p.drag_roll_n_s, p.arm_length_m * p.drag_pitch_n_s, p.drag_yaw_n_m_s],
            1,
        )

    @property
    def count(self) -> int:
        return self.state.shape[0]

    # -- model ----------------------------------------------------------------------------------
    def produced_inputs(self, commanded: np.ndarray) -> np.ndarray:
        """``U`` the rotors produce for a commanded ``U``: mix, clip to [0, F_max], apply γ."""
        p = self.params
        fast = kernels.produced_inputs(
            np.ascontiguousarray(commanded, dtype=float),
            p.arm_length_m,
            p.yaw_moment_per_thrust_m,
            p.rotor_thrust_max_n,
            self.rotor_effectiveness_loss,
            self.backend,
        )
        if fast is not None:
            return fast
        forces = rotor_forces_from_inputs(commanded, p.arm_length_m, p.yaw_moment_per_thrust_m)
        forces = np.clip(forces, 0.0, p.rotor_thrust_max_n[:, None])
        forces = forces * (1.0 - self.rotor_effectiveness_loss)
        return inputs_from_rotor_forces(forces, p.arm_length_m, p.yaw_moment_per_thrust_m)

    def kernel_parameters(self) -> dict[str, np.ndarray]:
        """Parameter arrays the integrator kernels take (see :mod:`quad_dynamics.kernels`)."""
        return {
            "inv_mass": self._inv_mass,
            "gravity": self.params.gravity_m_s2,
            "force": np.ascontiguousarray(self.disturbance_force, dtype=float),
            "torque": np.ascontiguousarray(self.disturbance_torque, dtype=float),
            "drag_linear": self._drag_linear,
            "drag_angular": self._drag_angular,
            "inv_inertia": self._inv_inertia,
        }

    def derivative(self, state: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """Right-hand side of eq (1) for produced inputs ``(N, 4)``."""
        return kernels.derivative_numpy(state, inputs, self.kernel_parameters())

    def step(self, commanded_inputs: np.ndarray, dt: float) -> np.ndarray:
        """Advance every vehicle by ``dt`` [s] with ``U`` held constant; returns the new state.

        ``dt`` is split into ``round(dt * physics_rate_hz)`` (at least one) equal RK4 sub-steps.
        """
        commanded_inputs = np.asarray(commanded_inputs, dtype=float)
        if commanded_inputs.shape != (self.count, 4):
            raise ValueError(f"inputs must have shape {(self.count, 4)}")
        inputs = self.produced_inputs(commanded_inputs)
        self.applied_inputs = inputs
        substeps = max(1, int(round(dt * self.physics_rate_hz)))
        x = kernels.integrate(
            np.ascontiguousarray(self.state),
            inputs,
            self.kernel_parameters(),
            substeps,
            dt / substeps,
            self.backend,
            self.physics_threads,
        )
        self.state = x
        return x

    def warm_up(self, dt: float) -> None:
        """One step and one odometry read on a copy, so the compiled kernels are built (or loaded
        from numba's cache) now, not in the first step of a run; this model is left untouched."""
        conversion_kernels.warm_up()
        scratch = copy.deepcopy(self)
        scratch.step(np.zeros((self.count, 4)), dt)
        scratch.odometry(0.0)

    # -- observation ----------------------------------------------------------------------------
    def odometry(self, stamp: float) -> Odometry:
        """The state as ``nav_msgs/Odometry`` carries it (twist in the body frame)."""
        return odometry_from_state(self.state, stamp, self.backend)


def odometry_from_state(state: np.ndarray, stamp: float, backend: str | None = None) -> Odometry:
    """Model state ``(N, 12)`` -> :class:`~swarm_interfaces.state.Odometry` (body-frame twist);
    compiled on the numba backend (:func:`kernels.odometry_arrays`), else numpy."""
    fast = kernels.odometry_arrays(state, backend)
    if fast is not None:
        position, orientation, linear, angular = fast
        return Odometry(float(stamp), position, orientation, linear, angular)
    return odometry_numpy(state, stamp)


def odometry_numpy(state: np.ndarray, stamp: float) -> Odometry:
    """The reference of :func:`odometry_from_state` in numpy."""
    euler = state[:, EUL]
    R = rotation_matrix(euler)
    v = state[:, VEL]
    v_body = np.stack(
        [
            R[:, 0, 0] * v[:, 0] + R[:, 1, 0] * v[:, 1] + R[:, 2, 0] * v[:, 2],
            R[:, 0, 1] * v[:, 0] + R[:, 1, 1] * v[:, 1] + R[:, 2, 1] * v[:, 2],
            R[:, 0, 2] * v[:, 0] + R[:, 1, 2] * v[:, 1] + R[:, 2, 2] * v[:, 2],
        ],
        axis=-1,
    )
    return Odometry(
        stamp=float(stamp),
        position=state[:, POS].copy(),
        orientation=euler_to_quaternion(euler),
        linear_velocity=v_body,
        angular_velocity=euler_rates_to_body_rates(euler, state[:, RATE]),
    )


def initial_state(position: np.ndarray, yaw: np.ndarray | float = 0.0) -> np.ndarray:
    """``(N, 12)`` state at rest at ``position`` ``(N, 3)`` with heading ``yaw`` [rad]."""
    position = np.atleast_2d(np.asarray(position, dtype=float))
    state = np.zeros((position.shape[0], STATE_SIZE))
    state[:, POS] = position
    state[:, 5] = yaw
    return state
