"""DDS domain allocation: every run (and every ROS test) gets a domain no other run holds.

A domain is held by an exclusive ``flock`` on ``<tmp>/firefly-swarm-domains/<id>.lock`` for as
long as the holder lives; the kernel releases it when the process dies, so a crashed run never
leaks its domain. Discovery is kept on this host (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``).
"""

from __future__ import annotations

import fcntl
import os
import random
import tempfile
from pathlib import Path

DOMAIN_RANGE = range(1, 102)  # 0 is everybody's default; Linux port mapping is safe to 101


class DomainLease:
    """An allocated ``ROS_DOMAIN_ID``; release it with :meth:`release` (or use ``with``)."""

    def __init__(self, domain_id: int, handle):
        self.domain_id = domain_id
        self._handle = handle

    def env(self, base: dict[str, str] | None = None) -> dict[str, str]:
        """Environment for a process of this run: domain, localhost-only discovery, Fast DDS."""
        env = dict(os.environ if base is None else base)
        env["ROS_DOMAIN_ID"] = str(self.domain_id)
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        env.pop("ROS_STATIC_PEERS", None)
        env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
        return env

    def release(self) -> None:
        if self._handle is not None:
            fcntl.flock(self._handle, fcntl.LOCK_UN)
            self._handle.close()
            self._handle = None

    def __enter__(self) -> DomainLease:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def lock_dir() -> Path:
    path = Path(tempfile.gettempdir()) / "firefly-swarm-domains"
    path.mkdir(parents=True, exist_ok=True)
    return path


def allocate_domain(seed: int | None = None) -> DomainLease:
    """Hold the first free domain of a random permutation of :data:`DOMAIN_RANGE`."""
    ids = list(DOMAIN_RANGE)
    random.Random(seed if seed is not None else os.getpid() ^ os.urandom(4)[0]).shuffle(ids)
    for domain_id in ids:
        handle = open(lock_dir() / f"{domain_id}.lock", "a")  # noqa: SIM115
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            continue
        return DomainLease(domain_id, handle)
    raise RuntimeError(f"no free ROS domain in {DOMAIN_RANGE.start}..{DOMAIN_RANGE.stop - 1}")
