"""FormationPlannerNode: publishes the mission's formation schedule on ``/swarm/formation``,
adapted to faults by the FTCC supervisor it hosts
(:class:`~ftcc_supervisor.node.SupervisedPlannerNode`).

Every ``plan_period_steps`` control steps (the planner tick j) it publishes the formation in
force at t_j, stamped j; followers apply it from step j + 1. Publishing every tick, changed or
not, is what lets a follower know it holds every plan up to a tick (per-topic FIFO), so lockstep
stays deterministic.
"""

from __future__ import annotations

from std_msgs.msg import Float64MultiArray

from formation_controller.schedule import FormationSchedule
from ftcc_supervisor.node import SUPERVISOR, SupervisedPlannerNode
from ftcc_supervisor.supervisor import FtccSupervisor
from swarm_interfaces import topics
from swarm_interfaces.conversions import plan_to_cdr
from swarm_interfaces.ros import qos


class FormationPlannerNode(SupervisedPlannerNode):
    def __init__(
        self,
        uavs: list[str],
        schedule: FormationSchedule,
        supervisor: FtccSupervisor,
        control_period_ns: int,
        plan_period_steps: int,
        *,
        lockstep: bool = True,
        recover: bool = False,
    ):
        super().__init__(
            "formation_planner",
            uavs,
            supervisor,
            control_period_ns,
            plan_period_steps,
            lockstep=lockstep,
            recover=recover,
        )
        self.schedule = schedule
        self.pub = self.create_publisher(Float64MultiArray, topics.FORMATION, qos(topics.PLAN_QOS))
        self.announce_ready()

    def plan_tick(self, stamp_ns, t, positions, yaws, fault_factors, offset_ns=0) -> None:
        intended = self.schedule.at(t)
        events = self.supervisor.update_team(t, fault_factors, intended)
        formation, reform = self.supervisor.adapt(t, intended, positions, yaws)
        if self.replaying:  # a restart catching up on ticks its predecessor published
            if self.repeating:
                self.pub.publish(plan_to_cdr(formation, stamp_ns, self.uavs))
            return
        self.publish_events(stamp_ns, events + reform, SUPERVISOR)
        self.pub.publish(plan_to_cdr(formation, stamp_ns, self.uavs))
