"""The planner side of the stack as ROS 2 glue: per planner tick, the odometry and the fault
factor of every UAV, the FTCC supervisor around the mission's own planner.

:class:`SupervisedPlannerNode` is the base of both planner nodes (the formation schedule's
:class:`~swarm_bringup.planner_node.FormationPlannerNode` and the fire mission's
:class:`~fire_gcs.node.GroundStationNode`). It hosts the supervisor's core
(:class:`~ftcc_supervisor.supervisor.FtccSupervisor`): the supervisor's decision and the plan
are one ``/swarm/formation`` message per tick, so the supervisor runs in the node that publishes
it (a separate process would add a hop to every tick and a second writer of the plan).

Subscribes every UAV's odometry (raw): in lockstep ``/uavN/tick_odom``, the samples stamped at a
planner tick, which its dynamics node publishes besides ``/uavN/odom``; in realtime ``/uavN/odom``;
and ``/uavN/fault``. Lockstep: tick j runs once the odometry and the fault report of every UAV
stamped j are in. Realtime: a timer at the planner rate ticks with the latest of each.
Subclasses implement :meth:`plan_tick`.
"""

from __future__ import annotations

import numpy as np
from nav_msgs.msg import Odometry as OdometryMsg
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray

from ftcc_supervisor.supervisor import FtccSupervisor
from swarm_interfaces import conversions as cv
from swarm_interfaces import topics
from swarm_interfaces.ros import SwarmNode, cdr_header_stamp_ns, qos

SUPERVISOR = "ftcc_supervisor"
"""Source of the supervisor's events."""


