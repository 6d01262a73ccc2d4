"""The drone adapter's core (pure): the stack's setpoint in, the drone's command out.

Everything here is in the stack's frames (world ENU, body FLU, SI units); the node converts to
and from the drone's frames and messages (:mod:`drone_bridge.messages`).

Command laws, for a setpoint (p_r, v_r, a_r, ψ_r, ψ̇_r) of ``/uavN/setpoint`` and the drone's
odometry (p, v, ψ):

- **velocity**: ``v = v_r + τ a_r + k_p (p_t - p)``, τ the drone's response time [s], k_p the
  position gain [1/s], p_t the setpoint held inside the limits, p the drone's position moved on
  by its velocity for the odometry's age (at most ``MAX_PREDICTION_S``), and the setpoint (p_r,
  v_r) moved on by v_r and a_r for its own age (:meth:`DroneAdapter.extrapolated`; the age from
  its stamp, :class:`SenderClock`); then the geofence and the altitude floor and ceiling as
  velocity barriers (towards a wall at most ``k_p`` times its distance, so the drone stops on it
  and is pushed back from beyond it), the horizontal speed clipped to ``max_speed_m_s`` and the
  vertical to ``max_climb_m_s``. Yaw rate
  ``ψ̇_r + k_ψ (ψ_r - ψ)``.
- **pose**: p_t and ψ_r (the autopilot's own position loop flies it).
- **attitude** (thrust vector): ``a = a_r + k_v (v - v_drone)`` with v the velocity law's
  output, thrust vector ``f = a + g e_z`` tilted at most ``max_tilt``, roll φ and pitch θ of
  the Z-Y-X attitude whose body z axis is along f at heading ψ, thrust ``hover_thrust |f| / g``.

Silence policy (``Silence``): no setpoint from the stack for ``stack_timeout_s``, or no
odometry from the drone for the odometry timeout, and the adapter **holds** (at the last
odometry position; blind, a zero velocity); after ``hold_s`` it **lands** at
``land_speed_m_s`` (blind: open loop, for as long as the last known altitude needs) and then
commands nothing but rest. A silent drone is lost to the team (the node tells the stack,
``uav.lost``); a stack that comes back within the hold takes the drone over again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from drone_bridge.config import BridgeConfig
from drone_bridge.frames import quat_to_matrix, wrap_angle, yaw_of
from swarm_interfaces.state import Odometry

WAITING, FOLLOWING, HOLDING, LANDING, LANDED = (
    "waiting",
    "following",
    "holding",
    "landing",
    "landed",
)
MODES = (WAITING, FOLLOWING, HOLDING, LANDING, LANDED)
MAX_YAW_RATE_RAD_S = math.pi / 2
"""Largest yaw rate the adapter commands [rad/s]."""
LANDED_HEIGHT_M = 0.05
"""Height above the ground (z = 0) under which a slow drone has landed [m]."""
BLIND_LANDING_MARGIN_S = 2.0
"""A blind landing descends this long beyond what the last known altitude needs [s]."""
MAX_PREDICTION_S = 0.2
"""Longest the adapter moves the drone's last odometry on by its velocity [s]."""
MIN_THRUST_FRACTION = 0.3
"""The attitude law never asks for less than this share of the hover thrust in flight."""
CLOCK_DRIFT = 1e-4
"""How fast a sender's clock may drift from this process's [s/s] (quartz: 10-50 ppm)."""
RESEAT_LATE_S, RESEAT_AFTER = 0.1, 20
"""``RESEAT_AFTER`` samples in a row each later than the least delay by ``RESEAT_LATE_S`` [s]
are not late: the sender's clock stepped (a restart on another host), and the least delay is
taken again from them."""


