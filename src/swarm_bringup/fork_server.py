"""Forking a run's node processes from one that has imported their code (a fork server).

A node process started afresh spends 0.6 s of CPU importing rclpy, numpy, the mission module and
the node modules before it builds its node: about 7 s of a 3-UAV ``fire`` run's start-up (12
processes) and 37 s of a 20-UAV run's (62), on 2 cores. So the orchestrator starts one server a
run (``python -m swarm_bringup.fork_server``, in the environment of the run's processes), which
imports all of that once and forks each node process on request; the forked process runs
:func:`swarm_bringup.node_process.main` as one started afresh would. The server never
initialises rclpy: it has no DDS participant and no DDS thread to lose in a fork.

Each node process is forked twice: the server forks an intermediate process, which forks the
node process and exits. The node process is then re-parented to the orchestrator, which is a
child subreaper (``PR_SET_CHILD_SUBREAPER``) while it holds a server: it waits for it, reads its
exit code and signals it as it does a ``subprocess.Popen`` (:class:`ForkedProcess`). The node
process leads a session of its own (as ``start_new_session``), its output goes to its log, its
stdin is ``/dev/null``, and its title (``ps``, ``/proc/PID/cmdline``) is the command line it
would have had.

The processes of a request are forked in one batch by one intermediate process, and start
together once it has forked the last: under load, forking them one at a time had each wait for
the CPU behind the ones already started (63 processes of a 20-UAV run took 22 s to fork).

Protocol, on the server's stdin and stdout: a JSON line
``{"processes": [{"args": [...], "log": PATH}, ...]}`` per batch (``args``:
:func:`~swarm_bringup.node_process.main`'s), answered by ``{"pids": [...]}`` or
``{"error": "..."}``. The end of its stdin (the orchestrator closed it, or died) ends the server.

LTTng-UST, loaded with rclpy's tracepoints, runs two listener threads in every process that loads
it; the server calls its fork hooks around each fork (as ``liblttng-ust-fork`` does), so a forked
node process can be traced as one started afresh.
"""

from __future__ import annotations

import ctypes
import gc
import json
import os
import select
import signal
import subprocess
import sys
import time
import traceback
from pathlib import Path
from typing import NoReturn

import setproctitle

SERVER_MODULE = "swarm_bringup.fork_server"
NODE_MODULE = "swarm_bringup.node_process"
ENV = "SWARM_FORK_SERVER"
"""``0`` starts every node process afresh (``python -m swarm_bringup.node_process``) instead of
forking it from the run's server; anything else, or unset, forks."""
REPLY_TIMEOUT_S = 120.0
"""Longest the orchestrator waits for the server's answer [s]: the first one waits for the
server's imports (a second alone, longer on a loaded machine)."""
_PR_SET_NAME = 15
_PR_SET_CHILD_SUBREAPER = 36


class ForkServerError(RuntimeError):
    """The server could not fork a process (it died, timed out, or said why)."""


def enabled(env: dict[str, str]) -> bool:
    """Whether the run's node processes are forked from a server (``SWARM_FORK_SERVER``)."""
    return env.get(ENV, "1") != "0"


def _prctl(option: int, value: int | bytes) -> None:
    libc = ctypes.CDLL(None, use_errno=True)
    argument = ctypes.c_char_p(value) if isinstance(value, bytes) else ctypes.c_ulong(value)
    zero = ctypes.c_ulong(0)
    if libc.prctl(ctypes.c_int(option), argument, zero, zero, zero) != 0:
        raise OSError(ctypes.get_errno(), f"prctl({option})")


