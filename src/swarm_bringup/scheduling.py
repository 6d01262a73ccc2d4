"""How the Linux scheduler treats the stack's node processes (``SWARM_SCHED``).

A lockstep step is a chain of hops (odometry, swarm state, setpoints, commands), each publish
waking several readers in other processes. Under the default policy a woken reader may take
the CPU from the publisher at once (wakeup preemption), so on 2 cores with 18 processes a
publish to three readers was cut into as many context switches, and every hop paid for them.
``SCHED_BATCH`` is the same priority without wakeup preemption: the reader runs when the
publisher blocks (or at the tick). A 5-UAV lockstep run switched contexts 2.2 times less so,
and lockstep ran faster in every pair measured (5 and 20 UAVs, ``fire``:
docs/performance.md); its results do not depend on timing. Realtime keeps the
usual policy: its control deadlines are wall-clock time, and a reader should run at once.

This module imports nothing heavy: the fork server applies the policy before it imports the
nodes' code, so every thread its forked processes have (numpy's included) inherits it.
"""

from __future__ import annotations

import os

ENV = "SWARM_SCHED"
"""``auto`` (default: ``batch`` in lockstep, ``normal`` in realtime), ``batch``
(``SCHED_BATCH``) or ``normal`` (``SCHED_OTHER``)."""
POLICIES = ("auto", "batch", "normal")


def policy(lockstep: bool, env: dict[str, str] | None = None) -> str:
    """``batch`` or ``normal``: the node processes' policy (``SWARM_SCHED`` of ``env``, default
    this process's environment); ValueError if it names an unknown one."""
    wanted = (os.environ if env is None else env).get(ENV, "auto")
    if wanted not in POLICIES:
        raise ValueError(f"{ENV}={wanted!r}: must be one of {', '.join(POLICIES)}")
    if wanted == "auto":
        return "batch" if lockstep else "normal"
    return wanted


def apply(name: str) -> bool:
    """Put the calling thread, and every thread it starts from now on (rclpy's and Fast DDS's),
    under policy ``name``; False where the system refuses (the thread keeps its policy)."""
    if name != "batch":
        return True
    try:
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
    except (AttributeError, OSError):  # not Linux, or a sandbox that forbids it
        return False
    return True
