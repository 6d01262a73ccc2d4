"""DynamicsNode: one simulated quadrotor. Subscribes ``/uavN/cmd``, publishes ``/uavN/odom``.

Rotor faults (eq 19-20) come from the mission's fault schedule and, at run time, from
``/uavN/fault_injection`` (four γ in [0, 1], applied from the next step on, replacing the
schedule for this UAV); every change of a rotor's γ is a ``fault.injected`` event.

Lockstep: it publishes the odometry stamped 0 when the run starts; the command that answers
the odometry stamped k (stamped k too) is integrated over one control period (in
``physics_rate_hz`` sub-steps) and the odometry stamped k + 1 goes out, until the mission's last
step. It does not wait for ``/clock``: its own command is all that step k + 1 of this vehicle
depends on, and the clock's barrier holds the team together through what the commands depend
on (the leader's setpoint follows ``/clock``, the followers' ``/swarm/state``). A hop through
the clock less on every step's path, and N fewer deliveries a step (docs/performance.md,
"Dynamics step on their command"). Realtime: a wall-clock timer at the control rate
integrates the latest command (zero-order hold) and publishes odometry stamped with the
current time.
"""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry as OdometryMsg
from std_msgs.msg import Float64MultiArray

from quad_dynamics.disturbance import DisturbanceSchedule
from quad_dynamics.faults import FaultSchedule
from quad_dynamics.model import QuadrotorDynamics
from quad_dynamics.noise import OdometryNoise, Turbulence
from swarm_interfaces import topics
from swarm_interfaces.airframe import Airframe
from swarm_interfaces.conversions import cdr_to_wrench, odometry_to_cdr
from swarm_interfaces.ros import SwarmNode, qos


