"""LockstepClockNode: starts the run once every node is ready, drives and ends it.

Lockstep: publishes ``/clock`` (rosgraph_msgs/Clock, simulation time) for step k when the
:class:`~swarm_bringup.lockstep.LockstepBarrier` allows, listening to every ``/uavN/cmd`` (raw,
only the stamp is read) and to the recorder's acknowledgements. Realtime: publishes the start
event with the wall-clock start time and the done event after the mission's duration.

Lockstep team missions: the clock also gathers every UAV's ``/uavN/odom`` sample of each step
and publishes them as one ``/swarm/state`` message once every UAV not lost has sent its own: a
follower's formation node reads that one message instead of every UAV's odometry (N - 1 nodes
each hearing N topics were most of a large team's deliveries). The odometry stamped k + 1 is
also what tells the barrier that the command stamped k arrived (the dynamics fly each command
as it comes), so the clock reads no command: N deliveries a step fewer, on the busiest process
of a large team (``LockstepBarrier(commands_heard=False)``).

Both modes: the clock watches the DDS liveliness of every UAV's processes (``/uavN/alive``).
When one stops asserting it for the mission's ``reliability.lease_s`` (in lockstep at least
``node_process.LOCKSTEP_MIN_LEASE_S``), is still not back a lease later and the UAV's commands
have stopped (in lockstep: the barrier has waited a lease for it), the clock declares the UAV
lost (event ``uav.lost``), stops waiting for its commands, and the run goes on without it (a
run that loses every UAV fails).
(The orchestrator declares a UAV whose process exits at once; this watch finds the ones that
freeze or that it cannot see.)
"""

from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry as OdometryMsg
from rclpy.event_handler import SubscriptionEventCallbacks
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Empty, Float64MultiArray, Header, String

from swarm_bringup.lockstep import LockstepBarrier
from swarm_interfaces import topics
from swarm_interfaces.cdr import clock_bytes
from swarm_interfaces.conversions import cdr_to_odometry, swarm_state_to_cdr, time_ns
from swarm_interfaces.ros import RUN_DONE, RUN_START, SwarmNode, cdr_header_stamp_ns, qos
from swarm_interfaces.state import Odometry

RECORDER_NODE = "recorder"


