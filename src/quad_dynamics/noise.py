"""Random disturbances and sensor noise, reproducible per seed and per vehicle (pure).

* :class:`Turbulence` — a wind force on each vehicle [N], world frame, a first-order
  Gauss-Markov process per axis: ``f_{k+1} = a f_k + σ √(1 - a²) w_k``, ``a = exp(-Δt/τ)``,
  ``w_k ~ N(0, 1)``, starting from ``f_0 = σ w_0`` (stationary: every sample has std ``σ``).
* :class:`OdometryNoise` — Gaussian noise on what a vehicle's odometry reports: position [m],
  body-frame velocity [m/s], attitude (Z-Y-X angles, [rad]) and body rates [rad/s].

Each vehicle draws from its own generator, seeded ``(seed, vehicle index, stream)``, one draw of
fixed size per control step; so the in-process simulator (all vehicles in one array) and a
DynamicsNode (one vehicle) produce the same numbers for the same vehicle, step by step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm_interfaces.state import Odometry, euler_to_quaternion

TURBULENCE_STREAM, ODOMETRY_STREAM = 1, 2


@dataclass(frozen=True)
class NoiseSettings:
    """The mission's ``noise:`` section (all zero: no noise, nothing drawn)."""

    seed: int = 0
    turbulence_n: float = 0.0
    turbulence_time_constant_s: float = 2.0
    position_m: float = 0.0
    velocity_m_s: float = 0.0
    attitude_rad: float = 0.0
    rate_rad_s: float = 0.0

    @property
    def has_turbulence(self) -> bool:
        return self.turbulence_n > 0.0

    @property
    def has_odometry_noise(self) -> bool:
        return any(s > 0.0 for s in self.odometry_sigmas)

    @property
    def odometry_sigmas(self) -> tuple[float, float, float, float]:
        return (self.position_m, self.velocity_m_s, self.attitude_rad, self.rate_rad_s)


def _generators(seed: int, vehicles: list[int], stream: int) -> list[np.random.Generator]:
    return [np.random.default_rng([int(seed), int(v), stream]) for v in vehicles]


class Turbulence:
    """Wind force [N] on ``vehicles`` (their mission indices); :meth:`step` once per control
    step, in order."""

    def __init__(self, settings: NoiseSettings, vehicles: list[int], control_period_s: float):
        self.sigma = float(settings.turbulence_n)
        self.a = math.exp(-control_period_s / settings.turbulence_time_constant_s)
        self._rngs = _generators(settings.seed, vehicles, TURBULENCE_STREAM)
        self.force: np.ndarray | None = None

    def step(self) -> np.ndarray:
        """The force ``(n, 3)`` held over this control step."""
        draws = np.array([rng.standard_normal(3) for rng in self._rngs]).reshape(-1, 3)
        if self.force is None:
            self.force = self.sigma * draws
        else:
            self.force = self.a * self.force + self.sigma * math.sqrt(1.0 - self.a**2) * draws
        return self.force.copy()


class OdometryNoise:
    """Adds the noise of :class:`NoiseSettings` to odometry of ``vehicles``; one call per
    control step, in order."""

    def __init__(self, settings: NoiseSettings, vehicles: list[int]):
        self.sigmas = np.repeat(np.array(settings.odometry_sigmas, dtype=float), 3)
        self._rngs = _generators(settings.seed, vehicles, ODOMETRY_STREAM)

    def apply(self, odom: Odometry) -> Odometry:
        draws = np.array([rng.standard_normal(12) for rng in self._rngs]).reshape(-1, 12)
        noise = draws * self.sigmas
        euler = odom.euler() + noise[:, 6:9]
        return Odometry(
            odom.stamp,
            odom.position + noise[:, 0:3],
            euler_to_quaternion(euler),
            odom.linear_velocity + noise[:, 3:6],
            odom.angular_velocity + noise[:, 9:12],
        )
