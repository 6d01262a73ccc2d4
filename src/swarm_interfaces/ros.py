"""rclpy glue shared by every node: QoS objects, the node base class, raw CDR stamp reading.

:class:`SwarmNode` gives each node of the stack the same behaviour at its boundary: it announces
readiness on ``/swarm/ready``, counts every rejected input per topic and reason, publishes those
counters on ``/diagnostics``, and hears the run's start/done events on ``/swarm/events``.
"""

from __future__ import annotations

import struct
import threading
import time
from collections import Counter, deque
from collections.abc import Iterable

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from std_msgs.msg import String

from swarm_interfaces import topics
from swarm_interfaces.compiled import (
    LATE_COMPILES,
    NUMBA_LOADED,
    compiled_kernel_count,
    numba_loaded,
)
from swarm_interfaces.conversions import (
    MalformedMessageError,
    diagnostics_msg,
    event_fields,
    event_msg,
)

_RELIABILITY = {
    "reliable": ReliabilityPolicy.RELIABLE,
    "best_effort": ReliabilityPolicy.BEST_EFFORT,
}
_DURABILITY = {
    "transient_local": DurabilityPolicy.TRANSIENT_LOCAL,
    "volatile": DurabilityPolicy.VOLATILE,
}
_HISTORY = {"keep_last": HistoryPolicy.KEEP_LAST, "keep_all": HistoryPolicy.KEEP_ALL}

RUN_START = "run.start"
RUN_DONE = "run.done"


def qos(profile: dict) -> QoSProfile:
    """``rclpy.qos.QoSProfile`` of one of the profiles in :mod:`swarm_interfaces.topics`."""
    out = QoSProfile(
        history=_HISTORY[profile["history"]],
        depth=profile["depth"],
        reliability=_RELIABILITY[profile["reliability"]],
        durability=_DURABILITY[profile["durability"]],
    )
    if "liveliness_lease_s" in profile:
        out.liveliness = _LIVELINESS[profile.get("liveliness", "automatic")]
        out.liveliness_lease_duration = Duration(seconds=profile["liveliness_lease_s"])
    return out


_LIVELINESS = {
    "automatic": LivelinessPolicy.AUTOMATIC,
    "manual_by_topic": LivelinessPolicy.MANUAL_BY_TOPIC,
}
ASSERTIONS_PER_LEASE = 4
"""How often a node asserts its ``/uavN/alive`` writers' liveliness: this many times a lease."""


_STAMP = struct.Struct("<iI")


def cdr_header_stamp_ns(data: bytes) -> int | None:
    """Stamp [ns] of a CDR message whose first field is a ``builtin_interfaces/Time`` (any
    message starting with ``std_msgs/Header``, and ``rosgraph_msgs/Clock``); None if unreadable.
    """
    if len(data) < 12 or data[0] != 0 or data[1] not in (1, 3):  # CDR / PL_CDR little endian
        return None
    sec, nanosec = _STAMP.unpack_from(data, 4)
    return sec * 1_000_000_000 + nanosec


QUIET_NODE_OPTIONS = {
    "start_parameter_services": False,
    "parameter_overrides": [
        Parameter("start_type_description_service", Parameter.Type.BOOL, False)
    ],
}
"""``Node`` options of every node of the stack: no parameter services and no type-description
service. Each rclpy node otherwise creates seven services (14 DDS endpoints) that nothing here
uses (a node's configuration is the mission file), and every endpoint is announced to every other
participant: with 62 processes (20 UAVs) start-up was stuck creating them."""

INIT_ARGS = ["swarm", "--ros-args", "--disable-external-lib-logs"]
"""``rclpy.init`` arguments of every process of the stack: no spdlog log file per process. Those
files stayed empty (the node logs go to each process's stdout, in the run's ``logs/``), and
spdlog's shutdown in ``rclpy.try_shutdown`` hung a recorder for over 4 s once in 14 runs."""


class _SharedReader:
    """One DDS reader of a topic for every node of a process that reads it as CDR bytes with the
    same QoS: each message is taken once and handed to each node's callback, in the order the
    nodes subscribed (:meth:`SwarmNode.subscribe_raw`)."""

    __slots__ = ("subscription", "callbacks", "delivered")

    def __init__(self) -> None:
        self.subscription = None
        self.callbacks: list = []
        self.delivered = False

    def __call__(self, data: bytes) -> None:
        self.delivered = True
        for callback in self.callbacks:
            callback(data)


_SHARED_READERS: dict[tuple, _SharedReader] | None = None


