"""The compiled integrator gives the numbers of the numpy reference."""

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
