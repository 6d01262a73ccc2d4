"""Formation control of section 4.2: the follower setpoints of eq (15)-(16) enhanced with eq (8).

For each follower the *target* is where the formation wants it now, computed from its parents'
odometry:

* l-ψ (one parent p, slot offset ``o`` in p's frame, eq 14)::

      p* = p_p + Rz(ψ_p) o,   v* = v_p + ψ̇_p ẑ × Rz(ψ_p) o,
      a* = a_p + ψ̈_p ẑ × Rz(ψ_p) o - ψ̇_p² Rz(ψ_p) o

  (a turning leader rotates the offset with it, so the formation does not shear);
* l-l (parents a, b at distances d_a, d_b, on a given side of the line a -> b): p* is the
  intersection of the two circles on that side; v*, a* are its finite differences.

``a_p`` and ``ψ̈_p`` are the parent's acceleration and yaw acceleration, estimated as finite
differences of its odometry velocity and yaw rate over one control period (lockstep, in-process),
or, in realtime, over the time between the parent's own samples (``sample_stamps``: samples come
unevenly there, and a node that was not scheduled for a while differs over several periods at
once; over the nominal period a 0.4 s stall read the leader's 0.1 m/s² as 1.8 m/s²). Realtime,
too, each UAV's latest sample is moved on to the step's time by its velocity and yaw rate (at
most ``MAX_SAMPLE_AGE_S``) before the targets and the safety layer use it: a parent heard 0.4 s
ago at 1.4 m/s is 0.55 m on from where it was heard. The formation
error ``e = p* - p_F`` (eq 15, the world-frame image of ``d^d - d``) and its rate drive the
sliding mode of eq (16) + (8)::

    s = ė + λ e,      a_F = a* + λ ė + k sat(s / ρ)

which is eq (16) (``Ẍ_F = Ẍ_L + λ(Ẋ_L - Ẋ_F)``, the equivalent control of s = ė + λe) with the
position term and the switching term of eq (8). The follower's own LQR + SMC controller then
tracks the setpoint ``(p*, v*, a_F, ψ_p)``.

Reconfiguration: when a new formation version arrives, each follower blends from its old target
to its new one with a minimum-jerk profile whose peak rate is at most
``max_reconfiguration_speed_m_s``; blends whose straight paths would bring two followers closer
than the minimum separation are staggered (index order). Finally the safety layer lifts every
commanded position near a UAV that has left the team over the point where it was last heard
(:func:`_pass_over`), then pushes it at least ``min_separation_m`` (plus the margin) away from
every other UAV's current position and removes velocity and acceleration toward it: whatever
the formation asks, no two UAVs are commanded closer.

A UAV that is the formation's leader (a follower promoted after a fault) or has left the team
gets no formation setpoint from here: its row holds its current position and the caller
replaces it (the leader's reference, the UAV's own landing).

Two backends compute the same setpoints (``backend``, default the process-wide
:data:`quad_dynamics.kernels.BACKEND`, ``SWARM_BACKEND``):

* ``numpy`` — the per-follower code below (:meth:`FormationController._blended_target`,
  :meth:`~FormationController._separate`, :meth:`~FormationController._detours`,
  :meth:`~FormationController._stagger`), the readable reference;
* ``numba`` — the compiled loops of :mod:`formation_controller.kernels` over all followers at
  once (and over all pairs at a formation change), bit-identical on FMA machines and within
  1e-12 elsewhere (``tests/test_formation_kernels.py``). What the controller looks up in a
  formation (roles, parents, offsets) is computed once per formation, for both.

numpy (and numba); imports neither rclpy nor messages.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np

from formation_controller.geometry import circle_intersection, rotate
from formation_controller.graph import L_L, L_PSI, Formation
from quad_controller.smc import SmcGains, saturation
from swarm_interfaces.lazy import lazy_module
from swarm_interfaces.state import Odometry, Setpoint, body_rates_to_euler_rates

kernels = lazy_module("formation_controller.kernels")
"""The compiled kernels, loaded on first use (:mod:`swarm_interfaces.lazy`)."""
conversion_kernels = lazy_module("swarm_interfaces.kernels")
"""The quaternion conversions' kernels (warmed up with this module's own)."""


@dataclass(frozen=True)
class FormationGains:
    """Gains of the formation SMC and limits of reconfiguration and separation.

    Attributes
    ----------
    smc : λ [1/s], k [m/s²], ρ [m/s] of eq (16) + (8), the same on x, y and z.
    max_reconfiguration_speed_m_s : peak speed of a follower's target during a blend [m/s].
    min_transition_s : shortest blend [s].
    min_separation_m : no two UAVs are ever commanded closer than this [m].
    separation_margin_m : the safety layer keeps commanded positions this much further out,
        so that tracking lag does not eat into ``min_separation_m`` [m].
    """

    smc: SmcGains = SmcGains(slope=1.0, switching_gain=0.5, boundary_layer=0.5)
    max_reconfiguration_speed_m_s: float = 0.6
    min_transition_s: float = 3.0
    min_separation_m: float = 0.5
    separation_margin_m: float = 0.3

    @property
    def command_separation_m(self) -> float:
        return self.min_separation_m + self.separation_margin_m


MIN_JERK_PEAK = 1.875  # peak / mean speed of 10s³ - 15s⁴ + 6s⁵
MIN_SAMPLE_STEP_FRACTION = 0.5
"""Realtime finite differences are taken over at least this share of the control period (two
samples of one UAV that arrive close together would otherwise amplify its noise)."""
MAX_SAMPLE_AGE_S = 0.5
"""Realtime: the longest a UAV's latest sample is moved on by its velocity [s] (the default
lease, after which a follower holds while its parent is silent)."""


def min_jerk(u: float) -> tuple[float, float, float]:
    """Shape ``s(u)`` and its first two derivatives with respect to ``u`` in [0, 1]."""
    if u <= 0.0:
        return 0.0, 0.0, 0.0
    if u >= 1.0:
        return 1.0, 0.0, 0.0
    return (
        10 * u**3 - 15 * u**4 + 6 * u**5,
        30 * u**2 - 60 * u**3 + 30 * u**4,
        60 * u - 180 * u**2 + 120 * u**3,
    )


@dataclass
class _Blend:
    """A follower moving from an old target (a formation, or a fixed point) to a new one."""

    old: Formation | None
    old_point: np.ndarray | None
    start_s: float
    duration_s: float
    climb_m: float = 0.0
    """Height of the vertical detour flown mid-blend (0: straight path)."""
    old_velocity: np.ndarray | None = None
    """With ``old_point``: the old target coasts from it at this velocity from ``start_s``."""


class _FormationTable:
    """What the controller reads from one formation, worked out once: roles, parents, l-ψ edge
    offsets and l-l geometry (pure functions of the formation), and the controller's follower
    rows in the layout of :func:`kernels.formation_rows` (``kind``, ``parent``, ``offset``)."""

    def __init__(self, formation: Formation, followers: list[int]):
        self.formation = formation
        self.roles = formation.roles()
        graph = np.asarray(formation.graph)
        self.parents: list[list[int]] = [[] for _ in range(graph.shape[1])]
        for p, m in zip(*np.nonzero(graph), strict=True):  # row-major: parents in index order
            self.parents[int(m)].append(int(p))
        self.flown = [m for m in followers if self.roles[m] in (L_PSI, L_L)]
        """The UAVs of ``followers`` that are followers of this formation."""
        self.flown_set = frozenset(self.flown)
        self._offsets: dict[int, np.ndarray] = {}
        self._ll: dict[int, tuple[float, float, int, float]] = {}
        count = len(followers)
        self.kind = np.full(count, kernels.NOT_FLOWN, dtype=np.int64)
        self.parent = np.zeros(count, dtype=np.int64)
        self.offset = np.zeros((count, 3))
        self.ll_rows: list[tuple[int, int]] = []
        """(row, UAV) of the l-l followers."""
        for row, m in enumerate(followers):
            if self.roles[m] == L_PSI:
                self.kind[row] = kernels.LPSI
                (self.parent[row],) = self.parents[m]
                self.offset[row] = self.edge_offset(m)
            elif self.roles[m] == L_L:
                self.kind[row] = kernels.GIVEN
                self.ll_rows.append((row, m))
        self.flown_rows = self.kind != kernels.NOT_FLOWN
        self.gone = np.flatnonzero(~formation.active_mask)
        """The UAVs that have left the team (a formation is not changed once made)."""

    def edge_offset(self, m: int) -> np.ndarray:
        """:meth:`Formation.edge_offset`."""
        if m not in self._offsets:
            (p,) = self.parents[m]
            self._offsets[m] = self.formation.slots[m] - self.formation.slots[p]
        return self._offsets[m]

    def ll_geometry(self, m: int) -> tuple[float, float, int, float]:
        """:meth:`Formation.ll_geometry`."""
        if m not in self._ll:
            self._ll[m] = self.formation.ll_geometry(m)
        return self._ll[m]


@dataclass
class _BlendRows:
    """The blends in progress in the layout of :func:`kernels.formation_rows` (numba backend),
    one row per follower; ``from_ll`` lists the rows blending from an l-l target:
    ``(row, UAV, old formation)``."""

    kind: np.ndarray
    parent: np.ndarray
    offset: np.ndarray
    given: np.ndarray
    point: np.ndarray
    velocity: np.ndarray
    start: np.ndarray
    duration: np.ndarray
    climb: np.ndarray
    from_ll: list

    @classmethod
    def none(cls, count: int) -> _BlendRows:
        return cls(
            kind=np.full(count, kernels.NO_BLEND, dtype=np.int64),
            parent=np.zeros(count, dtype=np.int64),
            offset=np.zeros((count, 3)),
            given=np.zeros((count, kernels.TARGET_WIDTH)),
            point=np.zeros((count, 3)),
            velocity=np.zeros((count, 3)),
            start=np.zeros(count),
            duration=np.ones(count),
            climb=np.zeros(count),
            from_ll=[],
        )


def _packed_target(target) -> np.ndarray:
    """``(p*, v*, a*, ψ, ψ̇)`` as one row of ``kernels.TARGET_WIDTH`` columns."""
    pos, vel, acc, yaw, yaw_rate = target
    return np.concatenate([pos, vel, acc, [yaw, yaw_rate]])


DETOUR_FRACTIONS = np.linspace(0.05, 0.95, 19)
"""Where along its straight path a blend is checked for UAVs in the way."""


class FormationController:
    """Setpoints of the followers ``followers`` (indices into the team of ``count`` UAVs).

    Parameters
    ----------
    followers : indices of the UAVs this object controls (all followers in the in-process
        simulator, one in a ROS FormationNode).
    initial_positions : (count, 3) start positions; before the first formation each follower's
        target is its start position, so take-off blends into the formation.
    gains : formation gains.
    control_period_s : control period [s] (finite differences).
    backend : ``"numba"`` (compiled loops over all followers) or ``"numpy"`` (the per-follower
        reference); default :data:`quad_dynamics.kernels.BACKEND`.
    """

    def __init__(
        self,
        followers: list[int],
        initial_positions: np.ndarray,
        gains: FormationGains | None = None,
        control_period_s: float = 0.01,
        backend: str | None = None,
    ):
        self.followers = list(followers)
        self.gains = gains or FormationGains()
        self.dt = float(control_period_s)
        self.initial_positions = np.asarray(initial_positions, dtype=float)
        self.formation: Formation | None = None
        self.blends: dict[int, _Blend] = {}
        self._prev_velocity: np.ndarray | None = None
        self._prev_yaw_rate: np.ndarray | None = None
        self._prev_stamps: np.ndarray | None = None
        """Realtime: each UAV's sample stamp [s] at the last step (``sample_stamps``)."""
        self._prev_accel: np.ndarray | None = None
        self._prev_yaw_accel: np.ndarray | None = None
        self._sample_times: np.ndarray | None = None
        """This step's sample stamps [s] (None: the step's own time for every UAV)."""
        self._period_steps: np.ndarray | None = None
        """One control period [s] per UAV: the finite differences' steps in lockstep."""
        self._step_time = 0.0
        self._prev_ll: dict[tuple[int, int], tuple] = {}
        """l-l target of the last step per (follower, version): (t, p*, v*, a*, the step [s])."""
        self.last_targets: np.ndarray = np.zeros((len(self.followers), 3))
        self.backend = backend or kernels.BACKEND
        if self.backend not in ("numba", "numpy"):
            raise ValueError(f"backend must be numba or numpy (got {self.backend!r})")
        if self.backend == "numba" and not kernels.COMPILED:
            raise RuntimeError("backend numba requested but numba is not available")
        self._rows = np.asarray(self.followers, dtype=np.int64)
        self._tables: dict[int, _FormationTable] = {}
        """Per formation in use (by identity): its :class:`_FormationTable`."""
        self._blend_rows = _BlendRows.none(len(self.followers))
        """:attr:`blends` packed for the kernel (numba backend)."""
        self._given = np.zeros((len(self.followers), kernels.TARGET_WIDTH))
        """l-l targets of this step, packed for the kernel (numba backend)."""

    def warm_up(self, formation: Formation) -> None:
        """Fly ``formation`` for two steps from the initial positions on a copy, so the compiled
        kernels are built (or loaded from numba's cache) before a node announces ready; this
        controller is left untouched."""
        conversion_kernels.warm_up()  # the team's Euler angles
        scratch = copy.deepcopy(self)
        odom = Odometry.at_rest(0.0, self.initial_positions)
        scratch.set_formation(formation, 0.0, odom)
        for k in range(2):
            odom.stamp = k * self.dt
            scratch.compute(odom.stamp, odom)

    @property
    def compiled(self) -> bool:
        """True when :meth:`compute` and the reconfiguration planning run the kernels."""
        return self.backend == "numba"

    def _table(self, formation: Formation) -> _FormationTable:
        table = self._tables.get(id(formation))
        if table is None or table.formation is not formation:
            table = self._tables[id(formation)] = _FormationTable(formation, self.followers)
        return table

    # -- formation changes ----------------------------------------------------------------------
    def set_formation(
        self,
        formation: Formation,
        t: float,
        odom: Odometry,
        sample_stamps: np.ndarray | None = None,
    ) -> None:
        """Switch to ``formation`` (T = H - G applied) at time ``t`` [s], blending smoothly
        (``sample_stamps`` as for :meth:`compute`)."""
        if self.formation is not None and formation.version == self.formation.version:
            return
        self._use_samples(t, sample_stamps)
        kin = self._kinematics(odom)
        old = self.formation
        plans = []
        flown = self.flown_by_formation(formation)
        flown_set = self._table(formation).flown_set
        for m in list(self.blends):
            if m not in flown_set:
                del self.blends[m]
        gone = ~formation.active_mask
        coasting = {}
        for m in flown:
            if old is not None and self._depends_on(old, m, gone):
                # Its old target hangs on a UAV that has left (falling, landing): start from
                # where m is, coasting at its velocity, not from the lost UAV's motion.
                coasting[m] = (kin["p"][m].copy(), kin["v"][m].copy())
                start = coasting[m][0]
            elif old is not None:
                start = self._target(old, m, kin, t)[0]
            else:
                start = self._hold_point(m)
            end = self._target(formation, m, kin, t)[0]
            dist = float(np.linalg.norm(end - start))
            duration = max(
                self.gains.min_transition_s,
                MIN_JERK_PEAK * dist / self.gains.max_reconfiguration_speed_m_s,
            )
            plans.append([m, start, end, t, duration])
        if self.compiled:
            climbs = self._detours_compiled(plans, kin["p"])
            self._stagger_compiled(plans)
        else:
            climbs = self._detours(plans, kin["p"])
            self._stagger(plans)
        for m, _start, _end, start_s, duration in plans:
            if m in coasting:
                point, velocity = coasting[m]
                point = point + velocity * (start_s - t)
                self.blends[m] = _Blend(None, point, start_s, duration, climbs[m], velocity)
                continue
            hold = None if old is not None else self._hold_point(m)
            self.blends[m] = _Blend(old, hold, start_s, duration, climbs[m])
        self.formation = formation
        in_use = {id(formation)} | {id(b.old) for b in self.blends.values() if b.old is not None}
        self._tables = {k: table for k, table in self._tables.items() if k in in_use}
        if self.compiled:
            self._pack_blends()

    def _depends_on(self, formation: Formation, m: int, gone: np.ndarray) -> bool:
        """Whether m's target in ``formation`` derives from a UAV in ``gone`` (through its
        chain of parents)."""
        parents = self._table(formation).parents
        frontier, seen = list(parents[m]), set()
        while frontier:
            p = frontier.pop()
            if gone[p]:
                return True
            if p not in seen:
                seen.add(p)
                frontier += parents[p]
        return False

    def flown_by_formation(self, formation: Formation | None = None) -> list[int]:
        """The UAVs of :attr:`followers` that are followers of ``formation`` (default: the one
        in force)."""
        formation = formation if formation is not None else self.formation
        return list(self._table(formation).flown)

    def _hold_point(self, m: int) -> np.ndarray:
        return self.initial_positions[m].copy()

    def _detours(self, plans: list, positions: np.ndarray) -> dict[int, float]:
        """Followers whose straight path passes near another UAV (where it is now or where it
        will be) fly over it: a vertical detour of twice the command separation."""
        sep = self.gains.command_separation_m
        ends = {m: end for m, _s, end, _t, _d in plans}
        climbs = {}
        for m, start, end, _t, _d in plans:
            others = [positions[j] for j in range(positions.shape[0]) if j != m]
            others += [e for j, e in ends.items() if j != m]
            climbs[m] = 0.0
            for u in DETOUR_FRACTIONS:
                point = start + (end - start) * u
                if any(np.linalg.norm(point - q) < sep for q in others):
                    climbs[m] = 2.0 * sep
                    break
        return climbs

    def _detours_compiled(self, plans: list, positions: np.ndarray) -> dict[int, float]:
        """:meth:`_detours` by :func:`kernels.detour_climbs`."""
        if not plans:
            return {}
        climbs = np.zeros(len(plans))
        kernels.detour_climbs(
            np.array([plan[0] for plan in plans], dtype=np.int64),
            np.array([plan[1] for plan in plans], dtype=float),
            np.array([plan[2] for plan in plans], dtype=float),
            np.ascontiguousarray(positions, dtype=float),
            DETOUR_FRACTIONS,
            self.gains.command_separation_m,
            climbs,
        )
        return {plan[0]: float(c) for plan, c in zip(plans, climbs, strict=True)}

    def _stagger(self, plans: list) -> None:
        """Delay blends whose straight paths would pass closer than the minimum separation."""
        sep = self.gains.command_separation_m
        for _ in range(len(plans)):
            moved = False
            for j in range(len(plans)):
                for i in range(j):
                    if self._paths_conflict(plans[i], plans[j], sep):
                        start = plans[i][3] + plans[i][4]
                        if plans[j][3] < start:
                            plans[j][3] = start
                            moved = True
            if not moved:
                return

    def _stagger_compiled(self, plans: list) -> None:
        """:meth:`_stagger` by :func:`kernels.stagger_starts`."""
        if not plans:
            return
        starts = np.array([plan[3] for plan in plans], dtype=float)
        kernels.stagger_starts(
            np.array([plan[1] for plan in plans], dtype=float),
            np.array([plan[2] for plan in plans], dtype=float),
            starts,
            np.array([plan[4] for plan in plans], dtype=float),
            self.gains.command_separation_m,
        )
        for plan, start in zip(plans, starts, strict=True):
            if start != plan[3]:
                plan[3] = float(start)

    @staticmethod
    def _paths_conflict(a, b, sep: float) -> bool:
        t0 = min(a[3], b[3])
        t1 = max(a[3] + a[4], b[3] + b[4])
        for t in np.linspace(t0, t1, 50):
            pa = a[1] + (a[2] - a[1]) * min_jerk((t - a[3]) / a[4])[0]
            pb = b[1] + (b[2] - b[1]) * min_jerk((t - b[3]) / b[4])[0]
            if np.linalg.norm(pa - pb) < sep:
                return True
        return False

    def _pack_blends(self) -> None:
        """:attr:`blends` into :attr:`_blend_rows` (after every formation change)."""
        rows = _BlendRows.none(len(self.followers))
        for row, m in enumerate(self.followers):
            blend = self.blends.get(m)
            if blend is None:
                continue
            rows.start[row], rows.duration[row] = blend.start_s, blend.duration_s
            rows.climb[row] = blend.climb_m
            if blend.old is not None:
                old = self._table(blend.old)
                if old.kind[row] == kernels.LPSI:
                    rows.kind[row] = kernels.FROM_LPSI
                    rows.parent[row], rows.offset[row] = old.parent[row], old.offset[row]
                else:  # l-l (its target, or the error of a leader, comes from _target)
                    rows.kind[row] = kernels.FROM_GIVEN
                    rows.from_ll.append((row, m, blend.old))
            elif blend.old_velocity is not None:
                rows.kind[row] = kernels.FROM_COAST
                rows.point[row], rows.velocity[row] = blend.old_point, blend.old_velocity
            else:
                rows.kind[row] = kernels.FROM_HOLD
                rows.point[row] = blend.old_point
        self._blend_rows = rows

    # -- per-step -------------------------------------------------------------------------------
    def _kinematics(self, odom: Odometry) -> dict:
        euler = odom.euler()
        steps, unchanged = self._sample_steps(odom.count)
        if self.compiled:
            kin = self._kinematics_compiled(odom, euler, steps)
            return self._moved_on(self._keep_unchanged(kin, unchanged))
        rates = body_rates_to_euler_rates(euler, odom.angular_velocity)
        velocity = odom.world_velocity()
        if self._prev_velocity is None:
            accel = np.zeros_like(velocity)
            yaw_accel = np.zeros(len(velocity))
        else:
            accel = (velocity - self._prev_velocity) / steps[:, None]
            yaw_accel = (rates[:, 2] - self._prev_yaw_rate) / steps
        kin = {
            "p": odom.position,
            "v": velocity,
            "a": accel,
            "yaw": euler[:, 2],
            "yaw_rate": rates[:, 2],
            "yaw_accel": yaw_accel,
        }
        return self._moved_on(self._keep_unchanged(kin, unchanged))

    def _kinematics_compiled(self, odom: Odometry, euler: np.ndarray, steps: np.ndarray) -> dict:
        """:meth:`_kinematics` by :func:`kernels.kinematics_rows`."""
        n = odom.count
        # contiguous, as realtime's moved-on copy is (one compiled signature for both)
        out = {"p": odom.position, "yaw": np.ascontiguousarray(euler[:, 2])}
        out["v"], out["a"] = np.empty((n, 3)), np.empty((n, 3))
        out["yaw_rate"], out["yaw_accel"] = np.empty(n), np.empty(n)
        none = self._prev_velocity is None
        kernels.kinematics_rows(
            euler,
            odom.linear_velocity,
            odom.angular_velocity,
            np.empty((0, 3)) if none else self._prev_velocity,
            np.empty(0) if none else self._prev_yaw_rate,
            steps,
            out["v"],
            out["a"],
            out["yaw_rate"],
            out["yaw_accel"],
        )
        return out

    def _target(self, formation: Formation, m: int, kin: dict, t: float):
        """(p*, v*, a*, yaw, yaw rate) of follower m under ``formation``."""
        table = self._table(formation)
        role = table.roles[m]
        if role == L_PSI:
            (p,) = table.parents[m]
            off = table.edge_offset(m)
            yaw, yaw_rate = kin["yaw"][p], kin["yaw_rate"][p]
            r_xy = rotate(off[:2], yaw)
            pos = kin["p"][p] + np.array([r_xy[0], r_xy[1], off[2]])
            spin = np.array([-yaw_rate * r_xy[1], yaw_rate * r_xy[0], 0.0])
            vel = kin["v"][p] + spin
            yaw_accel = kin["yaw_accel"][p]
            acc = (
                kin["a"][p]
                + yaw_accel * np.array([-r_xy[1], r_xy[0], 0.0])
                - yaw_rate**2 * np.array([r_xy[0], r_xy[1], 0.0])
            )
            return pos, vel, acc, yaw, yaw_rate
        if role == L_L:
            a, b = table.parents[m]
            d_a, d_b, side, dz = table.ll_geometry(m)
            # the target at its parents' samples (realtime: then moved on to the step's time)
            p_a, p_b = kin["sampled"][a], kin["sampled"][b]
            xy = circle_intersection(p_a[:2], p_b[:2], d_a, d_b, side)
            pos = np.array([xy[0], xy[1], 0.5 * (p_a[2] + p_b[2]) + dz])
            key = (m, formation.version)
            memory = self._prev_ll.get(key)
            # the target's time: the step's, or (realtime) its newer parent sample's
            times = self._sample_times
            at = t if times is None else float(max(times[a], times[b]))
            step = self.dt
            if memory is not None and memory[0] == at:  # asked twice, or no new parent sample
                _, pos, vel, acc, step = memory
            elif memory is not None:
                prev_at, prev_pos, prev_vel, _, prev_step = memory
                if times is None:
                    vel = (pos - prev_pos) / step
                    acc = (vel - prev_vel) / step
                else:  # uneven steps: vel is the mean over a step, so a spans half of each
                    step = max(at - prev_at, MIN_SAMPLE_STEP_FRACTION * self.dt)
                    vel = (pos - prev_pos) / step
                    acc = (vel - prev_vel) / (0.5 * (step + prev_step))
            else:
                vel = 0.5 * (kin["v"][a] + kin["v"][b])
                acc = np.zeros(3)
            self._prev_ll[key] = (at, pos, vel, acc, step)
            if times is not None:
                pos = pos + min(max(t - at, 0.0), MAX_SAMPLE_AGE_S) * vel
            return pos, vel, acc, kin["yaw"][a], kin["yaw_rate"][a]
        raise ValueError(f"UAV {m} is the leader of this formation, not a follower")

    def _blended_target(self, m: int, kin: dict, t: float):
        new = self._target(self.formation, m, kin, t)
        blend = self.blends.get(m)
        if blend is None:
            return new
        u = (t - blend.start_s) / blend.duration_s
        if u >= 1.0:
            del self.blends[m]
            return new
        if blend.old is not None:
            old = self._target(blend.old, m, kin, t)
        elif blend.old_velocity is not None:
            v = blend.old_velocity
            old = (blend.old_point + v * (t - blend.start_s), v, np.zeros(3), new[3], 0.0)
        else:
            old = (blend.old_point, np.zeros(3), np.zeros(3), new[3], 0.0)
        s, ds, dds = min_jerk(u)
        ds, dds = ds / blend.duration_s, dds / blend.duration_s**2
        dp, dv = new[0] - old[0], new[1] - old[1]
        pos = old[0] + s * dp
        vel = old[1] + s * dv + ds * dp
        acc = old[2] + s * (new[2] - old[2]) + 2 * ds * dv + dds * dp
        if blend.climb_m:
            # Vertical detour h·16u²(1-u)²: zero with zero slope at both ends, h at mid-blend.
            T = blend.duration_s
            bump = 16 * u * u * (1 - u) ** 2
            dbump = 16 * (2 * u - 6 * u**2 + 4 * u**3) / T
            ddbump = 16 * (2 - 12 * u + 12 * u**2) / T**2
            pos = pos + np.array([0.0, 0.0, blend.climb_m * bump])
            vel = vel + np.array([0.0, 0.0, blend.climb_m * dbump])
            acc = acc + np.array([0.0, 0.0, blend.climb_m * ddbump])
        return pos, vel, acc, new[3], new[4]

    def compute(
        self, t: float, odom: Odometry, sample_stamps: np.ndarray | None = None
    ) -> Setpoint:
        """Setpoints of ``followers`` at time ``t`` [s] from every UAV's odometry (N rows).

        ``sample_stamps``: each row's own odometry stamp [s] (realtime, where each UAV's latest
        sample is used, and a row can be the same sample as at the last step): finite
        differences are then taken between a UAV's distinct samples, over the time between them
        (at least ``MIN_SAMPLE_STEP_FRACTION`` of the period); a row whose sample has not
        changed keeps its last estimate. None: every call is one control period after the last
        (lockstep, in-process)."""
        if self.formation is None:
            raise RuntimeError("no formation set")
        self._use_samples(t, sample_stamps)
        kin = self._kinematics(odom)
        if self.compiled:
            out = self._compute_rows(t, kin)
            self._separate_compiled(out, self._pass_over_gone(out, kin["p"]))
        else:
            out = Setpoint.hold(t, kin["p"][self.followers], kin["yaw"][self.followers])
            g = self.gains.smc
            flown = self._table(self.formation).flown_set
            for row, m in enumerate(self.followers):
                if m not in flown:
                    continue
                pos, vel, acc, yaw, yaw_rate = self._blended_target(m, kin, t)
                self.last_targets[row] = pos
                err = pos - kin["p"][m]
                err_rate = vel - kin["v"][m]
                s = err_rate + g.slope * err
                accel = (
                    acc + g.slope * err_rate + g.switching_gain * saturation(s, g.boundary_layer)
                )
                out.position[row], out.velocity[row], out.acceleration[row] = pos, vel, accel
                out.yaw[row], out.yaw_rate[row] = yaw, yaw_rate
            self._separate(out, self._pass_over_gone(out, kin["p"]))
        self._prev_velocity = kin["v"]
        self._prev_yaw_rate = kin["yaw_rate"]
        self._prev_accel, self._prev_yaw_accel = kin["a"], kin["yaw_accel"]
        self._prev_stamps = self._sample_times
        return out

    def _use_samples(self, t: float, sample_stamps: np.ndarray | None) -> None:
        self._step_time = t
        self._sample_times = None if sample_stamps is None else np.asarray(sample_stamps, float)

    def _moved_on(self, kin: dict) -> dict:
        """Realtime: every row moved on from its sample's stamp to the step's time by its
        velocity and yaw rate (``kin["sampled"]``: the positions as sampled)."""
        kin["sampled"] = kin["p"]
        if self._sample_times is not None:
            age = np.clip(self._step_time - self._sample_times, 0.0, MAX_SAMPLE_AGE_S)
            kin["p"] = kin["p"] + age[:, None] * kin["v"]
            kin["yaw"] = kin["yaw"] + age * kin["yaw_rate"]
        return kin

    def _sample_steps(self, count: int) -> tuple[np.ndarray, np.ndarray | None]:
        """The time [s] each row's finite difference is taken over, and the rows whose sample
        is the one of the last step (None: none, as in lockstep)."""
        stamps, prev = self._sample_times, self._prev_stamps
        if stamps is None or prev is None or len(prev) != count:
            if self._period_steps is None or len(self._period_steps) != count:
                self._period_steps = np.full(count, self.dt)  # read only, by the kernels
            return self._period_steps, None
        steps = stamps - prev
        unchanged = steps <= 0.0
        return np.maximum(steps, MIN_SAMPLE_STEP_FRACTION * self.dt), unchanged

    def _keep_unchanged(self, kin: dict, unchanged: np.ndarray | None) -> dict:
        """Rows whose sample has not changed keep the last step's acceleration estimates."""
        if unchanged is not None and unchanged.any() and self._prev_accel is not None:
            kin["a"][unchanged] = self._prev_accel[unchanged]
            kin["yaw_accel"][unchanged] = self._prev_yaw_accel[unchanged]
        return kin

    def _compute_rows(self, t: float, kin: dict) -> Setpoint:
        """The loop of :meth:`compute` over all followers in :func:`kernels.formation_rows`;
        the l-l targets (with their finite-difference memory) are formed here first."""
        count = len(self.followers)
        out = Setpoint(
            t,
            np.empty((count, 3)),
            np.empty((count, 3)),
            np.empty((count, 3)),
            np.empty(count),
            np.empty(count),
        )
        table = self._table(self.formation)
        rows = self._blend_rows
        for row, m in table.ll_rows:
            self._given[row] = _packed_target(self._target(self.formation, m, kin, t))
        for row, m, old in rows.from_ll:
            blending = rows.kind[row] == kernels.FROM_GIVEN
            if blending and not (t - rows.start[row]) / rows.duration[row] >= 1.0:
                rows.given[row] = _packed_target(self._target(old, m, kin, t))
        g = self.gains.smc
        ended = kernels.formation_rows(
            t,
            self._rows,
            table.kind,
            table.parent,
            table.offset,
            self._given,
            rows.kind,
            rows.parent,
            rows.offset,
            rows.given,
            rows.point,
            rows.velocity,
            rows.start,
            rows.duration,
            rows.climb,
            kin["p"],
            kin["v"],
            kin["a"],
            kin["yaw"],
            kin["yaw_rate"],
            kin["yaw_accel"],
            g.slope,
            g.switching_gain,
            g.boundary_layer,
            out.position,
            out.velocity,
            out.acceleration,
            out.yaw,
            out.yaw_rate,
            self.last_targets,
        )
        if ended:
            for row, m in enumerate(self.followers):
                if rows.kind[row] == kernels.NO_BLEND:
                    self.blends.pop(m, None)
        return out

    def _separate(self, sp: Setpoint, positions: np.ndarray) -> None:
        """Safety layer: no commanded position closer than the minimum separation to another
        UAV's current position; no commanded velocity or acceleration toward it there."""
        sep = self.gains.command_separation_m
        flown = self._table(self.formation).flown_set
        for row, m in enumerate(self.followers):
            if m not in flown:
                continue
            for _ in range(2):
                for j in range(positions.shape[0]):
                    if j == m:
                        continue
                    r = sp.position[row] - positions[j]
                    dist = float(np.linalg.norm(r))
                    if dist >= sep:
                        continue
                    if dist < 1e-9:
                        r = positions[m] - positions[j]
                        dist = float(np.linalg.norm(r)) or 1.0
                        if not np.any(r):
                            r = np.array([1.0, 0.0, 0.0])
                    unit = r / dist
                    sp.position[row] = positions[j] + unit * sep
                    for vec in (sp.velocity, sp.acceleration):
                        toward = float(vec[row] @ unit)
                        if toward < 0.0:
                            vec[row] = vec[row] - toward * unit

    def _pass_over_gone(self, sp: Setpoint, positions: np.ndarray) -> np.ndarray:
        """Safety layer, first part: each flown command near a UAV that has left the team is
        lifted over it (:func:`_pass_over`); the positions the radial push (:meth:`_separate`)
        then keeps commands from, those UAVs left out (moved ``FAR_M`` away).

        A UAV that left the team stays where it was last heard (held, landing, or fallen), and
        the team's slots sweep past that point. Pushed straight out from it, a command that
        passes through it flips from behind to in front (no map of a ball onto its surface is
        continuous), and a follower flew through the gap, 0.29 m from the point with 0.5 m of
        minimum separation. Lifted over it, the command rises and comes down again smoothly,
        and over is where a UAV coming down is not."""
        table = self._table(self.formation)
        gone = table.gone
        if gone.size == 0:
            return positions
        sep = self.gains.command_separation_m
        flown = table.flown_set
        for row, m in enumerate(self.followers):
            if m in flown:
                for j in gone:
                    _pass_over(sp, row, positions[j], sep)
        others = positions.copy()
        others[gone] = FAR_M
        return others

    def _separate_compiled(self, sp: Setpoint, positions: np.ndarray) -> None:
        """:meth:`_separate` by :func:`kernels.separate_rows`."""
        kernels.separate_rows(
            sp.position,
            sp.velocity,
            sp.acceleration,
            self._rows,
            self._table(self.formation).flown_rows,
            positions,
            self.gains.command_separation_m,
        )


