"""Launching a mission through the ROS 2 stack: processes, readiness, progress, clean stop.

Each role of :func:`~swarm_bringup.node_process.plan_roles` runs as its own process (or each
UAV's nodes in one process with ``process_per_uav``, or all in one with ``single_process``), on
a DDS domain of its own with localhost-only discovery. The orchestrator watches the run from a
small rclpy node of its own: readiness and start from ``/swarm/ready`` and ``/swarm/events``,
progress from the recorder's acknowledgements on ``/swarm/lockstep_ack`` (lockstep) or the wall
clock (realtime), the end from the clock's ``run.done`` event and the recorder's final
acknowledgement. Nothing is synchronised with sleeps: every wait is on a condition with a
deadline.

Stopping (at the end, on Ctrl-C, or when a process dies): SIGINT to every node process but the
recorder, then to the recorder (it finalises the bag), SIGKILL for anything still alive after
``STOP_GRACE_S`` (plus ``STOP_S_PER_PROCESS`` each); a process killed or exiting non-zero fails
the run.

A UAV's process that dies mid-run does not fail it: the UAV is lost (the orchestrator publishes
``uav.lost``; the clock does for a process that freezes, from its DDS liveliness), the supervisor
re-forms the team without it, the UAV's other processes are stopped, and
``RunOutcome.lost_uavs`` says which process died and when. A formation planner that dies is
started again (``--recover``, ``RunOutcome.respawns``). The clock, the recorder or a fire
mission's ground station dying ends the run; a recorder's torn bag is recovered.
"""

from __future__ import annotations

import faulthandler
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from quad_controller.lqr import DESIGNS_ENV
from swarm_bringup import fork_server, kernel_cache, scheduling
from swarm_bringup.domains import (
    LOCALHOST_PARTICIPANTS,
    DomainLease,
    allocate_domain,
    localhost_discovery_env,
    network_discovery_env,
    run_peer_range,
)
from swarm_bringup.hosts import Placement, check_namespaces
from swarm_bringup.mission import Mission, MissionError
from swarm_bringup.node_process import (
    ORCHESTRATOR_NODE,
    PLANNER,
    RECORDER,
    STACK_DUMP_SIGNAL,
    TEARDOWN_S,
    TEARDOWN_SIGNAL,
    node_name,
    plan_roles,
)
from swarm_bringup.progress import ProgressBar
from swarm_interfaces.impairment import ENV as IMPAIR_ENV
from swarm_interfaces.impairment import impairment_from_env

STOP_GRACE_S = 10.0
STALL_LISTEN_S = 3.0
"""After a stall, how long the orchestrator listens to the per-step topics to say which lag."""
STOP_S_PER_PROCESS = 0.5
"""Stop allowance per process on top of ``STOP_GRACE_S`` (2 cores shared by dozens of them)."""
READY_TIMEOUT_S = 90.0
READY_S_PER_PROCESS = 3.0
"""Start-up allowance per process on top of ``READY_TIMEOUT_S``: each imports rclpy, numpy and
numba (62 processes for 20 UAVs share the cores)."""
STALL_TIMEOUT_S = 60.0
FIRST_STEP_S_PER_PROCESS = 4.0
"""Before the first step advances, every process loads its compiled kernels at once (numba's
cache): the stall allowance grows by this much per process (64 processes for 20 UAVs)."""
FINAL_ACK_TIMEOUT_S = 10.0
JOIN_WATCHDOG_S = 60.0
"""Longest the orchestrator may take to join its run's domain: rclpy's init, its monitor node
and executor (well under a second normally) [s]. See :func:`_hang_watchdog`."""


@contextmanager
def _hang_watchdog(seconds: float):
    """End this process (exit code 1) with its Python stacks on stderr if the block takes more
    than ``seconds``. A hang inside C++ holds the GIL, so neither Ctrl-C nor SIGTERM reaches
    Python then (Fast DDS looping on a profile's ``<nanosec>1000000000</nanosec>`` ate a core
    for 40 minutes that way); faulthandler's watchdog is a thread of its own in C."""
    faulthandler.dump_traceback_later(seconds, exit=True)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()


class PreflightError(MissionError):
    """A bridged UAV failed its pre-flight checks: the run is refused before the stack starts."""


STACK_DUMP_WAIT_S = 2.0
"""Longest the orchestrator waits for a hung process to write its stacks before killing it."""


def _dump_stacks(child: ChildProcess) -> None:
    """Ask a process that did not stop to write its Python stacks to its log (faulthandler), so
    the log says where it hung; returns once the log has grown (or after ``STACK_DUMP_WAIT_S``)."""
    size = child.log_path.stat().st_size if child.log_path.exists() else 0
    try:
        child.popen.send_signal(STACK_DUMP_SIGNAL)
    except ProcessLookupError:
        return
    deadline = time.monotonic() + STACK_DUMP_WAIT_S
    grown = -1
    while time.monotonic() < deadline:
        now_size = child.log_path.stat().st_size
        if now_size > size and now_size == grown:
            return  # grew and stopped growing for one poll
        grown = now_size if now_size > size else -1
        try:
            child.popen.wait(timeout=0.05)
            return
        except subprocess.TimeoutExpired:
            pass


