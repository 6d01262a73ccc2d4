"""The leader's reference as the team flies it: the mission's path, re-planned paths, slow-downs
and hand-overs to a new leader (pure; the simulator, the ReferenceNode and a promoted follower's
FormationNode all use it, so they give the same numbers).

* :meth:`LeaderReference.follow_path` — a new timed path from the ground station, joined
  without a jump (:func:`~quad_controller.references.continue_path`).
* :meth:`LeaderReference.set_speed` — the team flies at ``factor`` of its planned speed
  (section 4.4, a degraded UAV): the path is re-timed, ``τ̇ = r(t)``, with the rate ``r``
  ramped linearly over ``SPEED_RAMP_S``; the setpoint is ``p(τ)``, ``ṗ(τ) r`` and
  ``p̈(τ) r² + ṗ(τ) ṙ``. Paths the ground station plans already carry its speed, so only the
  mission's own reference is re-timed.
* :meth:`LeaderReference.take_over` — a follower promoted to leader (its predecessor was lost)
  continues the reference from where it is: from its own position and velocity, braking
  (:class:`Brake`: it was chasing a failing leader, whose motion it must not carry on), it
  hands over to the reference over ``PATH_BLEND_S`` (no jump in position or velocity; the gap
  it closes is its slot's distance from the old leader's).
"""

from __future__ import annotations

import numpy as np

from quad_controller.references import (
    PATH_BLEND_S,
    BlendedReference,
    Reference,
    ReferenceSample,
    continue_path,
)

SPEED_RAMP_S = 5.0
"""How long a change of the team's speed takes [s]."""


BRAKE_TIME_CONSTANT_S = 1.0
"""A promoted leader's own velocity at take-over decays with this time constant [s]."""


class Brake(Reference):
    """From ``position`` and ``velocity`` at ``t0``, the velocity decaying exponentially
    (time constant ``tau_s``): ``p = p0 + v0 τ (1 - e^(-Δt/τ))``, ``v = v0 e^(-Δt/τ)``."""

    def __init__(self, position, velocity, t0: float, yaw="velocity", tau_s=BRAKE_TIME_CONSTANT_S):
        self.position = np.asarray(position, dtype=float).copy()
        self.velocity = np.asarray(velocity, dtype=float).copy()
        self.t0, self.yaw, self.tau = float(t0), yaw, float(tau_s)

    def kinematics(self, t):
        decay = np.exp(-max(t - self.t0, 0.0) / self.tau)
        return (
            self.position + self.velocity * self.tau * (1.0 - decay),
            self.velocity * decay,
            -self.velocity * decay / self.tau,
        )


class TimeWarp:
    """Path time τ(t) whose rate changes linearly from ``r0`` to ``r1`` over ``ramp_s`` from
    each change; τ = t before the first."""

    def __init__(self):
        self.changes: list[tuple[float, float, float, float, float]] = []
        """(t0, τ0, r0, r1, ramp_s) of every change."""

    def rate(self, t: float) -> tuple[float, float]:
        """``(r, ṙ)`` at ``t``."""
        if not self.changes or t < self.changes[0][0]:
            return 1.0, 0.0
        t0, _, r0, r1, ramp = next(c for c in reversed(self.changes) if c[0] <= t)
        u = (t - t0) / ramp
        if u >= 1.0:
            return r1, 0.0
        return r0 + (r1 - r0) * u, (r1 - r0) / ramp

    def tau(self, t: float) -> float:
        if not self.changes or t < self.changes[0][0]:
            return t
        t0, tau0, r0, r1, ramp = next(c for c in reversed(self.changes) if c[0] <= t)
        dt = t - t0
        if dt < ramp:
            return tau0 + r0 * dt + 0.5 * (r1 - r0) * dt * dt / ramp
        return tau0 + r0 * dt + (r1 - r0) * (dt - 0.5 * ramp)

    def change(self, t: float, rate: float, ramp_s: float = SPEED_RAMP_S) -> None:
        r, _ = self.rate(t)
        self.changes.append((t, self.tau(t), r, float(rate), ramp_s))


