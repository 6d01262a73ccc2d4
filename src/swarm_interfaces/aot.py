"""The stack's numba kernels compiled ahead of time: node processes run them without numba.

``import numba`` maps llvmlite's LLVM into a process and keeps its JIT state: about 100 MB
resident and 1.5-2 s of CPU at start-up, in every node process that runs a kernel (the
dynamics, controller, formation and planner processes of a lockstep run). So the kernels that
the nodes call from Python are built once into one extension module (numba's ``pycc``, in a
child process: :func:`build`), and a node process binds those instead of numba's dispatchers
(:func:`bind`).

What is built: every numba dispatcher of a ``kernels`` module (:data:`compiled.PACKAGES`) that
the node kinds' warm-ups compiled, with the one signature it was compiled for (a dispatcher
compiled for two is refused: the build would have to guess which). Each entry point only
calls that dispatcher, so the code it runs is the dispatcher's own, compiled with its own
options (``error_model``, intrinsics): the numbers are those of the JIT, bit for bit
(``tests/test_aot.py``).

A compiled entry point trusts its arguments: an array of another dtype, number of dimensions
or layout would be read as the signature's, silently (or crash the process). Every bound kernel
therefore checks each array argument first (an ndarray, the dtype, the dimensions, C-contiguous,
aligned, writeable), as numba's dispatcher does when it picks a specialisation, and raises
TypeError naming the kernel and the argument where the dispatcher would have compiled another
specialisation. Scalars are converted by the entry point (a wrong type raises TypeError).

Which processes use it: ``SWARM_KERNELS=aot`` (set by :mod:`swarm_bringup.node_process`
unless the environment says otherwise) binds the build when it exists and is current;
``jit`` (the default elsewhere: the in-process simulator, the tests) uses numba's
dispatchers. A process that asks for ``aot`` and finds no current build falls back to the
JIT (:func:`kernels_mode` reports which). The build is keyed by :func:`digest`: the sources of
the kernel packages, the numba and Python versions and this CPU's features; the orchestrator
builds it before a run's nodes start (:func:`swarm_bringup.kernel_cache.ensure_warm`).
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.metadata
import importlib.util
import json
import os
import shutil
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

from swarm_interfaces.compiled import PACKAGES

KERNELS_ENV = "SWARM_KERNELS"
"""``aot`` (bind the ahead-of-time build where it exists) or ``jit`` (numba's dispatchers)."""

MODULE_PREFIX = "firefly_kernels_"

KEPT_BUILDS = 3
"""Builds left in :func:`build_dir` after a new one: it and the two before it (a tree switched
between two versions of the kernels builds neither again). Every change to a kernel package's
sources is a new key, and each build is about 1 MB: a working tree kept 24 of them before
older ones were removed."""

_bound: dict[str, str] = {}
"""Package -> how its kernels run in this process (``aot`` or ``jit``), once bound."""


def wanted() -> str:
    """The mode this process asks for (``SWARM_KERNELS``, default ``jit``); ValueError if it
    names another."""
    mode = os.environ.get(KERNELS_ENV, "jit")
    if mode not in ("aot", "jit"):
        raise ValueError(f"{KERNELS_ENV} must be aot or jit (got {mode!r})")
    return mode


def _cpu_features() -> str:
    try:
        with open("/proc/cpuinfo") as info:
            for line in info:
                if line.startswith(("flags", "Features")):
                    return line
    except OSError:
        pass
    return ""


def digest() -> str:
    """What the build depends on: every source file of the kernel packages (the kernels and
    the code that decides their argument types), numba's and Python's versions, the CPU."""
    h = hashlib.sha256()
    for package in PACKAGES:
        spec = importlib.util.find_spec(package)
        if spec is None or not spec.submodule_search_locations:
            continue
        for folder in spec.submodule_search_locations:
            for source in sorted(Path(folder).glob("*.py")):
                h.update(source.name.encode())
                h.update(source.read_bytes())
    try:
        numba_version = importlib.metadata.version("numba")
    except importlib.metadata.PackageNotFoundError:
        numba_version = "none"
    for part in (numba_version, sys.version, sys.platform, _cpu_features()):
        h.update(part.encode())
    return h.hexdigest()[:16]


def build_dir() -> Path:
    """Where the build lives: ``NUMBA_CACHE_DIR/firefly_aot`` when numba's cache is moved (a
    read-only install), else beside this module's bytecode."""
    cache_dir = os.environ.get("NUMBA_CACHE_DIR")
    if cache_dir:
        return Path(cache_dir) / "firefly_aot"
    return Path(__file__).resolve().parent / "__pycache__"


def _paths(key: str | None = None) -> tuple[str, Path, Path]:
    name = MODULE_PREFIX + (key or digest())
    folder = build_dir()
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    return name, folder / f"{name}{suffix}", folder / f"{name}.json"


def is_built() -> bool:
    """Whether a build for the current :func:`digest` exists."""
    _, library, manifest = _paths()
    return library.exists() and manifest.exists()


# -- building (a child process; imports numba) ---------------------------------------------------
def _argument_spec(numba_type) -> list:
    from numba.core import types

    if isinstance(numba_type, types.Array):
        if numba_type.layout != "C" or not numba_type.aligned:
            raise ValueError(f"only C-contiguous aligned arrays are built, not {numba_type}")
        return ["array", str(numba_type.dtype), numba_type.ndim, bool(numba_type.mutable)]
    if isinstance(numba_type, (types.Float, types.Integer, types.Boolean)):
        return ["scalar", str(numba_type)]
    raise ValueError(f"argument type {numba_type} is not built ahead of time")


def build(warm_up: Callable[[], None]) -> Path:
    """Compile every dispatcher that ``warm_up`` compiled into one extension module, beside its
    manifest (the argument specs the bound kernels check); return the module's path. Runs with
    the JIT (``SWARM_KERNELS=jit``) in the calling process; writes to a temporary folder and
    moves the files in place, so a concurrent build or a crash leaves no partial file."""
    if wanted() != "jit":
        raise RuntimeError(f"build with {KERNELS_ENV}=jit: the dispatchers are compiled from")
    import warnings

    warm_up()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pycc's pending deprecation
        from llvmlite import binding
        from numba.pycc import CC
    key = digest()
    name, library, manifest_path = _paths(key)
    folder = library.parent
    folder.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=".aot-", dir=folder))
    try:
        cc = CC(name)
        cc.output_dir = str(scratch)
        cc.target_cpu = binding.get_host_cpu_name()
        cc.verbose = False
        manifest: dict[str, dict[str, dict]] = {}
        for package in PACKAGES:
            module = sys.modules.get(f"{package}.kernels")
            if module is None:
                continue
            for attribute, value in sorted(vars(module).items()):
                if not isinstance(getattr(value, "overloads", None), dict):
                    continue
                signatures = value.nopython_signatures
                if not signatures:
                    continue  # called only from other kernels: compiled into their callers
                if len(signatures) > 1:
                    raise ValueError(
                        f"{package}.kernels.{attribute} is compiled for {len(signatures)} "
                        "signatures; the ahead-of-time build takes one"
                    )
                signature = signatures[0]
                symbol = f"{package}__{attribute}"
                arguments = ", ".join(f"a{i}" for i in range(len(signature.args)))
                scope = {"dispatcher": value}
                exec(f"def entry({arguments}):\n    return dispatcher({arguments})\n", scope)
                cc.export(symbol, signature)(scope["entry"])
                manifest.setdefault(package, {})[attribute] = {
                    "symbol": symbol,
                    "arguments": [_argument_spec(t) for t in signature.args],
                }
        cc.compile()
        (built,) = scratch.glob(f"{name}*")
        (scratch / "manifest.json").write_text(json.dumps(manifest, indent=1))
        os.replace(scratch / "manifest.json", manifest_path)
        os.replace(built, library)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    prune_builds(folder)
    return library