class SenderClock:
    """When a sender's samples were made, on this process's clock: the sample's stamp plus the
    least delay (receipt - stamp) seen so far, the delay of a sample that waited for nothing.

    A process that was not scheduled for a while (stopped, or starved of CPU on a loaded host)
    reads the newest sample only when it runs again: its receipt then says the sample is new,
    and a setpoint moved on from its receipt lagged its slot by the wait (0.15 s at 1.25 m/s:
    0.22 m of formation error in a CI run). The stamp says when it was made; the least delay
    maps the sender's clock onto this one whatever their offset, so another host's clock need
    not be synchronised. The least delay may grow by ``CLOCK_DRIFT`` per second (drift), and is
    taken again when the sender's clock steps (``RESEAT_AFTER``).
    """

    def __init__(self) -> None:
        self.least_delay_s: float | None = None
        self._last_received_s = 0.0
        self._late_run = 0
        self._late_run_least_s = math.inf

    def made_s(self, stamp_s: float, received_s: float) -> float:
        """When the sample stamped ``stamp_s`` [s, sender's clock] and received at
        ``received_s`` [s, this clock] was made [s, this clock]; never after its receipt."""
        delay = received_s - stamp_s
        least = self.least_delay_s
        if least is not None:
            least += CLOCK_DRIFT * max(received_s - self._last_received_s, 0.0)
        self._last_received_s = received_s
        if least is None or delay <= least:
            least = delay
            self._late_run, self._late_run_least_s = 0, math.inf
        elif delay - least > RESEAT_LATE_S:
            self._late_run += 1
            self._late_run_least_s = min(self._late_run_least_s, delay)
            if self._late_run >= RESEAT_AFTER:
                least = self._late_run_least_s
                self._late_run, self._late_run_least_s = 0, math.inf
        else:
            self._late_run, self._late_run_least_s = 0, math.inf
        self.least_delay_s = least
        return min(stamp_s + least, received_s)


@dataclass
class DroneState:
    """The drone's odometry in the stack's frames: when it was measured and received [s, wall
    clock], position [m] and velocity [m/s] in world ENU, attitude ``(x, y, z, w)`` body FLU to
    ENU, body rates [rad/s] (FLU)."""

    stamp_s: float
    received_s: float
    position: np.ndarray
    orientation: np.ndarray
    velocity: np.ndarray
    body_rates: np.ndarray

    @property
    def yaw(self) -> float:
        return yaw_of(self.orientation)

    def stack_odometry(self) -> Odometry:
        """The one-row image of the stack's ``/uavN/odom`` (linear velocity in the body
        frame, as ``nav_msgs/Odometry`` carries it in ``child_frame_id``)."""
        return Odometry(
            self.stamp_s,
            self.position[None, :].copy(),
            self.orientation[None, :].copy(),
            (quat_to_matrix(self.orientation).T @ self.velocity)[None, :],
            self.body_rates[None, :].copy(),
        )


@dataclass
class StackSetpoint:
    """``/uavN/setpoint``: position [m], velocity [m/s], feed-forward acceleration [m/s²] in
    world ENU, heading ψ_r [rad], yaw rate [rad/s]; when it was received and when it was made
    [s, this process's clock] (:class:`SenderClock`; None: as received)."""

    received_s: float
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    yaw: float
    yaw_rate: float
    made_s: float | None = None


@dataclass
class DroneCommand:
    """One command for the drone, in the stack's frames: ``kind`` of the setpoint interface;
    velocity [m/s] (ENU) and yaw rate [rad/s] (about up); position [m] and heading [rad]
    (pose); roll, pitch [rad] and thrust (the driver's units) (attitude)."""

    kind: str
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw_rate: float = 0.0
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    thrust: float = 0.0


