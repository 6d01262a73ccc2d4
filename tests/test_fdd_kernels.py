"""The compiled fault estimator (ftcc_supervisor.kernels) gives the numbers of the numpy
reference: γ̂ and γ̂^raw to 1e-12, the same flags and detection times, in closed loop with rotor
faults, on noisy odometry with every gate (ground, tilt, tiny and saturated commands, NaN), and
through a whole fault-tolerant flight."""

from functools import cache

import numpy as np
import pytest

from ftcc_supervisor import kernels
from ftcc_supervisor.fdd import RotorFaultEstimator
from ftcc_supervisor.onboard import FaultTolerantController
from quad_controller.controller import LqrSmcController
from quad_dynamics.model import QuadrotorDynamics, initial_state, odometry_from_state
from swarm_interfaces.airframe import DEFAULT_AIRFRAME
from swarm_interfaces.state import Odometry, Setpoint

pytestmark = pytest.mark.skipif(
    not kernels.available(), reason="no compiled kernel (numba missing or SWARM_BACKEND=numpy)"
)

DT = 0.01
TOL = 1e-12


def airframes_for(n: int):
    rng = np.random.default_rng(n)
    return [
        DEFAULT_AIRFRAME.with_overrides(
            mass_kg=float(m), drag_z_n_s_m=float(k), inertia_zz_kg_m2=float(j)
        )
        for m, k, j in zip(
            rng.uniform(1.2, 1.6, n),
            rng.uniform(0.05, 0.2, n),
            rng.uniform(0.03, 0.05, n),
            strict=True,
        )
    ]


@cache
def closed_loop(n: int, steps: int = 320) -> tuple:
    """``(odometry_k, command_{k-1})`` of ``n`` UAVs flown by the LQR-SMC cascade: most hover
    at 4-10 m, every fifth takes off from the ground, several lose part of a rotor (γ = 0.2,
    0.5 or 1.0, onsets 0.8-1.4 s; a dead rotor tumbles its UAV to the ground), one flies
    through a gust."""
    rng = np.random.default_rng(100 + n)
    airframes = airframes_for(n)
    start = np.column_stack([np.arange(n) * 3.0, np.zeros(n), rng.uniform(4.0, 10.0, n)])
    start[::5, 2] = 0.0
    goal = start.copy()
    goal[::5, 2] = 3.0
    dynamics = QuadrotorDynamics(airframes, initial_state(start, rng.uniform(-3, 3, n)))
    controller = LqrSmcController(airframes)
    setpoint = Setpoint.hold(0.0, goal, dynamics.state[:, 5])
    faults = [(i, i % 4, (0.5, 0.2, 1.0)[i % 3], 0.8 + 0.2 * (i % 4)) for i in range(0, n, 2)]
    faults = faults[:12]
    if n > 1:
        dynamics.disturbance_force[1] = [2.0, -1.0, 0.5]
    samples = []
    command = np.zeros((n, 4))
    for k in range(steps):
        t = k * DT
        odom = dynamics.odometry(t)
        samples.append((odom, command))
        command = controller.compute(odom, setpoint)
        for i, rotor, gamma, onset in faults:
            if t >= onset:
                dynamics.rotor_effectiveness_loss[i, rotor] = gamma
        dynamics.step(command, DT)
    return airframes, tuple(samples)


def with_noise(samples, seed: int) -> list:
    """The samples with sensor noise on every odometry field (and the commands as sent)."""
    rng = np.random.default_rng(seed)
    out = []
    for odom, command in samples:
        n = odom.count
        q = odom.orientation + rng.normal(scale=2e-3, size=(n, 4))
        out.append(
            (
                Odometry(
                    odom.stamp,
                    odom.position + rng.normal(scale=0.01, size=(n, 3)),
                    q / np.linalg.norm(q, axis=1, keepdims=True),
                    odom.linear_velocity + rng.normal(scale=0.02, size=(n, 3)),
                    odom.angular_velocity + rng.normal(scale=0.02, size=(n, 3)),
                ),
                command,
            )
        )
    return out


