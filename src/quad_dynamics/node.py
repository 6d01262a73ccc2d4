"""DynamicsNode: one simulated quadrotor. Subscribes ``/uavN/cmd``, publishes ``/uavN/odom``.

Lockstep: on clock step k it integrates the command stamped k-1 over one control period (in
``physics_rate_hz`` sub-steps, never publishing faster than the control rate) and publishes the
odometry stamped k. Realtime: a wall-clock timer at the control rate integrates the latest
command (zero-order hold) and publishes odometry stamped with the current time.
"""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry as OdometryMsg
from rosgraph_msgs.msg import Clock

from quad_dynamics.disturbance import DisturbanceSchedule
from quad_dynamics.model import QuadrotorDynamics
from swarm_interfaces import topics
from swarm_interfaces.airframe import Airframe
from swarm_interfaces.conversions import msg_to_wrench, odometry_to_msg, time_ns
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
        index: int = 0,
        lockstep: bool = True,
    ):
        super().__init__(f"{uav}_dynamics", lockstep=lockstep)
        self.disturbances = disturbances or DisturbanceSchedule()
        self.index = index
        self.uav = uav
        self.model = QuadrotorDynamics([airframe], initial_state.reshape(1, -1), physics_rate_hz)
        self.period_ns = int(control_period_ns)
        self.dt = self.period_ns / 1e9
        self.pending_cmd: dict[int, np.ndarray] = {}
        self.latest_cmd = np.zeros((1, 4))
        self.published_ns: int | None = None
        self.next_tick_ns: list[int] = []
        step = qos(topics.STEP_QOS)
        self.odom_pub = self.create_publisher(OdometryMsg, topics.odom(uav), step)
        self.create_subscription(WrenchStamped, topics.cmd(uav), self.on_cmd, step)
        if lockstep:
            self.create_subscription(Clock, topics.CLOCK, self.on_clock, step)
        self.announce_ready()

    def on_cmd(self, msg: WrenchStamped) -> None:
        cmd = msg_to_wrench(msg)
        stamp = time_ns(msg.header.stamp)
        if not cmd.is_finite().all():
            self.reject(topics.cmd(self.uav), "non-finite")
            return
        if self.lockstep:
            if self.published_ns is None or stamp > self.published_ns or stamp % self.period_ns:
                self.reject(topics.cmd(self.uav), "unexpected stamp")
                return
            if stamp < self.published_ns:
                self.reject(topics.cmd(self.uav), "stale stamp")
                return
            self.pending_cmd[stamp] = cmd.inputs
            self._advance()
        else:
            self.latest_cmd = cmd.inputs

    def on_clock(self, msg: Clock) -> None:
        self.next_tick_ns.append(time_ns(msg.clock))
        self._advance()

    def _advance(self) -> None:
        while self.next_tick_ns:
            tick = self.next_tick_ns[0]
            if self.published_ns is not None and tick <= self.published_ns:
                self.next_tick_ns.pop(0)
                continue
            if self.published_ns is not None:
                cmd = self.pending_cmd.pop(self.published_ns, None)
                if cmd is None:
                    return  # wait for the command of the previous step
                self._apply_disturbance(self.published_ns / 1e9)
                self.model.step(cmd, self.dt)
            self.next_tick_ns.pop(0)
            self.publish_odometry(tick)

    def _apply_disturbance(self, t: float) -> None:
        force, torque = self.disturbances.at(t, [self.index])
        self.model.disturbance_force[:] = force
        self.model.disturbance_torque[:] = torque

    def publish_odometry(self, stamp_ns: int) -> None:
        odom = self.model.odometry(stamp_ns / 1e9)
        self.odom_pub.publish(odometry_to_msg(odom, 0, self.uav, stamp_ns))
        self.published_ns = stamp_ns

    # -- realtime -------------------------------------------------------------------------------
    def on_start(self) -> None:
        if not self.lockstep:
            self.publish_odometry(self.now_ns())
            self.create_timer(self.dt, self._realtime_step)

    def _realtime_step(self) -> None:
        # Keep physics time equal to wall time: a late tick integrates the periods it missed.
        now = self.now_ns()
        periods = max(1, round((now - self.published_ns) / self.period_ns))
        if periods > 1:
            self.counters["realtime missed periods"] += periods - 1
        self._apply_disturbance((self.published_ns - (self.start_wall_ns or 0)) / 1e9)
        self.model.step(self.latest_cmd, self.dt * periods)
        self.publish_odometry(now)
