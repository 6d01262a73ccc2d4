"""Shared helpers of the test suite: run the CLI, read bags, wait on conditions."""

from __future__ import annotations

import fcntl
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from swarm_analysis.bagdata import load_run

SWARM = [sys.executable, "-m", "swarm_bringup.cli"]


_MACHINE_LOCKS = Path(tempfile.gettempdir()) / f"firefly-swarm-tests-{os.getuid()}"


# The fire mission losing its leader early in observation: fire lit nearer the first search
# lane (detection 22.3 s, confirmation 23.9 s), the leader's rotor failing at 34 s with the
# in-line formation settled, uav1 taking over the ground station's path at 34.3 s and the
# re-formation (promotion, re-parenting, a follower's FormationNode leading).
FIRE_LEADER_FAULT_EARLY = """extends: fire-leader-fault
name: fire-leader-fault-early
fire:
  ignition: {position: [12.0, 14.0], time_s: -300.0}
faults:
  - {uav: uav0, rotor: 1, gamma: 1.0, start_s: 34.0}
"""
FIRE_LEADER_FAULT_EARLY_S = 40.0


_CPU_SHARES: list = []
"""The files through which this process holds the CPU lock shared (:func:`cpu_share`)."""


def _flock(file, mode: int, timeout: float, what: str) -> None:
    def take() -> bool:
        try:
            fcntl.flock(file, mode | fcntl.LOCK_NB)
            return True
        except BlockingIOError:
            return False

    wait_for(take, timeout, what, 0.05)


@contextmanager
def _lock_file(name: str, mode: int, timeout: float, what: str):
    _MACHINE_LOCKS.mkdir(exist_ok=True)
    with open(_MACHINE_LOCKS / name, "a") as file:
        _flock(file, mode, timeout, what)
        try:
            yield file
        finally:
            fcntl.flock(file, fcntl.LOCK_UN)


@contextmanager
def cpu_share(timeout: float = 1800.0):
    """Every test holds the CPU lock shared while it runs (``conftest``), so that a test that
    must have the machine alone (:func:`machine`, ``alone``) can wait for the other
    pytest-xdist worker's current test to end and keep its next one from starting. A test
    waits at the gate while such a test is waiting or running, so that it is not starved by
    tests that start one after another."""
    _MACHINE_LOCKS.mkdir(exist_ok=True)
    with open(_MACHINE_LOCKS / "cpu", "a") as cpu:
        with _lock_file("gate", fcntl.LOCK_SH, timeout, "the gate of the CPU lock"):
            _flock(cpu, fcntl.LOCK_SH, timeout, "the CPU lock, shared")
        _CPU_SHARES.append(cpu)
        try:
            yield
        finally:
            _CPU_SHARES.remove(cpu)
            fcntl.flock(cpu, fcntl.LOCK_UN)


@contextmanager
def _cpu_alone(timeout: float):
    """The CPU lock exclusive: no other test runs. This process's own shares are given up while
    it waits (else it would wait for itself) and taken again before the gate opens."""
    mine = list(_CPU_SHARES)
    for file in mine:
        fcntl.flock(file, fcntl.LOCK_UN)
    with _lock_file("gate", fcntl.LOCK_EX, timeout, "the gate of the CPU lock, alone"):
        try:
            with _lock_file("cpu", fcntl.LOCK_EX, timeout, "the CPU lock, alone"):
                yield
        finally:
            for file in mine:
                _flock(file, fcntl.LOCK_SH, timeout, "the CPU lock, shared again")


@contextmanager
def machine(exclusive: bool = False, timeout: float = 1800.0, alone: bool = False):
    """Hold the machine for a ROS run: shared by lockstep runs (they only share the CPU),
    ``exclusive`` for a realtime run, whose deadlines a dozen other busy node processes would
    break. A file lock, so every pytest-xdist worker (and any other test session of this user)
    takes part. The realtime tests run first (``conftest.LONGEST_FIRST``), so they seldom wait.
    ``alone``: exclusive, and no other test runs either (:func:`cpu_share`): for the realtime
    run that needs both cores (the in-process tests on the other worker starved its adapter
    for 0.2 s at a time and cost 0.2-0.4 m of formation error in 2 CI runs of 3)."""
    if alone:
        with _cpu_alone(timeout), machine(exclusive=True, timeout=timeout):
            yield
        return
    mode = fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH
    with _lock_file("runs", mode, timeout, "the machine for a ROS run"):
        yield


def swarm(
    *args: str,
    cwd: Path | None = None,
    timeout: float = 600.0,
    check: bool = True,
    alone: bool = False,
    machine_held: bool = False,
) -> subprocess.CompletedProcess:
    """Run the CLI; a ``run`` holds the machine (:func:`machine`), exclusive with
    ``--realtime``, with no other test running either if ``alone``; ``machine_held``: the
    caller holds it already (a second lock of this process would wait for the first)."""
    if args and args[0] == "run" and not machine_held:
        with machine(exclusive="--realtime" in args, alone=alone):
            return _swarm(args, cwd, timeout, check)
    return _swarm(args, cwd, timeout, check)


