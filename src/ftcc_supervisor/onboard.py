"""The fault-tolerant flight of one UAV, on board (section 4.4, the UAV's own part).

:class:`FaultTolerantController` wraps the UAV's LQR + SMC controller with its fault detection
and diagnosis (:class:`~ftcc_supervisor.fdd.RotorFaultEstimator`) and a small mode machine:

* ``nominal`` — no rotor flagged.
* ``degraded`` — a rotor is flagged with γ̂ below :func:`landing_fault_factor`: the allocation
  knows the rotor's remaining effectiveness ``e = 1 - γ̂`` and asks it for ``F_i / e``
  (clipped to F_max), so the rotors produce what the cascade wants; the UAV stays in formation.
* ``landing`` — γ̂ of a rotor reaches :func:`landing_fault_factor`: the rotor can no longer
  carry its quarter of the weight with a control margin, ``(1 - γ) F_max < (1 + margin) m g /
  4``, and the UAV cannot finish the mission. It ignores its setpoint and descends vertically
  from where it is at ``descent_speed_m_s`` to the ground (the team flies at altitude, so
  straight down is away from it), then stops its motors (``landed``).
* ``terminated`` — the attitude is lost (roll or pitch beyond ``attitude_lost_rad`` after a
  fault): flight termination, motors off, as PX4 and ArduPilot do. With a rotor dead this is
  what happens: in eq (1) the partner rotor's torque can be removed but not reversed, so the
  pitch (or roll) rate built up before detection cannot be stopped. Cutting the motors makes
  the vehicle fall straight down instead of thrusting sideways into the team.

``fault_factor`` is γ_j of eq (21) as the UAV reports it on ``/uavN/fault``: the largest γ̂ of
its flagged rotors (0 while none is flagged). Vectorised over vehicles; no ROS.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ftcc_supervisor.fdd import FddSettings, RotorFaultEstimator
from quad_dynamics.model import inputs_from_rotor_forces, rotor_forces_from_inputs
from swarm_interfaces.airframe import Airframe, AirframeArrays
from swarm_interfaces.state import Odometry, Setpoint

NOMINAL, DEGRADED, LANDING, LANDED, TERMINATED = (
    "nominal",
    "degraded",
    "landing",
    "landed",
    "terminated",
)
MODES = (NOMINAL, DEGRADED, LANDING, LANDED, TERMINATED)
MOTORS_OFF = (LANDED, TERMINATED)


CONTROL_MARGIN = 0.15
"""Thrust a rotor must have above its share of the hover thrust to keep controlling the
attitude [-] (at γ = 0.5 the default rotor has 2 % left and its UAV wobbles by 0.3 m)."""


def landing_fault_factor(airframe: Airframe, margin: float = CONTROL_MARGIN) -> float:
    """γ from which a rotor can no longer carry its quarter of the weight with ``margin`` to
    spare: ``1 - (1 + margin) m g / (4 F_max)`` [-] (0.436 for the default airframe). At or
    above it the UAV lands."""
    share = airframe.mass_kg * airframe.gravity_m_s2 / 4.0
    return 1.0 - (1.0 + margin) * share / airframe.rotor_thrust_max_n


@dataclass(frozen=True)
class OnboardSettings:
    """Settings of the on-board fault handling.

    Attributes
    ----------
    fdd : the estimator's settings.
    descent_speed_m_s : vertical speed of a landing [m/s].
    attitude_lost_rad : roll or pitch beyond which a faulty UAV terminates its flight [rad].
    touchdown_m : altitude under which a landing UAV counts as down [m].
    min_effectiveness : the allocation never divides by less than this [-].
    """

    fdd: FddSettings = field(default_factory=FddSettings)
    descent_speed_m_s: float = 1.0
    attitude_lost_rad: float = 1.0
    touchdown_m: float = 0.05
    min_effectiveness: float = 0.1


class FaultTolerantController:
    """A controller for N vehicles with on-board fault detection, compensation and landing.

    ``compute(odometry, setpoint)`` has the controller's signature; :attr:`events` collects
    ``(t, vehicle, kind, message, values)`` of mode changes and detections (drained by the
    caller with :meth:`take_events`).
    """

    def __init__(
        self,
        controller,
        airframes: list[Airframe],
        control_period_s: float,
        settings: OnboardSettings | None = None,
    ):
        self.controller = controller
        self.settings = settings or OnboardSettings()
        self.params = AirframeArrays(list(airframes))
        self.fdd = RotorFaultEstimator(list(airframes), control_period_s, self.settings.fdd)
        n = len(airframes)
        self.landing_gamma = np.array([landing_fault_factor(a) for a in airframes])
        self.mode = [NOMINAL] * n
        self._nominal = np.ones(n, dtype=bool)
        self._all_nominal = True
        self._motors_off = np.zeros(n, dtype=bool)
        """Masks kept with :attr:`mode` (a step touches only the UAVs that are not nominal)."""
        self.landing_start = np.full((n, 4), np.nan)
        """Where and when each landing started: x, y, z [m], t [s]."""
        self.events: list[tuple] = []
        self._last_cmd: np.ndarray | None = None

    @property
    def count(self) -> int:
        return len(self.mode)

    @property
    def fault_factor(self) -> np.ndarray:
        """γ_j of eq (21) per vehicle: the largest γ̂ of its flagged rotors, else 0."""
        return np.max(np.where(self.fdd.faulty, self.fdd.gamma, 0.0), axis=1)

    def take_events(self) -> list[tuple]:
        out, self.events = self.events, []
        return out

    # -- modes ----------------------------------------------------------------------------------
    def _set_mode(self, i: int, mode: str, t: float, message: str, **values) -> None:
        self.mode[i] = mode
        self._nominal[i] = mode == NOMINAL
        self._all_nominal = bool(self._nominal.all())
        self._motors_off[i] = mode in MOTORS_OFF
        self.events.append((t, i, f"fault.{mode}", message, values))

    def _update_modes(self, odom: Odometry, newly_flagged: np.ndarray) -> None:
        if self._all_nominal and not np.count_nonzero(self.fdd.faulty):
            # No rotor flagged (so none newly) and γ_j = 0 everywhere: nothing to do. (Tests
            # of small masks that run every step count: 0.3 µs against ndarray.any's 1.3 µs.)
            return
        t = odom.stamp
        gamma_j = self.fault_factor
        # A nominal UAV with nothing flagged and γ_j = 0 has no transition to make: only the
        # others are visited.
        visit = np.flatnonzero(~self._nominal | (gamma_j > 0.0) | newly_flagged.any(axis=1))
        if not len(visit):
            return
        tilt = np.max(np.abs(odom.euler()[:, :2]), axis=1)
        for i in visit:
            for rotor in np.flatnonzero(newly_flagged[i]):
                self.events.append(
                    (
                        t,
                        i,
                        "fault.detected",
                        f"rotor {rotor + 1} at gamma {self.fdd.gamma[i, rotor]:.2f}",
                        {"rotor": int(rotor + 1), "gamma": float(self.fdd.gamma[i, rotor])},
                    )
                )
            mode = self.mode[i]
            if mode in MOTORS_OFF:
                continue
            if mode != NOMINAL and tilt[i] > self.settings.attitude_lost_rad:
                self._set_mode(i, TERMINATED, t, f"attitude lost ({tilt[i]:.2f} rad): motors off")
            elif mode in (NOMINAL, DEGRADED) and gamma_j[i] >= self.landing_gamma[i]:
                self.landing_start[i] = [*odom.position[i], t]
                self._set_mode(
                    i,
                    LANDING,
                    t,
                    f"gamma {gamma_j[i]:.2f}: cannot finish, landing",
                    gamma=float(gamma_j[i]),
                )
            elif mode == NOMINAL and gamma_j[i] > 0.0:
                self._set_mode(
                    i,
                    DEGRADED,
                    t,
                    f"gamma {gamma_j[i]:.2f}: compensating",
                    gamma=float(gamma_j[i]),
                )
            elif mode == LANDING and odom.position[i, 2] < self.settings.touchdown_m:
                self._set_mode(i, LANDED, t, "on the ground: motors off")

    def _landing_setpoints(self, setpoint: Setpoint) -> Setpoint:
        if self._all_nominal:
            return setpoint
        rows = [i for i, m in enumerate(self.mode) if m == LANDING]
        if not rows:
            return setpoint
        sp = Setpoint(
            setpoint.stamp,
            setpoint.position.copy(),
            setpoint.velocity.copy(),
            setpoint.acceleration.copy(),
            setpoint.yaw.copy(),
            setpoint.yaw_rate.copy(),
        )
        v = self.settings.descent_speed_m_s
        for i in rows:
            x, y, z, t0 = self.landing_start[i]
            # Aim a little below the ground, so the descent does not stall above it.
            height = z - v * (setpoint.stamp - t0)
            sp.position[i] = [x, y, max(height, -0.2)]
            sp.velocity[i] = [0.0, 0.0, -v if height > -0.2 else 0.0]
            sp.acceleration[i] = 0.0
            sp.yaw_rate[i] = 0.0
        return sp

    # -- one step -------------------------------------------------------------------------------
    def compute(self, odometry: Odometry, setpoint: Setpoint) -> np.ndarray:
        flagged_before = self.fdd.faulty.copy()
        if self._last_cmd is not None:
            self.fdd.update(odometry, self._last_cmd)
        self._update_modes(odometry, self.fdd.faulty & ~flagged_before)
        inputs = self.controller.compute(odometry, self._landing_setpoints(setpoint))
        inputs = self.compensate(inputs)
        if not self._all_nominal:
            inputs[self._motors_off] = 0.0
        self._last_cmd = inputs
        return inputs

    def compensate(self, inputs: np.ndarray) -> np.ndarray:
        """Ask each flagged rotor for ``F_i / (1 - γ̂_i)`` (clipped to [0, F_max]) so that it
        produces the force the cascade wants. Only vehicles with a flagged rotor are touched:
        each vehicle's command is its own business, as in its own controller node."""
        if not np.count_nonzero(self.fdd.faulty):
            return inputs
        rows = np.flatnonzero(self.fdd.faulty.any(axis=1))
        p = self.params
        arm, yaw_moment = p.arm_length_m[rows], p.yaw_moment_per_thrust_m[rows]
        forces = rotor_forces_from_inputs(inputs[rows], arm, yaw_moment)
        effectiveness = np.where(
            self.fdd.faulty[rows],
            np.maximum(1.0 - self.fdd.gamma[rows], self.settings.min_effectiveness),
            1.0,
        )
        forces = np.clip(forces / effectiveness, 0.0, p.rotor_thrust_max_n[rows, None])
        inputs = inputs.copy()
        inputs[rows] = inputs_from_rotor_forces(forces, arm, yaw_moment)
        return inputs
