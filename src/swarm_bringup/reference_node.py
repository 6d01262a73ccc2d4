"""ReferenceNode: publishes the leader's setpoint by sampling its reference trajectory.

Lockstep: one setpoint per clock step, stamped with the step. Realtime: a wall-clock timer at the
control rate, sampled at the time since the run's start.

With ``plan_period_steps`` (fire missions) the leader also follows the ground station's paths:
``/swarm/formation`` of tick j names the ``/swarm/leader_path`` in force (by its stamp); when it
changes, the reference continues onto the new path from step j + 1 without a jump
(:func:`~quad_controller.references.continue_path`), the same rule the formation nodes apply to
formations. In lockstep step j + 1 waits for the plan of tick j and, when it names a new path,
for that path.
"""

from __future__ import annotations

from nav_msgs.msg import Path
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import MultiDOFJointTrajectory

from quad_controller.references import Reference, continue_path
from swarm_interfaces import topics
from swarm_interfaces.conversions import (
    MalformedMessageError,
    msg_to_formation,
    msg_to_path,
    ns_to_s,
    setpoint_to_msg,
    time_ns,
)
from swarm_interfaces.ros import SwarmNode, qos


class ReferenceNode(SwarmNode):
    def __init__(
        self,
        uav: str,
        reference: Reference,
        control_period_ns: int,
        *,
        lockstep: bool = True,
        plan_period_steps: int | None = None,
    ):
        super().__init__(f"{uav}_reference", lockstep=lockstep)
        self.uav = uav
        self.reference = reference
        self.period_ns = int(control_period_ns)
        self.plan_period = plan_period_steps
        self.path_stamp_ns = 0
        """Stamp of the leader path flown (0: the initial one, published at tick 0)."""
        self.plans: dict[int, int] = {}
        """Planner tick stamp -> stamp of the leader path it names."""
        self.paths: dict[int, tuple] = {}
        self.clock_steps: set[int] = set()
        self.next_step = 0
        self.pub = self.create_publisher(
            MultiDOFJointTrajectory, topics.setpoint(uav), qos(topics.STEP_QOS)
        )
        if lockstep:
            self.create_subscription(Clock, topics.CLOCK, self.on_clock, qos(topics.STEP_QOS))
        if plan_period_steps is not None:
            plan_qos = qos(topics.PLAN_QOS)
            self.create_subscription(Float64MultiArray, topics.FORMATION, self.on_plan, plan_qos)
            self.create_subscription(Path, topics.LEADER_PATH, self.on_path, plan_qos)
        self.announce_ready()

    def publish_at(self, stamp_ns: int, mission_time_ns: int) -> None:
        sp = self.reference.setpoint(ns_to_s(mission_time_ns))
        self.pub.publish(setpoint_to_msg(sp, 0, self.uav, stamp_ns))

    # -- plans ----------------------------------------------------------------------------------
    def on_plan(self, msg: Float64MultiArray) -> None:
        try:
            plan = msg_to_formation(msg)
        except MalformedMessageError as exc:
            self.reject(topics.FORMATION, str(exc))
            return
        self.plans[plan.stamp_ns] = plan.leader_path_stamp_ns
        self._advance() if self.lockstep else self._apply_latest()

    def on_path(self, msg: Path) -> None:
        offset = 0 if self.lockstep else (self.start_wall_ns or 0)
        try:
            stamp, times, points = msg_to_path(msg, offset)
        except MalformedMessageError as exc:
            self.reject(topics.LEADER_PATH, str(exc))
            return
        self.paths[stamp] = (times, points)
        self._advance() if self.lockstep else self._apply_latest()

    def _switch(self, path_stamp_ns: int, t: float) -> None:
        if path_stamp_ns != self.path_stamp_ns and path_stamp_ns >= 0:
            times, points = self.paths.pop(path_stamp_ns)
            self.reference = continue_path(self.reference, times, points, t)
            self.path_stamp_ns = path_stamp_ns
        for old in [s for s in self.paths if s < self.path_stamp_ns]:
            del self.paths[old]

    # -- lockstep -------------------------------------------------------------------------------
    def on_clock(self, msg: Clock) -> None:
        self.clock_steps.add(time_ns(msg.clock) // self.period_ns)
        self._advance()

    def _advance(self) -> None:
        while self.next_step in self.clock_steps:
            k = self.next_step
            stamp = k * self.period_ns
            if self.plan_period is not None and k > 0 and (k - 1) % self.plan_period == 0:
                tick = (k - 1) * self.period_ns
                if tick not in self.plans:
                    return
                wanted = self.plans[tick]
                if wanted != self.path_stamp_ns and wanted >= 0 and wanted not in self.paths:
                    return
                del self.plans[tick]
                self._switch(wanted, ns_to_s(stamp))
            self.clock_steps.discard(k)
            self.publish_at(stamp, stamp)
            self.next_step += 1

    # -- realtime -------------------------------------------------------------------------------
    def _apply_latest(self) -> None:
        if not self.plans:
            return
        latest = self.plans[max(self.plans)]
        if latest == self.path_stamp_ns or latest in self.paths or latest < 0:
            self.plans.clear()
            if latest in self.paths:
                now = self.now_ns()
                self._switch(latest, (now - (self.start_wall_ns or now)) / 1e9)

    def on_start(self) -> None:
        if not self.lockstep:
            self.create_timer(self.period_ns / 1e9, self._tick)
            self._tick()

    def _tick(self) -> None:
        now = self.now_ns()
        self.publish_at(now, now - (self.start_wall_ns or now))