def _swarm(args, cwd, timeout, check) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        [*SWARM, *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    if check and proc.returncode != 0:
        raise AssertionError(
            f"swarm {' '.join(args)} exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}"
        )
    return proc


def assert_stopped_cleanly(summary: dict, other_notes: int = 0) -> None:
    """A run's summary says every process ended on its own: exit code 0, or its teardown
    watchdog (``TEARDOWN_SIGNAL``, after its files were closed) with a note that says so;
    ``other_notes``: how many notes of another kind it holds (a restart's)."""
    assert summary["failure"] is None, summary["failure"]
    cut_short = _ended_on_their_own(summary, summary["exit_codes"])
    assert len(summary["notes"]) == len(cut_short) + other_notes, summary["notes"]


def _ended_on_their_own(summary: dict, exit_codes: dict[str, int]) -> list[str]:
    """Every process of ``exit_codes`` exited 0 or was cut short by its teardown watchdog
    (after its files were closed) with a note of the summary naming it; those cut short."""
    from swarm_bringup.node_process import TEARDOWN_SIGNAL

    cut_short = [p for p, code in exit_codes.items() if code == -TEARDOWN_SIGNAL]
    assert all(c in (0, -TEARDOWN_SIGNAL) for c in exit_codes.values()), summary
    for process in cut_short:
        assert any(f"process {process} " in note for note in summary["notes"]), summary["notes"]
    return cut_short


def wait_for(condition, timeout: float, what: str, interval: float = 0.02):
    """Poll ``condition()`` until it is truthy (returned) or ``timeout`` [s] passes (raise)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def matched_readers(node, publisher, topic: str, readers: set[str]) -> bool:
    """True once every node in ``readers`` has a reader on ``topic`` in the graph and
    ``publisher`` is matched with every reader the graph shows there. A bare match count can be
    met by other readers while a named one is still undiscovered (then it never gets what is
    published: the publisher is gone before the reader matches)."""
    found = {info.node_name for info in node.get_subscriptions_info_by_topic(topic)}
    graph_readers = len(node.get_subscriptions_info_by_topic(topic))
    return readers <= found and publisher.get_subscription_count() >= graph_readers


def positions_by_stamp(bag_dir: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    data = load_run(bag_dir)
    return {uav: (t.odom_ns, t.position) for uav, t in data.uavs.items()}


def max_position_difference(bag_a: Path, bag_b: Path) -> float:
    a, b = positions_by_stamp(bag_a), positions_by_stamp(bag_b)
    assert a.keys() == b.keys()
    worst = 0.0
    for uav in a:
        np.testing.assert_array_equal(a[uav][0], b[uav][0])
        worst = max(worst, float(np.max(np.abs(a[uav][1] - b[uav][1]))))
    return worst


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie of an exited child still answers kill(0); it is gone for our purposes.
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except (FileNotFoundError, ProcessLookupError):  # (it went between the open and the read)
        return False


# -- process faults (test_process_faults, test_ros_realtime) ------------------------------
def start_run(out: Path, mission: str, *args: str) -> subprocess.Popen:
    """``swarm run MISSION --out OUT --no-progress ARGS`` in the background (the test acts on it
    while it flies; hold :func:`machine` around it)."""
    return subprocess.Popen(
        [*SWARM, "run", mission, "--out", str(out), "--no-progress", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def run_processes(out: Path, timeout: float = 180.0) -> dict:
    """The run's ``processes.json`` (its processes' pids, by label), once it is written."""
    return wait_for(
        lambda: (
            (out / "processes.json").exists() and json.loads((out / "processes.json").read_text())
        ),
        timeout,
        "processes.json",
    )


def wait_until_recorded(out: Path, recorded_bytes: int, proc: subprocess.Popen) -> dict:
    """The run's ``processes.json`` once its bag holds ``recorded_bytes`` (the recorder
    flushes every simulated second in lockstep, every 0.5 s of wall time in realtime)."""
    info = run_processes(out)
    mcap = out / "bag" / "bag_0.mcap"
    wait_for(
        lambda: proc.poll() is not None or (mcap.exists() and mcap.stat().st_size > recorded_bytes),
        300,
        f"{recorded_bytes} bytes recorded",
    )
    assert proc.poll() is None, proc.communicate()
    return info


def signal_when_recorded(
    out: Path, role: str, recorded_bytes: int, proc: subprocess.Popen, signum=signal.SIGKILL
) -> dict:
    """Send ``signum`` to ``role`` once the run's bag holds ``recorded_bytes``."""
    info = wait_until_recorded(out, recorded_bytes, proc)
    os.kill(info["processes"][role], signum)
    return info


def events_of(data, kind):
    return [e for e in data.events if e["kind"] == kind]


def assert_lost(out: Path, err: str, lost: dict[str, str | None], info: dict) -> dict:
    """The run succeeded, lost exactly ``lost`` ({uav: the process killed, None: frozen}),
    stopped every other process cleanly and passes every check of the team that is left."""
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failure"] is None, err
    assert {u: v["process"] for u, v in summary["lost_uavs"].items()} == lost
    codes = summary["exit_codes"]
    for uav, role in lost.items():
        if role is not None:
            assert summary["lost_uavs"][uav]["exit_code"] == -signal.SIGKILL
            assert f"process {role} exited with code -9 at t = " in err and f"{uav} lost" in err
            assert codes.pop(role) == -signal.SIGKILL
    # The others were stopped cleanly (a teardown that hung in DDS after the files were closed
    # is cut short by its watchdog, with a note: seen once in a fresh-clone CI run).
    _ended_on_their_own(summary, codes)
    for pid in info["processes"].values():
        wait_for(lambda pid=pid: not pid_alive(pid), 30, f"process {pid} to end")
    failed = [c for c in summary["metrics"]["checks"] if not c["passed"]]
    assert failed == [], failed
    return summary
