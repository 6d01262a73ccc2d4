"""The compiled LQR + SMC kernel gives the numbers of the numpy controller (section 4.1.2)."""

import os
import subprocess
import sys

import numpy as np
import pytest

from quad_controller import kernels
from quad_controller.controller import ControllerConfig, LqrSmcController
from quad_controller.lqr import LqrWeights
from quad_controller.variants import make_controller
from quad_dynamics.model import QuadrotorDynamics, initial_state, odometry_from_state
from swarm_interfaces.airframe import DEFAULT_AIRFRAME
from swarm_interfaces.state import Odometry, Setpoint

pytestmark = pytest.mark.skipif(
    kernels.COMPILED is None, reason="numba backend not selected or not installed"
)

TOL = 1e-12
"""Absolute agreement required per element (inputs [N, N m], references [rad], ∫e [m s])."""

INTEGRAL = ControllerConfig(lqr=LqrWeights(integral=0.5))


def _airframes(rng, n):
    return [
        DEFAULT_AIRFRAME.with_overrides(
            mass_kg=float(rng.uniform(1.0, 2.0)),
            inertia_xx_kg_m2=float(rng.uniform(0.02, 0.04)),
            inertia_yy_kg_m2=float(rng.uniform(0.02, 0.04)),
            drag_x_n_s_m=float(rng.uniform(0.0, 0.3)),
            drag_z_n_s_m=float(rng.uniform(0.0, 0.3)),
            rotor_thrust_max_n=float(rng.uniform(5.0, 9.0)),
        )
        for _ in range(n)
    ]


def _pair(airframes, config=None, period=0.01):
    ref = LqrSmcController(airframes, config, period, backend="numpy")
    fast = LqrSmcController(airframes, config, period, backend="numba")
    assert not ref.uses_kernel and fast.uses_kernel
    return ref, fast


def _sample(rng, n, far):
    """One odometry/setpoint pair: near hover, or far from it (large errors, saturating tilt,
    yaw errors beyond ±π, thrust at 0 and beyond 4 F_max, non-unit quaternions, strided
    arrays)."""
    state = np.zeros((n, 12))
    if far:
        state[:, :3] = rng.uniform(-20, 20, (n, 3)) + [0, 0, 20]
        state[:, 3:5] = rng.uniform(-1.3, 1.3, (n, 2))
        state[:, 5] = rng.uniform(-np.pi, np.pi, n)
        state[:, 6:9] = rng.normal(0, 5, (n, 3))
        state[:, 9:12] = rng.normal(0, 3, (n, 3))
        target = state[:, :3] + rng.uniform(-60, 60, (n, 3))
    else:
        state[:, :3] = rng.uniform(-5, 5, (n, 3)) + [0, 0, 5]
        state[:, 3:6] = rng.uniform(-0.05, 0.05, (n, 3))
        state[:, 6:12] = rng.normal(0, 0.05, (n, 6))
        target = state[:, :3] + rng.uniform(-0.2, 0.2, (n, 3))
    odom = odometry_from_state(state, 0.0)
    setpoint = Setpoint(
        0.0,
        target,
        rng.normal(0, 3 if far else 0.1, (n, 3)),
        rng.normal(0, 8 if far else 0.1, (n, 3)),
        state[:, 5] + rng.uniform(-3 * np.pi, 3 * np.pi, n) if far else rng.uniform(-3, 3, n),
        rng.normal(0, 1, n),
    )
    if far:
        # A non-unit quaternion (normalised by both paths) and strided views into wider arrays.
        wide = np.zeros((n, 9))
        wide[:, 2:6] = odom.orientation * rng.uniform(0.9, 1.1, (n, 1))
        wide[:, 6:9] = setpoint.position
        odom = Odometry(
            0.0, odom.position, wide[:, 2:6], odom.linear_velocity, odom.angular_velocity
        )
        setpoint.position = wide[:, 6:9]
    return odom, setpoint


def _assert_same(ref, fast, u_ref, u_fast):
    np.testing.assert_allclose(u_fast, u_ref, rtol=0, atol=TOL)
    np.testing.assert_allclose(fast.attitude_reference, ref.attitude_reference, rtol=0, atol=TOL)
    np.testing.assert_allclose(
        fast.position_error_integral, ref.position_error_integral, rtol=0, atol=TOL
    )
    return max(
        float(np.max(np.abs(u_fast - u_ref))),
        float(np.max(np.abs(fast.attitude_reference - ref.attitude_reference))),
        float(np.max(np.abs(fast.position_error_integral - ref.position_error_integral))),
    )


