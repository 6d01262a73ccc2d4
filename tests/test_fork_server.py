"""The fork server (``swarm_bringup.fork_server``): a forked node process is its caller's child,
leads a session of its own, carries the command line it would have had, writes its own log and
ends with its own exit code; the server ends with its stdin.

Whole runs through the server (every other ROS test) and without it (``SWARM_FORK_SERVER=0``:
``test_ros_stack.test_two_runs_at_once_equal_each_alone``) fly the same numbers.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys

import pytest

from helpers import wait_for
from swarm_bringup.domains import allocate_domain
from swarm_bringup.fork_server import ForkServer, ForkServerError

_PR_GET_CHILD_SUBREAPER = 37


def _subreaper() -> int:
    """Whether this process is a child subreaper (``prctl``)."""
    value = ctypes.c_int(-1)
    libc = ctypes.CDLL(None, use_errno=True)
    assert libc.prctl(_PR_GET_CHILD_SUBREAPER, ctypes.byref(value), 0, 0, 0) == 0
    return value.value


def _parent_and_session(pid: int) -> tuple[int, int]:
    """``/proc/PID/stat``'s parent pid and session id."""
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return int(fields[1]), int(fields[3])


def _udp_sockets(pid: int) -> int:
    """How many sockets the process holds (a DDS participant opens its UDP ports)."""
    count = 0
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            count += os.readlink(f"/proc/{pid}/fd/{fd}").startswith("socket:")
        except OSError:
            pass
    return count


def test_forked_processes_are_the_callers_children_with_their_logs_and_exit_codes(tmp_path):
    server = ForkServer(dict(os.environ), tmp_path / "server.log")
    try:
        assert _subreaper() == 1
        sideways = ["--mission", "fire", "--run-dir", str(tmp_path), "--mode", "sideways", "clock"]
        helped, refused = server.spawn(
            [(["--help"], tmp_path / "help.log"), (sideways, tmp_path / "refused.log")]
        )
        # waitpid on them works only for a child of this process
        assert helped.wait(timeout=120) == 0
        assert refused.wait(timeout=120) == 2
    finally:
        server.close()
    assert (tmp_path / "help.log").read_text().startswith("usage: swarm_bringup.node_process")
    assert "argument --mode: invalid choice: 'sideways'" in (tmp_path / "refused.log").read_text()
    assert server._server.returncode == 0  # it ended with its stdin
    assert _subreaper() == 0
    assert (tmp_path / "server.log").read_text() == ""


def test_a_server_that_died_is_an_error_for_the_caller_to_start_afresh(tmp_path):
    server = ForkServer(dict(os.environ), tmp_path / "server.log")
    try:
        server._server.kill()
        assert server._server.wait(timeout=60) == -signal.SIGKILL
        with pytest.raises(ForkServerError, match="the fork server is gone"):
            server.spawn([(["--help"], tmp_path / "help.log")])
    finally:
        server.close()
    assert not (tmp_path / "help.log").exists()


def test_a_forked_clock_joins_its_domain_in_a_session_of_its_own_and_stops_on_sigint(tmp_path):
    log = tmp_path / "clock.log"
    with allocate_domain() as lease:
        server = ForkServer(lease.env(), tmp_path / "server.log")
        clock = None
        try:
            (clock,) = server.spawn(
                [(["--mission", "fire", "--run-dir", str(tmp_path), "clock"], log)]
            )
            title = f"{sys.executable} -m swarm_bringup.node_process --mission fire" + (
                f" --run-dir {tmp_path} clock"
            )
            # setproctitle writes comm too (the title's first 15 bytes), then the process names
            # itself after its log: both set once both read so
            wait_for(
                lambda: (
                    (
                        open(f"/proc/{clock.pid}/cmdline").read().rstrip("\0"),
                        open(f"/proc/{clock.pid}/comm").read().strip(),
                    )
                    == (title, "clock")
                ),
                60,
                "the clock's title and name",
            )
            assert _parent_and_session(clock.pid) == (os.getpid(), clock.pid)
            # it waits for the run's other nodes: up once its participant holds its sockets
            wait_for(lambda: _udp_sockets(clock.pid) >= 2, 120, "the clock's DDS sockets")
            assert clock.poll() is None
            clock.send_signal(signal.SIGINT)
            assert clock.wait(timeout=60) == 0
        finally:
            if clock is not None and clock.poll() is None:
                os.killpg(clock.pid, signal.SIGKILL)
                clock.wait()
            server.close()
    assert "Traceback" not in log.read_text()
