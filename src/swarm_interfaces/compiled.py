"""How many compiled specialisations the stack's numba kernels hold in this process.

Every node compiles (or loads from numba's on-disk cache) the kernels it runs before it announces
ready (``warm_up``); a kernel compiled later stalls a step for seconds. Each node reports
``compiled_kernel_count() - count at the run's start`` in its diagnostics (``kernels compiled
after ready``), so a run shows whether any step waited for the compiler. The count is taken
again at the run's start, when every node of a process of several (``--process-per-uav``,
``--single-process``) has warmed up: the count is per process, and the nodes warm up one after
another.
"""

from __future__ import annotations

import sys

from swarm_interfaces.lazy import is_loaded

LATE_COMPILES = "kernels compiled after ready"
"""The diagnostics counter: specialisations a node compiled after it announced ready."""

NUMBA_LOADED = "numba loaded"
"""The diagnostics counter: 1 when numba is imported in the node's process (its kernels run on
numba's JIT), 0 when they run compiled ahead of time or the process runs none
(:mod:`swarm_interfaces.aot`)."""


def numba_loaded() -> int:
    return int("numba" in sys.modules)


PACKAGES = (
    "quad_dynamics",
    "quad_controller",
    "formation_controller",
    "ftcc_supervisor",
    "fire_gcs",
    "swarm_interfaces",
)
"""The packages whose ``kernels`` modules hold numba dispatchers."""


def compiled_kernel_count() -> int:
    """Compiled specialisations of every numba dispatcher in the loaded ``kernels`` modules."""
    total = 0
    for package in PACKAGES:
        module = sys.modules.get(f"{package}.kernels")
        if module is None or not is_loaded(module):
            continue  # never used here (swarm_interfaces.lazy)
        for value in vars(module).values():
            overloads = getattr(value, "overloads", None)
            if isinstance(overloads, dict):
                total += len(overloads)
    return total