# -- the orchestrator's side ---------------------------------------------------------------------
class ForkedProcess:
    """A node process forked by the server: the part of ``subprocess.Popen`` the orchestrator
    uses (``pid``, ``returncode``, ``poll``, ``wait``, ``send_signal``). It is the
    orchestrator's child, so its exit status is the orchestrator's to collect."""

    def __init__(self, pid: int, args: list[str]):
        self.pid = pid
        self.args = args
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            self._collect(os.WNOHANG)
        return self.returncode

    def _collect(self, options: int) -> None:
        try:
            pid, status = os.waitpid(self.pid, options)
        except ChildProcessError:  # collected by someone else: its code is unknown, -1
            self.returncode = -1
            return
        if pid:
            self.returncode = os.waitstatus_to_exitcode(status)

    def wait(self, timeout: float | None = None) -> int:
        if self.returncode is not None:
            return self.returncode
        if timeout is None:
            self._collect(0)
            return self.returncode
        deadline = time.monotonic() + timeout
        try:
            fd = os.pidfd_open(self.pid)
        except ProcessLookupError:  # collected already: poll says so
            fd = None
        try:
            while self.poll() is None:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise subprocess.TimeoutExpired(self.args, timeout)
                if fd is not None:
                    select.select([fd], [], [], remaining)  # readable once it has ended
        finally:
            if fd is not None:
                os.close(fd)
        return self.returncode

    def send_signal(self, signum: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, signum)


class ForkServer:
    """The run's fork server, seen from the orchestrator: :meth:`spawn` forks node processes
    that run ``node_process.main(args)``, each with its log; :meth:`close` ends the server."""

    def __init__(self, env: dict[str, str], log_path: Path):
        self.env = dict(env)
        _prctl(_PR_SET_CHILD_SUBREAPER, 1)
        with open(log_path, "w") as log:
            self._server = subprocess.Popen(
                [sys.executable, "-m", SERVER_MODULE],
                env=self.env,
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=log,
                start_new_session=True,
            )
        self._pending = b""

    def spawn(self, processes: list[tuple[list[str], Path]]) -> list[ForkedProcess]:
        """Fork a node process for each ``(args, log)``, all in one batch: they start together
        once all are forked."""
        batch = [{"args": list(args), "log": str(log)} for args, log in processes]
        try:
            self._server.stdin.write((json.dumps({"processes": batch}) + "\n").encode())
            self._server.stdin.flush()
        except (BrokenPipeError, ValueError) as e:
            raise ForkServerError(f"the fork server is gone ({e})") from e
        reply = json.loads(self._reply_line())
        if len(reply.get("pids", ())) != len(batch):
            raise ForkServerError(f"the fork server could not fork: {reply.get('error')}")
        return [
            ForkedProcess(pid, [sys.executable, "-m", NODE_MODULE, *args])
            for pid, (args, _) in zip(reply["pids"], processes, strict=True)
        ]

    def _reply_line(self) -> bytes:
        deadline = time.monotonic() + REPLY_TIMEOUT_S
        fd = self._server.stdout.fileno()
        while b"\n" not in self._pending:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise ForkServerError(f"the fork server did not answer in {REPLY_TIMEOUT_S:g} s")
            readable, _, _ = select.select([fd], [], [], remaining)
            if readable:
                chunk = os.read(fd, 65536)
                if not chunk:
                    code = self._server.wait()
                    raise ForkServerError(f"the fork server exited with code {code}")
                self._pending += chunk
        line, self._pending = self._pending.split(b"\n", 1)
        return line

    def close(self, timeout_s: float = 10.0) -> None:
        """End the server (the end of its stdin) and collect it; the processes it forked are
        the orchestrator's and live on. Stops being a subreaper."""
        try:
            self._server.stdin.close()
        except BrokenPipeError:
            pass
        try:
            self._server.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self._server.kill()
            self._server.wait()
        self._server.stdout.close()
        _prctl(_PR_SET_CHILD_SUBREAPER, 0)


# -- the server's side ---------------------------------------------------------------------------
class _LttngForkHooks:
    """LTTng-UST's fork hooks (``ust_before_fork``, ``ust_after_fork_parent``,
    ``ust_after_fork_child``), when the library is loaded in this process; else no-ops."""

    def __init__(self):
        self._lib = None
        self._sigset = ctypes.create_string_buffer(128)  # a sigset_t
        for line in Path("/proc/self/maps").read_text().splitlines():
            path = line.split()[-1]
            name = os.path.basename(path)
            if name.startswith("liblttng-ust-") and "tracepoint" not in name:
                try:
                    lib = ctypes.CDLL(path, mode=os.RTLD_NOLOAD)
                except OSError:
                    continue
                hooks = ("ust_before_fork", "ust_after_fork_parent", "ust_after_fork_child")
                if all(hasattr(lib, hook) for hook in hooks):
                    self._lib = lib
                    break

    def before(self) -> None:
        if self._lib is not None:
            self._lib.ust_before_fork(self._sigset)

    def after_parent(self) -> None:
        if self._lib is not None:
            self._lib.ust_after_fork_parent(self._sigset)

    def after_child(self) -> None:
        if self._lib is not None:
            self._lib.ust_after_fork_child(self._sigset)


