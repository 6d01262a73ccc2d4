"""Fire detection by the UAVs' downward sensors, and alarm confirmation (Assumptions 3 and 4).

Each UAV carries a downward-looking sensor of its own type (Assumption 3: the team's sensors
differ) whose footprint on the ground is a disc of radius ``h·tan(fov/2)`` under the UAV at
altitude h (Assumption 4). A sensor *detects* when burning area lies in its footprint: the
footprint centre is inside the front, or a front vertex is within the footprint. Sensors are
imperfect: a true detection is missed with probability ``miss_probability`` per look, and a
false positive fires with probability ``false_positive_rate`` per look; both drawn from a seeded
generator, so runs are reproducible.

An alarm is *confirmed* only when a second sensor, on a different UAV, detects fire near the
first detection within ``confirmation_window_s`` (a lone hit, true or spurious, stays
unconfirmed): the source's rule that different sensors confirm an alarm.

Pure numpy; imports neither rclpy nor messages.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from swarm_interfaces.lazy import lazy_module

_kernels = lazy_module("fire_gcs.kernels")


@dataclass(frozen=True)
class SensorSpec:
    """A downward fire sensor.

    Attributes
    ----------
    field_of_view_rad : full cone angle [rad].
    miss_probability : chance a look at burning ground reports nothing.
    false_positive_rate : chance a look at unburnt ground reports fire.
    """

    field_of_view_rad: float = np.radians(60.0)
    miss_probability: float = 0.0
    false_positive_rate: float = 0.0

    def footprint_radius(self, altitude_m: float) -> float:
        """Radius of the footprint on the ground [m] (0 on the ground)."""
        return max(0.0, float(altitude_m)) * self._half_angle_tan

    @property
    def _half_angle_tan(self) -> float:
        # tan(FOV/2), kept: every look of every UAV asks (a frozen dataclass, so by hand).
        cached = self.__dict__.get("_tan")
        if cached is None:
            cached = float(np.tan(0.5 * self.field_of_view_rad))
            object.__setattr__(self, "_tan", cached)
        return cached


@dataclass(frozen=True)
class Detection:
    """One sensor report: who saw what, where, when."""

    t_s: float
    uav: int
    position: tuple[float, float]
    """Footprint centre on the ground [m]."""
    genuine: bool
    """True when burning ground really was in the footprint (known to the simulation only)."""


def sees_fire(front_points: np.ndarray, inside, centre: np.ndarray, radius: float) -> bool:
    """True when the disc (centre, radius) overlaps the burning area."""
    if radius <= 0.0 or front_points is None or len(front_points) == 0:
        return False
    if inside(centre[None])[0]:
        return True
    if _kernels.COMPILED:
        nearest = _kernels.min_distance_sq(
            np.ascontiguousarray(front_points, dtype=float), float(centre[0]), float(centre[1])
        )
    else:
        nearest = np.min(np.sum((front_points - centre) ** 2, axis=1))
    return bool(nearest <= radius * radius)


@dataclass
class DetectionModel:
    """The sensors of a team: looks, noise and alarm confirmation.

    Parameters
    ----------
    sensors : one :class:`SensorSpec` per UAV.
    seed : seed of the noise generator.
    confirmation_radius_m : a confirming detection must lie this close to the first [m].
    confirmation_window_s : and come within this time of it [s].
    """

    sensors: list[SensorSpec]
    seed: int = 0
    confirmation_radius_m: float = 30.0
    confirmation_window_s: float = 600.0
    rng: np.random.Generator = field(init=False)
    pending: list[Detection] = field(default_factory=list)
    """Unconfirmed alarms still inside their confirmation window, oldest first."""
    rejected: list[Detection] = field(default_factory=list)
    """Alarms whose window passed with no second sensor agreeing."""
    alarm: Detection | None = None
    """The alarm that was confirmed (None until then)."""
    confirmation: Detection | None = None

    def __post_init__(self):
        self.rng = np.random.default_rng(self.seed)

    def look(
        self, t: float, positions: np.ndarray, front_points: np.ndarray | None, inside
    ) -> list[Detection]:
        """Every sensor looks once; returns this look's detections (the model keeps only the
        alarms it still weighs: a history of every detection grew for the whole run and went
        into every checkpoint of the ground station, 85 kB of its 196 kB at 170 s)."""
        self.expire(t)
        new = []
        for uav, spec in enumerate(self.sensors):
            centre = np.asarray(positions[uav][:2], dtype=float)
            radius = spec.footprint_radius(positions[uav][2])
            truth = (
                radius > 0
                and front_points is not None
                and sees_fire(front_points, inside, centre, radius)
            )
            # Draw both numbers every look so the stream does not depend on the outcome.
            miss, false_positive = self.rng.random(2).tolist()
            if truth and miss >= spec.miss_probability:
                new.append(Detection(t, uav, (float(centre[0]), float(centre[1])), True))
            elif not truth and radius > 0 and false_positive < spec.false_positive_rate:
                new.append(Detection(t, uav, (float(centre[0]), float(centre[1])), False))
        for det in new:
            self._consider(det)
        return new

    def expire(self, t: float) -> list[Detection]:
        """Drop (and return) pending alarms older than the confirmation window."""
        old = [a for a in self.pending if t - a.t_s > self.confirmation_window_s]
        self.pending = [a for a in self.pending if t - a.t_s <= self.confirmation_window_s]
        self.rejected += old
        return old

    def _consider(self, det: Detection) -> None:
        if self.confirmation is not None:
            return
        self.expire(det.t_s)
        for alarm in self.pending:
            near = (
                np.hypot(det.position[0] - alarm.position[0], det.position[1] - alarm.position[1])
                <= self.confirmation_radius_m
            )
            if det.uav != alarm.uav and near:
                self.alarm, self.confirmation = alarm, det
                return
        if not any(
            a.uav == det.uav
            and np.hypot(det.position[0] - a.position[0], det.position[1] - a.position[1])
            <= self.confirmation_radius_m
            for a in self.pending
        ):
            self.pending.append(det)

    @property
    def first_alarm(self) -> Detection | None:
        """The oldest alarm still waiting for confirmation."""
        return self.pending[0] if self.pending else None

    @property
    def confirmed(self) -> bool:
        return self.confirmation is not None
