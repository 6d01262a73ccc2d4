"""Modules that load on first use: the numba kernels stay out of processes that never run them.

``import numba`` costs a process about 1 s of CPU and 104 MB resident. Every process of the stack
parses its mission, and the mission's configuration classes live next to the code that runs the
kernels (``ControllerConfig``, ``FormationGains``), so importing the kernels eagerly put numba into
the clock, the recorder and the leader's reference too. ``lazy_module`` is importlib's
``LazyLoader`` recipe: the module object exists at once, its code runs at the first attribute
access (in a node: when it builds its controller, model or formation controller).
"""

from __future__ import annotations

import importlib.util
import sys
import types


def lazy_module(name: str) -> types.ModuleType:
    """The module ``name``, imported now if it already is, else executed on first use."""
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.find_spec(name)
    if spec is None or spec.loader is None:
        raise ImportError(f"no module named {name!r}")
    loader = importlib.util.LazyLoader(spec.loader)
    spec.loader = loader
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    loader.exec_module(module)
    parent, _, child = name.rpartition(".")
    if parent:
        setattr(sys.modules[parent], child, module)
    return module


def is_loaded(module: types.ModuleType) -> bool:
    """Whether a module's code has run; asking does not load a lazy one (``type`` does not go
    through its attribute lookup, and a lazy module turns into a plain one when it loads)."""
    return type(module) is types.ModuleType