REPEAT_NS = 1_000_000_000
"""How far back a restarted planner publishes its predecessor's plans again [ns]: a SIGKILLed
planner's last plans (0.4 s of them in one run) reached the followers but not the recorder."""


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
        recover: bool = False,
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
        self.lost: set[int] = set()
        """UAVs declared lost (``topics.UAV_LOST``): ticks go on without their samples, with
        their last known position and gamma = 1."""
        self.last_known: dict[int, tuple] = {}
        self.replaying = False
        """True while a restarted planner runs ticks its predecessor already published
        (:meth:`plan_tick` then updates the supervisor and publishes no events)."""
        self.repeating = False
        """True for the replayed ticks of the last ``REPEAT_NS`` before the first new one:
        their plans are published again (a reader that had not yet got them from the dead
        predecessor, such as the recorder, gets them now; the followers drop repeats)."""
        self.recovering = bool(recover) and lockstep
        self._first_odom: dict[int, int] = {}
        self._newest_odom_ns = -1
        self._clock_ns = -1
        self._clock_first_ns = -1
        """The first clock step a restart heard: its history's oldest (oldest first)."""
        if self.recovering:
            # The writers' histories (STEP_QOS: the last 200 steps) hold what a restart needs:
            # each UAV's odometry and fault reports, and the clock's latest step.
            self.next_tick = None
            # Its own reader (not subscribe_raw's shared one): destroyed once recovered.
            self._clock_sub = self.create_subscription(
                Clock, topics.CLOCK, self._on_clock, qos(topics.STEP_QOS), raw=True
            )
        step = qos(topics.STEP_QOS)
        # Lockstep: the tick samples only (``topics.tick_odom``); realtime: the newest of all.
        odom_topic = topics.tick_odom if lockstep else topics.odom
        self.odom_topics = [odom_topic(name_i) for name_i in self.uavs]
        for i, (name_i, topic) in enumerate(zip(self.uavs, self.odom_topics, strict=True)):
            self.subscribe_raw(OdometryMsg, topic, lambda data, i=i: self.on_odom(i, data), step)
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
        if self.next_tick is None:
            return True  # a restart that has not found its first tick yet
        if stamp < self.next_tick * self.tick_ns:
            if not self.recovering:  # a restart reads the writers' older history: not garbage
                self.reject(topic, "stale stamp")
            return False
        return True

    def on_odom(self, index: int, data: bytes) -> None:
        topic = self.odom_topics[index]
        stamp = cdr_header_stamp_ns(data)
        if stamp is None:
            self.reject(topic, "unreadable")
            return
        if self.lockstep and not self._tick_stamp_ok(topic, stamp):
            return
        got = self.read_sample(topic, cv.cdr_to_odometry, data, self.uavs[index])
        if got is None:
            return
        _, odom = got
        sample = (odom.position[0], float(odom.euler()[0, 2]))
        self.last_known[index] = sample
        if self.recovering:
            self._first_odom.setdefault(index, stamp)
            self._newest_odom_ns = max(self._newest_odom_ns, stamp)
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
        if index in self.lost:
            return  # gamma = 1 from the loss on, whatever arrives late
        if not self.lockstep:
            self.latest_fault[index] = gamma
            return
        if not self._tick_stamp_ok(topic, stamp):
            return
        self.faults.setdefault(stamp, {})[index] = gamma
        self._advance()

    def on_uav_lost(self, uav: str, stamp_ns: int) -> None:
        index = self.uavs.index(uav) if uav in self.uavs else None
        if index is None:
            return
        self.lost.add(index)
        self.latest_fault[index] = 1.0
        if index not in self.latest_odom and index in self.last_known:
            self.latest_odom[index] = self.last_known[index]
        if self.lockstep:
            self._advance()

    def _on_clock(self, data: bytes) -> None:
        stamp = cdr_header_stamp_ns(data)
        if stamp is not None:
            self._clock_ns = max(self._clock_ns, stamp)
            if self._clock_first_ns < 0:
                self._clock_first_ns = stamp
            if self.recovering:
                self._advance()  # the odometry may all be in and only the clock awaited

    def _recovered_start(self) -> bool:
        """A restart starts at the first tick every UAV's odometry history reaches back to
        (histories arrive oldest first), once each has sent its first sample and the clock's
        history has caught up with the newest odometry: a dynamics node publishes step k only
        after the clock did, so an older clock step is one whose history is still arriving (a
        clock 0.8 s out of date once made the restart publish 19 plans twice, with their
        events); and the clock's history all in: once it spans the writer's depth
        (``STEP_HISTORY_DEPTH`` steps), its newest step is the clock's step. The odometry
        history, 200 planner ticks, reaches 20 s back against the clock's 2 s, so its newest
        sample may be older than the clock's oldest step while both are still arriving; a
        restart that started then once published 16 plans twice, where it repeats 11 at most.
        (A clock history from step 0, a restart in the run's first 2 s, cannot show it is all
        in: the odometry's newest sample bounds it then.)"""
        if self.next_tick is not None:
            return True
        waited = [i for i in range(len(self.uavs)) if i not in self.lost]
        if any(i not in self._first_odom for i in waited):
            return False
        if self._clock_ns < self._newest_odom_ns:
            return False
        spanned = self._clock_ns - self._clock_first_ns
        if self._clock_first_ns > 0 and spanned < (topics.STEP_HISTORY_DEPTH - 1) * self.period_ns:
            return False
        oldest = max(self._first_odom[i] for i in waited)
        first_heard = -(-oldest // self.tick_ns)
        start = self.recovery_start_tick(first_heard)
        if start is not None and start < first_heard:
            raise RuntimeError(
                f"{self.get_name()}: cannot recover: its state is of tick {start}, the odometry"
                f" history reaches back to tick {first_heard} only"
            )
        self.next_tick = first_heard if start is None else start
        for table in (self.odom, self.faults):
            for stamp in [s for s in table if s < self.next_tick * self.tick_ns]:
                del table[stamp]
        return True

    def recovery_start_tick(self, first_heard: int) -> int | None:
        """The tick a restart runs first, its state then being that of the ticks before, or
        None: ``first_heard``, the first every UAV's odometry history reaches back to (the
        supervisor's state follows from the recent fault reports and odometry alone). Called
        once, when the histories are in (the clock's latest step is ``_clock_ns``)."""
        return None

    def _advance(self) -> None:
        if self.recovering and not self._recovered_start():
            return
        waited = [i for i in range(len(self.uavs)) if i not in self.lost]
        while True:
            stamp = self.next_tick * self.tick_ns
            samples, gammas = self.odom.get(stamp, {}), self.faults.get(stamp, {})
            if any(i not in samples or i not in gammas for i in waited):
                return
            self.odom.pop(stamp, None)
            self.faults.pop(stamp, None)
            for i in self.lost:
                gammas[i] = 1.0
                if i not in samples:
                    samples[i] = self.last_known.get(i, (np.zeros(3), 0.0))
            self._run_tick(stamp, cv.ns_to_s(stamp), samples, gammas)

    def _run_tick(self, stamp: int, t: float, samples: dict, gammas: dict, offset_ns=0) -> None:
        if self.recovering:
            # The clock has published step S: the followers flew up to step S - 1 and so
            # used every plan up to tick S - 2. From tick S - 1 on the restart publishes (an
            # out-of-date S only makes it publish a plan twice, never skip one).
            first_needed = self._clock_ns - self.period_ns
            self.replaying = stamp < first_needed
            self.repeating = first_needed - REPEAT_NS <= stamp < first_needed
            if not self.replaying:
                self.recovering = False
                self.destroy_subscription(self._clock_sub)
                self.publish_event(
                    stamp, "plan.recovered", f"restarted planner publishes from tick {stamp}"
                )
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
        if any(i not in self.latest_odom for i in range(len(self.uavs)) if i not in self.lost):
            return
        for i in self.lost:
            self.latest_odom.setdefault(i, (np.zeros(3), 0.0))
        now = self.now_ns()
        start = self.start_wall_ns or now
        self._run_tick(now, (now - start) / 1e9, self.latest_odom, self.latest_fault, start)