def prune_builds(folder: Path, keep: int = KEPT_BUILDS) -> list[str]:
    """Remove all but the ``keep`` newest builds (by their manifest's time) from ``folder``;
    return the names removed. A process that has one of them loaded keeps it (the file goes
    when the process ends); one that wants it again builds it again."""
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    manifests = sorted(
        folder.glob(f"{MODULE_PREFIX}*.json"), key=lambda m: m.stat().st_mtime, reverse=True
    )
    removed = []
    for manifest in manifests[keep:]:
        manifest.with_name(manifest.stem + suffix).unlink(missing_ok=True)
        manifest.unlink(missing_ok=True)
        removed.append(manifest.stem)
    return removed


# -- binding (every process that asks for it; no numba) ------------------------------------------
_library = None
_manifest: dict | None = None


def _load() -> tuple[object, dict] | None:
    global _library, _manifest
    if _library is None:
        name, library, manifest = _paths()
        if not (library.exists() and manifest.exists()):
            return None
        spec = importlib.util.spec_from_file_location(name, library)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        _library, _manifest = module, json.loads(manifest.read_text())
    return _library, _manifest


def checked(kernel: str, function, arguments: list) -> Callable:
    """``function`` behind a check of each array argument against its spec (see the module
    docstring); the check is generated as straight-line code (a few µs for 20 arrays)."""
    import numpy as np

    scope = {"function": function, "ndarray": np.ndarray, "_refuse": _refuse, "kernel": kernel}
    names = [f"a{i}" for i in range(len(arguments))]
    lines = [f"def bound({', '.join(names)}):"]
    for i, spec in enumerate(arguments):
        if spec[0] != "array":
            continue
        _, dtype, ndim, writeable = spec
        scope[f"d{i}"] = np.dtype(dtype)
        flags = "f.c_contiguous and f.aligned" + (" and f.writeable" if writeable else "")
        lines += [
            f"    if type(a{i}) is not ndarray or not (a{i}.dtype is d{i} or a{i}.dtype == d{i})"
            f" or a{i}.ndim != {ndim}:",
            f"        _refuse(kernel, {i}, a{i}, d{i}, {ndim}, {writeable})",
            f"    f = a{i}.flags",
            f"    if not ({flags}):",
            f"        _refuse(kernel, {i}, a{i}, d{i}, {ndim}, {writeable})",
        ]
    lines.append(f"    return function({', '.join(names)})")
    exec("\n".join(lines) + "\n", scope)
    bound = scope["bound"]
    bound.__name__ = bound.__qualname__ = kernel.rsplit(".", 1)[-1]
    bound.__doc__ = f"{kernel}, compiled ahead of time (swarm_interfaces.aot)."
    return bound


