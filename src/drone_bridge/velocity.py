"""Velocity and body rates of a drone whose driver sends poses only (Crazyswarm2's ``/cfN/pose``):
finite differences of successive poses, low-pass filtered (pure)."""

from __future__ import annotations

import numpy as np

from drone_bridge.frames import quat_multiply

TIME_CONSTANT_S = 0.05
"""The low-pass filter's time constant [s]."""


class VelocityEstimator:
    def __init__(self, time_constant_s: float = TIME_CONSTANT_S):
        self.tau = float(time_constant_s)
        self._last: tuple[float, np.ndarray, np.ndarray] | None = None
        self.velocity = np.zeros(3)
        self.rates = np.zeros(3)

    def update(self, stamp_s: float, position, orientation) -> tuple[np.ndarray, np.ndarray]:
        """The estimate after a pose stamped ``stamp_s`` [s]: world velocity [m/s], body rates
        [rad/s]. A pose not newer than the last leaves it as it is."""
        position = np.asarray(position, dtype=float)
        q = np.asarray(orientation, dtype=float)
        if self._last is not None:
            t0, p0, q0 = self._last
            dt = stamp_s - t0
            if dt <= 0.0:
                return self.velocity.copy(), self.rates.copy()
            alpha = dt / (self.tau + dt)
            self.velocity += alpha * ((position - p0) / dt - self.velocity)
            conj = np.array([-q0[0], -q0[1], -q0[2], q0[3]])
            dq = quat_multiply(conj, q)
            if dq[3] < 0:
                dq = -dq
            self.rates += alpha * (2.0 * dq[:3] / dt - self.rates)
        self._last = (stamp_s, position, q)
        return self.velocity.copy(), self.rates.copy()