def _run_node(args: list[str], log_path: str) -> NoReturn:
    """In the forked node process: its session, its log, its title; then ``node_process.run``
    (its ``main`` and the end of a node process)."""
    from swarm_bringup import node_process

    try:
        os.setsid()
        devnull = os.open(os.devnull, os.O_RDONLY)
        log = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(devnull, 0)
        os.dup2(log, 1)
        os.dup2(log, 2)
        os.close(devnull)
        os.close(log)
        setproctitle.setproctitle(" ".join([sys.executable, "-m", NODE_MODULE, *args]))
        _prctl(_PR_SET_NAME, Path(log_path).stem.encode()[:15])  # top's name: the log's
        sys.argv = [node_process.__file__, *args]
    except BaseException:
        traceback.print_exc()
        os._exit(1)
    node_process.run(args)


def _fork(hooks: _LttngForkHooks, batch: list[dict], closing: list[int]) -> list[int]:
    """Fork a node process for each request of ``batch`` through one intermediate process,
    which exits once it has forked them all; their pids. Each waits until the intermediate has
    forked the last (the end of the ``go`` pipe), so none takes the CPU from the forking."""
    pid_read, pid_write = os.pipe()
    go_read, go_write = os.pipe()
    hooks.before()
    try:
        intermediate = os.fork()
    except OSError:
        hooks.after_parent()
        for fd in (pid_read, pid_write, go_read, go_write):
            os.close(fd)
        raise
    if intermediate == 0:
        pids = []
        try:
            os.close(pid_read)
            for request in batch:
                node = os.fork()
                if node == 0:
                    try:
                        for fd in (pid_write, go_write, *closing):
                            os.close(fd)
                        hooks.after_child()
                        os.read(go_read, 1)  # the end of the pipe: every process is forked
                        os.close(go_read)
                    except BaseException:
                        os._exit(1)
                    _run_node(request["args"], request["log"])
                pids.append(node)
            os.write(pid_write, json.dumps(pids).encode())
        except BaseException:
            for pid in pids:  # all or none
                os.kill(pid, signal.SIGKILL)
        finally:
            os._exit(0)
    hooks.after_parent()
    for fd in (pid_write, go_read, go_write):
        os.close(fd)
    with os.fdopen(pid_read, "rb") as pipe:
        text = pipe.read()
    os.waitpid(intermediate, 0)  # once it has gone, its children are the orchestrator's
    if not text:
        raise OSError("the intermediate process could not fork them all")
    return json.loads(text)


def serve() -> int:
    """The server's loop: requests on stdin, answers on stdout, until stdin ends."""
    requests, answers = os.dup(0), os.dup(1)
    devnull = os.open(os.devnull, os.O_RDWR)
    os.dup2(devnull, 0)
    os.dup2(2, 1)  # anything printed goes to the server's log
    os.close(devnull)
    from swarm_bringup import scheduling

    # Before the nodes' code is imported (numpy's threads): the forked processes inherit it.
    scheduling.apply(os.environ.get(scheduling.ENV, "normal"))
    from swarm_bringup import node_process

    node_process.import_node_code()
    hooks = _LttngForkHooks()
    gc.freeze()  # the imported objects stay in pages the forked processes share
    pending = b""
    while True:
        chunk = os.read(requests, 65536)
        if not chunk:
            return 0
        pending += chunk
        while b"\n" in pending:
            line, pending = pending.split(b"\n", 1)
            try:
                batch = json.loads(line)["processes"]
                answer = {"pids": _fork(hooks, batch, [requests, answers])}
            except (OSError, ValueError, KeyError, TypeError) as e:
                answer = {"error": f"{type(e).__name__}: {e}"}
            os.write(answers, (json.dumps(answer) + "\n").encode())


if __name__ == "__main__":
    sys.exit(serve())
