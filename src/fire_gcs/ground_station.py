"""The ground station's mission logic (section 4.3): phases, the leader's path, formations.

Phases, as the source's scenario runs them:

1. **search** — the team sweeps the area in triangular formation along a planned lawn-mower path
   (Assumption 2);
2. **detection** — a sensor sees fire: the alarm goes to the leader and the ground station, which
   predicts the front with the fire model, plans the leader's orbit around the predicted
   perimeter at a safety offset and altitude, and sends the in-line formation (followers at
   1 m / 180° and 4 m / 180°, appendix B.3);
3. **confirmation** — the team flies the perimeter until a second, different sensor sees the fire
   (Assumption 3). An alarm no other sensor confirms within the window is rejected and the
   team resumes the search where it left it;
4. **observation** — the team keeps circling the growing front; every ``replan_period_s`` the
   orbit is re-planned around the newly predicted front when it has moved more than
   ``replan_drift_m``;
5. **fighting** — from ``fighting_after_s`` past confirmation, once the leader's orbit comes up
   to the head, the leader switches to the orbit of :meth:`fighting_front`, which runs straight
   across the head over burning ground; the team, in file, releases suppressant: every UAV
   over the front slows the front's vertices under its footprint for ``suppression_s``. When
   the last follower has crossed, the team is back on the orbit, observing.

In simulation the ground station also hosts the world's fire (a :class:`FireFront` started at the
mission's ignition) and the team's sensors (:class:`DetectionModel`); its own prediction is that
front advanced by the planning look-ahead with the model's rates (perfect knowledge of the
rates; the front it starts from is what its sensors map, here the simulated truth).

``tick(t, positions, leader, active, speed_factor)`` runs once per planner tick and returns
what the ground station publishes. After a fault (section 4.4) the FTCC supervisor tells it who
leads (paths start from that UAV), who is still in the team (a UAV that has left senses nothing)
and how fast the team can fly: paths are planned at ``speed_factor`` of the mission's speeds,
and a change of speed re-times the path being flown from the leader's position on.
Pure numpy; imports neither rclpy nor messages.
"""

from __future__ import annotations

import operator
from dataclasses import dataclass, field

import numpy as np

from fire_gcs.detection import DetectionModel, SensorSpec
from fire_gcs.fire_model import (
    FireFront,
    SpreadRates,
    edge_lengths,
    ellipse_front,
    support,
    wind_axes,
)
from fire_gcs.planning import (
    clip_half_plane,
    lawnmower,
    orbit_ring,
    perimeter_path,
    ramp_times,
    rounded_polyline,
)
from formation_controller.graph import Formation

SEARCH, DETECTION, CONFIRMATION, OBSERVATION, FIGHTING = (
    "search",
    "detection",
    "confirmation",
    "observation",
    "fighting",
)
PHASES = (SEARCH, DETECTION, CONFIRMATION, OBSERVATION, FIGHTING)


@dataclass(frozen=True)
class FireMissionConfig:
    """Everything the ground station needs to run the fire mission (SI units)."""

    area_min: tuple[float, float]
    area_max: tuple[float, float]
    ignition: tuple[float, float]
    ignition_time_s: float
    rates: SpreadRates
    formations: dict[str, Formation]
    """Formations by phase name: at least ``search`` and ``detection``; ``fighting`` optional."""
    sensors: tuple[SensorSpec, ...]
    search_altitude_m: float = 6.0
    search_speed_m_s: float = 1.5
    swath_m: float = 12.0
    perimeter_offset_m: float = 2.0
    perimeter_altitude_m: float = 6.0
    perimeter_speed_m_s: float = 1.0
    lookahead_s: float = 30.0
    replan_period_s: float = 10.0
    replan_drift_m: float = 0.5
    """Re-plan the orbit when the predicted one has moved this far from the flown one [m]."""
    fighting_after_s: float | None = None
    suppression_s: float = 120.0
    suppression_factor: float = 0.2
    seed: int = 0
    confirmation_window_s: float = 300.0
    fire_step_s: float = 0.1