class DroneAdapter:
    """One bridged UAV's adapter state machine (modes ``waiting`` -> ``following`` ->
    ``holding`` -> ``landing`` -> ``landed``).

    Parameters
    ----------
    config : the UAV's bridge.
    gravity_m_s2 : g [m/s²] (attitude interface).
    """

    def __init__(self, config: BridgeConfig, gravity_m_s2: float = 9.81):
        self.config = config
        self.g = float(gravity_m_s2)
        self.mode = WAITING
        self.drone: DroneState | None = None
        self.setpoint: StackSetpoint | None = None
        self.lost = False
        """The drone is lost to the team (silent, or declared lost by the stack): it never
        follows again."""
        self.reason = ""
        self._since = 0.0
        self._hold_point = np.zeros(3)
        self._hold_yaw = 0.0
        self._blind_land_s = 0.0
        self._first_setpoint_s = 0.0
        self._now_s = 0.0

    # -- inputs ---------------------------------------------------------------------------------
    def on_odometry(self, state: DroneState) -> None:
        self.drone = state

    def on_setpoint(self, setpoint: StackSetpoint) -> None:
        if self.setpoint is None:
            self._first_setpoint_s = setpoint.received_s
        self.setpoint = setpoint

    def drone_fresh(self, now_s: float) -> bool:
        d = self.drone
        return d is not None and now_s - d.received_s <= self.config.odometry.timeout_s

    def stack_fresh(self, now_s: float) -> bool:
        s = self.setpoint
        return s is not None and now_s - s.received_s <= self.config.silence.stack_timeout_s

    def lose(self, now_s: float, reason: str) -> list[dict]:
        """The stack declared this UAV lost (its processes died, say): hold, then land."""
        self.lost = True
        if self.mode in (WAITING, FOLLOWING):
            return self._hold(now_s, reason)
        return []

    # -- the step -------------------------------------------------------------------------------
    def step(
        self, now_s: float, judge_silence: bool = True
    ) -> tuple[DroneCommand | None, list[dict]]:
        """The command to send now (None: nothing yet) and the mode changes as events
        (``{"kind", "message", "values"}``). ``judge_silence`` False: the caller itself was not
        scheduled for a while, and the messages it has not read yet may be there; no mode
        changes this step."""
        self._now_s = now_s
        events = self._transitions(now_s) if judge_silence else []
        if self.mode == WAITING:
            return None, events
        if self.mode == FOLLOWING:
            return self._follow(self.setpoint), events
        if self.mode == HOLDING:
            return self._track_hold(now_s, self._hold_point, descend=0.0), events
        if self.mode == LANDING:
            return self._track_hold(now_s, self._hold_point, descend=1.0), events
        return self._rest(), events

    def _transitions(self, now_s: float) -> list[dict]:
        drone, stack = self.drone_fresh(now_s), self.stack_fresh(now_s)
        cfg = self.config
        if self.mode == WAITING:
            if self.setpoint is None:
                return []
            if drone:
                return self._enter(
                    FOLLOWING, now_s, "the stack's setpoints and the drone's odometry"
                )
            if now_s - self._first_setpoint_s > cfg.odometry.timeout_s:
                self.lost = True
                return self._hold(now_s, "drone")
            return []
        if self.mode == FOLLOWING:
            if not drone:
                self.lost = True
                return self._hold(now_s, "drone")
            if not stack:
                return self._hold(now_s, "stack")
            return []
        if self.mode in (HOLDING, LANDING) and not drone and not self.lost:
            self.lost = True  # silent while held for the stack: lost to the team too
        if self.mode == HOLDING:
            if not self.lost and stack and drone:
                return self._enter(FOLLOWING, now_s, "the stack is back")
            if now_s - self._since >= cfg.silence.hold_s:
                height = max(0.0, float(self._hold_point[2]))
                self._blind_land_s = height / cfg.silence.land_speed_m_s + BLIND_LANDING_MARGIN_S
                return self._enter(LANDING, now_s, f"held {cfg.silence.hold_s:g} s")
            return []
        if self.mode == LANDING:
            d = self.drone
            if drone and d is not None:
                down = d.position[2] <= LANDED_HEIGHT_M and abs(d.velocity[2]) < 0.2
            else:
                down = now_s - self._since >= self._blind_land_s
            if down:
                return self._enter(LANDED, now_s, "on the ground")
        return []

    def _hold(self, now_s: float, reason: str) -> list[dict]:
        self.reason = reason
        if self.drone is not None:
            self._hold_point = self.drone.position.copy()
            self._hold_yaw = self.drone.yaw
        why = {
            "drone": f"no odometry from the drone for {self.config.odometry.timeout_s:g} s",
            "stack": f"no setpoint from the stack for {self.config.silence.stack_timeout_s:g} s",
        }.get(reason, reason)
        return self._enter(HOLDING, now_s, why)

    def _enter(self, mode: str, now_s: float, why: str) -> list[dict]:
        self.mode, self._since = mode, now_s
        p = (
            self._hold_point
            if mode != FOLLOWING
            else (self.drone.position if self.drone is not None else np.zeros(3))
        )
        values = {
            "uav": self.config.uav,
            "mode": mode,
            "x": repr(float(p[0])),
            "y": repr(float(p[1])),
            "z": repr(float(p[2])),
        }
        if mode == HOLDING:
            values["reason"] = self.reason
        return [
            {
                "kind": f"bridge.{mode}",
                "message": f"{self.config.uav} {mode}: {why}",
                "values": values,
            }
        ]

    # -- command laws ---------------------------------------------------------------------------
    def _limited_target(self, position: np.ndarray, floor: float | None = None) -> np.ndarray:
        lim = self.config.limits
        lo = np.array([*lim.fence_min, lim.altitude_floor_m if floor is None else floor])
        hi = np.array([*lim.fence_max, lim.altitude_ceiling_m])
        return np.clip(position, lo, hi)

    def velocity_law(
        self, target: np.ndarray, velocity_ff: np.ndarray, floor: float | None = None
    ) -> np.ndarray:
        """The velocity command [m/s] towards ``target`` with feed-forward ``velocity_ff``,
        inside the limits (``floor``: the altitude floor, lower while landing)."""
        cfg, lim = self.config.setpoint, self.config.limits
        p = self._predicted_position()
        k = cfg.position_gain
        v = velocity_ff + k * (self._limited_target(target, floor) - p)
        lo = np.array([*lim.fence_min, lim.altitude_floor_m if floor is None else floor])
        hi = np.array([*lim.fence_max, lim.altitude_ceiling_m])
        v = np.minimum(v, k * (hi - p))
        v = np.maximum(v, k * (lo - p))
        horizontal = math.hypot(v[0], v[1])
        if horizontal > lim.max_speed_m_s:
            v[:2] *= lim.max_speed_m_s / horizontal
        v[2] = min(max(v[2], -lim.max_climb_m_s), lim.max_climb_m_s)
        return v

    def _predicted_position(self) -> np.ndarray:
        """Where the drone is now: its last odometry moved on by its velocity for the
        odometry's age (the driver's latency and the wait for this step), at most
        ``MAX_PREDICTION_S``."""
        d = self.drone
        age = min(max(self._now_s - d.stamp_s, 0.0), MAX_PREDICTION_S)
        return d.position + age * d.velocity

    def _yaw_rate(self, yaw: float, yaw_rate_ff: float) -> float:
        rate = yaw_rate_ff + self.config.setpoint.yaw_gain * wrap_angle(yaw - self.drone.yaw)
        return min(max(rate, -MAX_YAW_RATE_RAD_S), MAX_YAW_RATE_RAD_S)

    def extrapolated(self, sp: StackSetpoint, now_s: float) -> tuple[np.ndarray, np.ndarray, float]:
        """Where the stack's setpoint is at ``now_s``: position [m] and velocity [m/s] moved on
        by its velocity and acceleration, heading [rad] by its yaw rate, for the time since it
        was made (:class:`SenderClock`), at most the stack timeout (after which the adapter
        holds). A stack that is not scheduled for a while (a loaded host, a late packet) leaves
        the drone flying on with its slot: with the last position held instead, a formation node
        stopped for 0.4 s at 1.5 m/s pulled the drone back towards where its slot had been, and
        left it 0.22 m off once the setpoints came again."""
        made = sp.received_s if sp.made_s is None else sp.made_s
        age = min(max(now_s - made, 0.0), self.config.silence.stack_timeout_s)
        a = sp.acceleration
        return (
            sp.position + age * sp.velocity + 0.5 * age * age * a,
            sp.velocity + age * a,
            sp.yaw + age * sp.yaw_rate,
        )

    def _follow(self, sp: StackSetpoint) -> DroneCommand:
        cfg = self.config.setpoint
        kind = cfg.kind
        position, velocity, yaw = self.extrapolated(sp, self._now_s)
        if kind == "pose":
            return DroneCommand(kind, position=self._limited_target(position), yaw=yaw)
        # the velocity interface leads the drone's lag; the attitude law feeds a_r forward itself
        lead = cfg.response_time_s if kind == "velocity" else 0.0
        v = self.velocity_law(position, velocity + lead * sp.acceleration)
        rate = self._yaw_rate(yaw, sp.yaw_rate)
        if kind == "velocity":
            return DroneCommand(kind, velocity=v, yaw_rate=rate)
        return self._attitude(sp.acceleration + cfg.velocity_gain * (v - self.drone.velocity), rate)

    def _track_hold(self, now_s: float, point: np.ndarray, descend: float) -> DroneCommand:
        """Hold ``point`` (``descend`` 0) or land below it (``descend`` 1)."""
        cfg, sil = self.config.setpoint, self.config.silence
        kind = cfg.kind
        fresh = self.drone_fresh(now_s)
        sink = descend * sil.land_speed_m_s
        target = point.copy()
        if descend:
            target[2] = max(0.0, point[2] - sink * (now_s - self._since))
        if kind == "pose":
            return DroneCommand(
                kind,
                position=self._limited_target(target, 0.0 if descend else None),
                yaw=self._hold_yaw,
            )
        if not fresh:  # blind: stop, or sink at the landing speed
            if kind == "velocity":
                return DroneCommand(kind, velocity=np.array([0.0, 0.0, -sink]))
            level = 1.0 - 0.1 * descend  # open loop: a little under the hover thrust
            return DroneCommand(kind, thrust=cfg.hover_thrust * level, yaw=self._hold_yaw)
        v_ff = np.array([0.0, 0.0, -sink])
        v = self.velocity_law(target, v_ff, floor=0.0 if descend else None)
        rate = self._yaw_rate(self._hold_yaw, 0.0)
        if kind == "velocity":
            return DroneCommand(kind, velocity=v, yaw_rate=rate)
        return self._attitude(cfg.velocity_gain * (v - self.drone.velocity), rate)

    def _rest(self) -> DroneCommand:
        kind = self.config.setpoint.kind
        if kind == "pose":
            target = self._hold_point.copy()
            target[2] = 0.0
            return DroneCommand(kind, position=target, yaw=self._hold_yaw)
        return DroneCommand(kind, yaw=self._hold_yaw)  # zero velocity, zero thrust

    def _attitude(self, acceleration: np.ndarray, yaw_rate: float) -> DroneCommand:
        cfg, lim = self.config.setpoint, self.config.limits
        f = acceleration + np.array([0.0, 0.0, self.g])
        f[2] = max(f[2], MIN_THRUST_FRACTION * self.g)
        horizontal = math.hypot(f[0], f[1])
        most = f[2] * math.tan(lim.max_tilt_rad)
        if horizontal > most:
            f[:2] *= most / horizontal
        psi = self.drone.yaw
        c, s = math.cos(psi), math.sin(psi)
        fx, fy = c * f[0] + s * f[1], -s * f[0] + c * f[1]  # Rz(-ψ) f
        pitch = math.atan2(fx, f[2])
        roll = math.atan2(-fy, math.hypot(fx, f[2]))
        thrust = min(cfg.max_thrust, cfg.hover_thrust * float(np.linalg.norm(f)) / self.g)
        return DroneCommand("attitude", yaw_rate=yaw_rate, roll=roll, pitch=pitch, thrust=thrust)
