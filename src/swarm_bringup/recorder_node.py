"""RecorderNode: writes every topic of the run to a rosbag2-compatible MCAP bag.

Subscriptions are raw (the CDR bytes go to the bag untouched). The log time of a message whose
first field is a stamp (Header or Clock) is that stamp, otherwise the latest clock time in
lockstep or, in realtime, the time the message reached the recorder. With ``send_times``
(realtime runs) the publish time is the DDS source timestamp, when the publisher sent the
message: the odometry-to-command latency is measured from it (the recorder may lag behind the
run, so its receive time would not do). Lockstep bags keep publish time = log time, so two runs
give the same bag.

In realtime the recorded topics are not read through the executor: their subscriptions sit on
a second node that no executor spins (``<recorder>_taps``), and a timer takes whatever each
holds every ``DRAIN_PERIOD_S``, with each message's DDS timestamps (``take_message``). rclpy's
``EventsExecutor`` cannot hand those timestamps to a callback, and the
``SingleThreadedExecutor`` that can cost 385 µs of CPU a message against 97 µs taken this way
(``docs/performance.md``): with 5 UAVs at 100 Hz (1,500 per-step messages a second) the
recorder fell behind and kept fewer than a fifth of them.

In lockstep the recorder acknowledges step k on ``/swarm/lockstep_ack`` once it holds every
per-step topic's sample of step k (every ``RECORDER_ACK_PERIOD_STEPS`` steps, and the last step);
the clock never runs more than ``RECORDER_WINDOW_STEPS`` ahead of that, so nothing is ever
dropped. A recorder that dies leaves a bag the orchestrator recovers (``swarm bag recover``).
"""

from __future__ import annotations

from pathlib import Path

from rclpy.node import Node
from std_msgs.msg import Header

from swarm_bringup.clock_node import RECORDER_NODE
from swarm_interfaces import topics
from swarm_interfaces.bag import FLUSH_PERIOD_S, BagWriter, message_class
from swarm_interfaces.conversions import time_msg
from swarm_interfaces.ros import QUIET_NODE_OPTIONS, SwarmNode, cdr_header_stamp_ns, qos

DRAIN_PERIOD_S = 0.01
"""Realtime: how often the recorder takes the messages its topics hold [s]; a topic's queue
(``spec.qos`` depth, 200 on the step topics) holds seconds of them."""

FLUSH_PERIOD_NS = 1_000_000_000
"""In lockstep the bag is flushed at every whole second of simulated time: a killed recorder
loses at most a second of the run, however fast or slow the run goes."""
LOCKSTEP_WALL_FLUSH_S = 5.0
"""In lockstep the writer's own wall-clock flush (``FLUSH_PERIOD_S`` in realtime) is only a
backstop for a run whose simulated time stands still. Each flush closes an MCAP chunk, and the
writer keeps every chunk's index (2.5 kB with 30 channels) for the summary it writes at the end:
flushed every 0.5 s of wall time as well, a 5-UAV soak at 0.42x grew the recorder 7.3 % in 10
simulated minutes (3,600 chunks); one chunk per simulated second is 4.5 MB in 30 minutes."""


