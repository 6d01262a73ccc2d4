"""Actuator faults of eq (19)-(20) as a schedule over time (pure).

A fault takes ``gamma`` [-] of one rotor's thrust away from ``start_s`` on: ``γ_i = 0`` healthy,
``γ_i = 1`` a dead rotor. Profile ``step`` applies it at once; ``ramp`` grows it linearly over
``ramp_s``. The dynamics applies ``F_i = (1 - γ_i) sat(F_i^c)`` (saturation first), holding the
value sampled at the start of each control step over that step, in the in-process simulator
and in the DynamicsNode alike. Faults injected at run time (``/uavN/fault_injection``) replace
the scheduled values of that UAV from the next step on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ROTORS = 4


@dataclass(frozen=True)
class RotorFault:
    """``gamma`` of rotor ``rotor`` (0-based) of vehicle ``vehicle`` from ``start_s`` [s],
    reached after ``ramp_s`` [s] (0: a step)."""

    vehicle: int
    rotor: int
    gamma: float
    start_s: float
    ramp_s: float = 0.0

    def at(self, t: float) -> float:
        if t < self.start_s:
            return 0.0
        if self.ramp_s <= 0.0:
            return self.gamma
        return self.gamma * min(1.0, (t - self.start_s) / self.ramp_s)


@dataclass(frozen=True)
class FaultSchedule:
    faults: tuple[RotorFault, ...] = ()

    def at(self, t: float, vehicles: list[int]) -> np.ndarray:
        """``γ (n, 4)`` of the given vehicles at time ``t``; several faults on one rotor
        compound (the rotor keeps the product of what each leaves)."""
        gamma = np.zeros((len(vehicles), ROTORS))
        for fault in self.faults:
            if fault.vehicle in vehicles:
                row, g = vehicles.index(fault.vehicle), fault.at(t)
                gamma[row, fault.rotor] += g - gamma[row, fault.rotor] * g  # 1 - (1-a)(1-b)
        return gamma

    def onsets(self) -> list[RotorFault]:
        return sorted(self.faults, key=lambda f: f.start_s)
