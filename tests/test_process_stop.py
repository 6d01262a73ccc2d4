"""How a stack process ends when its ROS teardown hangs: without rclpy, with a C call that holds
the GIL standing in for a Fast DDS participant that does not go away."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

from swarm_bringup import orchestrator
from swarm_bringup.node_process import STACK_DUMP_SIGNAL, TEARDOWN_SIGNAL

# ctypes.PyDLL keeps the GIL through the call: no Python thread (a threading.Timer watchdog)
# runs until it returns.
HANG_HOLDING_THE_GIL = "import ctypes; ctypes.PyDLL(None).sleep(120)"


def _run_python(code: str, timeout: float) -> tuple[subprocess.CompletedProcess, float]:
    """Run ``code`` in a fresh interpreter: its outcome and how long it took [s]."""
    started = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout
    )
    return proc, time.monotonic() - started


def test_teardown_watchdog_ends_a_process_stuck_holding_the_gil():
    code = (
        "import sys\n"
        "from swarm_bringup.node_process import arm_teardown_watchdog\n"
        "arm_teardown_watchdog(0.5)\n"
        "def stuck_in_teardown():\n"
        f"    {HANG_HOLDING_THE_GIL}\n"
        "stuck_in_teardown()\n"
    )
    proc, elapsed = _run_python(code, timeout=60)
    assert proc.returncode == -TEARDOWN_SIGNAL
    # ceil(0.5) + 1 s after arming, not the 120 s of the hang (interpreter start-up on top)
    assert elapsed < 30.0
    # faulthandler wrote where it was stuck before the kernel ended it
    assert "stuck_in_teardown" in proc.stderr


def _hung_child(tmp_path: Path) -> orchestrator.ChildProcess:
    """A process that ignores SIGINT, writes its stacks on ``STACK_DUMP_SIGNAL`` and hangs."""
    code = (
        "import faulthandler, signal, sys\n"
        f"faulthandler.register({int(STACK_DUMP_SIGNAL)}, all_threads=True)\n"
        "signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
        "print('ready', flush=True)\n"
        "def spinning_forever():\n"
        "    while True:  # a signal ends libc's sleep early\n"
        f"        {HANG_HOLDING_THE_GIL}\n"
        "spinning_forever()\n"
    )
    log_path = tmp_path / "hung.log"
    with open(log_path, "w") as log:
        popen = subprocess.Popen(
            [sys.executable, "-c", code],
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    return orchestrator.ChildProcess(["hung"], popen, log_path)


def test_a_process_that_does_not_stop_is_killed_with_its_stacks_in_its_log(tmp_path, monkeypatch):
    from helpers import wait_for

    monkeypatch.setattr(orchestrator, "STOP_GRACE_S", 0.5)
    monkeypatch.setattr(orchestrator, "STOP_S_PER_PROCESS", 0.0)
    child = _hung_child(tmp_path)
    wait_for(lambda: "ready" in child.log_path.read_text(), 30.0, "the hung child to start")
    orch = orchestrator.Orchestrator.__new__(orchestrator.Orchestrator)
    orch._stop([child])
    assert child.popen.returncode == -signal.SIGKILL
    log = child.log_path.read_text()
    assert "spinning_forever" in log, log


def test_an_orchestrator_stuck_in_c_while_joining_its_domain_ends_with_its_stacks(tmp_path):
    """The orchestrator's monitor node hangs while it is created, holding the GIL (as Fast DDS
    did on a heartbeat of 10⁹ ns): deaf to SIGTERM, it would hold a core until killed. The join
    watchdog ends it with exit code 1 and its stack on stderr, and the fork server it started
    ends with it (its stdin closes)."""
    from helpers import pid_alive, wait_for

    pid_file = tmp_path / "fork_server.pid"
    code = (
        "import ctypes, sys\n"
        "from pathlib import Path\n"
        "from swarm_bringup import fork_server, orchestrator\n"
        "from swarm_bringup.mission import load_mission\n"
        "orchestrator.JOIN_WATCHDOG_S = 2.0\n"
        "orchestrator.kernel_cache.is_warm = lambda: True  # no kernel runs before the hang\n"
        "start_server = fork_server.ForkServer.__init__\n"
        "def noting_its_pid(self, *args, **kwargs):\n"
        "    start_server(self, *args, **kwargs)\n"
        f"    Path({str(pid_file)!r}).write_text(str(self._server.pid))\n"
        "fork_server.ForkServer.__init__ = noting_its_pid\n"
        "def stuck_creating_the_monitor(context):\n"
        f"    {HANG_HOLDING_THE_GIL}\n"
        "orchestrator._monitor_node = stuck_creating_the_monitor\n"
        "mission = load_mission('diamond').with_duration(1.0)\n"
        f"out = Path({str(tmp_path / 'run')!r})\n"
        "orchestrator.Orchestrator(mission, out, progress=False).run()\n"
    )
    proc, elapsed = _run_python(code, timeout=110)
    assert proc.returncode == 1, proc.stderr
    assert elapsed < 60.0  # not the hang's 120 s
    assert "Timeout" in proc.stderr and "stuck_creating_the_monitor" in proc.stderr, proc.stderr
    server = int(pid_file.read_text())
    wait_for(lambda: not pid_alive(server), 30.0, "the fork server to end")


def test_the_swarm_command_skips_the_exit_teardown_after_ros_and_keeps_its_exit_code():
    """After a command that ran ROS, ``swarm`` (``cli.console``) ends without the handlers that
    run at exit: an exit handler that never returns (as Fast DDS's participant factory spun in
    its destructor at exit once) does not hold the command, which exits with its own code and
    has written all its output. Without ROS the exit is the interpreter's usual one."""
    command = (
        "import atexit\n"
        "from swarm_bringup import cli\n"
        "def reporting(argv=None):\n"
        "    print('report written', end='')  # no newline: still in the buffer at the end\n"
        "    return 3\n"
        "cli.main = reporting\n"
    )
    after_ros = (
        "import rclpy  # what a run imports\n" + command + "def stuck_at_exit():\n"
        f"    {HANG_HOLDING_THE_GIL}\n"
        "atexit.register(stuck_at_exit)\n"
        "cli.console()\n"
    )
    proc, elapsed = _run_python(after_ros, timeout=100)
    assert proc.returncode == 3, proc.stderr
    assert proc.stdout == "report written"
    assert elapsed < 60.0  # not the exit handler's 120 s

    without_ros = (
        command + "atexit.register(lambda: print(' | exit handlers ran'))\ncli.console()\n"
    )
    proc, _ = _run_python(without_ros, timeout=100)
    assert proc.returncode == 3, proc.stderr
    assert proc.stdout == "report written | exit handlers ran\n"
