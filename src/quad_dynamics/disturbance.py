"""External disturbances (wind gusts) as a schedule over time (pure).

A gust is a force [N] in the world frame and a torque [N m] about the body axes, applied to some
vehicles from ``start_s`` for ``duration_s``. The dynamics holds the value sampled at the start of
each control step over that step (in the in-process simulator and in the DynamicsNode alike).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Gust:
    vehicles: tuple[int, ...]
    start_s: float
    duration_s: float
    force_n: tuple[float, float, float] = (0.0, 0.0, 0.0)
    torque_n_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def active(self, t: float) -> bool:
        return self.start_s <= t < self.start_s + self.duration_s


@dataclass(frozen=True)
class DisturbanceSchedule:
    gusts: tuple[Gust, ...] = ()

    def at(self, t: float, vehicles: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """``(force (n, 3), torque (n, 3))`` on the given vehicles at time ``t``."""
        force = np.zeros((len(vehicles), 3))
        torque = np.zeros((len(vehicles), 3))
        for gust in self.gusts:
            if gust.active(t):
                for row, v in enumerate(vehicles):
                    if v in gust.vehicles:
                        force[row] += gust.force_n
                        torque[row] += gust.torque_n_m
        return force, torque