class LockstepClockNode(SwarmNode):
    def __init__(
        self,
        uavs: list[str],
        control_period_ns: int,
        last_step: int,
        expected_nodes: list[str],
        *,
        lockstep: bool = True,
        recorder: bool = True,
        lease_s: float = 0.5,
        bridged: tuple[str, ...] = (),
        health_topics: bool = False,
        swarm_state: bool = False,
    ):
        """``swarm_state``: lockstep, gather and publish ``/swarm/state`` (team missions).
        ``health_topics``: realtime, the controllers send ``/uavN/health`` with the first
        command of every planner tick (team missions; for a tick under half the lease): the
        silence watch hears that instead of every command, a tenth of the deliveries (at 100 Hz
        the clock spent 8-9 % of a core on the 5 UAVs' commands)."""
        super().__init__("lockstep_clock", lockstep=lockstep)
        self.expected = set(expected_nodes)
        self.ready: set[str] = set()
        self.period_ns = int(control_period_ns)
        self.last_step = int(last_step)
        # Each command known from the odometry that follows it: no command read.
        commands_from_odometry = lockstep and swarm_state
        self.barrier = LockstepBarrier(
            uavs,
            control_period_ns,
            last_step,
            topics.RECORDER_WINDOW_STEPS if recorder else None,
            commands_heard=not commands_from_odometry,
        )
        self.finished = False
        self.clock_pub = self.create_publisher(Clock, topics.CLOCK, qos(topics.STEP_QOS))
        self.uavs = list(uavs)
        self.state_pub = None
        self.state_samples: dict[int, dict[int, Odometry]] = {}
        """Step stamp [ns] -> UAV index -> its odometry sample of the step (``/swarm/state``)."""
        self.state_step = 0
        """The next step whose ``/swarm/state`` is to be published."""
        if lockstep and swarm_state:
            step = qos(topics.STEP_QOS)
            self.state_pub = self.create_publisher(Float64MultiArray, topics.SWARM_STATE, step)
            for i, uav in enumerate(self.uavs):
                self.subscribe_raw(
                    OdometryMsg, topics.odom(uav), lambda data, i=i: self.on_odom(i, data), step
                )
        self.create_subscription(String, topics.READY, self.on_ready, qos(topics.EVENT_QOS))
        self.last_heard_ns: dict[str, int] = {}
        """When each UAV's latest sign that it still flies arrived [ns, monotonic]: a command,
        or in realtime its health report (team missions) or, bridged, its odometry."""
        for uav in [] if commands_from_odometry else uavs:
            # A bridged UAV (a real drone behind its adapter, realtime only) sends no commands:
            # its odometry is what shows it is still flying.
            bridged_uav = uav in bridged and not lockstep
            if bridged_uav:
                msg_type, topic, profile = OdometryMsg, topics.odom(uav), topics.LATEST_QOS
            elif health_topics and not lockstep:
                msg_type, topic, profile = DiagnosticArray, topics.health(uav), topics.EVENT_QOS
            else:
                msg_type, topic = WrenchStamped, topics.cmd(uav)
                profile = topics.STEP_QOS if lockstep else topics.LATEST_QOS
            self.subscribe_raw(
                msg_type, topic, lambda data, uav=uav: self.on_cmd(uav, data), qos(profile)
            )
        if lockstep:
            self.create_subscription(Header, topics.LOCKSTEP_ACK, self.on_ack, qos(topics.ACK_QOS))
        self.lease_s = float(lease_s)
        self.not_alive: dict[str, int] = {}
        self._suspects: dict[str, object] = {}
        """UAVs whose liveliness lapsed, with the timer that confirms the loss."""
        self._step_sent_ns = time.monotonic_ns()
        """When the clock published its latest step [ns, monotonic] (lockstep)."""
        self._alive_subs = [
            self.create_subscription(
                Empty,
                topics.alive(uav),
                lambda _msg: None,
                qos(topics.alive_qos(self.lease_s)),
                event_callbacks=SubscriptionEventCallbacks(
                    liveliness=lambda info, uav=uav: self.on_liveliness(uav, info)
                ),
            )
            for uav in uavs
        ]
        # Not needed by the clock itself (it waits for the others), but a run that never starts
        # then names the clock too when its process is the one that did not come up.
        self.announce_ready()

    def on_liveliness(self, uav: str, info) -> None:
        """The liveliness of the writers on ``/<uav>/alive`` changed. A writer that stops
        asserting it (not a clean close: that unmatches it without a not-alive count) makes the
        UAV a suspect; if it is still not alive ``lease_s`` later and its commands stopped too
        (:meth:`_silent`), one of the UAV's processes died or froze, and the UAV is lost. (On a
        loaded machine a writer's liveliness can lapse for a moment and come back: measured up
        to 0.17 s with a 0.5 s lease, 4 UAVs in realtime on 2 cores.) A process that exits is
        declared by the orchestrator at once; this catches the ones that freeze or that it
        cannot see (on another host)."""
        self.not_alive[uav] = info.not_alive_count
        if info.not_alive_count_change <= 0 or uav in self.lost_uavs or self.finished:
            return
        if uav not in self._suspects:
            self._suspects[uav] = self.create_timer(
                self.lease_s, lambda uav=uav: self._confirm_lost(uav)
            )

    def _silent(self, uav: str) -> bool:
        """The UAV's commands stopped too, for a lease: in lockstep the barrier has waited
        that long for its command of the current step, in realtime none came (a bridged UAV's
        odometry, which its adapter publishes, stands for its commands; in a team mission, its
        health reports, which its controller sends with a command every planner tick). A
        writer whose liveliness lapsed while its commands flow is alive: seen in realtime on 2
        cores, when another UAV's process died, for 0.7 s. In lockstep, behind the barrier
        alone is every UAV whose step is pending (with one UAV, always): a hover's only UAV,
        its process starved for about 1 s on 2 cores, was lost at 10.8 s of 20 in a CI run
        before the wait was asked for too."""
        if self.lockstep:
            behind = self.barrier.command_step.get(uav, self.barrier.step) < self.barrier.step
            waited_ns = time.monotonic_ns() - self._step_sent_ns
            return behind and waited_ns > self.lease_s * 1e9
        last = self.last_heard_ns.get(uav)
        return last is None or time.monotonic_ns() - last > self.lease_s * 1e9

    def _confirm_lost(self, uav: str) -> None:
        timer = self._suspects.pop(uav, None)
        if timer is None:
            # A timer that expired twice before its first event ran (the EventsExecutor queues
            # each expiry; 20 UAVs starting on 2 cores): its second event finds it destroyed.
            # Once this raised KeyError and ended the clock before step 0.
            return
        self.destroy_timer(timer)
        if uav in self.lost_uavs or self.finished:
            return
        if self.not_alive.get(uav, 0) <= 0:
            return  # it came back
        if not self.started or not self._silent(uav):
            self._suspects[uav] = self.create_timer(
                self.lease_s, lambda uav=uav: self._confirm_lost(uav)
            )  # look again while its liveliness stays lapsed
            return
        self.lost_uavs.add(uav)
        self.barrier.remove_uav(uav)
        self._publish_states()
        stamp = max(self.barrier.step, 0) * self.period_ns if self.lockstep else self.now_ns()
        self.publish_event(
            stamp,
            topics.UAV_LOST,
            f"{uav} lost: a process of it stopped asserting liveliness"
            f" (lease {self.lease_s:g} s) and did not come back within {self.lease_s:g} s",
            level="error",
            uav=uav,
            lease_s=self.lease_s,
        )
        self._advance()

    def on_uav_lost(self, uav: str, stamp_ns: int) -> None:
        """Someone else declared it (the orchestrator, which saw its process exit)."""
        self.barrier.remove_uav(uav)
        self._publish_states()
        self._advance()

    def on_ready(self, msg: String) -> None:
        self.ready.add(msg.data)
        if not self.started and self.expected <= self.ready:
            self.started = True
            wall = self.now_ns()
            self.publish_event(
                0 if self.lockstep else wall,
                RUN_START,
                "all nodes ready",
                wall_start_ns=wall,
                wall_end_ns=wall + self.last_step * self.period_ns,
                nodes=len(self.ready),
            )
            if self.lockstep:
                self._advance()
            else:
                self.create_timer(self.last_step * self.period_ns / 1e9, self._realtime_done)

    def on_cmd(self, uav: str, data: bytes) -> None:
        self.last_heard_ns[uav] = time.monotonic_ns()
        if not self.lockstep:
            return
        stamp = cdr_header_stamp_ns(data)
        if stamp is None:
            self.reject(topics.cmd(uav), "unreadable")
            return
        self.barrier.on_command(uav, stamp)
        self._advance()

    def on_odom(self, index: int, data: bytes) -> None:
        uav = self.uavs[index]
        topic = topics.odom(uav)
        got = self.read_step_sample(
            topic, cdr_to_odometry, data, self.period_ns, self.state_step, uav
        )
        if got is None:
            return
        stamp, odom = got
        self.state_samples.setdefault(stamp, {})[index] = odom
        self._publish_states()
        self.barrier.on_command(uav, stamp - self.period_ns)  # it answers the command stamped k-1
        self._advance()

    def _publish_states(self) -> None:
        """``/swarm/state`` of every step whose samples are all in (a lost UAV's row absent)."""
        if self.state_pub is None:
            return
        while True:
            stamp = self.state_step * self.period_ns
            samples = self.state_samples.get(stamp)
            if samples is None:
                return
            if len(samples) + len(self.lost_uavs) < len(self.uavs):
                return  # (counted first: a look at each UAV per sample is O(N²) a step)
            if any(i not in samples for i, u in enumerate(self.uavs) if u not in self.lost_uavs):
                return
            del self.state_samples[stamp]
            self.state_pub.publish(swarm_state_to_cdr(stamp, self.uavs, samples))
            self.state_step += 1

    def on_ack(self, msg: Header) -> None:
        if msg.frame_id == RECORDER_NODE:
            self.barrier.on_recorder_ack(time_ns(msg.stamp) // self.period_ns)
            self._advance()

    def _advance(self) -> None:
        if not self.started or self.finished:
            return
        for step in self.barrier.next_steps():
            self.clock_pub.publish(clock_bytes(self.barrier.stamp_ns(step)))
            self._step_sent_ns = time.monotonic_ns()
        if self.barrier.done:
            self.finished = True
            self.publish_event(
                self.barrier.stamp_ns(self.last_step), RUN_DONE, f"{self.last_step} steps"
            )

    def _realtime_done(self) -> None:
        if not self.finished:
            self.finished = True
            self.publish_event(self.now_ns(), RUN_DONE, "duration elapsed")

    def on_start(self) -> None:  # the clock starts the run itself
        pass
