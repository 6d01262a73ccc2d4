"""The process-wide choice of kernel backend: ``SWARM_BACKEND=numba`` (default, when numba is
installed) or ``numpy`` (the readable references).

Read once per process, without importing numba (a process that never runs a kernel does not pay
for it: :mod:`swarm_interfaces.lazy`). Every ``kernels`` module compiles on this choice, so a
ROS node and the in-process simulator in one environment run the same arithmetic.
"""

from __future__ import annotations

import importlib.util
import os


def select_backend() -> str:
    wanted = os.environ.get("SWARM_BACKEND", "numba")
    if wanted not in ("numba", "numpy"):
        raise ValueError(f"SWARM_BACKEND must be numba or numpy (got {wanted!r})")
    if wanted == "numba" and importlib.util.find_spec("numba") is None:
        return "numpy"
    return wanted


BACKEND = select_backend()
