"""Random wind and sensor noise (quad_dynamics.noise): reproducible per seed, the same numbers for
a vehicle alone (a DynamicsNode) as in the whole team (the simulator), with the statistics
they promise."""

import math

import numpy as np
import pytest

from quad_dynamics.noise import NoiseSettings, OdometryNoise, Turbulence
from swarm_bringup.mission import MissionError, load_mission, parse_mission
from swarm_bringup.simulator import simulate
from swarm_interfaces.state import Odometry, euler_to_quaternion

WIND = NoiseSettings(seed=4, turbulence_n=0.5, turbulence_time_constant_s=2.0)


def test_turbulence_of_a_vehicle_alone_equals_its_row_in_the_team():
    team = Turbulence(WIND, [0, 1, 2, 3], 0.01)
    alone = Turbulence(WIND, [2], 0.01)
    for _ in range(200):
        np.testing.assert_array_equal(team.step()[2], alone.step()[0])


def test_turbulence_is_a_stationary_gauss_markov_process():
    """Std σ on every axis and lag-k autocorrelation exp(-k Δt / τ)."""
    wind = Turbulence(WIND, list(range(40)), 0.01)
    samples = np.array([wind.step() for _ in range(20000)])  # 200 s = 100 τ, 40 vehicles
    assert np.std(samples) == pytest.approx(0.5, rel=0.05)
    assert abs(np.mean(samples)) < 0.05
    x = samples - samples.mean(axis=0)
    lag = 100  # 1 s
    corr = np.sum(x[lag:] * x[:-lag]) / np.sum(x * x)
    assert corr == pytest.approx(math.exp(-1.0 / 2.0), abs=0.03)


def test_seeds_give_different_and_repeatable_streams():
    a = [Turbulence(WIND, [0], 0.01).step() for _ in range(2)]
    np.testing.assert_array_equal(a[0], a[1])
    other = Turbulence(NoiseSettings(seed=5, turbulence_n=0.5), [0], 0.01).step()
    assert not np.array_equal(a[0], other)


def test_odometry_noise_has_its_sigmas_and_keeps_unit_quaternions():
    settings = NoiseSettings(seed=1, position_m=0.01, velocity_m_s=0.02, attitude_rad=0.003)
    noise = OdometryNoise(settings, list(range(50)))
    euler = np.tile([0.1, -0.05, 2.0], (50, 1))
    truth = Odometry(
        0.0, np.zeros((50, 3)), euler_to_quaternion(euler), np.ones((50, 3)), np.zeros((50, 3))
    )
    seen = [noise.apply(truth) for _ in range(200)]
    pos = np.array([o.position for o in seen])
    vel = np.array([o.linear_velocity for o in seen])
    att = np.array([o.euler() for o in seen]) - euler
    assert np.std(pos) == pytest.approx(0.01, rel=0.05)
    assert np.std(vel - 1.0) == pytest.approx(0.02, rel=0.05)
    assert np.std(att) == pytest.approx(0.003, rel=0.05)
    assert np.all([o.angular_velocity == 0.0 for o in seen])  # σ 0: untouched
    norms = np.linalg.norm(np.array([o.orientation for o in seen]), axis=-1)
    np.testing.assert_allclose(norms, 1.0, atol=1e-12)


def test_a_mission_without_noise_draws_nothing_and_one_with_noise_is_repeatable():
    quiet = load_mission("hover").with_duration(3.0)
    assert quiet.noise_models([0]) == (None, None)
    data = dict(quiet.data, noise={"seed": 2, "turbulence": {"force_n": 0.3}})
    noisy = parse_mission(data, "noisy.yaml")
    a, b = simulate(noisy), simulate(noisy)
    np.testing.assert_array_equal(a.state, b.state)
    assert np.max(np.abs(a.state[-1, 0, :2] - simulate(quiet).state[-1, 0, :2])) > 1e-3


@pytest.mark.parametrize(
    ("noise", "message"),
    [
        ({"seed": -1}, "noise.seed: must be >= 0"),
        ({"turbulence": {"force_n": -0.1}}, "noise.turbulence.force_n: must be >= 0"),
        ({"odometry": {"attitude_rad": 1.0}}, "noise.odometry.attitude_rad: must be <= 0.5"),
        ({"odometry": {"jitter": 1.0}}, "noise.odometry.jitter"),
    ],
)
def test_bad_noise_is_named(noise, message):
    data = dict(load_mission("hover").data, noise=noise)
    with pytest.raises(MissionError, match=message.replace(".", r"\.")):
        parse_mission(data, "bad.yaml")