def _refuse(kernel: str, index: int, value, dtype, ndim: int, writeable: bool) -> None:
    if hasattr(value, "dtype") and hasattr(value, "flags"):
        got = (
            f"{value.dtype} with {value.ndim} dimension(s), "
            f"C-contiguous {value.flags.c_contiguous}, writeable {value.flags.writeable}"
        )
    else:
        got = type(value).__name__
    needed = "C-contiguous writeable" if writeable else "C-contiguous"
    raise TypeError(
        f"{kernel}: argument {index} must be a {needed} {dtype} array with {ndim} "
        f"dimension(s) (the ahead-of-time build's signature), got {got}"
    )


def bind(package: str, namespace: dict, names: tuple[str, ...]) -> bool:
    """Put the built kernels ``names`` of ``package`` into its module ``namespace`` (its
    globals) when this process asks for ``aot`` and a current build holds every one; True when
    it did. Otherwise the module compiles its kernels with numba as before."""
    if wanted() != "aot":
        _bound[package] = "jit"
        return False
    loaded = _load()
    exports = loaded[1].get(package, {}) if loaded is not None else {}
    if not exports or any(name not in exports for name in names):
        _bound[package] = "jit"
        return False
    library = loaded[0]
    for attribute in names:
        spec = exports[attribute]
        function = getattr(library, spec["symbol"])
        namespace[attribute] = checked(
            f"{package}.kernels.{attribute}", function, spec["arguments"]
        )
    _bound[package] = "aot"
    return True


def kernels_mode() -> dict[str, str]:
    """How each kernel package loaded in this process runs: ``aot`` or ``jit``."""
    return dict(_bound)