def share_readers() -> None:
    """From now on, the nodes of this process that read one topic as CDR bytes with one QoS
    share one DDS reader (:meth:`SwarmNode.subscribe_raw`), and a message they all read is
    parsed and checked once (:meth:`SwarmNode.read_sample`).

    For a process that hosts several nodes (``--single-process``, one process per UAV): a
    ``--single-process`` 20-UAV run had 21 readers of each ``/uavN/odom`` (the controller and 19
    formation nodes, and the recorder, which keeps its own), so each sample was taken, parsed
    and checked 20 times. Call it before any node of the process exists: the nodes must all
    subscribe before the first message is delivered (a reader's history is not delivered
    twice) and are destroyed together."""
    global _SHARED_READERS
    _SHARED_READERS = {}


class _LocalBus:
    """A process of several nodes: the per-step messages (CDR bytes) its own nodes write,
    handed to its own nodes that read them in the process, as rclcpp's intra-process
    communication does for composed nodes (rclpy has none).

    A message published on a local topic still goes to DDS (the recorder of another process,
    ``ros2 topic echo``, a late joiner's transient-local history), but the nodes of this
    process read no DDS copy of it: a reader of a local topic is a callback here, not a DDS
    reader (its only writer is in this process). Each message is taken, parsed and checked
    once for all of them (:meth:`SwarmNode.read_sample`).

    Deliveries wait until the callback that published them returns, as a DDS delivery would:
    the callbacks the executor runs (a node's subscriptions and timers, through
    :meth:`SwarmNode.create_subscription` and :meth:`SwarmNode.create_timer`) drain the queue
    when they end, in publication order, each message to its readers in the order they
    subscribed. A message published outside any callback is delivered at once."""

    __slots__ = ("topics", "readers", "published", "queue", "depth")

    def __init__(self, topic_names: Iterable[str]) -> None:
        self.topics = frozenset(topic_names)
        self.readers: dict[str, list] = {name: [] for name in self.topics}
        self.published: set[str] = set()
        self.queue: deque = deque()
        self.depth = 0

    def subscribe(self, node_name: str, topic: str, callback) -> None:
        if topic in self.published:
            raise RuntimeError(f"{node_name} subscribed to {topic} after its first message")
        self.readers[topic].append(callback)

    def publisher(self, topic: str, publish):
        """``publish`` (a DDS publisher's) that also hands each message to this process's
        readers of ``topic``."""
        readers = self.readers[topic]

        def publish_here_too(data: bytes) -> None:
            publish(data)
            self.published.add(topic)
            for callback in readers:
                self.queue.append((callback, data))
            if self.depth == 0:
                self._drain()

        return publish_here_too

    def run(self, callback):
        """``callback`` as the executor runs it: the deliveries it publishes follow its end."""

        def run_then_deliver(*args):
            self.depth += 1
            try:
                result = callback(*args)
            finally:
                self.depth -= 1
            if self.depth == 0 and self.queue:
                self._drain()
            return result

        return run_then_deliver

    def _drain(self) -> None:
        queue = self.queue
        self.depth += 1
        try:
            while queue:
                callback, data = queue.popleft()
                callback(data)
        finally:
            self.depth -= 1


class _LocalReader:
    """What :meth:`SwarmNode.subscribe_raw` returns for a topic of the process's local bus:
    it has as many writers as the process has publishers on it."""

    __slots__ = ("node", "topic_name")

    def __init__(self, node: Node, topic: str) -> None:
        self.node, self.topic_name = node, topic

    def get_publisher_count(self) -> int:
        return self.node.count_publishers(self.topic_name)


_LOCAL_BUS: _LocalBus | None = None


def deliver_locally(topic_names: Iterable[str]) -> None:
    """From now on, ``topic_names`` (per-step topics whose every writer is a node of this
    process, CDR bytes) reach this process's readers through :class:`_LocalBus`. Call it
    before any node of the process exists, with :func:`share_readers`."""
    global _LOCAL_BUS
    _LOCAL_BUS = _LocalBus(topic_names)


def _qos_key(profile: QoSProfile) -> tuple:
    values = (getattr(profile, name) for name in QoSProfile.__slots__)
    return tuple(v.nanoseconds if isinstance(v, Duration) else v for v in values)


_LAST_READ: dict[str, tuple] = {}
"""Topic -> (bytes, parse, arguments, outcome) of the latest sample :meth:`SwarmNode.read_sample`
read on it: the next node handed the same bytes object (a shared reader) reuses the outcome."""


def _read_outcome(parse, data: bytes, args: tuple, kwargs: dict) -> tuple:
    """``(stamp_ns, sample, None)`` of a usable sample, or ``(None, None, reason)``."""
    try:
        stamp, sample = parse(data, *args, **kwargs)
    except MalformedMessageError as exc:
        return None, None, str(exc)
    problem = sample.row_problem()
    if problem is not None:
        return None, None, problem
    return stamp, sample, None


