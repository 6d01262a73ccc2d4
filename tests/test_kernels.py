"""The compiled integrator gives the numbers of the numpy reference."""

import os

import numpy as np
import pytest

from quad_dynamics import kernels
from quad_dynamics.model import QuadrotorDynamics, initial_state
from swarm_interfaces.airframe import DEFAULT_AIRFRAME

pytestmark = pytest.mark.skipif(kernels._COMPILED is None, reason="numba not installed")


def test_numba_backend_is_the_default_when_installed():
    assert kernels.BACKEND == "numba"


def test_numba_and_numpy_integrators_agree():
    rng = np.random.default_rng(11)
    n = 16
    airframes = [
        DEFAULT_AIRFRAME.with_overrides(mass_kg=float(m)) for m in rng.uniform(1.0, 2.0, n)
    ]
    start = initial_state(rng.uniform(-5, 5, (n, 3)) + [0, 0, 6], rng.uniform(-3, 3, n))
    start[:4, 2] = 0.0  # some on the ground
    a = QuadrotorDynamics(airframes, start, backend="numpy")
    b = QuadrotorDynamics(airframes, start, backend="numba")
    gust = rng.normal(scale=0.5, size=(n, 3))
    for dyn in (a, b):
        dyn.disturbance_force[:] = gust
    for _ in range(300):
        cmd = np.column_stack([rng.uniform(8, 20, n), rng.uniform(-0.05, 0.05, (n, 3))])
        a.step(cmd, 0.01)
        b.step(cmd, 0.01)
    np.testing.assert_allclose(b.state, a.state, rtol=0, atol=1e-9)
    assert np.any(a.state[:4, 2] == 0.0) or np.all(a.state[:4, 2] > 0.0)


@pytest.mark.parametrize("threads", [2, 3])
def test_physics_split_over_threads_equals_one_thread_bit_for_bit(threads):
    """With :data:`kernels.MIN_VEHICLES_PER_THREAD` vehicles per thread the integration runs
    blocks of rows on threads at once; every vehicle's numbers are the single thread's, to the
    last bit, with different airframes, gusts and rotor faults per vehicle and some on the
    ground."""
    rng = np.random.default_rng(7)
    n = 3 * kernels.MIN_VEHICLES_PER_THREAD + 13
    airframes = [
        DEFAULT_AIRFRAME.with_overrides(mass_kg=float(m)) for m in rng.uniform(1.0, 2.0, n)
    ]
    start = initial_state(rng.uniform(-5, 5, (n, 3)) + [0, 0, 6], rng.uniform(-3, 3, n))
    start[::7, 2] = 0.0
    one = QuadrotorDynamics(airframes, start)
    split = QuadrotorDynamics(airframes, start, physics_threads=threads)
    force, torque = rng.normal(scale=0.5, size=(n, 3)), rng.normal(scale=0.01, size=(n, 3))
    for dyn in (one, split):
        dyn.disturbance_force[:], dyn.disturbance_torque[:] = force, torque
        dyn.rotor_effectiveness_loss[::5, 2] = 0.4
    for _ in range(50):
        cmd = np.column_stack([rng.uniform(8, 20, n), rng.uniform(-0.05, 0.05, (n, 3))])
        a, b = one.step(cmd, 0.01), split.step(cmd, 0.01)
        np.testing.assert_array_equal(b, a)
    assert kernels._COMPILED_BLOCKS.signatures  # it did split
    assert np.ptp(one.state[:, 2]) > 1.0  # the vehicles went different ways
    with pytest.raises(ValueError, match="physics_threads must be >= 1"):
        QuadrotorDynamics(airframes, start, physics_threads=0)


def test_a_whole_run_split_over_threads_equals_one_thread_and_a_forked_child_runs_it_too():
    """An in-process run of a team that splits (two blocks of 35) gives the single thread's
    histories bit for bit; a child forked after the parent used the threads (a sweep's worker)
    runs the same mission to the same numbers on one thread, where GNU OpenMP would have made
    numba end it."""
    from concurrent.futures import ProcessPoolExecutor

    from swarm_bringup.scale import grid_mission
    from swarm_bringup.simulator import simulate

    mission = grid_mission(2 * kernels.MIN_VEHICLES_PER_THREAD + 6, duration_s=2.0)
    split = simulate(mission, physics_threads=2)
    assert kernels._THREADS_PID == os.getpid()
    one = simulate(mission, physics_threads=1)
    for field in ("state", "cmd", "setpoint_position", "odom_orientation"):
        np.testing.assert_array_equal(getattr(split, field), getattr(one, field), err_msg=field)
    assert split.state[-1, :, 2].min() > 1.0  # every vehicle took off
    with ProcessPoolExecutor(1) as pool:
        forked = pool.submit(_final_state_in_child, mission.to_yaml()).result(timeout=120)
    np.testing.assert_array_equal(forked, split.state[-1])


def _final_state_in_child(mission_yaml: str) -> np.ndarray:
    import yaml

    from swarm_bringup.mission import parse_mission
    from swarm_bringup.simulator import simulate

    mission = parse_mission(yaml.safe_load(mission_yaml), "forked")
    return simulate(mission, physics_threads=2).state[-1]


def test_compiled_odometry_and_rotor_mixing_equal_numpy():
    """The odometry of a state (quaternion, body-frame twist) and the inputs the rotors produce
    (eq 2 inverted, saturation, γ, eq 2) are the numpy reference's, to the last bit."""
    from quad_dynamics.model import odometry_from_state, odometry_numpy

    rng = np.random.default_rng(5)
    state = rng.normal(size=(40, 12))
    state[:, 3:5] *= 0.6
    state[:, 5] *= 4.0  # headings beyond ±π
    fast, ref = odometry_from_state(state, 2.5, "numba"), odometry_numpy(state, 2.5)
    for name in ("position", "orientation", "linear_velocity", "angular_velocity"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(ref, name))
    assert fast.stamp == ref.stamp == 2.5
    dyn = QuadrotorDynamics([DEFAULT_AIRFRAME] * 40, state)
    dyn.rotor_effectiveness_loss[:] = rng.uniform(0.0, 1.0, (40, 4))
    dyn.rotor_effectiveness_loss[:10] = 0.0
    cmd = np.column_stack([rng.uniform(-2, 40, 40), rng.normal(scale=0.8, size=(40, 3))])
    dyn.backend = "numba"
    fast_u = dyn.produced_inputs(cmd)
    dyn.backend = "numpy"
    np.testing.assert_array_equal(fast_u, dyn.produced_inputs(cmd))
    assert np.all(fast_u[:, 0] <= 4 * DEFAULT_AIRFRAME.rotor_thrust_max_n + 1e-12)