def edge_case_samples(n: int, steps: int = 260, seed: int = 0) -> list:
    """A noisy random walk through every gate of the estimator: on the ground (z = 0 and just
    below the clearance), rolled or pitched beyond max_tilt, pitch near π/2, yaw across ±π
    (angle differences wrap), commands that are tiny, zero, saturated or negative per rotor,
    and a few NaN fields (one body rate: half the rotors' estimates become NaN)."""
    rng = np.random.default_rng(seed)
    mass = np.array([a.mass_kg for a in airframes_for(n)])
    state = initial_state(
        np.column_stack([rng.uniform(-5, 5, (n, 2)), rng.uniform(0.5, 8.0, n)]),
        rng.uniform(-np.pi, np.pi, n),
    )
    state[n // 2 :, 5] = np.pi - 0.02  # yaw straddles ±π
    out = []
    for k in range(steps):
        state[:, 0:3] += rng.normal(scale=0.02, size=(n, 3))
        state[:, 3:5] = np.clip(state[:, 3:5] + rng.normal(scale=0.01, size=(n, 2)), -0.6, 0.6)
        state[:, 5] += rng.normal(scale=0.03, size=n)
        state[:, 6:12] = 0.9 * state[:, 6:12] + rng.normal(scale=0.05, size=(n, 6))
        s = state.copy()
        phase = (np.arange(n) + k // 20) % 10
        s[phase == 1, 2] = 0.0  # on the ground
        s[phase == 2, 2] = 0.03  # below the clearance
        s[phase == 3, 3] = 1.2  # rolled beyond max_tilt
        s[phase == 4, 4] = -1.1  # pitched beyond max_tilt
        s[phase == 5, 4] = 1.45  # near the Euler singularity (tan θ ≈ 8)
        odom = odometry_from_state(s, k * DT)
        u1 = mass * 9.81 * rng.uniform(0.8, 1.2, n)
        command = np.column_stack([u1, rng.normal(scale=0.05, size=(n, 3))])
        kind = (np.arange(n) * 7 + k) % 11
        command[kind == 1] = [0.3, 0.0, 0.0, 0.0]  # every rotor asked for < min_command
        command[kind == 2] = 0.0
        command[kind == 3, 0] = 40.0  # saturated (10 N per rotor > F_max)
        command[kind == 4, 2] = 3.0  # rotor 2 asked for a negative force: clipped to 0
        command[kind == 5, 1:] = [0.0, 0.0, 0.2]  # yaw: front pair strong, side pair tiny
        if k == steps // 2:
            odom.angular_velocity[0, 0] = np.nan  # U2 unknown: F3, F4 NaN for vehicle 0
            command[-1, 3] = np.nan
        out.append((odom, command))
    return out


def replay(samples, airframes, backend: str) -> dict:
    fdd = RotorFaultEstimator(airframes, DT, backend=backend)
    names = ("gamma", "gamma_raw", "faulty", "detected_at_s", "_above_since", "_sxy", "_sxx")
    history = {name: [] for name in names}
    with np.errstate(all="ignore"):  # the NaN samples
        for odom, command in samples:
            fdd.update(odom, command)
            for name in names:
                history[name].append(np.array(getattr(fdd, name)))
    return {name: np.array(values) for name, values in history.items()}


def assert_same(a: dict, b: dict) -> None:
    for name in ("gamma", "gamma_raw", "_sxy", "_sxx"):
        np.testing.assert_allclose(b[name], a[name], rtol=0, atol=TOL, equal_nan=True, err_msg=name)
    for name in ("faulty", "detected_at_s", "_above_since"):
        np.testing.assert_array_equal(b[name], a[name], err_msg=name)  # NaN equals NaN


@pytest.mark.parametrize("n", [1, 3, 100])
def test_numba_matches_numpy_in_closed_loop_with_rotor_faults(n):
    airframes, samples = closed_loop(n)
    assert len(samples) >= 200
    a = replay(samples, airframes, "numpy")
    b = replay(samples, airframes, "numba")
    assert_same(a, b)
    # The run exercises the detector: faults are found, and at the same times.
    assert a["faulty"][-1].any()
    assert np.isfinite(a["detected_at_s"][-1]).sum() == a["faulty"][-1].sum()


@pytest.mark.parametrize("n", [1, 3, 100])
def test_numba_matches_numpy_on_noisy_closed_loop_odometry(n):
    airframes, samples = closed_loop(n)
    noisy = with_noise(samples, seed=n)
    assert_same(replay(noisy, airframes, "numpy"), replay(noisy, airframes, "numba"))


@pytest.mark.parametrize("n", [1, 3, 100])
def test_numba_matches_numpy_through_every_gate_and_nan(n):
    samples = edge_case_samples(n, seed=n)
    a = replay(samples, airframes_for(n), "numpy")
    b = replay(samples, airframes_for(n), "numba")
    assert_same(a, b)
    assert np.isnan(a["gamma_raw"]).any() and np.isnan(a["_above_since"]).any()
    assert a["faulty"].any()  # the noise drives estimates over the threshold


def fly_fault_tolerant(backend: str, rotor: int = 2, gamma: float = 0.5, onset_s: float = 2.0):
    """One UAV at 10 m under the fault-tolerant controller, whose estimator uses ``backend``;
    rotor ``rotor`` loses ``gamma`` of its thrust at ``onset_s``."""
    dynamics = QuadrotorDynamics(DEFAULT_AIRFRAME, initial_state(np.array([[0.0, 0.0, 10.0]])))
    ftc = FaultTolerantController(LqrSmcController([DEFAULT_AIRFRAME]), [DEFAULT_AIRFRAME], DT)
    ftc.fdd = RotorFaultEstimator([DEFAULT_AIRFRAME], DT, ftc.settings.fdd, backend=backend)
    setpoint = Setpoint.hold(0.0, [[0.0, 0.0, 10.0]])
    events = []
    for k in range(int(4.0 / DT)):
        t = k * DT
        command = ftc.compute(dynamics.odometry(t), setpoint)
        events += ftc.take_events()
        if t >= onset_s:
            dynamics.rotor_effectiveness_loss[0, rotor] = gamma
        dynamics.step(command, DT)
    return ftc.fdd.detected_at_s[0] - onset_s, events, dynamics.state


def test_detection_latency_of_a_half_rotor_fault_is_the_same_with_both_backends():
    latency_np, events_np, state_np = fly_fault_tolerant("numpy")
    latency_nb, events_nb, state_nb = fly_fault_tolerant("numba")
    assert 0.0 < latency_np[2] < 1.0
    np.testing.assert_array_equal(latency_nb, latency_np)  # rotor 2 only, same instant
    assert np.isnan(np.delete(latency_np, 2)).all()
    assert [e[:3] for e in events_nb] == [e[:3] for e in events_np]
    np.testing.assert_allclose(state_nb, state_np, rtol=0, atol=1e-9)


def test_first_update_only_stores_the_sample():
    airframes, samples = closed_loop(3)
    for backend in ("numpy", "numba"):
        fdd = RotorFaultEstimator(airframes, DT, backend=backend)
        gamma = fdd.update(samples[0][0], None)
        assert gamma is fdd.gamma and not gamma.any() and not fdd.faulty.any()
        assert np.isnan(fdd.detected_at_s).all() and fdd._prev is not None


def test_switching_backend_and_resetting_between_updates_keep_the_numbers():
    """The state left by one backend is picked up by the other; flags reset in place or by
    rebinding an attribute (what an on-board supervisor may do) behave the same."""
    airframes, samples = closed_loop(3)
    a = RotorFaultEstimator(airframes, DT, backend="numpy")
    b = RotorFaultEstimator(airframes, DT, backend="numba")
    for k, (odom, command) in enumerate(samples):
        if k % 50 == 25:
            b.backend = "numpy" if b.backend == "numba" else "numba"
        if k == 200:
            for fdd in (a, b):
                fdd.faulty[0] = False
                fdd.detected_at_s = np.full((3, 4), np.nan)
        a.update(odom, command)
        b.update(odom, command)
        np.testing.assert_allclose(b.gamma, a.gamma, rtol=0, atol=TOL)
        np.testing.assert_array_equal(b.faulty, a.faulty)
        np.testing.assert_array_equal(b.detected_at_s, a.detected_at_s)
    assert a.faulty.any()
    np.testing.assert_array_equal(b.uav_fault_factor, a.uav_fault_factor)


def test_mismatched_shapes_raise():
    airframes, samples = closed_loop(3)
    fdd = RotorFaultEstimator(airframes, DT, backend="numba")
    fdd.update(samples[0][0], samples[0][1])
    with pytest.raises(ValueError, match="3 vehicles"):
        fdd.update(samples[1][0], samples[1][1][:2])
    with pytest.raises(ValueError, match="3 vehicles"):
        fdd.update(samples[1][0].select([0, 1]), samples[1][1])
    assert fdd.update(samples[1][0], samples[1][1]).shape == (3, 4)


def test_nan_and_infinite_estimates_sort_as_np_sort_does():
    """The common mode is the mean of the two smallest γ̂^raw in ``np.sort`` order (NaN last,
    -inf first), wherever the odd values sit among the rotors."""
    airframes, samples = closed_loop(3)
    a = RotorFaultEstimator(airframes, DT, backend="numpy")
    b = RotorFaultEstimator(airframes, DT, backend="numba")
    with np.errstate(all="ignore"):
        for k, (odom, command) in enumerate(samples[:120]):
            if k == 60:
                for fdd in (a, b):
                    fdd._sxy[0, :2] = np.nan  # rotors 1, 2 of UAV 0 unknown
                    fdd._sxy[1, 1] = np.inf  # γ̂^raw = -inf for rotor 2 of UAV 1
                    fdd._sxy[2, :3] = np.nan  # three of four: the common mode is NaN
            a.update(odom, command)
            b.update(odom, command)
            np.testing.assert_allclose(b.gamma_raw, a.gamma_raw, rtol=0, atol=TOL)
            np.testing.assert_allclose(b.gamma, a.gamma, rtol=0, atol=TOL)
            np.testing.assert_array_equal(b.faulty, a.faulty)
    assert np.isfinite(a.gamma[0, 2:]).all() and np.isnan(a.gamma[2]).all()


def numpy_rounds_like_the_kernel() -> bool:
    """Whether this numpy build sums ``np.einsum("nij,nj->ni")`` as ``(0 + 2) + 1`` and rounds
    sin/cos like libm, the two assumptions of bit-identity (kernels module docstring)."""
    import math

    import numba

    rng = np.random.default_rng(5)
    R, v = rng.normal(size=(257, 3, 3)), rng.normal(size=(257, 3))
    p = R * v[:, None, :]
    einsum_order = np.array_equal(
        np.einsum("nij,nj->ni", R, v), (p[..., 0] + p[..., 2]) + p[..., 1]
    )

    @numba.njit
    def libm(x):
        out = np.empty((2, x.size))
        for i in range(x.size):
            out[0, i], out[1, i] = math.sin(x[i]), math.cos(x[i])
        return out

    x = rng.uniform(-3.5, 3.5, 20000)
    return einsum_order and np.array_equal(libm(x), np.stack([np.sin(x), np.cos(x)]))


@pytest.mark.parametrize("n", [1, 3, 100])
def test_bit_identical_where_numpy_rounds_like_the_kernel(n):
    if not numpy_rounds_like_the_kernel():
        pytest.skip("this numpy build rounds differently: agreement to 1e-12 only")
    airframes, samples = closed_loop(n)
    for seq, frames in ((samples, airframes), (edge_case_samples(n, seed=n), airframes_for(n))):
        a, b = replay(seq, frames, "numpy"), replay(seq, frames, "numba")
        for name in a:
            np.testing.assert_array_equal(b[name], a[name], err_msg=name)