FAR_M = 1e12
"""Where the radial push of the safety layer sees a UAV that has left the team [m]: out of
reach (it is passed over instead, :func:`_pass_over`)."""


def _pass_over(sp: Setpoint, row: int, gone_position: np.ndarray, sep: float) -> None:
    """Lift the command of ``sp`` row ``row`` over a UAV that left the team, at
    ``gone_position`` [m]: ``sep`` [m] above it within ``sep`` of it horizontally, blended
    smoothly (cosine) to no lift at ``2 sep``, and to no lift for commands from ``sep`` to
    ``2 sep`` below it; continuous everywhere, and never within ``sep`` of it. The vertical
    velocity follows the lift as the command moves; the vertical acceleration is scaled down
    with the part of the command that is kept."""
    r = sp.position[row] - gone_position
    h = math.hypot(r[0], r[1])
    lift = sep - r[2]
    if h >= 2.0 * sep or lift <= 0.0 or r[2] <= -2.0 * sep:
        return
    if h <= sep:
        across, d_across = 1.0, 0.0
    else:
        phase = math.pi * (h - sep) / sep
        across, d_across = 0.5 * (1.0 + math.cos(phase)), -0.5 * math.pi / sep * math.sin(phase)
    below = 1.0 if r[2] >= -sep else 0.5 * (1.0 + math.cos(math.pi * (-sep - r[2]) / sep))
    weight = across * below
    h_rate = (r[0] * sp.velocity[row, 0] + r[1] * sp.velocity[row, 1]) / h if h > 0.0 else 0.0
    sp.position[row, 2] += weight * lift
    sp.velocity[row, 2] = (1.0 - weight) * sp.velocity[row, 2] + below * d_across * h_rate * lift
    sp.acceleration[row, 2] *= 1.0 - weight