@dataclass
class ChildProcess:
    roles: list[str]
    popen: subprocess.Popen | fork_server.ForkedProcess
    log_path: Path

    @property
    def label(self) -> str:
        return "+".join(self.roles) if len(self.roles) < 4 else f"{len(self.roles)} roles"


def _start(cmd: list[str], env: dict[str, str], roles: list[str], log_path: Path) -> ChildProcess:
    """Start a process of the run in its own session, its output in ``log_path``."""
    with open(log_path, "w") as log:
        popen = subprocess.Popen(
            cmd,
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
    return ChildProcess(roles, popen, log_path)


@dataclass
class RunOutcome:
    out_dir: Path
    bag_dir: Path
    domain_id: int
    interrupted: bool = False
    failure: str | None = None
    wall_time_s: float = 0.0
    stepping_wall_s: float = 0.0
    """Wall time from the start event to the end (excludes process start-up)."""
    sim_time_s: float = 0.0
    processes: int = 0
    exit_codes: dict[str, int | None] = field(default_factory=dict)
    peak_rss_mb: dict[str, float] = field(default_factory=dict)
    """Peak resident memory of each process (``VmHWM``, Linux), read before it is stopped."""
    stepping_cpu_s: dict[str, float] = field(default_factory=dict)
    """CPU time [s] (user + system) each process spent from the start event to the end."""
    notes: list[str] = field(default_factory=list)
    """What went wrong without costing the run anything (a teardown cut short)."""
    respawns: list[dict] = field(default_factory=list)
    """Processes started again after they died: which, exit code, when, the new log."""
    lost_uavs: dict[str, dict] = field(default_factory=dict)
    """UAVs whose process died during the run: which process, its exit code, when (simulated
    time [s] of the last step the recorder acknowledged) and the wall time since the start."""


def cpu_time_s(pid: int) -> float | None:
    """User plus system CPU time of a live process [s] (``/proc/PID/stat``; None elsewhere)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        fields = stat[stat.rindex(")") + 2 :].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def peak_rss_mb(pid: int, field: str = "VmHWM") -> float | None:
    """``VmHWM`` (peak resident memory) of a live process [MB], or another ``/proc/PID/status``
    memory field (``VmRSS``: resident now); None where /proc does not say."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(f"{field}:"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        return None
    return None


def run_start_monotonic(
    wall_start_ns: int, now_monotonic_s: float, now_wall_ns: int, spawned_monotonic_s: float
) -> float:
    """When the run started [s, this process's monotonic clock], from the clock node's
    ``wall_start_ns`` (its system clock when it published ``run.start``), heard at
    ``now_monotonic_s`` / ``now_wall_ns``.

    The moment the event is heard is late by however long it took to arrive: the process of a
    ``--single-process`` run starts stepping at once, and its event reached the monitor 1.8 s
    late in a 5 s run (12x reported, 2.3x flown). The event's own stamp says when it was sent.
    The delay it gives is kept within [0, time since the processes were spawned], so a clock
    on another host that disagrees with this one cannot move the start before the spawn or
    after the event was heard."""
    if wall_start_ns <= 0:  # not stamped: the moment it was heard
        return now_monotonic_s
    delay_s = (now_wall_ns - int(wall_start_ns)) / 1e9
    return now_monotonic_s - min(max(delay_s, 0.0), max(now_monotonic_s - spawned_monotonic_s, 0.0))


def _monitor_node(context):
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Header, String

    from swarm_interfaces import topics
    from swarm_interfaces.conversions import event_fields, time_ns
    from swarm_interfaces.ros import (
        QUIET_NODE_OPTIONS,
        RUN_DONE,
        RUN_START,
        cdr_header_stamp_ns,
        qos,
    )

    class Monitor(Node):
        def __init__(self):
            super().__init__(ORCHESTRATOR_NODE, context=context, **QUIET_NODE_OPTIONS)
            self.ready: set[str] = set()
            self.started_wall: float | None = None
            """When the run started [s, monotonic] (:func:`run_start_monotonic`)."""
            self.spawned = time.monotonic()
            """When the node processes were started (set again just before)."""
            self.done = False
            self.final_ack = False
            self.sim_ns = 0
            self.events = 0
            self.phase = ""
            self.create_subscription(String, topics.READY, self._ready, qos(topics.EVENT_QOS))
            self.create_subscription(
                DiagnosticArray, topics.EVENTS, self._event, qos(topics.EVENT_QOS)
            )
            self._ack_sub = self.create_subscription(
                Header, topics.LOCKSTEP_ACK, self._ack, qos(topics.ACK_QOS)
            )
            self._ready_pub = self.create_publisher(String, topics.READY, qos(topics.EVENT_QOS))
            self.announced = False
            self._events_pub = self.create_publisher(
                DiagnosticArray, topics.EVENTS, qos(topics.EVENT_QOS)
            )
            self.lost: dict[str, str] = {}
            """UAV -> who declared it lost (``topics.UAV_LOST`` events, the clock's or ours)."""
            self.last_stamp: dict[str, int] = {}
            """Per-step topic -> latest stamp seen [ns], once :meth:`watch_steps` is called."""

        def announce_when_heard(self) -> None:
            """Tell the clock this orchestrator is ready once it hears the recorder's
            acknowledgements (volatile: only those sent after the match arrive). The clock
            waits for it, as for every node: on a loaded host the orchestrator's participant
            matched the others 3.5 s after they started, the run had flown 10 s of a hover
            by then, and a killed recorder was reported dead at t = 0.00 s (3 runs of 4 with
            the cores busy). Its progress is the recorder's acknowledgements."""
            if not self.announced and self._ack_sub.get_publisher_count() > 0:
                self.announced = True
                self._ready_pub.publish(String(data=ORCHESTRATOR_NODE))

        def watch_steps(self, uavs: list[str]) -> None:
            """Listen to the clock and every UAV's odometry, setpoint and command (only after a
            stall: their history reaches a late reader, so the latest stamps arrive at once)."""
            self._watch(topics.CLOCK, qos(topics.STEP_QOS))
            for uav in uavs:
                for topic in (topics.odom(uav), topics.setpoint(uav), topics.cmd(uav)):
                    self._watch(topic, qos(topics.STEP_QOS))

        def _watch(self, topic: str, profile) -> None:
            from geometry_msgs.msg import WrenchStamped
            from nav_msgs.msg import Odometry
            from trajectory_msgs.msg import MultiDOFJointTrajectory

            kind = topic.rsplit("/", 1)[1]
            msg_type = {
                "odom": Odometry,
                "setpoint": MultiDOFJointTrajectory,
                "clock": Clock,
            }.get(kind, WrenchStamped)

            def seen(data: bytes) -> None:
                stamp = cdr_header_stamp_ns(data)
                if stamp is not None:
                    self.last_stamp[topic] = max(self.last_stamp.get(topic, -1), stamp)

            self.last_stamp[topic] = -1
            self.create_subscription(msg_type, topic, seen, profile, raw=True)

        def behind(self) -> str:
            """The per-step topics whose latest sample is older than the clock's step."""
            clock = max(self.last_stamp.get(topics.CLOCK, -1), self.sim_ns)
            late = [
                f"{topic} (last {'none' if s < 0 else f'{s / 1e9:.2f} s'})"
                for topic, s in self.last_stamp.items()
                if s < clock and topic != topics.CLOCK
            ]
            return ", ".join(late[:8]) + (f" and {len(late) - 8} more" if len(late) > 8 else "")

        def declare_lost(self, uav: str, stamp_ns: int, message: str, **values) -> None:
            """Publish ``uav.lost`` for a UAV whose process this orchestrator saw exit: every
            node stops waiting for it at once (the clock's liveliness watch would take up to
            two leases)."""
            from swarm_interfaces.conversions import event_msg

            self.lost.setdefault(uav, ORCHESTRATOR_NODE)
            self._events_pub.publish(
                event_msg(
                    stamp_ns,
                    ORCHESTRATOR_NODE,
                    topics.UAV_LOST,
                    message,
                    "error",
                    uav=uav,
                    **values,
                )
            )

        def _ready(self, msg):
            self.ready.add(msg.data)

        def _event(self, msg):
            for ev in event_fields(msg):
                self.events += 1
                if ev["kind"].startswith("phase."):
                    self.phase = ev["kind"][len("phase.") :]
                if ev["kind"] == RUN_START and self.started_wall is None:
                    self.started_wall = run_start_monotonic(
                        int(ev["values"].get("wall_start_ns", "0")),
                        time.monotonic(),
                        time.time_ns(),
                        self.spawned,
                    )
                elif ev["kind"] == RUN_DONE:
                    self.done = True
                elif ev["kind"] == topics.UAV_LOST:
                    self.lost.setdefault(ev["values"].get("uav", ""), ev["source"])

        def _ack(self, msg):
            # Progress is the recorder's: every step it acknowledges is flown and recorded.
            if msg.frame_id == "recorder/final":
                self.final_ack = True
            elif msg.frame_id == "recorder":
                self.sim_ns = max(self.sim_ns, time_ns(msg.stamp))

    return Monitor()


CATCH_UP_S = 0.25
"""How long the orchestrator handles what its monitor has already received before it dates a
process's death [s]."""


def _catch_up(executor) -> None:
    """Handle what has arrived for the monitor, for ``CATCH_UP_S`` at most: on a loaded host its
    progress lags the recorder's acknowledgements (a killed recorder was dated 0.4 s before its
    last recorded step once in 9 runs with the cores busy)."""
    deadline = time.monotonic() + CATCH_UP_S
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)