def test_lqr_smc_uses_the_kernel_with_the_numba_backend():
    assert LqrSmcController([DEFAULT_AIRFRAME]).uses_kernel == (kernels.BACKEND == "numba")
    assert LqrSmcController([DEFAULT_AIRFRAME], backend="numba").uses_kernel
    assert not LqrSmcController([DEFAULT_AIRFRAME], backend="numpy").uses_kernel
    with pytest.raises(ValueError, match="backend"):
        LqrSmcController([DEFAULT_AIRFRAME], backend="cuda")


@pytest.mark.parametrize("kind", ["full_smc", "pid", "lqr"])
def test_comparison_variants_keep_the_numpy_path(kind, monkeypatch):
    ctrl = make_controller(kind, [DEFAULT_AIRFRAME] * 2, None, 0.01)
    assert type(ctrl) is not LqrSmcController and not ctrl.uses_kernel
    calls = []
    original = type(ctrl).angular_acceleration
    monkeypatch.setattr(
        type(ctrl),
        "angular_acceleration",
        lambda self, *a: calls.append(a[0]) or original(self, *a),
    )
    dyn = QuadrotorDynamics(DEFAULT_AIRFRAME, initial_state(np.array([[0, 0, 1.0]] * 2)), count=2)
    ctrl.compute(dyn.odometry(0.0), Setpoint.hold(0.0, [[1.0, 0.0, 1.0]] * 2))
    assert calls == [0, 1, 2]


def test_a_subclass_overriding_one_law_keeps_the_numpy_path():
    class Softer(LqrSmcController):
        def yaw_within_authority(self, U1, U2, U3, U4):
            return 0.5 * super().yaw_within_authority(U1, U2, U3, U4)

    assert not Softer([DEFAULT_AIRFRAME], backend="numba").uses_kernel


@pytest.mark.parametrize("n", [1, 3, 100])
@pytest.mark.parametrize("config", [None, INTEGRAL], ids=["no_integral", "integral"])
@pytest.mark.parametrize("far", [False, True], ids=["near_hover", "far"])
def test_kernel_matches_numpy_on_random_batches(n, config, far):
    rng = np.random.default_rng(1000 * n + 10 * far + (config is not None))
    airframes = _airframes(rng, n)
    ref, fast = _pair(airframes, config, period=0.02 if far else 0.01)
    u_all, att_all, int_all = [], [], []
    for _ in range(60):
        odom, setpoint = _sample(rng, n, far)
        u_ref = ref.compute(odom, setpoint)
        u_fast = fast.compute(odom, setpoint)
        _assert_same(ref, fast, u_ref, u_fast)
        u_all.append(u_ref)
        att_all.append(ref.attitude_reference)
        int_all.append(np.abs(ref.position_error_integral))
    u_all, att_all, integral = map(np.concatenate, (u_all, att_all, int_all))
    if config is None:
        assert np.all(integral == 0.0)
    else:
        assert np.all(integral[-n:] > 0.0)
    if far and n >= 3:
        # The regimes the sample is meant to reach were reached (by the numpy reference).
        # Tilt of the reference: cos(tilt) = cos φ_r cos θ_r, at the limit when it saturates.
        tilt = np.arccos(np.cos(att_all[:, 0]) * np.cos(att_all[:, 1]))
        assert np.any(np.abs(tilt - ControllerConfig().max_tilt_rad) < 1e-9)
        assert np.any(u_all[:, 0] == 0.0) and np.any(u_all[:, 3] == 0.0)
        if config is not None:
            assert np.any(integral == INTEGRAL.integral_limit_m_s)


def test_kernel_agrees_at_hand_picked_edges():
    """Hand-picked edges: at rest on the ground, tilt exactly at the limit, yaw error ±π."""
    ref, fast = _pair([DEFAULT_AIRFRAME] * 4, INTEGRAL)
    state = initial_state(np.array([[0, 0, 0.0], [1, 2, 3.0], [0, 0, 5.0], [0, 0, 5.0]]))
    state[1, 5] = np.pi
    state[2, 5] = -np.pi
    odom = odometry_from_state(state, 0.0)
    sp = Setpoint.hold(0.0, state[:, :3] + [[0, 0, 1.0], [0, 0, 0], [1e3, 0, 0], [0, 0, -50]])
    sp.yaw[1] = 0.0
    sp.yaw[2] = np.pi
    for _ in range(5):
        _assert_same(ref, fast, ref.compute(odom, sp), fast.compute(odom, sp))


