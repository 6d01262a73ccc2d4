"""Fill numba's on-disk cache once before a run's node processes start, when it is cold, and
build the kernels ahead of time for the node processes (:mod:`swarm_interfaces.aot`).

Every node process warms up its kernels before it announces ready (``SwarmNode.warm_up``). With a
warm cache that loads them (1-2 s per process); with a cold one (the first run after an install
or after a kernel changed) every process compiles the same kernels at the same time: a 2 s
``fire`` run took 89 s of start-up on 2 cores, and a run of 15 processes was not ready after
126 s. So the orchestrator first asks :func:`is_warm`; when the cache is cold,
:func:`ensure_warm` runs :func:`fill` once, split over two child processes
(``python -m swarm_bringup.kernel_cache KIND...``). They build the core objects of every node
kind that has kernels (dynamics, controller, formation, ground station: the built-in ``fire``
mission has them all) the way :mod:`node_process` does, run their warm-ups, and compile the
quaternion conversions of big in-process teams; the nodes then load what they compiled. Kernels
are specialised on argument types, not on team size or gains, so one fill serves every
mission.

:func:`is_warm` costs no numba import: it looks for a stamp file that :func:`ensure_warm`
writes, named after everything that decides what numba caches (the kernel modules' sources, the
numba and Python versions, ``NUMBA_CACHE_DIR`` and ``SWARM_BACKEND``), and for numba's index
files of each kernel package (a cache emptied since).

The node processes then run the kernels compiled ahead of time, without numba (about 100 MB
resident and 1.5-2 s of start-up less per process): :func:`ensure_warm` also builds them once
when the build for these sources is missing (``python -m swarm_bringup.kernel_cache --build``,
one child process, about 15 s with a warm cache), unless the nodes will not use it
(``SWARM_KERNELS=jit`` or ``SWARM_BACKEND=numpy``).
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import importlib.util
import os
import subprocess
import sys
from pathlib import Path

from swarm_interfaces import aot
from swarm_interfaces.backend import BACKEND
from swarm_interfaces.compiled import PACKAGES


def _stamp_path() -> Path:
    digest = hashlib.sha256()
    for package in PACKAGES:
        spec = importlib.util.find_spec(f"{package}.kernels")
        if spec is not None and spec.origin:
            digest.update(Path(spec.origin).read_bytes())
    try:
        numba_version = importlib.metadata.version("numba")
    except importlib.metadata.PackageNotFoundError:
        numba_version = "none"
    for part in (
        numba_version,
        sys.version,
        sys.executable,
        os.environ.get("NUMBA_CACHE_DIR", ""),
        os.environ.get("SWARM_BACKEND", ""),
    ):
        digest.update(part.encode())
    return Path(__file__).resolve().parent / "__pycache__" / f"kernels-{digest.hexdigest()[:16]}"


def _cached_here(package: str) -> bool:
    """Whether numba's cache holds index files of ``package``'s kernels: in ``NUMBA_CACHE_DIR``
    when it is set, else beside the source or in the user-wide cache (read-only installs)."""
    cache_dir = os.environ.get("NUMBA_CACHE_DIR")
    if cache_dir:
        return any(Path(cache_dir).glob(f"{package}_*/kernels.*.nbi"))
    spec = importlib.util.find_spec(f"{package}.kernels")
    if spec is None or not spec.origin:
        return False
    if any((Path(spec.origin).parent / "__pycache__").glob("kernels.*.nbi")):
        return True
    return any((Path.home() / ".cache" / "numba").glob(f"**/{package}*/kernels.*.nbi"))


def is_warm() -> bool:
    """True when :func:`ensure_warm` filled the cache for these kernels, numba, Python and
    cache folder, and the cache still holds every kernel package's index files; and the node
    processes' ahead-of-time build exists where they will use it."""
    return _filled() and (not nodes_use_aot() or aot.is_built())


def _filled() -> bool:
    return _stamp_path().exists() and all(_cached_here(p) for p in PACKAGES)


