"""The controllers the source compares its LQR + SMC cascade against (section 4.1).

The source claims that LQR on the outer (position) loop with SMC on the inner loop is as accurate
and robust as a full SMC with less computation and less chattering. To test the claim, the same
cascade (same allocation, same tilt inversion, same drag compensation) is run with other laws:

* ``full_smc`` — SMC on position too: per horizontal axis ``a = a_r + λė + k sat(s/ρ)``.
* ``pid`` — a PID cascade: PID on position and altitude, PD on attitude and yaw.
* ``lqr`` — LQR alone: the position LQR, and LQR on each of altitude, roll, pitch, yaw (each a
  double integrator ``q̈ = u`` with ``Q = diag(q1, q2)``, ``R = 1``, gains from ``lqr.solve_lqr``).

The default gains give every variant the same linear closed loop as ``lqr_smc`` has inside its
boundary layers (same proportional and derivative gains per channel), so the comparison isolates
the laws, not the tuning. Pure numpy; imports neither rclpy nor messages.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from quad_controller.controller import ControllerConfig, LqrSmcController
from quad_controller.smc import SmcGains, sliding_acceleration
from swarm_interfaces.airframe import Airframe

CONTROLLER_TYPES = ("lqr_smc", "full_smc", "pid", "lqr")

POSITION_SMC = SmcGains(slope=1.0, switching_gain=1.8, boundary_layer=1.0)
"""Position SMC of ``full_smc``: inside the layer kp = 1.8 1/s², kd = 2.8 1/s, like the LQR."""


@dataclass(frozen=True)
class PidGains:
    """``a = kp·e + ki·∫e + kd·ė`` (units of the channel's acceleration per unit of error)."""

    kp: float
    ki: float
    kd: float


def _pd_equivalent(gains: SmcGains) -> tuple[float, float]:
    """(kp, kd) of an SMC channel inside its boundary layer: a = (λ + k/ρ)ė + (kλ/ρ)e."""
    ratio = gains.switching_gain / gains.boundary_layer
    return ratio * gains.slope, gains.slope + ratio


class FullSmcController(LqrSmcController):
    """SMC on every channel (position included)."""

    name = "full_smc"

    def __init__(
        self,
        airframes,
        config=None,
        control_period_s=0.01,
        position: SmcGains = None,
    ):
        super().__init__(airframes, config, control_period_s)
        self.position_gains = position or POSITION_SMC

    def desired_horizontal_acceleration(self, position, velocity, setpoint):
        err = setpoint.position[:, :2] - position[:, :2]
        err_rate = setpoint.velocity[:, :2] - velocity[:, :2]
        acc = sliding_acceleration(err, err_rate, setpoint.acceleration[:, :2], self.position_gains)
        p = self.params
        drag = np.stack([p.drag_x_n_s_m, p.drag_y_n_s_m], 1) / p.mass_kg[:, None] * velocity[:, :2]
        return acc + drag


class PidController(LqrSmcController):
    """A PID cascade with the same linear gains as the LQR + SMC cascade."""

    name = "pid"

    def __init__(
        self,
        airframes,
        config=None,
        control_period_s=0.01,
        position_ki: float = 0.3,
        altitude_ki: float = 1.0,
    ):
        super().__init__(airframes, config, control_period_s)
        kp, kd = self._accel_gain[0], self._accel_gain[1]
        self.position = PidGains(kp, position_ki, kd)
        akp, akd = _pd_equivalent(self.config.altitude)
        self.altitude = PidGains(akp, altitude_ki, akd)
        self.attitude = [
            PidGains(*_pd_pair(g)) for g in (self.config.roll, self.config.pitch, self.config.yaw)
        ]
        n = self.count
        self.position_integral = np.zeros((n, 2))
        self.altitude_integral = np.zeros(n)

    def desired_horizontal_acceleration(self, position, velocity, setpoint):
        err = setpoint.position[:, :2] - position[:, :2]
        err_rate = setpoint.velocity[:, :2] - velocity[:, :2]
        limit = self.config.integral_limit_m_s
        self.position_integral = np.clip(
            self.position_integral + err * self.control_period_s, -limit, limit
        )
        g = self.position
        p = self.params
        drag = np.stack([p.drag_x_n_s_m, p.drag_y_n_s_m], 1) / p.mass_kg[:, None] * velocity[:, :2]
        return (
            setpoint.acceleration[:, :2]
            + g.kp * err
            + g.ki * self.position_integral
            + g.kd * err_rate
            + drag
        )

    def vertical_acceleration(self, e_z, de_z, reference_acc_z):
        limit = self.config.integral_limit_m_s
        self.altitude_integral = np.clip(
            self.altitude_integral + e_z * self.control_period_s, -limit, limit
        )
        g = self.altitude
        return reference_acc_z + g.kp * e_z + g.ki * self.altitude_integral + g.kd * de_z

    def angular_acceleration(self, axis, error, error_rate, reference_acc):
        g = self.attitude[axis]
        return reference_acc + g.kp * error + g.kd * error_rate


def _pd_pair(gains: SmcGains) -> tuple[float, float, float]:
    kp, kd = _pd_equivalent(gains)
    return kp, 0.0, kd


class LqrOnlyController(LqrSmcController):
    """LQR on every channel: position (eq 9-11) and each inner double integrator."""

    name = "lqr"

    def __init__(self, airframes, config=None, control_period_s=0.01):
        super().__init__(airframes, config, control_period_s)
        from quad_controller.lqr import solve_lqr

        A = np.array([[0.0, 1.0], [0.0, 0.0]])
        B = np.array([[0.0], [1.0]])
        self.inner_gains = []
        for gains in (self.config.altitude, self.config.roll, self.config.pitch, self.config.yaw):
            kp, kd = _pd_equivalent(gains)
            # Weights that give exactly (kp, kd) with R = 1: q1 = kp², q2 = kd² - 2 kp.
            Q = np.diag([kp * kp, max(kd * kd - 2.0 * kp, 0.0)])
            K, _, _ = solve_lqr(A, B, Q, np.array([[1.0]]))
            self.inner_gains.append(np.asarray(K, dtype=float)[0])

    def vertical_acceleration(self, e_z, de_z, reference_acc_z):
        K = self.inner_gains[0]
        return reference_acc_z + K[0] * e_z + K[1] * de_z

    def angular_acceleration(self, axis, error, error_rate, reference_acc):
        K = self.inner_gains[1 + axis]
        return reference_acc + K[0] * error + K[1] * error_rate


def make_controller(
    kind: str,
    airframes: Sequence[Airframe],
    config: ControllerConfig | None,
    control_period_s: float,
) -> LqrSmcController:
    """A controller of the given type (``CONTROLLER_TYPES``) for ``airframes``."""
    classes = {
        "lqr_smc": LqrSmcController,
        "full_smc": FullSmcController,
        "pid": PidController,
        "lqr": LqrOnlyController,
    }
    if kind not in classes:
        raise ValueError(f"unknown controller type {kind!r} (known: {', '.join(classes)})")
    return classes[kind](list(airframes), config, control_period_s)