@dataclass
class GroundStationOutput:
    """What one tick publishes: the formation in force, the leader's path (times, points),
    events of this tick, the fire front and this tick's detections."""

    formation: Formation
    path_times: np.ndarray
    path_points: np.ndarray
    events: list[dict] = field(default_factory=list)
    front: np.ndarray | None = None
    detections: list = field(default_factory=list)
    path_version: int = 0


class FireGroundStation:
    TAKE_OFF_S = 12.0
    """The leader holds the sweep's first point this long [s]: the team climbs and forms up."""
    ACCELERATION_M_S2 = 0.5
    """The leader speeds up from rest and slows to a stop at this rate [m/s²]."""

    def __init__(self, config: FireMissionConfig, start_positions: np.ndarray):
        self.cfg = config
        self.phase = SEARCH
        self.front: FireFront | None = None
        self._downwind_of = self._downwind_vector = None  # (see _downwind)
        self._prediction: tuple | None = None  # (see predicted_front)
        self._ring_length: tuple = (None, 0.0)  # (ring, its length [m]; see _lap_s)
        self.detection = DetectionModel(
            list(config.sensors),
            seed=config.seed,
            confirmation_window_s=config.confirmation_window_s,
        )
        lead = np.asarray(start_positions[0], dtype=float)
        sweep = lawnmower(
            config.area_min, config.area_max, config.swath_m, config.search_altitude_m
        )
        climb = np.array([[lead[0], lead[1], config.search_altitude_m]])
        self.search_points = rounded_polyline(np.vstack([climb, sweep]), 0.5 * config.swath_m)
        self.path_times, self.path_points = self._timed(
            self.search_points, self.TAKE_OFF_S, config.search_speed_m_s
        )
        self.path_version = 0
        self.formation = config.formations[SEARCH]
        self.phase_times: dict[str, float] = {}
        self._last_replan = -np.inf
        self._search_resume_index = 0
        self._formation_version = 0
        self.releases = 0
        self.suppressed_vertices = 0
        self.clockwise = False
        """Direction of the perimeter orbit (chosen at detection)."""
        self.pass_end_s: float | None = None
        """When the leader reaches the end of the head pass [s]."""
        self.speed_factor = 1.0
        """Fraction of the mission's speeds the team flies at (set by the FTCC supervisor)."""

    # -- helpers --------------------------------------------------------------------------------
    @staticmethod
    def _timed(points: np.ndarray, t0: float, speed: float, from_rest: bool = True):
        """Times of ``points`` flown from ``t0`` at ``speed``; ``from_rest``: accelerating
        from standstill at ``ACCELERATION_M_S2`` (the reference holds the first point before
        ``t0``), else already at cruise speed. Both stop at the end."""
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
        return t0 + ramp_times(arc, speed, FireGroundStation.ACCELERATION_M_S2, from_rest), points

    def _set_formation(self, name: str) -> None:
        base = self.cfg.formations[name]
        self._formation_version += 1
        self.formation = Formation(base.graph, base.slots, self._formation_version)

    def _set_path(self, times: np.ndarray, points: np.ndarray) -> None:
        self.path_times, self.path_points = times, points
        self.path_version += 1

    def _enter(self, phase: str, t: float, events: list, message: str, **values) -> None:
        self.phase = phase
        self.phase_times[phase] = t
        events.append({"kind": f"phase.{phase}", "t_s": t, "message": message, **values})

    def _lit_front(self, t: float) -> FireFront:
        """The world's fire at ``t`` [s], lit at ``ignition_time_s`` (which may be before the
        mission starts): with constant rates the exact eq (17) ellipse of its age, otherwise a
        small circle advanced over its age."""
        cfg = self.cfg
        age = t - cfg.ignition_time_s
        ignition = np.asarray(cfg.ignition, dtype=float)
        if isinstance(cfg.rates, SpreadRates):
            age = max(age, 0.5 / cfg.rates.a)  # at least the 0.5 m starting radius
            front = FireFront(
                ellipse_front(ignition, cfg.rates, age, 120), cfg.rates, max_spacing_m=1.5
            )
        else:
            front = FireFront.from_ignition(
                ignition, cfg.rates, radius_m=0.5, vertices=120, max_spacing_m=1.5
            )
            front.t = cfg.ignition_time_s
            front.advance(age, max(cfg.fire_step_s, 1.0))
        front.t = t
        return front

    def __getstate__(self) -> dict:
        # Caches are not state: a checkpoint (fire_gcs.node) leaves them out (the kept
        # prediction was a sixth of its bytes); they are rebuilt when next asked for.
        state = self.__dict__.copy()
        state["_prediction"] = None
        state["_ring_length"] = (None, 0.0)
        state["_downwind_of"] = state["_downwind_vector"] = None
        return state

    def predicted_front(self, horizon_s: float) -> np.ndarray:
        """The front advanced ``horizon_s`` ahead with the model (a copy; the world is not
        touched). The last prediction is kept while the front stays as it was: a drift check
        that finds the orbit moved re-plans it from the same prediction (50 model steps, 4 ms).
        The front's points, rates and releases are replaced, never changed in place, when it
        moves, so the objects themselves tell."""
        front = self.front
        state = (front.points, front.rates, front.suppression)
        key = (front.t, float(horizon_s), self.cfg.fire_step_s)
        kept = self._prediction
        if kept is not None and kept[1] == key and all(map(operator.is_, kept[0], state)):
            return kept[2].copy()
        ahead = FireFront(front.points.copy(), front.rates, front.max_spacing_m, front.t)
        ahead.suppression = list(front.suppression)
        ahead.advance(horizon_s, max(self.cfg.fire_step_s, horizon_s / 50.0))
        self._prediction = (state, key, ahead.points)
        return ahead.points.copy()

    def _orbit(self, t: float, start_xy: np.ndarray, laps: float = 3.0):
        """(times, points) from ``start_xy`` at ``t`` onto the orbit of the predicted front."""
        front = self.predicted_front(self.cfg.lookahead_s)
        self._ring = orbit_ring(front, self.cfg.perimeter_offset_m)
        return perimeter_path(
            front,
            self.cfg.perimeter_offset_m,
            self.cfg.perimeter_altitude_m,
            self.cfg.perimeter_speed_m_s * self.speed_factor,
            start_xy,
            t,
            laps=laps,
            spacing_m=0.5,
            clockwise=self.clockwise,
        )

    def heading_at(self, t: float) -> np.ndarray:
        """Unit direction [x, y] of the leader's current path at time ``t``."""
        i = int(np.clip(np.searchsorted(self.path_times, t), 1, len(self.path_times) - 1))
        for j in list(range(i, len(self.path_times))) + list(range(i - 1, 0, -1)):
            d = self.path_points[j, :2] - self.path_points[j - 1, :2]
            if np.linalg.norm(d) > 1e-9:
                return d / np.linalg.norm(d)
        return np.array([1.0, 0.0])

    def _choose_direction(self, t: float, leader_xy: np.ndarray) -> None:
        """Orbit the way the leader is already turning: clockwise when the fire lies on its
        right, so the team joins the orbit without reversing (and swinging the in-line
        formation round)."""
        heading = self.heading_at(t)
        to_fire = np.mean(self.front.points, axis=0) - leader_xy
        self.clockwise = bool(heading[0] * to_fire[1] - heading[1] * to_fire[0] < 0)

    def _plan_orbit(self, t: float, leader_xy: np.ndarray) -> None:
        self._set_path(*self._orbit(t, leader_xy))
        self._last_replan = t

    def _trail_s(self) -> float:
        """Time [s] the last follower of the fighting formation flies behind the leader."""
        fighting = self.cfg.formations[FIGHTING]
        slots = fighting.slots
        reach = float(np.max(np.linalg.norm(slots[:, :2] - slots[fighting.leader, :2], axis=1)))
        return reach / (self.cfg.perimeter_speed_m_s * self.speed_factor) + 1.0

    def _orbit_drift(self) -> float:
        """How far [m] the predicted orbit has moved from the one being flown (support
        functions compared over all directions): re-plan only when it matters, since every
        re-plan is a join the followers must absorb."""
        ring = orbit_ring(self.predicted_front(self.cfg.lookahead_s), self.cfg.perimeter_offset_m)
        phi = np.linspace(0.0, 2 * np.pi, 72, endpoint=False)
        dirs = np.stack([np.cos(phi), np.sin(phi)], 1)
        return float(np.max(np.abs(support(ring, dirs) - support(self._ring, dirs))))

    HEAD_INSET_M = 1.0
    """The fighting orbit crosses the head this far upwind of the head's most downwind point,
    over burning ground [m]."""
    PASS_LEAD_S = 12.0
    """Fighting starts when the leader's orbit reaches the head this soon [s] (the new path's
    hand-over takes ``PATH_BLEND_S`` of it)."""

    def _downwind(self) -> np.ndarray:
        """The world unit vector downwind (kept while the front's rates stay: wind_axes took
        19 µs a call, on every tick of the observation phase)."""
        rates = self.front.rates
        if self._downwind_of is not rates:
            theta = rates.theta if isinstance(rates, SpreadRates) else 0.0
            self._downwind_vector, self._downwind_of = wind_axes(theta)[1], rates
        return self._downwind_vector

    def fighting_front(self) -> np.ndarray:
        """The current front with its head cut off across the wind, ``perimeter_offset_m +
        HEAD_INSET_M`` upwind of the head: the orbit around it (at the usual offset) keeps its
        distance along the flanks and runs straight across the head, the team in file over the
        burning edge, entering from the orbit and leaving onto it without turning back."""
        ey = self._downwind()
        along = self.front.points @ ey
        limit = float(np.max(along)) - self.cfg.perimeter_offset_m - self.HEAD_INSET_M
        return clip_half_plane(self.front.points, ey, limit)

    def _time_at_head(self, t: float, leader_xy: np.ndarray) -> float | None:
        """When the leader's current path next passes the head (its most downwind point
        within one lap ahead) [s], or None."""
        here = int(np.argmin(np.linalg.norm(self.path_points[:, :2] - leader_xy, axis=1)))
        ahead_t, ahead_p = self.path_times[here:], self.path_points[here:, :2]
        lap = ahead_t <= t + 1.5 * self._lap_s()
        if np.count_nonzero(lap) < 2:
            return None
        i = int(np.argmax(ahead_p[lap] @ self._downwind()))
        return float(ahead_t[lap][i])

    def _lap_s(self) -> float:
        """Time [s] of one lap of the orbit flown (its length kept while the ring stays: the
        observation phase asks on every tick)."""
        if self._ring_length[0] is not self._ring:
            self._ring_length = (self._ring, float(np.sum(edge_lengths(self._ring))))
        return self._ring_length[1] / (self.cfg.perimeter_speed_m_s * self.speed_factor)

    def _pass_due(self, t: float, leader_xy: np.ndarray) -> bool:
        at_head = self._time_at_head(t, leader_xy)
        return at_head is not None and 0.0 < at_head - t <= self.PASS_LEAD_S

    def _plan_head_pass(self, t: float, leader_xy: np.ndarray) -> None:
        """Switch the leader to the orbit of :meth:`fighting_front`; the pass ends when the
        last follower has crossed the head."""
        times, points = perimeter_path(
            self.fighting_front(),
            self.cfg.perimeter_offset_m,
            self.cfg.perimeter_altitude_m,
            self.cfg.perimeter_speed_m_s * self.speed_factor,
            leader_xy,
            t,
            laps=2.0,
            spacing_m=0.5,
            clockwise=self.clockwise,
        )
        self._set_path(times, points)
        along = points[:, :2] @ self._downwind()
        top = (along >= np.max(along) - 0.05) & (times > t)
        self.pass_end_s = float(times[np.flatnonzero(top)[0]]) if top.any() else t
        # The straight part runs on from the first top point while it stays on top.
        for k in range(np.flatnonzero(top)[0] if top.any() else len(times), len(times)):
            if not top[k]:
                break
            self.pass_end_s = float(times[k])
        self._last_replan = t

    def _retime(self, t: float, leader: np.ndarray) -> None:
        """Fly the rest of the current path at the phase's speed x :attr:`speed_factor`, from
        the leader's position on."""
        ahead = self.path_times > t
        if np.count_nonzero(ahead) < 2:
            return
        base = self.cfg.search_speed_m_s if self.phase == SEARCH else self.cfg.perimeter_speed_m_s
        start = np.array([[leader[0], leader[1], self.path_points[ahead][0, 2]]])
        points = np.vstack([start, self.path_points[ahead]])
        self._set_path(*self._timed(points, t, base * self.speed_factor, from_rest=False))

    # -- one tick -------------------------------------------------------------------------------
    def tick(
        self,
        t: float,
        positions: np.ndarray,
        leader: int = 0,
        active: np.ndarray | None = None,
        speed_factor: float = 1.0,
    ) -> GroundStationOutput:
        cfg, events = self.cfg, []
        if not self.phase_times:  # the first tick: the mission starts with the search
            self._enter(SEARCH, t, events, "sweeping the coverage area")
        positions = np.asarray(positions, dtype=float)
        if active is not None and not np.all(active):
            positions = positions.copy()
            positions[~np.asarray(active, dtype=bool), 2] = 0.0  # its sensor is out
        if speed_factor != self.speed_factor:
            self.speed_factor = speed_factor
            if self.phase != FIGHTING and t >= self.TAKE_OFF_S:
                self._retime(t, positions[leader])
                events.append(
                    {
                        "kind": "plan.speed",
                        "t_s": t,
                        "message": f"team slowed to {speed_factor:.0%} of its speed",
                        "speed_factor": speed_factor,
                    }
                )
        if self.front is None and t >= cfg.ignition_time_s:
            self.front = self._lit_front(t)
            events.append(
                {
                    "kind": "fire.ignition",
                    "t_s": t,
                    "message": f"lit {t - cfg.ignition_time_s:g} s ago",
                    "x": float(cfg.ignition[0]),
                    "y": float(cfg.ignition[1]),
                    "age_s": float(t - cfg.ignition_time_s),
                }
            )
        if self.front is not None:
            while self.front.t < t - 1e-9:
                self.front.step(min(cfg.fire_step_s, t - self.front.t))
        pending_before = list(self.detection.pending)
        confirmed_before = self.detection.confirmed
        detections = self.detection.look(
            t,
            positions,
            None if self.front is None else self.front.points,
            None if self.front is None else self.front.contains,
        )
        for alarm in self.detection.pending:
            if alarm not in pending_before:
                events.append(
                    {
                        "kind": "fire.alarm",
                        "t_s": t,
                        "uav": alarm.uav,
                        "message": f"uav{alarm.uav} sees fire",
                        "x": alarm.position[0],
                        "y": alarm.position[1],
                        "genuine": alarm.genuine,
                    }
                )
        if self.detection.confirmed and not confirmed_before:
            c = self.detection.confirmation
            events.append(
                {
                    "kind": "fire.confirmed",
                    "t_s": t,
                    "uav": c.uav,
                    "message": f"uav{c.uav} confirms uav{self.detection.alarm.uav}'s alarm",
                    "x": c.position[0],
                    "y": c.position[1],
                }
            )
        leader_xy = np.asarray(positions[leader][:2], dtype=float)

        if self.phase == SEARCH and self.detection.first_alarm is not None:
            alarm = self.detection.first_alarm
            self._enter(DETECTION, t, events, f"alarm from uav{alarm.uav}", uav=alarm.uav)
            self._search_resume_index = int(
                np.argmin(np.linalg.norm(self.search_points[:, :2] - leader_xy, axis=1))
            )
            self._set_formation(DETECTION)
            if self.front is not None:
                self._choose_direction(t, leader_xy)
                self._plan_orbit(t, leader_xy)
            self._enter(CONFIRMATION, t, events, "orbiting the predicted front")
        elif self.phase == CONFIRMATION:
            if self.detection.confirmed:
                conf = self.detection.confirmation
                self._enter(
                    OBSERVATION,
                    t,
                    events,
                    f"confirmed by uav{conf.uav}",
                    uav=conf.uav,
                    alarm_uav=self.detection.alarm.uav,
                )
            elif self.detection.first_alarm is None:  # rejected: resume the search
                self._enter(SEARCH, t, events, "alarm rejected: no second sensor agreed")
                self._set_formation(SEARCH)
                remaining = self.search_points[self._search_resume_index + 1 :]
                self._set_path(
                    *self._timed(
                        np.vstack([[[*leader_xy, cfg.search_altitude_m]], remaining]),
                        t,
                        cfg.search_speed_m_s * self.speed_factor,
                        from_rest=False,
                    )
                )
        elif self.phase == OBSERVATION and self.front is not None:
            # (Without a fire to orbit, e.g. two agreeing false alarms before ignition, the
            # team holds the path it has.)
            fight_at = (
                None
                if cfg.fighting_after_s is None
                else self.phase_times[OBSERVATION] + cfg.fighting_after_s
            )
            if (
                fight_at is not None
                and t >= fight_at
                and FIGHTING in cfg.formations
                and FIGHTING not in self.phase_times
                and self._pass_due(t, leader_xy)
            ):
                self._enter(FIGHTING, t, events, "suppressing the head of the fire")
                self._set_formation(FIGHTING)
                self._plan_head_pass(t, leader_xy)
            elif t - self._last_replan >= cfg.replan_period_s:
                drift = self._orbit_drift()
                self._last_replan = t
                remaining = self.path_times[-1] - t
                if drift > cfg.replan_drift_m or remaining < cfg.replan_period_s * 2:
                    self._plan_orbit(t, leader_xy)
                    events.append(
                        {
                            "kind": "plan.orbit",
                            "t_s": t,
                            "message": "orbit re-planned",
                            "drift_m": drift,
                        }
                    )
        elif self.phase == FIGHTING:
            for uav, p in enumerate(positions):
                radius = cfg.sensors[uav].footprint_radius(p[2])
                if radius > 0:
                    hit = self.front.suppress(
                        p[:2], radius, t + cfg.suppression_s, cfg.suppression_factor
                    )
                    self.suppressed_vertices += hit
                    self.releases += int(hit > 0)
            if t >= self.pass_end_s + self._trail_s():
                events.append(
                    {
                        "kind": "fire.suppression",
                        "t_s": t,
                        "message": f"{self.releases} releases over the front",
                        "releases": self.releases,
                        "vertices_hit": self.suppressed_vertices,
                    }
                )
                self._enter(OBSERVATION, t, events, "suppression done, observing")
                self._set_formation(DETECTION)
                self._plan_orbit(t, leader_xy)

        return GroundStationOutput(
            formation=self.formation,
            path_times=self.path_times,
            path_points=self.path_points,
            events=events,
            front=None if self.front is None else self.front.points.copy(),
            detections=detections,
            path_version=self.path_version,
        )