def nodes_use_aot() -> bool:
    """Whether the node processes will bind the ahead-of-time build (their default, unless
    this environment says ``SWARM_KERNELS=jit`` or ``SWARM_BACKEND=numpy``)."""
    return BACKEND == "numba" and os.environ.get(aot.KERNELS_ENV, "aot") == "aot"


KINDS = ("controller", "dynamics", "formation", "ground_station", "conversions")
"""The node kinds that run kernels (``conversions``: :mod:`swarm_interfaces.kernels`)."""

SHARES = (("controller",), ("dynamics", "formation", "ground_station", "conversions"))
"""How :func:`ensure_warm` splits the work between two child processes (about even)."""


def fill(kinds: tuple[str, ...] = KINDS) -> None:
    """Warm up the kernels of the node ``kinds`` (all by default)."""
    from swarm_bringup.mission import load_mission

    mission = load_mission("fire")
    dt = mission.control_period_ns / 1e9
    if "controller" in kinds:
        from quad_controller.controller import warm_up

        warm_up(mission.make_fault_tolerant_controller([0]), 1, dt)
    if "dynamics" in kinds:
        from quad_dynamics.model import QuadrotorDynamics, initial_state

        state = initial_state(mission.initial_positions()[:1], mission.initial_yaws()[0])
        QuadrotorDynamics([mission.airframe(0)], state, mission.physics_rate_hz).warm_up(dt)
    if "formation" in kinds:
        from formation_controller.formation import FormationController

        core = FormationController(
            [mission.followers[0]], mission.initial_positions(), mission.formation_gains(), dt
        )
        core.warm_up(mission.initial_formation())
    if "ground_station" in kinds:
        from fire_gcs import kernels

        kernels.warm_up()
    if "conversions" in kinds:  # quaternions of teams of more than 32 (in-process runs)
        from swarm_interfaces import kernels

        kernels.warm_up()


def _wait_all(children: list[subprocess.Popen], timeout_s: float) -> list[int]:
    codes = []
    for child in children:
        try:
            codes.append(child.wait(timeout=timeout_s))
        except subprocess.TimeoutExpired:
            child.kill()
            codes.append(child.wait())
    return codes


def ensure_warm(log: Path, timeout_s: float = 900.0) -> bool:
    """Fill the cache in two child processes when it is cold, then build the kernels ahead of
    time when the nodes use that and it is missing (their output to ``log``); True when it did
    either. A failing fill or build is not an error here: the nodes then compile for
    themselves (numba's JIT)."""
    if is_warm():
        return False
    with log.open("w") as out:
        if not _filled():
            _fill_in_children(out, timeout_s)
        if nodes_use_aot() and not aot.is_built():
            _wait_all([_child(["--build"], out)], timeout_s)
    return True


def _child(arguments: list[str], out) -> subprocess.Popen:
    """``python -m swarm_bringup.kernel_cache ARGUMENTS`` on numba's JIT (which it fills, and
    builds from), its output to ``out``."""
    return subprocess.Popen(
        [sys.executable, "-m", "swarm_bringup.kernel_cache", *arguments],
        stdout=out,
        stderr=subprocess.STDOUT,
        env=dict(os.environ, **{aot.KERNELS_ENV: "jit"}),
    )


def _fill_in_children(out, timeout_s: float) -> bool:
    codes = _wait_all([_child(list(share), out) for share in SHARES], timeout_s)
    if all(code == 0 for code in codes):
        stamp = _stamp_path()
        try:
            stamp.parent.mkdir(parents=True, exist_ok=True)
            stamp.write_text(" ".join(KINDS) + "\n")
        except OSError as exc:  # a read-only install: the nodes load what was compiled anyway
            print(f"kernel cache filled, stamp not written: {exc}", file=sys.stderr)
        return True
    return False


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv == ["--build"]:
        built = aot.build(fill)
        print(f"kernels built ahead of time: {built}")
        return 0
    kinds = tuple(argv) or KINDS
    unknown = sorted(set(kinds) - set(KINDS))
    if unknown:
        print(f"unknown node kind(s) {unknown}; known: {', '.join(KINDS)}", file=sys.stderr)
        return 2
    fill(kinds)
    print(f"kernels compiled for: {', '.join(kinds)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