MONITOR_TEARDOWN_S = 5.0
"""Longest the orchestrator waits for its monitor node's ROS teardown [s]: Fast DDS has hung in
``Publisher.destroy`` after every child had exited (seen in a fresh-clone suite)."""


def _teardown(rclpy, executor, monitor, context) -> None:
    if executor is not None:
        executor.shutdown()
    if monitor is not None:
        monitor.destroy_node()
    rclpy.try_shutdown(context=context)


def _bounded(work, timeout_s: float) -> bool:
    """Run ``work`` in a daemon thread; False if it had not finished after ``timeout_s``."""
    import threading

    thread = threading.Thread(target=work, daemon=True)
    thread.start()
    thread.join(timeout_s)
    return not thread.is_alive()


class Orchestrator:
    """Runs one mission through the ROS 2 stack.

    Parameters
    ----------
    mission : a validated mission.
    out_dir : output folder (must not exist yet); gets ``mission.yaml``, ``bag/``, ``logs/``.
    realtime : wall-clock timers instead of lockstep.
    single_process : compose every node into one process.
    process_per_uav : compose each UAV's nodes (dynamics, controller, formation or reference
        node; a bridged UAV's adapter and formation node) into one process, as on one onboard
        computer per drone; the clock, recorder and planner keep one each.
    progress : draw a progress bar on stderr.
    placement : which host (machine or network namespace) runs each role
        (:mod:`swarm_bringup.hosts`); None: every process on this host, localhost discovery.
        Checked here, before anything starts.
    """

    def __init__(
        self,
        mission: Mission,
        out_dir: Path,
        *,
        realtime: bool = False,
        single_process: bool = False,
        process_per_uav: bool = False,
        progress: bool = True,
        placement: Placement | None = None,
        domain_id: int | None = None,
    ):
        self._check_bridges(mission, realtime, domain_id)
        self.fixed_domain = domain_id
        if single_process and process_per_uav:
            raise MissionError("--single-process and --process-per-uav exclude each other")
        if placement is not None and process_per_uav:
            raise MissionError(
                f"{placement.source}: --hosts and --process-per-uav exclude each other"
            )
        if placement is not None:
            if single_process:
                raise MissionError(
                    f"{placement.source}: --hosts and --single-process exclude each other"
                )
            placement.check_roles(plan_roles(mission))
            check_namespaces(placement)
        self.placement = placement
        try:
            impairment = impairment_from_env()
        except ValueError as exc:
            raise MissionError(str(exc)) from None
        if impairment is not None:
            if not realtime:
                raise MissionError(f"{IMPAIR_ENV}: impairs realtime runs only (add --realtime)")
            if impairment.uav not in mission.uav_names:
                raise MissionError(
                    f"{IMPAIR_ENV}: uav: unknown UAV {impairment.uav!r} "
                    f"(the mission has {mission.uav_names})"
                )
        self.mission = mission
        self.out_dir = Path(out_dir)
        self.realtime = realtime
        self.single_process = single_process
        self.process_per_uav = process_per_uav
        self.progress = progress
        self.children: list[ChildProcess] = []
        self.drones: list[ChildProcess] = []
        """Stand-in drones (``bridge.standin``): not nodes of the stack, stopped last."""
        self._lost_processes: set[str] = set()
        """Processes of lost UAVs (died, or stopped because a sibling died or froze)."""
        self._env: dict[str, str] = {}
        """The environment of the run's processes (a restart gets the same)."""
        self._domain_id: int | None = None
        self._peer_range = LOCALHOST_PARTICIPANTS
        """The participant ids the run's processes announce themselves to (``domains``)."""
        self._fork_server: fork_server.ForkServer | None = None
        """Forks the node processes (``swarm_bringup.fork_server``); None: each starts afresh."""
        self._fork_failure: str | None = None
        self._interrupted = False
        self.teardown_hung = False
        """True when the monitor's ROS teardown did not finish (the process should then end
        without the interpreter's teardown, see ``cli.cmd_run``)."""

    @staticmethod
    def _check_bridges(mission: Mission, realtime: bool, domain_id: int | None) -> None:
        """A bridged UAV flies a real drone (or its stand-in): only in real time, and a real
        one only on its driver's domain (``domain_id``)."""
        for uav in mission.bridged_uavs:
            i = mission.uav_names.index(uav)
            if not realtime:
                raise MissionError(
                    f"uavs[{i}].bridge: {uav} is bridged to a drone, which flies in real time"
                    " (add --realtime)"
                )
            if mission.bridge(uav).standin is None and domain_id is None:
                raise MissionError(
                    f"uavs[{i}].bridge: {uav} is a real drone (no standin): give --domain N,"
                    " the ROS_DOMAIN_ID its driver publishes on"
                )

    # -- processes ------------------------------------------------------------------------------
    def _spawn_standins(self, env: dict[str, str]) -> None:
        """Start the stand-in drone of every bridged UAV that has one (before the preflight)."""
        for uav in self.mission.bridged_uavs:
            if self.mission.bridge(uav).standin is None:
                continue
            name = f"standin_{uav}"
            cmd = [
                sys.executable,
                "-m",
                "drone_bridge.standin_node",
                "--mission",
                str(self.out_dir / "mission.yaml"),
                "--uav",
                uav,
                "--log",
                str(self.out_dir / f"{name}.npz"),
            ]
            log_path = self.out_dir / "logs" / f"{name}.log"
            self.drones.append(_start(cmd, env, [f"{uav}/standin"], log_path))

    def _preflight(self, monitor, executor) -> None:
        """Listen to every bridged UAV's odometry; PreflightError naming the first that fails
        (``drone_bridge.preflight``) before any node of the stack starts."""
        from drone_bridge.probe import preflight

        bridges = {u: self.mission.bridge(u) for u in self.mission.bridged_uavs}
        if not bridges:
            return
        if self.progress:
            print(f"pre-flight checks of {', '.join(bridges)} ...", file=sys.stderr)
        positions = self.mission.initial_positions()
        expected = {u: positions[self.mission.uav_names.index(u)] for u in bridges}
        failures = preflight(monitor, executor, bridges, expected, lambda: self._interrupted)
        if failures:
            raise PreflightError(f"pre-flight check failed: {failures[0]}")

    def _spawn(
        self, groups: list[list[str]], env: dict[str, str], restart: int = 0
    ) -> list[ChildProcess]:
        """Start a process for each group of roles: forked from the run's fork server, all in
        one batch, where the server can (``swarm_bringup.fork_server``), else afresh."""
        planned = [self._command(roles, env, restart) for roles in groups]
        server = self._fork_server
        if server is not None and all(e == server.env for _, e, _ in planned):
            try:
                forked = server.spawn([(cmd[3:], log) for cmd, _, log in planned])
                return [
                    ChildProcess(roles, process, log)
                    for roles, process, (_, _, log) in zip(groups, forked, planned, strict=True)
                ]
            except fork_server.ForkServerError as e:  # start these and the rest afresh
                self._fork_failure = str(e)
                self._fork_server = None
                server.close()
        return [
            _start(cmd, e, roles, log) for roles, (cmd, e, log) in zip(groups, planned, strict=True)
        ]

    def _command(
        self, roles: list[str], env: dict[str, str], restart: int
    ) -> tuple[list[str], dict[str, str], Path]:
        """The command line, environment and log of the process of ``roles``."""
        logs = self.out_dir / "logs"
        owners = {role.split("/")[0] for role in roles}
        if len(roles) == 1:
            name = roles[0].replace("/", "_")
        else:
            name = owners.pop() if len(owners) == 1 and "/" in roles[0] else "stack"
        log_path = logs / (f"{name}.{restart}.log" if restart else f"{name}.log")
        cmd = [
            sys.executable,
            "-m",
            "swarm_bringup.node_process",
            "--mission",
            str(self.out_dir / "mission.yaml"),
            "--run-dir",
            str(self.out_dir),
            "--mode",
            "realtime" if self.realtime else "lockstep",
            *(["--recover"] if restart else []),
            *roles,
        ]
        if self.placement is not None:
            host = self.placement.host_of(roles[0])
            env = dict(env)
            network_discovery_env(env, host.address, self.placement.addresses)
            if host.netns is not None:
                cmd = ["ip", "netns", "exec", host.netns, *cmd]
        return cmd, env, log_path

    def _process_groups(self, roles: list[str]) -> list[list[str]]:
        """The roles of each process to start, in the order of ``roles``."""
        if self.single_process:
            return [roles]
        if not self.process_per_uav:
            return [[role] for role in roles]
        groups: dict[str, list[str]] = {}
        for role in roles:
            groups.setdefault(role.split("/")[0] if "/" in role else role, []).append(role)
        return list(groups.values())

    def _dead_child(self) -> ChildProcess | None:
        for child in self.children:
            if child.popen.poll() is not None and child.label not in self._lost_processes:
                return child
        return None

    @staticmethod
    def _uav_of(child: ChildProcess) -> str | None:
        """The UAV all of a process's roles belong to, or None (the clock, recorder, planner,
        or a single process holding several UAVs)."""
        owners = {role.split("/")[0] if "/" in role else None for role in child.roles}
        return owners.pop() if len(owners) == 1 else None

    def _lose_uav(self, dead: ChildProcess, monitor, outcome: RunOutcome) -> None:
        """A UAV's process died mid-run: the UAV is lost (``uav.lost``, and the team re-forms
        without it); its other processes are stopped, the run goes on."""
        uav = self._uav_of(dead)
        t_s = monitor.sim_ns / 1e9
        message = f"{uav} lost: process {dead.label} exited with code {dead.popen.returncode}"
        if uav not in monitor.lost:
            # Stamped as the nodes stamp events: wall time in realtime, else the last step
            # the recorder acknowledged.
            stamp = time.time_ns() if self.realtime else monitor.sim_ns
            monitor.declare_lost(uav, stamp, message, process=dead.label)
        outcome.lost_uavs[uav] = {
            "process": dead.label,
            "exit_code": dead.popen.returncode,
            "t_s": t_s,
            "wall_s": time.monotonic() - monitor.started_wall,
            "declared_by": monitor.lost[uav],
        }
        outcome.notes.append(
            f"process {dead.label} exited with code {dead.popen.returncode} at t = {t_s:.2f} s:"
            f" {uav} lost, the run went on without it (log: {dead.log_path})"
        )
        self._retire(uav, [dead])

    def _write_processes(self) -> None:
        """``processes.json``: the run's domain and each process's pid (what ``swarm fault``
        and the tests read), replaced atomically."""
        run_info = {
            "domain_id": self._domain_id,
            "peer_range": self._peer_range,
            "processes": {c.label: c.popen.pid for c in self.children},
        }
        if self.placement is not None:
            run_info["discovery"] = {
                "address": self.placement.orchestrator_address,
                "peers": self.placement.addresses,
            }
            run_info["hosts"] = {
                c.label: {
                    "host": (h := self.placement.host_of(c.roles[0])).name,
                    "address": h.address,
                    "netns": h.netns,
                }
                for c in self.children
            }
        tmp = self.out_dir / "processes.json.tmp"
        tmp.write_text(json.dumps(run_info, indent=2) + "\n")
        tmp.rename(self.out_dir / "processes.json")

    def _respawn(self, dead: ChildProcess, monitor, outcome: RunOutcome) -> None:
        """The planner died: start it again; it recovers its state from the topics (the
        followers hold their last plan meanwhile, and lockstep waits for the next one)."""
        restart = len(outcome.respawns) + 1
        (child,) = self._spawn([dead.roles], self._env, restart)
        self.children[self.children.index(dead)] = child  # its exit no longer counts
        self._write_processes()
        outcome.respawns.append(
            {
                "process": dead.label,
                "exit_code": dead.popen.returncode,
                "t_s": monitor.sim_ns / 1e9,
                "wall_s": time.monotonic() - monitor.started_wall,
                "log": str(child.log_path),
            }
        )
        outcome.notes.append(
            f"process {dead.label} exited with code {dead.popen.returncode} at"
            f" t = {monitor.sim_ns / 1e9:.2f} s: started again ({restart} of"
            f" {self.mission.planner_respawns}), log {child.log_path}"
        )

    def _retire(self, uav: str, dead: list[ChildProcess]) -> None:
        """Stop the processes of a lost UAV (a frozen one is killed after the grace). A bridged
        UAV's adapter stays, and with it the rest of its process (``--process-per-uav``: its
        formation node): it holds, then lands the real drone."""
        rest = [
            c
            for c in self.children
            if c not in dead and self._uav_of(c) == uav and f"{uav}/adapter" not in c.roles
        ]
        for child in [*dead, *rest]:
            self._lost_processes.add(child.label)
            if child.popen.poll() is None:
                child.popen.send_signal(signal.SIGCONT)  # a stopped one (SIGSTOP) can then quit
        self._stop(rest)

    def _lost_by_liveliness(self, monitor, outcome: RunOutcome) -> None:
        """The clock declared a UAV lost whose processes are all still there (one froze, or
        is cut off): stop them (SIGCONT first), and say so."""
        for uav, source in monitor.lost.items():
            if uav in outcome.lost_uavs or source == ORCHESTRATOR_NODE:
                continue
            mine = [c for c in self.children if self._uav_of(c) == uav]
            if not mine or any(c.popen.poll() is not None for c in mine):
                continue  # a process of it exited: _lose_uav reports it
            outcome.lost_uavs[uav] = {
                "process": None,
                "exit_code": None,
                "t_s": monitor.sim_ns / 1e9,
                "wall_s": time.monotonic() - monitor.started_wall,
                "declared_by": source,
            }
            outcome.notes.append(
                f"{uav} declared lost by {source}"
                + (" (liveliness)" if source == "lockstep_clock" else "")
                + f" at t = {monitor.sim_ns / 1e9:.2f} s"
                f" with its processes still running: stopped them"
                + (" (its adapter lands the drone)" if uav in self.mission.bridged_uavs else "")
            )
            self._retire(uav, [])

    def _stop(self, children: list[ChildProcess]) -> None:
        for child in children:
            if child.popen.poll() is None:
                child.popen.send_signal(signal.SIGINT)
        deadline = time.monotonic() + STOP_GRACE_S + STOP_S_PER_PROCESS * len(children)
        for child in children:
            remaining = max(0.0, deadline - time.monotonic())
            try:
                child.popen.wait(timeout=remaining)
            except subprocess.TimeoutExpired:
                _dump_stacks(child)
                try:
                    os.killpg(child.popen.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass  # it ended on its own in the meantime
                child.popen.wait()

    def stop_all(self) -> None:
        recorder = [c for c in self.children if RECORDER in c.roles]
        others = [c for c in self.children if c not in recorder]
        self._stop(others)
        self._stop(recorder)
        self._stop(self.drones)

    # -- the run --------------------------------------------------------------------------------
    def run(self) -> RunOutcome:
        self.out_dir.mkdir(parents=True, exist_ok=False)
        (self.out_dir / "logs").mkdir()
        (self.out_dir / "mission.yaml").write_text(self.mission.to_yaml())
        if not kernel_cache.is_warm():
            if self.progress:
                print(
                    "compiling the kernels once (a cold cache or changed sources) ...",
                    file=sys.stderr,
                )
            kernel_cache.ensure_warm(self.out_dir / "logs" / "kernel_cache.log")
        try:
            if self.fixed_domain is not None:
                return self._run(DomainLease(self.fixed_domain, None))
            with allocate_domain() as lease:
                return self._run(lease)
        except PreflightError:
            shutil.rmtree(self.out_dir, ignore_errors=True)  # the run never started
            raise

    def _run(self, lease: DomainLease) -> RunOutcome:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        from swarm_interfaces.ros import INIT_ARGS

        outcome = RunOutcome(self.out_dir, self.out_dir / "bag", lease.domain_id)
        roles = plan_roles(self.mission)
        expected = {node_name(r, self.mission) for r in roles}
        groups = self._process_groups(roles)
        standins = [
            u for u in self.mission.bridged_uavs if self.mission.bridge(u).standin is not None
        ]
        # A domain of the run's own (not a user's, with its drivers on it): announced to the
        # ids of its processes (and a few spare) rather than to LOCALHOST_PARTICIPANTS.
        own = self.fixed_domain is None
        self._peer_range = (
            run_peer_range(len(groups) + len(standins)) if own else LOCALHOST_PARTICIPANTS
        )
        env = lease.env(peer_range=self._peer_range)
        env["ROS_LOG_DIR"] = str(self.out_dir / "logs")
        env["PYTHONUNBUFFERED"] = "1"
        env[scheduling.ENV] = scheduling.policy(not self.realtime, env)  # the fork server's too
        # The controllers' LQR designs, made once here rather than in every controller process.
        env[DESIGNS_ENV] = str(self.mission.save_lqr_designs(self.out_dir / "lqr_designs.json"))
        self._env = env
        if self.placement is None:
            localhost_discovery_env(os.environ)
        else:  # the monitor joins the team on the orchestrator's address
            network_discovery_env(
                os.environ, self.placement.orchestrator_address, self.placement.addresses
            )
        context = rclpy.Context()
        with _hang_watchdog(JOIN_WATCHDOG_S):
            rclpy.init(
                args=INIT_ARGS,
                context=context,
                domain_id=lease.domain_id,
                signal_handler_options=SignalHandlerOptions.NO,
            )
        previous = signal.signal(signal.SIGINT, self._on_sigint)
        previous_term = signal.signal(signal.SIGTERM, self._on_sigint)
        started = time.monotonic()
        monitor = executor = None
        try:
            if self.placement is None and len(groups) > 1 and fork_server.enabled(env):
                # it imports the nodes' code while the monitor starts
                log = self.out_dir / "logs" / "fork_server.log"
                self._fork_server = fork_server.ForkServer(env, log)
            with _hang_watchdog(JOIN_WATCHDOG_S):
                monitor = _monitor_node(context)
                executor = SingleThreadedExecutor(context=context)
                executor.add_node(monitor)
            self._spawn_standins(env)
            self._preflight(monitor, executor)
            monitor.spawned = time.monotonic()
            self.children = self._spawn(groups, env)
            outcome.processes = len(self.children)
            self._domain_id = lease.domain_id
            self._write_processes()
            self._supervise(monitor, executor, expected, outcome)
        finally:
            for child in self.children:
                rss = peak_rss_mb(child.popen.pid) if child.popen.poll() is None else None
                if rss is not None:
                    outcome.peak_rss_mb[child.label] = rss
            self.stop_all()
            if self._fork_server is not None:
                self._fork_server.close()
                self._fork_server = None
            if self._fork_failure is not None:
                outcome.notes.append(
                    f"the fork server failed ({self._fork_failure}): processes started afresh"
                )
            lost = self._lost_processes
            for child in self.children:
                code = outcome.exit_codes[child.label] = child.popen.returncode
                if code == -TEARDOWN_SIGNAL:
                    outcome.notes.append(
                        f"process {child.label} closed its files but its ROS teardown took over "
                        f"{TEARDOWN_S:g} s and was cut short (stack in {child.log_path})"
                    )
                elif code != 0 and outcome.failure is None and child.label not in lost:
                    how = "was killed" if code == -signal.SIGKILL else f"exited with code {code}"
                    outcome.failure = f"process {child.label} {how} on stop (log: {child.log_path})"
            self._recover_bag(outcome)
            self.teardown_hung = not _bounded(
                lambda: _teardown(rclpy, executor, monitor, context), MONITOR_TEARDOWN_S
            )
            signal.signal(signal.SIGINT, previous)
            signal.signal(signal.SIGTERM, previous_term)
            outcome.wall_time_s = time.monotonic() - started
            outcome.interrupted = self._interrupted
        return outcome

    @staticmethod
    def _recover_bag(outcome: RunOutcome) -> None:
        """A recorder that died leaves its MCAP without index and no ``metadata.yaml``:
        rewrite what it flushed into a valid bag (``swarm bag recover``) and say so."""
        from swarm_interfaces.bag import METADATA_FILE
        from swarm_interfaces.bag_recovery import RecoveryError, recover_bag

        bag = outcome.bag_dir
        if not bag.is_dir() or (bag / METADATA_FILE).exists() or not any(bag.glob("*.mcap")):
            return
        try:
            result = recover_bag(bag)
        except RecoveryError as exc:
            outcome.notes.append(f"the bag was left torn and could not be recovered: {exc}")
            return
        end = "" if result.last_ns is None else f", up to log time {result.last_ns / 1e9:.3f} s"
        outcome.notes.append(
            f"the recorder did not close the bag: {result.message_count} complete messages"
            f" recovered into an indexed bag{end} (torn original: {result.torn_file.name})"
        )

    def _on_sigint(self, signum, frame) -> None:
        self._interrupted = True

    def _supervise(self, monitor, executor, expected: set[str], outcome: RunOutcome) -> None:
        duration = self.mission.duration_s
        bar = ProgressBar(duration, enabled=self.progress)
        ready_s = READY_TIMEOUT_S + READY_S_PER_PROCESS * len(self.children)
        ready_deadline = time.monotonic() + ready_s
        last_progress_ns, last_progress_wall = -1, time.monotonic()
        cpu_at_start: dict[str, float | None] = {}

        def stall_s(sim_ns: int) -> float:
            first = FIRST_STEP_S_PER_PROCESS * len(self.children) if sim_ns == 0 else 0.0
            return STALL_TIMEOUT_S + first

        while not self._interrupted:
            executor.spin_once(timeout_sec=0.05)
            dead = self._dead_child()
            if dead is not None and not monitor.done:
                _catch_up(executor)  # a death is dated by the latest step the monitor heard of
            if (
                dead is not None
                and not monitor.done
                and monitor.started_wall is not None
                and self._uav_of(dead) is not None
            ):
                self._lose_uav(dead, monitor, outcome)
                continue
            if (
                dead is not None
                and not monitor.done
                and monitor.started_wall is not None
                and dead.roles == [PLANNER]
                and len(outcome.respawns) < self.mission.planner_respawns
            ):
                self._respawn(dead, monitor, outcome)
                continue
            if monitor.lost.keys() - outcome.lost_uavs.keys() and not monitor.done:
                self._lost_by_liveliness(monitor, outcome)
            if dead is not None and not monitor.done:
                outcome.failure = (
                    f"process {dead.label} exited with code {dead.popen.returncode} at "
                    f"t = {monitor.sim_ns / 1e9:.2f} s (log: {dead.log_path})"
                )
                break
            now = time.monotonic()
            if monitor.started_wall is None:
                monitor.announce_when_heard()
                if now > ready_deadline:
                    missing = sorted(expected - monitor.ready)
                    if not monitor.announced:  # it has not heard the recorder
                        missing.append(ORCHESTRATOR_NODE)
                    outcome.failure = f"nodes not ready after {ready_s:.0f} s: {missing}"
                    break
                continue
            if not cpu_at_start:
                cpu_at_start = {c.label: cpu_time_s(c.popen.pid) for c in self.children}
            if self.realtime:
                monitor.sim_ns = int((now - monitor.started_wall) * 1e9)
            sim_s = min(monitor.sim_ns / 1e9, duration)
            bar.update(sim_s, now - monitor.started_wall, monitor.events, monitor.phase)
            if monitor.sim_ns != last_progress_ns:
                last_progress_ns, last_progress_wall = monitor.sim_ns, now
            elif now - last_progress_wall > stall_s(monitor.sim_ns) and not monitor.done:
                monitor.watch_steps(self.mission.uav_names)
                listen_until = time.monotonic() + STALL_LISTEN_S
                while time.monotonic() < listen_until:
                    executor.spin_once(timeout_sec=0.05)
                waiting = monitor.behind()
                outcome.failure = (
                    f"lockstep stalled at t = {sim_s:.2f} s for {stall_s(monitor.sim_ns):.0f} s"
                    + (f"; behind the clock: {waiting}" if waiting else "")
                )
                break
            if monitor.done:
                deadline = now + FINAL_ACK_TIMEOUT_S
                while not monitor.final_ack and time.monotonic() < deadline:
                    executor.spin_once(timeout_sec=0.05)
                    if self._interrupted:
                        break
                outcome.sim_time_s = duration
                outcome.stepping_wall_s = time.monotonic() - monitor.started_wall
                for child in self.children:
                    start, end = cpu_at_start.get(child.label), cpu_time_s(child.popen.pid)
                    if start is not None and end is not None:
                        outcome.stepping_cpu_s[child.label] = end - start
                break
        bar.finish()
        if outcome.sim_time_s == 0.0:
            outcome.sim_time_s = min(monitor.sim_ns / 1e9, duration)
        everyone = set(self.mission.uav_names)
        if outcome.failure is None and everyone <= monitor.lost.keys() | outcome.lost_uavs.keys():
            outcome.failure = (
                f"every UAV was lost ({', '.join(sorted(everyone))}): none flew the mission to"
                f" its end (t = {outcome.sim_time_s:.2f} s)"
            )