@pytest.mark.parametrize("config", [None, INTEGRAL], ids=["no_integral", "integral"])
def test_closed_loop_trajectories_agree(config):
    """300 steps of eq (1) under each path (same integrator): the same trajectories."""
    rng = np.random.default_rng(7)
    n = 3
    airframes = _airframes(rng, n)
    start = initial_state(rng.uniform(-2, 2, (n, 3)) * [1, 1, 0], rng.uniform(-3, 3, n))
    ref, fast = _pair(airframes, config)
    dyn = [QuadrotorDynamics(airframes, start) for _ in range(2)]
    for d in dyn:
        d.disturbance_force[1] = [0.4, -0.3, 0.2]
    dt, worst = 0.01, 0.0
    for k in range(300):
        t = k * dt
        w = 0.8
        centre = np.array([4 * np.cos(w * t), 3 * np.sin(w * t), 2.0 + 0.5 * t])
        sp = Setpoint(
            t,
            start[:, :3] * [1, 1, 0] + centre,
            np.tile([-4 * w * np.sin(w * t), 3 * w * np.cos(w * t), 0.5], (n, 1)),
            np.tile([-4 * w * w * np.cos(w * t), -3 * w * w * np.sin(w * t), 0.0], (n, 1)),
            np.full(n, 1.5 * t),  # turns through ±π
            np.full(n, 1.5),
        )
        u = [ctrl.compute(d.odometry(t), sp) for ctrl, d in zip((ref, fast), dyn, strict=True)]
        worst = max(worst, _assert_same(ref, fast, *u))
        for d, uk in zip(dyn, u, strict=True):
            d.step(uk, dt)
        np.testing.assert_allclose(dyn[1].state, dyn[0].state, rtol=0, atol=TOL)
    assert np.all(dyn[0].state[:, 2] > 1.0)  # it flew


def test_kernel_refuses_a_setpoint_for_other_vehicles():
    ctrl = LqrSmcController([DEFAULT_AIRFRAME] * 3, backend="numba")
    odom = odometry_from_state(initial_state(np.zeros((3, 3))), 0.0)
    with pytest.raises(ValueError, match="one row per controlled vehicle"):
        ctrl.compute(odom, Setpoint.hold(0.0, [[0.0, 0.0, 1.0]]))


def test_reset_clears_the_kernel_state():
    ctrl = LqrSmcController([DEFAULT_AIRFRAME], INTEGRAL, backend="numba")
    odom = odometry_from_state(initial_state(np.array([[0, 0, 1.0]])), 0.0)
    ctrl.compute(odom, Setpoint.hold(0.0, [[1.0, 0.0, 1.0]]))
    assert np.any(ctrl.position_error_integral != 0.0)
    ctrl.reset()
    assert np.all(ctrl.position_error_integral == 0.0)
    assert np.all(ctrl.attitude_reference == 0.0)


BIT_IDENTICAL = """
import numpy as np
import test_controller_kernels as t
rng = np.random.default_rng(3)
for n, config, far in [(1, None, False), (3, t.INTEGRAL, True), (100, t.INTEGRAL, True)]:
    ref, fast = t._pair(t._airframes(rng, n), config)
    for _ in range(50):
        odom, sp = t._sample(rng, n, far)
        assert np.array_equal(ref.compute(odom, sp), fast.compute(odom, sp))
        assert np.array_equal(ref.attitude_reference, fast.attitude_reference)
        assert np.array_equal(ref.position_error_integral, fast.position_error_integral)
print("bit-identical")
"""


def test_bit_identical_when_numpy_uses_the_c_library():
    """The only differences come from numpy's SIMD (SVML) tan/arcsin/arctan2: with numpy's
    runtime-dispatched SIMD switched off, kernel and numpy path are bit-identical."""
    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    except ImportError:
        pytest.skip("numpy does not expose its CPU dispatch")
    found = [f for f in __cpu_dispatch__ if __cpu_features__.get(f)]
    env = dict(os.environ, NPY_DISABLE_CPU_FEATURES=" ".join(found), SWARM_BACKEND="numba")
    proc = subprocess.run(
        [sys.executable, "-c", BIT_IDENTICAL],
        cwd=os.path.dirname(__file__),
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "bit-identical" in proc.stdout