class RecorderNode(SwarmNode):
    def __init__(
        self,
        bag_dir: Path,
        specs: list[topics.TopicSpec],
        final_reporters: list[str],
        control_period_ns: int,
        *,
        last_step: int | None = None,
        lockstep: bool = True,
        send_times: bool = False,
        custom_data: dict[str, str] | None = None,
        metadata_records: dict[str, dict[str, str]] | None = None,
    ):
        super().__init__(RECORDER_NODE, lockstep=lockstep)
        self.bag = BagWriter(
            bag_dir,
            custom_data=custom_data or {},
            metadata_records=metadata_records,
            flush_period_s=LOCKSTEP_WALL_FLUSH_S if lockstep else FLUSH_PERIOD_S,
        )
        self.period_ns = int(control_period_ns)
        self.latest_ns = 0
        self.per_step_latest: dict[str, int] = {s.name: -1 for s in specs if s.per_step}
        self.acked_step = -1
        self.last_step = last_step
        self.stamped = {s.name for s in specs if s.msg_type in topics.STAMPED_TYPES}
        self.final_reporters = set(final_reporters)
        self.finals: set[str] = set()
        self.ack_pub = self.create_publisher(Header, topics.LOCKSTEP_ACK, qos(topics.ACK_QOS))
        self._taps = None
        self._tapped: list[tuple[str, object, type]] = []
        self._awaited: list = []
        """Realtime: the tapped per-step subscriptions whose writer must be matched before the
        recorder is ready (:meth:`SwarmNode.announce_ready`)."""
        if send_times:
            self._taps = Node(f"{RECORDER_NODE}_taps", context=self.context, **QUIET_NODE_OPTIONS)
        for spec in specs:
            self.bag.add_topic(spec.name, spec.msg_type, [spec.qos])
            cls = message_class(spec.msg_type)
            if self._taps is not None:
                sub = self._taps.create_subscription(
                    cls, spec.name, _never_called, qos(spec.qos), raw=True
                )
                self._tapped.append((spec.name, sub.handle, cls))
                if spec.per_step and spec.name != topics.CLOCK:  # no /clock in realtime
                    self._awaited.append(sub)
                continue
            self.subscribe_raw(
                cls,
                spec.name,
                lambda data, name=spec.name: self.on_message(name, data),
                qos(spec.qos),
                shared=False,
            )
        if self._taps is not None:
            self.create_timer(DRAIN_PERIOD_S, self.drain)
        # Realtime: ready once every per-step writer is matched (a writer matched later than
        # its 2 s of history reaches back lost its first samples to the bag).
        self.announce_ready(matched=self._awaited)

    def drain(self) -> None:
        """Realtime: record every message the tapped topics hold, each with its DDS source
        timestamp (publish time) and reception timestamp (log time of unstamped messages)."""
        for name, handle, cls in self._tapped:
            with handle:
                while (taken := handle.take_message(cls, True)) is not None:
                    data, info = taken
                    self.on_message(
                        name,
                        data,
                        info.get("source_timestamp") or None,
                        info.get("received_timestamp") or None,
                    )

    def on_message(
        self, topic: str, data: bytes, sent_ns: int | None = None, received_ns: int | None = None
    ) -> None:
        """Record one message; ``sent_ns``: its DDS source timestamp (the bag's publish time);
        ``received_ns``: when it reached this process (realtime log time if unstamped)."""
        stamp = cdr_header_stamp_ns(data) if topic in self.stamped else None
        log_ns = stamp
        if log_ns is None:
            log_ns = received_ns if received_ns is not None else self._fallback_ns()
        self.bag.write(topic, data, log_ns, sent_ns)
        if topic == topics.CLOCK and stamp is not None and self._next_step(stamp):
            if self.lockstep and stamp // FLUSH_PERIOD_NS > self.latest_ns // FLUSH_PERIOD_NS:
                self.bag.flush()  # a recorder killed now loses under a second of the run
            self.latest_ns = stamp
        if topic in self.per_step_latest and stamp is not None:
            if stamp > self.per_step_latest[topic]:
                self.per_step_latest[topic] = stamp
                # What every per-step topic holds is at most this stamp's step: no ack can be
                # due before it is an ack period on (or the last step), so the minimum over
                # all of them (60 for 20 UAVs) is left alone until then.
                step = stamp // self.period_ns
                if step - self.acked_step >= topics.RECORDER_ACK_PERIOD_STEPS or (
                    self.last_step is not None and step >= self.last_step
                ):
                    self._maybe_ack()
        if topic == topics.DIAGNOSTICS:
            self._note_final(data)

    def _next_step(self, stamp: int) -> bool:
        """The clock's steps come one period apart, in order: only those move the time the
        recorder logs unstamped messages at (a stray ``/clock`` message is recorded as it
        came, and counted, but moves nothing)."""
        if stamp == self.latest_ns + self.period_ns or (stamp == 0 and self.latest_ns == 0):
            return True
        if stamp != self.latest_ns:
            self.reject(topics.CLOCK, "not the clock's next step")
        return False

    def _fallback_ns(self) -> int:
        return self.latest_ns if self.lockstep else self.now_ns()

    def _maybe_ack(self) -> None:
        if not self.lockstep:
            return
        complete = min(self.per_step_latest.values())
        step = complete // self.period_ns
        if complete < 0 or step <= self.acked_step:
            return
        last = self.last_step is not None and step >= self.last_step
        if last or step - self.acked_step >= topics.RECORDER_ACK_PERIOD_STEPS:
            self.acked_step = step
            self.ack_pub.publish(Header(stamp=time_msg(complete), frame_id=RECORDER_NODE))

    def on_uav_lost(self, uav: str, stamp_ns: int) -> None:
        """A lost UAV's per-step topics no longer gate the acknowledgements, and its nodes are
        not waited for at the end."""
        for topic in (topics.odom(uav), topics.setpoint(uav), topics.cmd(uav)):
            self.per_step_latest.pop(topic, None)
        self.final_reporters = {n for n in self.final_reporters if not n.startswith(f"{uav}_")}
        self._maybe_ack()
        self._maybe_final()

    def _note_final(self, data: bytes) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.serialization import deserialize_message

        msg = deserialize_message(data, DiagnosticArray)
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            if values.get("final") == "1":
                self.finals.add(status.hardware_id)
        self._maybe_final()

    def _maybe_final(self) -> None:
        if self.final_reporters and self.final_reporters <= self.finals:
            self.ack_pub.publish(
                Header(stamp=time_msg(self.latest_ns), frame_id=f"{RECORDER_NODE}/final")
            )
            self.final_reporters = set()

    def close(self) -> None:
        if self._taps is not None:
            self.drain()  # what arrived since the last timer
        self.bag.close()

    def destroy_node(self) -> None:
        if self._taps is not None:
            self._taps.destroy_node()
            self._taps = None
        super().destroy_node()


def _never_called(_data) -> None:
    """Callback of a tapped subscription: its node is never spun (``RecorderNode.drain``)."""