class WarpedReference(Reference):
    """``base`` flown on the path time of a :class:`TimeWarp`."""

    def __init__(self, base: Reference, warp: TimeWarp):
        self.base, self.warp, self.yaw = base, warp, base.yaw

    def kinematics(self, t):
        p, v, a = self.base.kinematics(self.warp.tau(t))
        r, dr = self.warp.rate(t)
        return p, v * r, a * r * r + v * dr

    def _held_yaw(self, t: float) -> float:
        return self.base._held_yaw(self.warp.tau(t))


class LeaderReference:
    """The reference the team's leader flies, whoever it is."""

    def __init__(self, reference: Reference, retime: bool = True):
        self.base = reference
        self.retime = retime
        """Re-time the reference for slow-downs (the mission's own reference) or not (paths
        the ground station plans at the team's speed)."""
        self.warp = TimeWarp()
        self.speed_factor = 1.0
        self._takeover: tuple[Reference, float] | None = None
        self._composed: Reference | None = None
        """:attr:`reference` as last composed (it is sampled every step and changes only with
        a new path, a speed change or a take-over)."""

    @property
    def reference(self) -> Reference:
        if self._composed is None:
            ref = WarpedReference(self.base, self.warp) if self.warp.changes else self.base
            if self._takeover is not None:
                brake, t0 = self._takeover
                ref = BlendedReference(brake, ref, t0, PATH_BLEND_S)
            self._composed = ref
        return self._composed

    def follow_path(self, times, points, t: float) -> None:
        self.base = continue_path(self.reference, times, points, t)
        self._takeover = None
        self.warp = TimeWarp()
        self._composed = None

    def set_speed(self, factor: float, t: float) -> None:
        if factor == self.speed_factor:
            return
        self.speed_factor = float(factor)
        if self.retime:
            self.warp.change(t, factor)
            self._composed = None

    def take_over(self, t: float, position, velocity) -> None:
        self._takeover = (Brake(position, velocity, t, self.base.yaw), t)
        self._composed = None

    def sample(self, t: float) -> ReferenceSample:
        return self.reference.sample(t)

    def sample_floats(self, t: float) -> tuple[list, list, list, float, float]:
        return self.reference.sample_floats(t)


class PlannedLeader:
    """A :class:`LeaderReference` driven by the plans of ``/swarm/formation``: each plan names
    the leader path in force (by the stamp of its ``/swarm/leader_path`` message; -1: the
    mission's own reference) and the team's speed. The ReferenceNode and every FormationNode
    keep one (a follower's is its reference should it be promoted)."""

    def __init__(self, reference: Reference, retime: bool):
        self.leader = LeaderReference(reference, retime)
        self.paths: dict[int, tuple] = {}
        self.path_stamp_ns = 0
        """Stamp of the path flown (0: the initial one, published at tick 0)."""

    def add_path(self, stamp_ns: int, times, points) -> None:
        self.paths[stamp_ns] = (times, points)

    def has_path(self, path_stamp_ns: int) -> bool:
        """Whether a plan naming this path can be applied now."""
        return (
            path_stamp_ns == self.path_stamp_ns or path_stamp_ns < 0 or path_stamp_ns in self.paths
        )

    def switch_path(self, path_stamp_ns: int, t: float) -> None:
        if path_stamp_ns != self.path_stamp_ns and path_stamp_ns >= 0:
            times, points = self.paths.pop(path_stamp_ns)
            self.leader.follow_path(times, points, t)
            self.path_stamp_ns = path_stamp_ns
        for old in [s for s in self.paths if s < self.path_stamp_ns]:
            del self.paths[old]

    def apply(self, path_stamp_ns: int, speed_factor: float, t: float, take_over=None) -> None:
        """The plan in force from ``t``: its path, then (``take_over = (position, velocity)``)
        this UAV taking over as leader, then the team's speed."""
        self.switch_path(path_stamp_ns, t)
        if take_over is not None:
            self.leader.take_over(t, *take_over)
        self.leader.set_speed(speed_factor, t)

    def setpoint(self, t: float):
        return self.leader.sample(t).as_setpoint(t)
