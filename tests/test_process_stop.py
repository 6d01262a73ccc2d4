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


def test_teardown_watchdog_ends_a_process_stuck_holding_the_gil():
    code = (
        "import sys\n"
        "from swarm_bringup.node_process import arm_teardown_watchdog\n"
        "arm_teardown_watchdog(0.5)\n"
        "def stuck_in_teardown():\n"
        f"    {HANG_HOLDING_THE_GIL}\n"
        "stuck_in_teardown()\n"
    )
    started = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    elapsed = time.monotonic() - started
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
