"""Every node builds its compiled kernels before it announces ready, so no step waits seconds for
numba: after the warm-up, flying the same objects compiles nothing more, and the warm-up leaves
them as they were. Run in a fresh interpreter, where nothing else has compiled a kernel yet."""

import json
import subprocess
import sys

SCRIPT = r"""
import copy, json
import numpy as np
from formation_controller.formation import FormationController
from quad_controller.controller import warm_up
from quad_dynamics.model import QuadrotorDynamics, initial_state
from swarm_bringup.mission import load_mission
from swarm_interfaces.compiled import compiled_kernel_count
from swarm_interfaces.state import Odometry

mission = load_mission("fire")
dt = mission.control_period_ns / 1e9
start = initial_state(mission.initial_positions()[1:2], mission.initial_yaws()[1])
model = QuadrotorDynamics([mission.airframe(1)], start, mission.physics_rate_hz)
controller = mission.make_fault_tolerant_controller([1])
core = FormationController([1], mission.initial_positions(), mission.formation_gains(), dt)
before = compiled_kernel_count()
pristine = copy.deepcopy((model.state, core.formation, core.blends))
model.warm_up(dt)
warm_up(controller, 1, dt)
core.warm_up(mission.initial_formation())
untouched = (
    np.array_equal(model.state, pristine[0])
    and core.formation is None and core.blends == {}
    and controller._last_cmd is None
)
ready = compiled_kernel_count()
# Fly the follower for 3 s: the leader (row 0) and uav2 parked 5 m above their starts, a rotor of
# the follower failing at 1 s so the fault detection and compensation run too.
others = mission.initial_positions() + [0.0, 0.0, 5.0]
team = Odometry.at_rest(0.0, others)
core.set_formation(mission.initial_formation(), 0.0, team)
for k in range(300):
    t = k * dt
    own = model.odometry(t)
    team = Odometry.at_rest(t, others)
    team.position[1] = own.position[0]
    team.orientation[1] = own.orientation[0]
    team.linear_velocity[1] = own.linear_velocity[0]
    team.angular_velocity[1] = own.angular_velocity[0]
    sp = core.compute(t, team)
    if k == 100:
        model.rotor_effectiveness_loss[0, 1] = 0.4
    model.step(controller.compute(own, sp), dt)
print(json.dumps({
    "before": before, "ready": ready, "after": compiled_kernel_count(),
    "untouched": bool(untouched), "climbed_m": float(model.state[0, 2] - start[0, 2]),
    "flagged": bool(controller.fdd.faulty.any()),
}))
"""


def test_warm_up_compiles_every_kernel_a_step_runs():
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=600, check=True
    )
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["ready"] > result["before"]  # the warm-up built the kernels
    assert result["after"] == result["ready"]  # and flying compiled nothing more
    assert result["untouched"]
    # The loop really flew: the follower took off and its fault was found.
    assert result["climbed_m"] > 0.1  # a min-jerk blend: 0.25 m in 3 s
    assert result["flagged"]


LAZY = r"""
import json, sys
from swarm_bringup import clock_node, mission, recorder_node, reference_node
from quad_controller import controller, node as controller_node
from quad_dynamics import model as dynamics_model
from formation_controller import formation
from ftcc_supervisor import fdd, onboard
from swarm_interfaces.compiled import compiled_kernel_count

m = mission.load_mission("fire")
steps = {"imported": ("numba" in sys.modules, compiled_kernel_count())}
m.reference().sample(1.0)  # what the leader's reference node computes
import numpy as np
from swarm_interfaces import state
state.yaw_through_quaternion(np.zeros(1))  # and converts (the row path: no kernels run here)
state.quaternion_to_euler(state.euler_to_quaternion(np.zeros((1, 3))))
steps["reference"] = ("numba" in sys.modules, compiled_kernel_count())
start = dynamics_model.initial_state(m.initial_positions()[:1], m.initial_yaws()[0])
dynamics = dynamics_model.QuadrotorDynamics([m.airframe(0)], start, m.physics_rate_hz)
dynamics.warm_up(m.control_period_ns / 1e9)
steps["dynamics"] = ("numba" in sys.modules, compiled_kernel_count())
print(json.dumps(steps))
"""


def test_kernels_load_only_where_they_run():
    """Importing every node module and parsing a mission loads no numba (the clock, recorder
    and reference processes stay without it: 104 MB and 1 s of CPU each); the first model that
    steps loads and compiles its kernels."""
    out = subprocess.run(
        [sys.executable, "-c", LAZY], capture_output=True, text=True, timeout=600, check=True
    )
    steps = json.loads(out.stdout.strip().splitlines()[-1])
    assert steps["imported"] == [False, 0]
    assert steps["reference"] == [False, 0]
    assert steps["dynamics"][0] is True and steps["dynamics"][1] > 0


def test_a_cold_kernel_cache_is_found_and_filled_once(tmp_path, monkeypatch):
    """The orchestrator fills a cold numba cache once before it starts the nodes
    (``swarm_bringup.kernel_cache``). Here on the ground station's kernels alone (the full
    fill compiles for about 36 s): an empty cache folder reads cold, a fill of one kind
    writes that package's index files and no other, and a cache read as warm is left alone."""
    import os

    from swarm_bringup import kernel_cache

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    assert not kernel_cache.is_warm()
    assert not any(kernel_cache._cached_here(p) for p in kernel_cache.PACKAGES)
    done = subprocess.run(
        [sys.executable, "-m", "swarm_bringup.kernel_cache", "ground_station"],
        capture_output=True,
        text=True,
        timeout=600,
        env=dict(os.environ),
    )
    assert done.returncode == 0, done.stderr
    assert "kernels compiled for: ground_station" in done.stdout
    assert [kernel_cache._cached_here(p) for p in kernel_cache.PACKAGES] == [
        p == "fire_gcs" for p in kernel_cache.PACKAGES
    ]
    assert "swarm_interfaces" in kernel_cache.PACKAGES  # the conversions: not filled yet
    assert not kernel_cache.is_warm()  # the other kinds are still cold
    bad = subprocess.run(
        [sys.executable, "-m", "swarm_bringup.kernel_cache", "planner"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert bad.returncode == 2 and "unknown node kind(s) ['planner']" in bad.stderr
    monkeypatch.setattr(kernel_cache, "is_warm", lambda: True)
    assert kernel_cache.ensure_warm(tmp_path / "fill.log") is False
    assert not (tmp_path / "fill.log").exists()
