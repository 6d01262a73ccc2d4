"""ReferenceNode: publishes the leader's setpoint by sampling the mission's reference trajectory.

Lockstep: one setpoint per clock step, stamped with the step. Realtime: a wall-clock timer at the
control rate, sampled at the time since the run's start.
"""

from __future__ import annotations

from rosgraph_msgs.msg import Clock
from trajectory_msgs.msg import MultiDOFJointTrajectory

from quad_controller.references import Reference
from swarm_interfaces import topics
from swarm_interfaces.conversions import ns_to_s, setpoint_to_msg, time_ns
from swarm_interfaces.ros import SwarmNode, qos


class ReferenceNode(SwarmNode):
    def __init__(
        self, uav: str, reference: Reference, control_period_ns: int, *, lockstep: bool = True
    ):
        super().__init__(f"{uav}_reference", lockstep=lockstep)
        self.uav = uav
        self.reference = reference
        self.period_ns = int(control_period_ns)
        self.pub = self.create_publisher(
            MultiDOFJointTrajectory, topics.setpoint(uav), qos(topics.STEP_QOS)
        )
        if lockstep:
            self.create_subscription(Clock, topics.CLOCK, self.on_clock, qos(topics.STEP_QOS))
        self.announce_ready()

    def publish_at(self, stamp_ns: int, mission_time_ns: int) -> None:
        sp = self.reference.setpoint(ns_to_s(mission_time_ns))
        self.pub.publish(setpoint_to_msg(sp, 0, self.uav, stamp_ns))

    def on_clock(self, msg: Clock) -> None:
        stamp = time_ns(msg.clock)
        self.publish_at(stamp, stamp)

    def on_start(self) -> None:
        if not self.lockstep:
            self.create_timer(self.period_ns / 1e9, self._tick)
            self._tick()

    def _tick(self) -> None:
        now = self.now_ns()
        self.publish_at(now, now - (self.start_wall_ns or now))
