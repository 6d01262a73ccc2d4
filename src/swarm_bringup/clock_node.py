"""LockstepClockNode: starts the run once every node is ready, drives and ends it.

Lockstep: publishes ``/clock`` (rosgraph_msgs/Clock, simulation time) for step k when the
:class:`~swarm_bringup.lockstep.LockstepBarrier` allows, listening to every ``/uavN/cmd`` (raw,
only the stamp is read) and to the recorder's acknowledgements. Realtime: publishes the start
event with the wall-clock start time and the done event after the mission's duration.
"""

from __future__ import annotations

from geometry_msgs.msg import WrenchStamped
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Header, String

from swarm_bringup.lockstep import LockstepBarrier
from swarm_interfaces import topics
from swarm_interfaces.cdr import clock_bytes
from swarm_interfaces.conversions import time_ns
from swarm_interfaces.ros import RUN_DONE, RUN_START, SwarmNode, cdr_header_stamp_ns, qos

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
    ):
        super().__init__("lockstep_clock", lockstep=lockstep)
        self.expected = set(expected_nodes)
        self.ready: set[str] = set()
        self.period_ns = int(control_period_ns)
        self.last_step = int(last_step)
        self.barrier = LockstepBarrier(
            uavs,
            control_period_ns,
            last_step,
            topics.RECORDER_WINDOW_STEPS if recorder else None,
        )
        self.finished = False
        self.clock_pub = self.create_publisher(Clock, topics.CLOCK, qos(topics.STEP_QOS))
        self.create_subscription(String, topics.READY, self.on_ready, qos(topics.EVENT_QOS))
        if lockstep:
            for uav in uavs:
                self.create_subscription(
                    WrenchStamped,
                    topics.cmd(uav),
                    lambda data, uav=uav: self.on_cmd(uav, data),
                    qos(topics.STEP_QOS),
                    raw=True,
                )
            self.create_subscription(Header, topics.LOCKSTEP_ACK, self.on_ack, qos(topics.ACK_QOS))
        # Not needed by the clock itself (it waits for the others), but a run that never starts
        # then names the clock too when its process is the one that did not come up.
        self.announce_ready()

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
                nodes=len(self.ready),
            )
            if self.lockstep:
                self._advance()
            else:
                self.create_timer(self.last_step * self.period_ns / 1e9, self._realtime_done)

    def on_cmd(self, uav: str, data: bytes) -> None:
        stamp = cdr_header_stamp_ns(data)
        if stamp is None:
            self.reject(topics.cmd(uav), "unreadable")
            return
        self.barrier.on_command(uav, stamp)
        self._advance()

    def on_ack(self, msg: Header) -> None:
        if msg.frame_id == RECORDER_NODE:
            self.barrier.on_recorder_ack(time_ns(msg.stamp) // self.period_ns)
            self._advance()

    def _advance(self) -> None:
        if not self.started or self.finished:
            return
        for step in self.barrier.next_steps():
            self.clock_pub.publish(clock_bytes(self.barrier.stamp_ns(step)))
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
