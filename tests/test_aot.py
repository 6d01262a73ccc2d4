"""The kernels compiled ahead of time (``swarm_interfaces.aot``), which the node processes run
without numba, against numba's JIT: the same numbers bit for bit, no numba in the process, and
every array argument checked before the compiled code trusts it."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from swarm_interfaces import aot

RUNS = r"""
import json, sys
import numpy as np
from swarm_bringup.mission import load_mission
from swarm_bringup.scale import grid_mission
from swarm_bringup.simulator import simulate
from swarm_interfaces import aot

runs = {
    # the fire model and planner (ground station kernels), LQR + SMC, formation, dynamics
    "fire": load_mission("fire").with_duration(6.0),
    # rotor fault estimation (FDD kernel) through a fault and its reconfiguration
    "fault": load_mission("diamond-partial-fault").with_duration(24.0),
    # more than 32 UAVs: the quaternion conversions' kernels
    "grid": grid_mission(40, duration_s=0.3),
}
arrays = {}
for name, mission in runs.items():
    result = simulate(mission)
    for field in ("state", "cmd", "setpoint_position", "odom_orientation", "gamma_estimate"):
        value = getattr(result, field)
        if value is not None:
            arrays[f"{name}.{field}"] = value
np.savez(sys.argv[1], **arrays)
print(json.dumps({"numba": "numba" in sys.modules, "modes": aot.kernels_mode()}))
"""


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """The build the orchestrator makes before a run (it is kept: a build for these sources
    serves every later run)."""
    from swarm_bringup import kernel_cache

    if not aot.is_built():
        kernel_cache.ensure_warm(tmp_path_factory.mktemp("aot") / "kernel_cache.log")
    assert aot.is_built()


def _simulate(kernels: str, out) -> dict:
    env = dict(os.environ, **{aot.KERNELS_ENV: kernels})
    done = subprocess.run(
        [sys.executable, "-c", RUNS, str(out)],
        capture_output=True,
        text=True,
        timeout=900,
        env=env,
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_kernels_compiled_ahead_of_time_give_the_jits_numbers_without_numba(built, tmp_path):
    """Three in-process runs that call every kernel (the fire, a rotor fault through its
    reconfiguration, 40 UAVs) once on the ahead-of-time build and once on the JIT: every
    state, command, setpoint, orientation and fault estimate is equal bit for bit, and the
    ahead-of-time process never imported numba."""
    ahead = _simulate("aot", tmp_path / "aot.npz")
    jit = _simulate("jit", tmp_path / "jit.npz")
    packages = {
        "quad_dynamics",
        "quad_controller",
        "ftcc_supervisor",
        "formation_controller",
        "fire_gcs",
        "swarm_interfaces",
    }
    assert ahead == {"numba": False, "modes": dict.fromkeys(packages, "aot")}
    assert jit == {"numba": True, "modes": dict.fromkeys(packages, "jit")}
    with np.load(tmp_path / "aot.npz") as a, np.load(tmp_path / "jit.npz") as j:
        assert sorted(a.files) == sorted(j.files)
        assert {"fault.gamma_estimate", "grid.state", "fire.cmd"} <= set(a.files)
        for name in a.files:
            assert a[name].shape == j[name].shape and a[name].size > 0, name
            np.testing.assert_array_equal(a[name], j[name], err_msg=name)
        # the fault was estimated (the estimator's kernel ran through it)
        assert np.nanmax(a["fault.gamma_estimate"]) > 0.25  # rotor 3 at gamma 0.3


SPEC = [["array", "float64", 2, True], ["scalar", "float64"], ["array", "int64", 1, False]]


def _kernel():
    calls = []

    def compiled(rows, scale, index):
        calls.append((rows.shape, scale, index.tolist()))
        return 7

    return aot.checked("pkg.kernels.rows_kernel", compiled, SPEC), calls


def test_a_bound_kernel_passes_arrays_of_its_signature_through():
    kernel, calls = _kernel()
    assert kernel(np.zeros((3, 4)), 2.0, np.arange(2)) == 7
    read_only = np.arange(2)
    read_only.flags.writeable = False  # argument 2 is only read: its signature allows it
    assert kernel(np.zeros((1, 2)), 1, read_only) == 7
    assert calls == [((3, 4), 2.0, [0, 1]), ((1, 2), 1, [0, 1])]
    assert kernel.__name__ == "rows_kernel"


@pytest.mark.parametrize(
    "rows, index, wrong",
    [
        (np.zeros((3, 4), dtype=np.float32), np.arange(2), "argument 0 .* got float32"),
        (np.zeros((4, 3)).T, np.arange(2), "argument 0 .* C-contiguous False"),
        (np.zeros(4), np.arange(2), "argument 0 .* got float64 with 1 dimension"),
        (np.zeros((3, 4)), np.arange(2.0), "argument 2 must be a C-contiguous int64 array"),
        ([[0.0]], np.arange(2), "argument 0 .* got list"),
        (
            np.frombuffer(bytes(16), dtype=np.float64).reshape(2, 1),
            np.arange(2),
            "argument 0 .* writeable False",
        ),
    ],
)
def test_a_bound_kernel_refuses_an_array_its_compiled_code_would_misread(rows, index, wrong):
    """The compiled entry point would read any buffer as its signature's: another dtype, a
    transposed or a 1-d array, a list, a read-only output. Each is refused, naming the kernel
    and the argument, before the compiled code runs."""
    kernel, calls = _kernel()
    with pytest.raises(TypeError, match=r"pkg\.kernels\.rows_kernel: " + wrong):
        kernel(rows, 1.0, index)
    assert calls == []


def test_the_jit_is_used_where_asked_or_where_no_current_build_exists(monkeypatch, tmp_path):
    """``SWARM_KERNELS=jit`` binds nothing; ``aot`` without a build for these sources (an
    empty build folder) binds nothing either, so the module compiles with numba; a name the
    build lacks binds nothing; an unknown mode is refused."""
    namespace: dict = {}
    monkeypatch.setenv(aot.KERNELS_ENV, "jit")
    assert aot.bind("fire_gcs", namespace, ("advance_rows",)) is False
    monkeypatch.setenv(aot.KERNELS_ENV, "aot")
    monkeypatch.setattr(aot, "_library", None)
    monkeypatch.setattr(aot, "_manifest", None)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    assert not aot.is_built()
    assert aot.bind("fire_gcs", namespace, ("advance_rows",)) is False
    assert namespace == {}
    monkeypatch.setattr(aot, "_load", lambda: (object(), {"fire_gcs": {"advance_rows": {}}}))
    assert aot.bind("fire_gcs", namespace, ("advance_rows", "contains_rows")) is False
    assert namespace == {}
    monkeypatch.setenv(aot.KERNELS_ENV, "llvm")
    with pytest.raises(ValueError, match="SWARM_KERNELS must be aot or jit"):
        aot.wanted()


def test_the_build_is_keyed_by_the_kernel_packages_sources(monkeypatch, tmp_path):
    """A changed source file of a kernel package (a kernel, or code that decides its argument
    types) names another build, so a stale one is never bound."""
    import swarm_interfaces.compiled as compiled

    before = aot.digest()
    package = tmp_path / "pkg_under_test"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "kernels.py").write_text("X = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(aot, "PACKAGES", (*compiled.PACKAGES, "pkg_under_test"))
    with_package = aot.digest()
    (package / "kernels.py").write_text("X = 2\n")
    assert len({before, with_package, aot.digest()}) == 3


def test_older_builds_are_removed_but_the_newest_three(tmp_path):
    """A build leaves the newest ``KEPT_BUILDS`` (it and the two before it); the others' library
    and manifest go, and nothing else in the folder is touched."""
    import importlib.machinery

    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    names = [f"{aot.MODULE_PREFIX}{i:016x}" for i in range(6)]
    for age, name in enumerate(names):  # names[0] the newest
        for path in (tmp_path / f"{name}{suffix}", tmp_path / f"{name}.json"):
            path.write_text("{}")
            os.utime(path, (1_000_000 - age * 100, 1_000_000 - age * 100))
    (tmp_path / "kernels.other-52.py311.nbi").write_text("numba's own cache")
    removed = aot.prune_builds(tmp_path)
    assert sorted(removed) == names[aot.KEPT_BUILDS :]
    left = sorted(p.name for p in tmp_path.iterdir())
    kept = names[: aot.KEPT_BUILDS]
    assert left == sorted(
        [f"{n}{suffix}" for n in kept]
        + [f"{n}.json" for n in kept]
        + ["kernels.other-52.py311.nbi"]
    )
    assert aot.prune_builds(tmp_path) == []  # nothing more to remove