FINAL_ACK_TIMEOUT_S = 3.0
"""How long a node waits at the end for its readers to acknowledge what it published [s]."""


MATCH_POLL_S = 0.02
"""How often a node waiting to be ready checks that its readers have matched their writers [s]."""


class SwarmNode(Node):
    """Base class of the stack's nodes.

    Parameters
    ----------
    name : ROS node name.
    lockstep : True when driven by the lockstep clock, False for wall-clock timers.
    """

    def __init__(self, name: str, *, lockstep: bool):
        super().__init__(name, **QUIET_NODE_OPTIONS)
        self.lockstep = lockstep
        self.counters: Counter[str] = Counter()
        self.started = False
        self.ended = False
        """The run is over (``run.done`` heard): nothing more of the run is published (a
        node's final diagnostics aside)."""
        self.start_wall_ns: int | None = None
        self._ready_pub = self.create_publisher(String, topics.READY, qos(topics.EVENT_QOS))
        self._diag_pub = self.create_publisher(
            DiagnosticArray, topics.DIAGNOSTICS, qos(topics.EVENT_QOS)
        )
        self._events_pub = self.create_publisher(
            DiagnosticArray, topics.EVENTS, qos(topics.EVENT_QOS)
        )
        self._events_sub = self.create_subscription(
            DiagnosticArray, topics.EVENTS, self._on_event, qos(topics.EVENT_QOS)
        )
        self.last_stamp_ns = 0
        self.end_wall_ns: int | None = None
        """When the run ends [ns, wall clock] (realtime; from ``run.start``)."""
        self._kernels_at_ready = compiled_kernel_count()
        self._step_timers: list = []
        self.lost_uavs: set[str] = set()
        """UAVs declared lost (``topics.UAV_LOST``, by the orchestrator or the clock): no sample
        of theirs is awaited."""
        self._alive_pubs: list = []
        self._alive_stop = threading.Event()

    def keep_alive(self, uav: str, lease_s: float) -> None:
        """Hold a writer on ``/<uav>/alive`` whose DDS liveliness tells the clock this process
        of the UAV is running: a thread of its own asserts it :data:`ASSERTIONS_PER_LEASE`
        times a lease (``topics.alive_qos``), so a busy node stays alive and a killed or frozen
        process is lost within ``lease_s``."""
        from std_msgs.msg import Empty

        pub = self.create_publisher(Empty, topics.alive(uav), qos(topics.alive_qos(lease_s)))
        self._alive_pubs.append(pub)
        pub.assert_liveliness()
        threading.Thread(
            target=_assert_liveliness,
            args=(pub, lease_s / ASSERTIONS_PER_LEASE, self._alive_stop),
            name=f"alive:{topics.alive(uav)}",
            daemon=True,
        ).start()

    def destroy_node(self) -> None:
        self._alive_stop.set()  # the assertion threads stop before their writers go
        super().destroy_node()

    # -- lifecycle ------------------------------------------------------------------------------
    def announce_ready(self, matched: list | None = None) -> None:
        """Warm up (:meth:`warm_up`), then tell the clock this node has created every publisher
        and subscription and is ready to step.

        ``matched``: subscriptions that must each have matched a writer first (polled every
        ``MATCH_POLL_S``). A realtime run starts when every node is ready, and discovery on a
        loaded machine took up to 2.6 s: a controller whose odometry reader matched that late
        sent no command for the first 2.6 s of the run, and a recorder lost the first 44
        commands (more than the writer's history held). Lockstep needs no wait: the clock's
        barrier and the writers' history cover a late match."""
        waiting = [sub for sub in matched or [] if sub.get_publisher_count() < 1]
        if waiting:
            timer = None

            def poll() -> None:
                if all(sub.get_publisher_count() >= 1 for sub in waiting):
                    self.destroy_timer(timer)
                    self.announce_ready()

            timer = self.create_timer(MATCH_POLL_S, poll)
            return
        self.warm_up()
        self._kernels_at_ready = compiled_kernel_count()
        self._ready_pub.publish(String(data=self.get_name()))

    def warm_up(self) -> None:
        """Build (or load from numba's cache) the compiled kernels this node's steps run, on
        scratch copies of its state, so no step waits for the compiler (nodes with kernels
        override it)."""

    def _on_event(self, msg: DiagnosticArray) -> None:
        for event in event_fields(msg):
            if event["kind"] == RUN_START and not self.started:
                self.started = True
                # Every node of this process has warmed up by now (the run starts once all are
                # ready): counted from here, another node's warm-up is not this one's late
                # compile (in a process of several nodes it was, 3-8 per node).
                self._kernels_at_ready = compiled_kernel_count()
                self.start_wall_ns = int(event["values"].get("wall_start_ns", "0"))
                self.end_wall_ns = int(event["values"].get("wall_end_ns", "0")) or None
                self.on_start()
            elif event["kind"] == RUN_DONE:
                self.ended = True
                self.on_done(event["stamp_ns"])
            elif event["kind"] == topics.UAV_LOST:
                uav = event["values"].get("uav", "")
                if uav and uav not in self.lost_uavs:
                    self.lost_uavs.add(uav)
                    self.on_uav_lost(uav, event["stamp_ns"])

    def on_start(self) -> None:
        """Called once when the run starts (realtime nodes start their timers here)."""

    def on_uav_lost(self, uav: str, stamp_ns: int) -> None:
        """Called once per UAV declared lost (nodes that wait for its samples stop waiting; the
        supervisor counts it as gamma = 1)."""

    def on_done(self, stamp_ns: int) -> None:
        """Called when the run is over: stop the step timers, wait until every reader holds
        what this node published, publish the final counters.

        The recorder's final acknowledgement waits for every node's final counters, and the
        orchestrator stops the processes after it. A reliable writer's data is lost when its
        process stops before a reader has it, and DDS does not order one writer's messages
        against another's: a planner's final counters reached the recorder before its last
        plans had, and the bag lacked them. So the counters go out only once every writer of the
        node is acknowledged (within ``FINAL_ACK_TIMEOUT_S`` in all: the reader of a process
        that died stays matched until its lease ends, and never acknowledges)."""
        for timer in self._step_timers:
            timer.cancel()
        deadline = time.monotonic() + FINAL_ACK_TIMEOUT_S
        for pub in self.publishers:
            left = max(0.0, deadline - time.monotonic())
            if not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                self.counters[f"unacknowledged at the end {pub.topic_name}"] += 1
        self.publish_diagnostics(stamp_ns, final=True)

    def create_step_timer(self, period_s: float, callback):
        """A realtime wall-clock timer that runs until the run is over: it does nothing from
        the run's end on (``wall_end_ns`` of ``run.start``) and is cancelled at ``run.done``, so
        nothing is published past the mission's end. (Cancelled at ``run.done`` alone, a
        dynamics node whose process was busy heard of the end late and published 0.2 s past it.)"""

        def tick() -> None:
            if self.end_wall_ns is None or self.now_ns() < self.end_wall_ns:
                callback()

        timer = self.create_timer(period_s, tick)
        self._step_timers.append(timer)
        return timer

    # -- boundary -------------------------------------------------------------------------------
    def reject(self, topic: str, reason: str) -> None:
        """Count one rejected input (never propagated); warn at most once per second."""
        self.counters[f"rejected {topic} {reason}"] += 1
        self.counters["rejected"] += 1
        self.get_logger().warning(f"rejected input on {topic}: {reason}", throttle_duration_sec=1.0)

    def create_publisher(self, msg_type, topic: str, qos_profile, **kwargs):
        """rclpy's; on a topic of the process's local bus (:func:`deliver_locally`), its
        ``publish`` also hands each message to the process's readers."""
        publisher = super().create_publisher(msg_type, topic, qos_profile, **kwargs)
        if _LOCAL_BUS is not None and topic in _LOCAL_BUS.topics:
            # CDR bytes only, straight to rclpy's binding: its ``publish`` checks the type
            # and holds the handle for each call, 1.8 of 3.9 µs (a destroyed publisher's
            # binding raises ``RCLError`` all the same)
            publisher.publish = _LOCAL_BUS.publisher(topic, publisher.handle.publish_raw)
        return publisher

    def create_subscription(self, msg_type, topic: str, callback, qos_profile, **kwargs):
        """rclpy's; with a local bus, its deliveries follow each callback."""
        if _LOCAL_BUS is not None:
            callback = _LOCAL_BUS.run(callback)
        return super().create_subscription(msg_type, topic, callback, qos_profile, **kwargs)

    def create_timer(self, timer_period_sec: float, callback, *args, **kwargs):
        """rclpy's; with a local bus, its deliveries follow each callback."""
        if _LOCAL_BUS is not None:
            callback = _LOCAL_BUS.run(callback)
        return super().create_timer(timer_period_sec, callback, *args, **kwargs)

    def subscribe_raw(
        self, msg_type, topic: str, callback, qos_profile: QoSProfile, shared: bool = True
    ):
        """A subscription that hands ``callback`` each message's CDR bytes
        (:mod:`swarm_interfaces.cdr`); after :func:`share_readers`, one reader per topic and QoS
        serves every node of the process (``shared``: this one too), and a topic of the local
        bus (:func:`deliver_locally`) has no DDS reader here at all. Returns the (possibly
        shared) subscription, or a :class:`_LocalReader`."""
        if _LOCAL_BUS is not None and topic in _LOCAL_BUS.topics:
            _LOCAL_BUS.subscribe(self.get_name(), topic, callback)
            return _LocalReader(self, topic)
        if _SHARED_READERS is None or not shared:
            return self.create_subscription(msg_type, topic, callback, qos_profile, raw=True)
        key = (id(self.context), topic, msg_type, _qos_key(qos_profile))
        reader = _SHARED_READERS.get(key)
        if reader is None:
            reader = _SHARED_READERS[key] = _SharedReader()
            reader.subscription = self.create_subscription(
                msg_type, topic, reader, qos_profile, raw=True
            )
        elif reader.delivered:
            raise RuntimeError(f"{self.get_name()} joined the shared reader of {topic} too late")
        reader.callbacks.append(callback)
        return reader.subscription

    def read_sample(self, topic: str, parse, data: bytes, *args, **kwargs) -> tuple | None:
        """``(stamp_ns, sample)`` of a per-step message (``parse(data, *args, **kwargs)``, one of
        the ``cdr_to_*`` readers), or None: unreadable, in the wrong frame, non-finite or
        beyond physical limits, it is rejected and counted. The nodes a shared reader hands the
        same bytes to share the sample (parsed and checked once, each node counting its own
        rejections): no node modifies a sample in place. (Read-only arrays would say so, but
        the kernels compiled ahead of time take writeable arrays only.)"""
        last = _LAST_READ.get(topic)
        if last is not None and last[0] is data and last[1] is parse and last[2] == (args, kwargs):
            outcome = last[3]
        else:
            outcome = _read_outcome(parse, data, args, kwargs)
            _LAST_READ[topic] = (data, parse, (args, kwargs), outcome)
        stamp, sample, problem = outcome
        if problem is not None:
            self.reject(topic, problem)
            return None
        return stamp, sample

    def read_step_sample(
        self, topic: str, parse, data: bytes, period_ns: int, next_step: int, *args
    ) -> tuple | None:
        """:meth:`read_sample` of a lockstep per-step message, which must also be stamped on
        the step grid (``period_ns``) at step ``next_step`` or later (else rejected, counted:
        ``stale or off-grid stamp``)."""
        got = self.read_sample(topic, parse, data, *args)
        if got is not None and (got[0] % period_ns or got[0] < next_step * period_ns):
            self.reject(topic, "stale or off-grid stamp")
            return None
        return got

    def read_leader_path(self, msg) -> tuple | None:
        """``(stamp_ns, times [s], points)`` of a ``/swarm/leader_path`` message, its times on
        mission time (realtime: since the run's start); None (rejected, counted) if malformed."""
        from swarm_interfaces.conversions import MalformedMessageError, msg_to_path

        offset = 0 if self.lockstep else (self.start_wall_ns or 0)
        try:
            return msg_to_path(msg, offset)
        except MalformedMessageError as exc:
            self.reject(topics.LEADER_PATH, str(exc))
            return None

    def publish_diagnostics(self, stamp_ns: int, final: bool = False) -> None:
        counters = dict(self.counters)
        counters.setdefault("rejected", 0)
        counters[LATE_COMPILES] = compiled_kernel_count() - self._kernels_at_ready
        counters[NUMBA_LOADED] = numba_loaded()
        counters["final"] = int(final)
        self._diag_pub.publish(diagnostics_msg(stamp_ns, self.get_name(), counters))

    def publish_event(
        self,
        stamp_ns: int,
        kind: str,
        message: str = "",
        level: str | None = None,
        source: str | None = None,
        **values,
    ) -> None:
        """One event on ``/swarm/events``; ``source`` names the part of the node it comes from
        (default: the node's name)."""
        self._events_pub.publish(
            event_msg(stamp_ns, source or self.get_name(), kind, message, level, **values)
        )

    def now_ns(self) -> int:
        return self.get_clock().now().nanoseconds


def _assert_liveliness(publisher, period_s: float, stop: threading.Event) -> None:
    """Assert ``publisher``'s liveliness every ``period_s`` until ``stop`` (or its node is
    destroyed under it)."""
    while not stop.wait(period_s):
        try:
            publisher.assert_liveliness()
        except Exception:  # the writer is gone (its node destroyed): nothing left to assert
            return
