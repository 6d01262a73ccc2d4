"""FormationPlannerNode: publishes the mission's formation schedule on ``/swarm/formation``.

Every ``plan_period_steps`` control steps (the planner tick j) it publishes the formation in
force at t_j, stamped j; followers apply it from step j + 1. Publishing every tick, changed or
not, is what lets a follower know it holds every plan up to a tick (per-topic FIFO), so lockstep
stays deterministic. The ground station (fire mission) takes this role later.
"""

from __future__ import annotations

from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray

from formation_controller.schedule import FormationSchedule
from swarm_interfaces import topics
from swarm_interfaces.conversions import formation_to_msg, ns_to_s, time_ns
from swarm_interfaces.ros import SwarmNode, qos


class FormationPlannerNode(SwarmNode):
    def __init__(
        self,
        uavs: list[str],
        schedule: FormationSchedule,
        control_period_ns: int,
        plan_period_steps: int,
        *,
        lockstep: bool = True,
    ):
        super().__init__("formation_planner", lockstep=lockstep)
        self.uavs = list(uavs)
        self.schedule = schedule
        self.period_ns = int(control_period_ns)
        self.plan_period = int(plan_period_steps)
        self.pub = self.create_publisher(Float64MultiArray, topics.FORMATION, qos(topics.PLAN_QOS))
        if lockstep:
            self.create_subscription(Clock, topics.CLOCK, self.on_clock, qos(topics.STEP_QOS))
        self.announce_ready()

    def publish_plan(self, stamp_ns: int, mission_time_s: float) -> None:
        f = self.schedule.at(mission_time_s)
        self.pub.publish(formation_to_msg(f.graph, f.slots, f.version, stamp_ns, self.uavs))

    def on_clock(self, msg: Clock) -> None:
        stamp = time_ns(msg.clock)
        if (stamp // self.period_ns) % self.plan_period == 0:
            self.publish_plan(stamp, ns_to_s(stamp))

    def on_start(self) -> None:
        if not self.lockstep:
            self.create_timer(self.plan_period * self.period_ns / 1e9, self._tick)

    def _tick(self) -> None:
        now = self.now_ns()
        self.publish_plan(now, (now - (self.start_wall_ns or now)) / 1e9)