class DynamicsNode(SwarmNode):
    def __init__(
        self,
        uav: str,
        airframe: Airframe,
        initial_state: np.ndarray,
        physics_rate_hz: float,
        control_period_ns: int,
        *,
        disturbances: DisturbanceSchedule | None = None,
        faults: FaultSchedule | None = None,
        turbulence: Turbulence | None = None,
        odometry_noise: OdometryNoise | None = None,
        index: int = 0,
        lockstep: bool = True,
        plan_period_steps: int | None = None,
        last_step: int | None = None,
    ):
        """``plan_period_steps``: a team mission's planner period [steps]; in lockstep every
        sample stamped at a tick goes out on ``topics.tick_odom`` too (the planner's input).
        ``last_step``: lockstep, the mission's final step K (its command is not flown: the run
        simulates steps 0..K); None: no end."""
        super().__init__(f"{uav}_dynamics", lockstep=lockstep)
        self.disturbances = disturbances or DisturbanceSchedule()
        self.faults = faults or FaultSchedule()
        self.turbulence = turbulence
        self.odometry_noise = odometry_noise
        """Random wind and sensor noise of this vehicle (``quad_dynamics.noise``), or None."""
        self.injected: np.ndarray | None = None
        """γ injected at run time (replaces the schedule), or None."""
        self.index = index
        self._gusts_here = any(index in gust.vehicles for gust in self.disturbances.gusts)
        self._faults_here = any(fault.vehicle == index for fault in self.faults.faults)
        self.uav = uav
        self.model = QuadrotorDynamics([airframe], initial_state.reshape(1, -1), physics_rate_hz)
        self.period_ns = int(control_period_ns)
        self.dt = self.period_ns / 1e9
        self.last_step = last_step
        self.latest_cmd = np.zeros((1, 4))
        self.published_ns: int | None = None
        step = qos(topics.STEP_QOS)
        self.odom_pub = self.create_publisher(OdometryMsg, topics.odom(uav), step)
        self.plan_period = plan_period_steps if lockstep else None
        self.tick_odom_pub = None
        if self.plan_period is not None:
            self.tick_odom_pub = self.create_publisher(OdometryMsg, topics.tick_odom(uav), step)
        # Per-step topics are read and written as CDR bytes (swarm_interfaces.cdr): 100 µs less
        # per message than rclpy's message objects.
        inputs = step if lockstep else qos(topics.LATEST_QOS)
        self.subscribe_raw(WrenchStamped, topics.cmd(uav), self.on_cmd, inputs)
        self.create_subscription(
            Float64MultiArray, topics.fault_injection(uav), self.on_injection, step
        )
        self.announce_ready()

    def warm_up(self) -> None:
        self.model.warm_up(self.dt)

    def on_cmd(self, data: bytes) -> None:
        got = self.read_sample(topics.cmd(self.uav), cdr_to_wrench, data, self.uav)
        if got is None:
            return
        stamp, cmd = got
        if not self.lockstep:
            self.latest_cmd = cmd.inputs
            return
        # The one command to fly answers the odometry last published; anything else (off the
        # step grid, a step already flown, one further ahead) is someone else's.
        if self.published_ns is None or stamp > self.published_ns or stamp % self.period_ns:
            self.reject(topics.cmd(self.uav), "unexpected stamp")
            return
        if stamp < self.published_ns:
            self.reject(topics.cmd(self.uav), "stale stamp")
            return
        if self.last_step is not None and stamp // self.period_ns >= self.last_step:
            return  # the last step's command: the run ends there
        self._apply_disturbance(stamp / 1e9)
        self.model.step(cmd.inputs, self.dt)
        self.publish_odometry(stamp + self.period_ns)

    def on_injection(self, msg: Float64MultiArray) -> None:
        gamma = np.asarray(msg.data, dtype=float)
        if gamma.shape != (4,) or not np.all(np.isfinite(gamma)):
            self.reject(topics.fault_injection(self.uav), "needs four finite values")
            return
        if not np.all((gamma >= 0.0) & (gamma <= 1.0)):
            self.reject(topics.fault_injection(self.uav), "gamma outside [0, 1]")
            return
        self.injected = gamma

    def _apply_disturbance(self, t: float) -> None:
        if self._gusts_here or self.turbulence is not None:  # else the zeros the model holds
            force, torque = self.disturbances.at(t, [self.index])
            if self.turbulence is not None:
                force = force + self.turbulence.step()
            self.model.disturbance_force[:] = force
            self.model.disturbance_torque[:] = torque
        if self.injected is not None:
            gamma = self.injected
        elif self._faults_here:
            gamma = self.faults.at(t, [self.index])[0]
        else:
            return  # no fault of this vehicle's: gamma stays 0
        if np.array_equal(gamma, self.model.rotor_effectiveness_loss[0]):
            return
        for rotor in np.flatnonzero(gamma != self.model.rotor_effectiveness_loss[0]):
            self.publish_event(
                int(round(t * 1e9)) if self.lockstep else self.now_ns(),
                "fault.injected",
                f"rotor {rotor + 1} at gamma {gamma[rotor]:.2f}",
                uav=self.uav,
                rotor=int(rotor + 1),
                gamma=float(gamma[rotor]),
            )
        self.model.rotor_effectiveness_loss[0] = gamma

    def publish_odometry(self, stamp_ns: int) -> None:
        odom = self.model.odometry(stamp_ns / 1e9)
        if self.odometry_noise is not None:
            odom = self.odometry_noise.apply(odom)
        data = odometry_to_cdr(odom, 0, self.uav, stamp_ns)
        self.odom_pub.publish(data)
        if self.tick_odom_pub is not None and (stamp_ns // self.period_ns) % self.plan_period == 0:
            self.tick_odom_pub.publish(data)
        self.published_ns = stamp_ns
        self.counters["odometry published"] += 1  # the bag must hold as many

    # -- realtime -------------------------------------------------------------------------------
    def on_start(self) -> None:
        if self.lockstep:
            self.publish_odometry(0)
        else:
            self.publish_odometry(self.now_ns())
            self.create_step_timer(self.dt, self._realtime_step)

    def _realtime_step(self) -> None:
        # Keep physics time equal to wall time: a late tick integrates the periods it missed.
        now = self.now_ns()
        periods = max(1, round((now - self.published_ns) / self.period_ns))
        if periods > 1:
            self.counters["realtime missed periods"] += periods - 1
        self._apply_disturbance((self.published_ns - (self.start_wall_ns or 0)) / 1e9)
        self.model.step(self.latest_cmd, self.dt * periods)
        self.publish_odometry(now)
