"""The planner side of the stack as ROS 2 glue: per planner tick, the odometry and the fault
factor of every UAV, the FTCC supervisor around the mission's own planner.

:class:`SupervisedPlannerNode` is the base of both planner nodes (the formation schedule's
:class:`~swarm_bringup.planner_node.FormationPlannerNode` and the fire mission's
:class:`~fire_gcs.node.GroundStationNode`). It hosts the supervisor's core
(:class:`~ftcc_supervisor.supervisor.FtccSupervisor`): the supervisor's decision and the plan
are one ``/swarm/formation`` message per tick, so the supervisor runs in the node that publishes
it (a separate process would add a hop to every tick and a second writer of the plan).

Subscribes every ``/uavN/odom`` (raw: only planner-tick samples are deserialized in lockstep)
and ``/uavN/fault``. Lockstep: tick j runs once the odometry and the fault report of every UAV
stamped j are in. Realtime: a timer at the planner rate ticks with the latest of each.
Subclasses implement :meth:`plan_tick`.
"""

from __future__ import annotations

import numpy as np
from nav_msgs.msg import Odometry as OdometryMsg
from std_msgs.msg import Float64MultiArray

from ftcc_supervisor.supervisor import FtccSupervisor
from swarm_interfaces import conversions as cv
from swarm_interfaces import topics
from swarm_interfaces.ros import SwarmNode, cdr_header_stamp_ns, qos

SUPERVISOR = "ftcc_supervisor"
"""Source of the supervisor's events."""


class SupervisedPlannerNode(SwarmNode):
    def __init__(
        self,
        name: str,
        uavs: list[str],
        supervisor: FtccSupervisor,
        control_period_ns: int,
        plan_period_steps: int,
        *,
        lockstep: bool = True,
    ):
        super().__init__(name, lockstep=lockstep)
        self.uavs = list(uavs)
        self.supervisor = supervisor
        self.period_ns = int(control_period_ns)
        self.plan_period = int(plan_period_steps)
        self.tick_ns = self.period_ns * self.plan_period
        self.next_tick = 0
        self.odom: dict[int, dict[int, tuple]] = {}
        self.faults: dict[int, dict[int, float]] = {}
        self.latest_odom: dict[int, tuple] = {}
        self.latest_fault: dict[int, float] = {}
        step = qos(topics.STEP_QOS)
        for i, name_i in enumerate(self.uavs):
            self.create_subscription(
                OdometryMsg,
                topics.odom(name_i),
                lambda data, i=i: self.on_odom(i, data),
                step,
                raw=True,
            )
            self.create_subscription(
                Float64MultiArray, topics.fault(name_i), lambda m, i=i: self.on_fault(i, m), step
            )

    # -- inputs ---------------------------------------------------------------------------------
    def _tick_stamp_ok(self, topic: str, stamp: int) -> bool:
        """Lockstep: True for a planner-tick stamp not yet used (off-grid and stale stamps are
        counted as rejected; other steps are ignored)."""
        if stamp % self.period_ns:
            self.reject(topic, "off-grid stamp")
            return False
        if stamp % self.tick_ns:
            return False
        if stamp < self.next_tick * self.tick_ns:
            self.reject(topic, "stale stamp")
            return False
        return True

    def on_odom(self, index: int, data: bytes) -> None:
        topic = topics.odom(self.uavs[index])
        stamp = cdr_header_stamp_ns(data)
        if stamp is None:
            self.reject(topic, "unreadable")
            return
        if self.lockstep and not self._tick_stamp_ok(topic, stamp):
            return
        try:
            _, odom = cv.cdr_to_odometry(data)
        except cv.MalformedMessageError as exc:
            self.reject(topic, str(exc))
            return
        if not odom.is_finite().all():
            self.reject(topic, "non-finite")
            return
        sample = (odom.position[0], float(odom.euler()[0, 2]))
        if not self.lockstep:
            self.latest_odom[index] = sample
            return
        self.odom.setdefault(stamp, {})[index] = sample
        self._advance()

    def on_fault(self, index: int, msg: Float64MultiArray) -> None:
        topic = topics.fault(self.uavs[index])
        try:
            stamp, gamma, _ = cv.msg_to_fault(msg)
        except cv.MalformedMessageError as exc:
            self.reject(topic, str(exc))
            return
        if not self.lockstep:
            self.latest_fault[index] = gamma
            return
        if not self._tick_stamp_ok(topic, stamp):
            return
        self.faults.setdefault(stamp, {})[index] = gamma
        self._advance()

    def _advance(self) -> None:
        n = len(self.uavs)
        while True:
            stamp = self.next_tick * self.tick_ns
            samples, gammas = self.odom.get(stamp, {}), self.faults.get(stamp, {})
            if len(samples) < n or len(gammas) < n:
                return
            del self.odom[stamp], self.faults[stamp]
            self._run_tick(stamp, cv.ns_to_s(stamp), samples, gammas)

    def _run_tick(self, stamp: int, t: float, samples: dict, gammas: dict, offset_ns=0) -> None:
        n = len(self.uavs)
        positions = np.array([samples[i][0] for i in range(n)])
        yaws = np.array([samples[i][1] for i in range(n)])
        fault_factors = np.array([gammas.get(i, 0.0) for i in range(n)])
        self.plan_tick(stamp, t, positions, yaws, fault_factors, offset_ns)
        self.next_tick += 1

    def plan_tick(self, stamp_ns, t, positions, yaws, fault_factors, offset_ns) -> None:
        raise NotImplementedError

    def publish_events(self, stamp_ns: int, events: list[dict], source: str | None) -> None:
        for event in events:
            values = {k: v for k, v in event.items() if k not in ("kind", "t_s", "message")}
            self.publish_event(
                stamp_ns, event["kind"], event.get("message", ""), source=source, **values
            )

    # -- realtime -------------------------------------------------------------------------------
    def on_start(self) -> None:
        if not self.lockstep:
            self.create_step_timer(self.tick_ns / 1e9, self._realtime_tick)

    def _realtime_tick(self) -> None:
        if len(self.latest_odom) < len(self.uavs):
            return
        now = self.now_ns()
        start = self.start_wall_ns or now
        self._run_tick(now, (now - start) / 1e9, self.latest_odom, self.latest_fault, start)
