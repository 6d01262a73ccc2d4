"""ReferenceNode: publishes the first leader's setpoint by sampling its reference trajectory.

Lockstep: one setpoint per clock step, stamped with the step. Realtime: a wall-clock timer at the
control rate, sampled at the time since the run's start.

With ``plan_period_steps`` (team missions) the leader follows the plans on ``/swarm/formation``
(:class:`~quad_controller.leader.PlannedLeader`): the plan of tick j names the
``/swarm/leader_path`` in force (fire missions) and the team's speed, applied from step j + 1,
the same rule the formation nodes apply to formations; a new path continues the old one without
a jump. In lockstep step j + 1 waits for the plan of tick j and, when it names a new path, for
that path. A leader lost to a fault keeps publishing its reference: its own controller has
taken over (it lands), and the promoted follower's FormationNode leads.
"""

from __future__ import annotations

from nav_msgs.msg import Path
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import MultiDOFJointTrajectory

from formation_controller.graph import GraphError, planned_formation
from quad_controller.leader import PlannedLeader
from quad_controller.references import Reference
from swarm_interfaces import topics
from swarm_interfaces.conversions import (
    MalformedMessageError,
    msg_to_formation,
    ns_to_s,
    setpoint_to_cdr,
)
from swarm_interfaces.ros import SwarmNode, cdr_header_stamp_ns, qos


class ReferenceNode(SwarmNode):
    def __init__(
        self,
        uav: str,
        reference: Reference,
        control_period_ns: int,
        *,
        lockstep: bool = True,
        plan_period_steps: int | None = None,
        planned_paths: bool = False,
        team: list[str] | None = None,
    ):
        """``team``: the mission's UAVs in order; a plan for another team, or with a graph no
        follower would take, is refused (its speed factor and path are not applied)."""
        super().__init__(f"{uav}_reference", lockstep=lockstep)
        self.uav = uav
        self.team = None if team is None else list(team)
        self.planned = PlannedLeader(reference, retime=not planned_paths)
        self.period_ns = int(control_period_ns)
        self.plan_period = plan_period_steps
        self.plans: dict[int, tuple[int, float]] = {}
        """Planner tick stamp -> (stamp of the leader path it names, speed factor)."""
        self.clock_steps: set[int] = set()
        self.next_step = 0
        self.pub = self.create_publisher(
            MultiDOFJointTrajectory, topics.setpoint(uav), qos(topics.STEP_QOS)
        )
        if lockstep:
            self.subscribe_raw(Clock, topics.CLOCK, self.on_clock, qos(topics.STEP_QOS))
        if plan_period_steps is not None:
            plan_qos = qos(topics.PLAN_QOS)
            self.create_subscription(Float64MultiArray, topics.FORMATION, self.on_plan, plan_qos)
            if planned_paths:
                self.create_subscription(Path, topics.LEADER_PATH, self.on_path, plan_qos)
        self.announce_ready()

    def publish_at(self, stamp_ns: int, mission_time_ns: int) -> None:
        sp = self.planned.setpoint(ns_to_s(mission_time_ns))
        self.pub.publish(setpoint_to_cdr(sp, 0, self.uav, stamp_ns))

    # -- plans ----------------------------------------------------------------------------------
    def on_plan(self, msg: Float64MultiArray) -> None:
        try:
            plan = msg_to_formation(msg)
            if self.team is not None:
                planned_formation(plan, self.team)  # refused as the followers refuse it
        except (MalformedMessageError, GraphError) as exc:
            self.reject(topics.FORMATION, str(exc))
            return
        if self.lockstep and plan.stamp_ns < (self.next_step - 1) * self.period_ns:
            return  # a restarted planner repeating a plan this node has used
        self.plans[plan.stamp_ns] = (plan.leader_path_stamp_ns, plan.speed_factor)
        self._advance() if self.lockstep else self._apply_latest()

    def on_path(self, msg: Path) -> None:
        path = self.read_leader_path(msg)
        if path is None:
            return
        self.planned.add_path(*path)
        self._advance() if self.lockstep else self._apply_latest()

    # -- lockstep -------------------------------------------------------------------------------
    def on_clock(self, data: bytes) -> None:
        stamp = cdr_header_stamp_ns(data)
        if stamp is None:
            self.reject(topics.CLOCK, "unreadable")
            return
        if stamp % self.period_ns:
            self.reject(topics.CLOCK, "off-grid stamp")
            return
        if stamp // self.period_ns < self.next_step:
            self.reject(topics.CLOCK, "stale stamp")
            return
        # (A step further ahead waits in the set until the clock gets there: a reference
        # setpoint depends on the step alone.)
        self.clock_steps.add(stamp // self.period_ns)
        self._advance()

    def _advance(self) -> None:
        while self.next_step in self.clock_steps:
            k = self.next_step
            stamp = k * self.period_ns
            if self.plan_period is not None and k > 0 and (k - 1) % self.plan_period == 0:
                tick = (k - 1) * self.period_ns
                if tick not in self.plans or not self.planned.has_path(self.plans[tick][0]):
                    return
                path_stamp, speed = self.plans.pop(tick)
                self.planned.apply(path_stamp, speed, ns_to_s(stamp))
            self.clock_steps.discard(k)
            self.publish_at(stamp, stamp)
            self.next_step += 1

    # -- realtime -------------------------------------------------------------------------------
    def _apply_latest(self) -> None:
        if not self.plans:
            return
        path_stamp, speed = self.plans[max(self.plans)]
        if self.planned.has_path(path_stamp):
            self.plans.clear()
            now = self.now_ns()
            self.planned.apply(path_stamp, speed, (now - (self.start_wall_ns or now)) / 1e9)

    def on_start(self) -> None:
        if not self.lockstep:
            self.create_step_timer(self.period_ns / 1e9, self._tick)
            self._tick()

    def _tick(self) -> None:
        now = self.now_ns()
        self.publish_at(now, now - (self.start_wall_ns or now))
