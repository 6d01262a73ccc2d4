"""The LQR (position) + SMC (altitude, attitude, yaw) cascade of section 4.1.2, for N vehicles.

Outer loop (under-actuated subsystem, eq 4 and 9-11): per horizontal axis the LQR of
:mod:`quad_controller.lqr` turns position/velocity error (and optionally its integral) into a
desired acceleration; the reference acceleration is fed forward and the nominal drag ``k/m·v``
compensated. The horizontal acceleration is limited so the tilt stays within ``max_tilt_rad``,
rotated into the yaw frame and inverted exactly through eq (1) into roll/pitch references::

    f = (a_x, a_y, g + z̈_r)            desired specific force, world frame [m/s²]
    f_ψ = Rz(-ψ) f                      the same in the heading frame
    φ_r = asin(-f_ψy / |f|),  θ_r = atan2(f_ψx, f_ψz)

(to first order φ_r = -a_y/g, θ_r = a_x/g: eq 9). Inner loop and fully actuated subsystem: the
sliding-mode laws of :mod:`quad_controller.smc` for z (U1), φ (U2), θ (U3) and ψ (U4). The roll
and pitch references are treated as quasi-static (φ̇_r = φ̈_r = 0); the attitude loop is an order
of magnitude faster than the position loop.

Every array carries a leading vehicle axis; one object controls one UAV in a ROS node or a
thousand in the in-process simulator, with the same numbers. Imports neither rclpy nor messages.

Two implementations compute :meth:`LqrSmcController.compute`: the numpy methods below (the
readable reference, one per block of the cascade) and the compiled loop over vehicles of
:mod:`quad_controller.kernels`, used with the numba backend (``SWARM_BACKEND``, see
:mod:`quad_dynamics.kernels`) whenever the instance's laws are this class's own; a subclass
that overrides a law (the comparison variants) runs the numpy methods. Both give the same
inputs to 1e-12 (``tests/test_controller_kernels.py``).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from quad_controller.lqr import LqrDesign, LqrWeights, design_axis_lqr
from quad_controller.smc import SmcGains, sliding_acceleration, wrap_angle
from swarm_interfaces.airframe import Airframe, AirframeArrays
from swarm_interfaces.lazy import lazy_module
from swarm_interfaces.state import Odometry, Setpoint, body_rates_to_euler_rates

kernels = lazy_module("quad_controller.kernels")
"""The compiled kernels, loaded on first use (:mod:`swarm_interfaces.lazy`)."""
conversion_kernels = lazy_module("swarm_interfaces.kernels")
"""The quaternion conversions' kernels (warmed up with this module's own)."""


@dataclass(frozen=True)
class ControllerConfig:
    """Gains and limits of the LQR + SMC cascade (defaults tuned for the default airframe).

    Attributes
    ----------
    lqr : weights of eq (11) for both horizontal axes.
    altitude, roll, pitch, yaw : sliding-mode gains (λ [1/s], k, ρ) per channel.
    max_tilt_rad : limit on the roll/pitch references [rad].
    integral_limit_m_s : clamp of the LQR integral state [m s] (only with an integral weight).
    """

    lqr: LqrWeights = field(default_factory=LqrWeights)
    altitude: SmcGains = SmcGains(slope=2.5, switching_gain=3.0, boundary_layer=0.6)
    roll: SmcGains = SmcGains(slope=12.0, switching_gain=40.0, boundary_layer=2.0)
    pitch: SmcGains = SmcGains(slope=12.0, switching_gain=40.0, boundary_layer=2.0)
    yaw: SmcGains = SmcGains(slope=4.0, switching_gain=8.0, boundary_layer=1.0)
    max_tilt_rad: float = 0.6
    integral_limit_m_s: float = 2.0


class LqrSmcController:
    """LQR outer loop + SMC inner loop for ``N`` vehicles.

    Parameters
    ----------
    airframes : the nominal model the controller believes in, one per vehicle.
    config : gains; the LQR gain is designed here, once.
    control_period_s : sample period [s] (integral state only).
    backend : ``"numba"`` or ``"numpy"`` (default: :data:`quad_dynamics.kernels.BACKEND`);
        ``"numba"`` runs the compiled kernel unless a subclass overrides one of the laws
        (:attr:`uses_kernel`).
    """

    name = "lqr_smc"

    _KERNEL_LAWS = (
        "desired_horizontal_acceleration",
        "attitude_references",
        "vertical_acceleration",
        "angular_acceleration",
        "yaw_within_authority",
    )
    """The methods :func:`quad_controller.kernels.lqr_smc_rows` inlines."""

    def __init__(
        self,
        airframes: Sequence[Airframe],
        config: ControllerConfig | None = None,
        control_period_s: float = 0.01,
        backend: str | None = None,
    ):
        self.config = config or ControllerConfig()
        self.params = AirframeArrays(airframes)
        self.control_period_s = float(control_period_s)
        g = float(self.params.gravity_m_s2[0])
        self.design: LqrDesign = design_axis_lqr(self.config.lqr, gravity=g)
        # a = g·u = -(g K) x_s: gains in acceleration units, computed once.
        self._accel_gain = g * self.design.K[0]
        n = len(self.params)
        self.position_error_integral = np.zeros((n, 2))
        self.attitude_reference = np.zeros((n, 3))
        """Last (φ_r, θ_r, ψ_r) [rad], for logging."""
        self.backend = backend or kernels.BACKEND
        if self.backend not in ("numba", "numpy"):
            raise ValueError(f"backend must be numba or numpy (got {self.backend!r})")
        own_laws = all(
            getattr(type(self), law) is getattr(LqrSmcController, law) for law in self._KERNEL_LAWS
        )
        self._kernel = None
        if self.backend == "numba" and own_laws:
            if kernels.COMPILED is None:
                raise RuntimeError("backend numba requested but numba is not available")
            self._kernel = kernels.COMPILED
            self._inputs_shape = (n, 4)
            # Constants of the kernel, packed once: (N, ·) airframe columns and the gains.
            self._kernel_params = kernels.pack_parameters(self.params)
            self._kernel_gains = kernels.pack_gains(
                self.config, self._accel_gain, self.design.has_integral, self.control_period_s
            )

    @property
    def uses_kernel(self) -> bool:
        """True when :meth:`compute` runs the compiled kernel, False for the numpy methods."""
        return self._kernel is not None

    @property
    def count(self) -> int:
        return len(self.params)

    def reset(self) -> None:
        self.position_error_integral[:] = 0.0
        self.attitude_reference[:] = 0.0

    # -- outer loop -----------------------------------------------------------------------------
    def desired_horizontal_acceleration(self, position, velocity, setpoint: Setpoint) -> np.ndarray:
        """LQR feedback + feed-forward + drag compensation, world frame ``(N, 2)`` [m/s²]."""
        err = position[:, :2] - setpoint.position[:, :2]
        err_rate = velocity[:, :2] - setpoint.velocity[:, :2]
        K = self._accel_gain
        feedback = -(K[0] * err + K[1] * err_rate)
        if self.design.has_integral:
            limit = self.config.integral_limit_m_s
            self.position_error_integral = np.clip(
                self.position_error_integral + err * self.control_period_s, -limit, limit
            )
            feedback = feedback - K[2] * self.position_error_integral
        p = self.params
        drag = np.stack([p.drag_x_n_s_m, p.drag_y_n_s_m], 1) / p.mass_kg[:, None] * velocity[:, :2]
        return setpoint.acceleration[:, :2] + feedback + drag

    def attitude_references(self, horizontal_acc, vertical_acc, yaw) -> tuple:
        """Exact inversion of eq (1) with tilt limit: returns ``(φ_r, θ_r)`` [rad]."""
        g = self.params.gravity_m_s2
        fz = np.maximum(g + vertical_acc, 0.1 * g)
        max_h = fz * np.tan(self.config.max_tilt_rad)
        h_norm = np.sqrt(horizontal_acc[:, 0] ** 2 + horizontal_acc[:, 1] ** 2)
        scale = np.minimum(1.0, max_h / np.maximum(h_norm, 1e-12))
        ax = horizontal_acc[:, 0] * scale
        ay = horizontal_acc[:, 1] * scale
        c, s = np.cos(yaw), np.sin(yaw)
        fx = c * ax + s * ay
        fy = -s * ax + c * ay
        norm = np.sqrt(fx * fx + fy * fy + fz * fz)
        roll_ref = np.arcsin(np.clip(-fy / norm, -1.0, 1.0))
        pitch_ref = np.arctan2(fx, fz)
        limit = self.config.max_tilt_rad
        return np.clip(roll_ref, -limit, limit), np.clip(pitch_ref, -limit, limit)

    # -- channel laws (overridden by the comparison variants) -----------------------------------
    def vertical_acceleration(self, e_z, de_z, reference_acc_z) -> np.ndarray:
        """Altitude law: eq (6) + (8), signs derived in :mod:`quad_controller.smc` [m/s²]."""
        return sliding_acceleration(e_z, de_z, reference_acc_z, self.config.altitude)

    def angular_acceleration(self, axis: int, error, error_rate, reference_acc) -> np.ndarray:
        """Roll (0), pitch (1), yaw (2) laws: eq (12), (13), (7) + (8) [rad/s²]."""
        gains = (self.config.roll, self.config.pitch, self.config.yaw)[axis]
        return sliding_acceleration(error, error_rate, reference_acc, gains)

    # -- whole cascade --------------------------------------------------------------------------
    def compute(self, odometry: Odometry, setpoint: Setpoint) -> np.ndarray:
        """Control inputs ``(N, 4)`` ``[U1 N, U2 N m, U3 N m, U4 N m]`` for one sample.

        With the kernel (:attr:`uses_kernel`) the integral state and :attr:`attitude_reference`
        are updated in place; the numpy path below rebinds them to new arrays.
        """
        if self._kernel is not None:
            inputs = np.empty(self._inputs_shape)
            self._kernel(
                odometry.position,
                odometry.orientation,
                odometry.linear_velocity,
                odometry.angular_velocity,
                setpoint.position,
                setpoint.velocity,
                setpoint.acceleration,
                setpoint.yaw,
                setpoint.yaw_rate,
                self._kernel_params,
                self._kernel_gains,
                self.position_error_integral,
                self.attitude_reference,
                inputs,
            )
            return inputs
        cfg, p = self.config, self.params
        euler = odometry.euler()
        rates = body_rates_to_euler_rates(euler, odometry.angular_velocity)
        position = odometry.position
        velocity = odometry.world_velocity()
        phi, theta, psi = euler[:, 0], euler[:, 1], euler[:, 2]

        # Altitude: the fully actuated subsystem of eq (3).
        e_z = setpoint.position[:, 2] - position[:, 2]
        de_z = setpoint.velocity[:, 2] - velocity[:, 2]
        vertical_acc = self.vertical_acceleration(e_z, de_z, setpoint.acceleration[:, 2])
        tilt_cos = np.maximum(np.cos(theta) * np.cos(phi), np.cos(cfg.max_tilt_rad + 0.3))
        thrust = (
            p.mass_kg
            * (p.gravity_m_s2 + vertical_acc + p.drag_z_n_s_m / p.mass_kg * velocity[:, 2])
            / tilt_cos
        )
        thrust = np.maximum(thrust, 0.0)

        # Position (outer loop) -> roll/pitch references.
        horizontal_acc = self.desired_horizontal_acceleration(position, velocity, setpoint)
        roll_ref, pitch_ref = self.attitude_references(
            horizontal_acc, setpoint.acceleration[:, 2], psi
        )
        yaw_ref = setpoint.yaw

        # Attitude and heading (inner loop).
        zero = np.zeros_like(phi)
        roll_acc = self.angular_acceleration(0, roll_ref - phi, -rates[:, 0], zero)
        pitch_acc = self.angular_acceleration(1, pitch_ref - theta, -rates[:, 1], zero)
        yaw_acc = self.angular_acceleration(
            2, wrap_angle(yaw_ref - psi), setpoint.yaw_rate - rates[:, 2], zero
        )
        U2 = p.inertia_xx_kg_m2 * roll_acc + p.arm_length_m * p.drag_roll_n_s * rates[:, 0]
        U3 = p.inertia_yy_kg_m2 * pitch_acc + p.arm_length_m * p.drag_pitch_n_s * rates[:, 1]
        U4 = p.inertia_zz_kg_m2 * yaw_acc + p.drag_yaw_n_m_s * rates[:, 2]
        U4 = self.yaw_within_authority(thrust, U2, U3, U4)
        self.attitude_reference = np.stack([roll_ref, pitch_ref, yaw_ref], 1)
        return np.stack([thrust, U2, U3, U4], 1)

    def yaw_within_authority(self, U1, U2, U3, U4) -> np.ndarray:
        """Yaw has the lowest priority: limit U4 so that, with U1..U3 as commanded, every rotor
        force of eq (2) stays in [0, F_max] (a yaw demand never steals lift)."""
        p = self.params
        L, K, f_max = p.arm_length_m, p.yaw_moment_per_thrust_m, p.rotor_thrust_max_n
        roll, pitch = 2.0 * np.abs(U2) / L, 2.0 * np.abs(U3) / L
        low = np.maximum(pitch - U1, U1 + roll - 4.0 * f_max)
        high = np.minimum(U1 - roll, 4.0 * f_max - U1 - pitch)
        return np.where(low <= high, np.clip(U4 / K, low, high), 0.0) * K


def warm_up(controller, count: int, control_period_s: float) -> None:
    """Run three samples of ``controller`` (any object with ``compute(odometry, setpoint)``:
    the cascade, a comparison variant or the fault-tolerant wrapper) on a copy, hovering 1 m
    above the origin, so its compiled kernels are built (or loaded from numba's cache) before a
    node announces ready; ``controller`` itself is left untouched."""
    conversion_kernels.warm_up()  # a setpoint's yaw, the odometry's Euler angles
    scratch = copy.deepcopy(controller)
    goal = np.tile([0.0, 0.0, 1.0], (count, 1))
    for k in range(3):
        t = k * control_period_s
        scratch.compute(Odometry.at_rest(t, np.zeros((count, 3))), Setpoint.hold(t, goal))
