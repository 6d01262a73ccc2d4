"""LQR design (eq 9-11), sliding-mode laws (eq 6-8, 12-13, 22-25) and tracking."""

import numpy as np
import pytest

from quad_controller.controller import ControllerConfig, LqrSmcController
from quad_controller.lqr import LqrWeights, design_axis_lqr
from quad_controller.smc import SmcGains, sliding_acceleration
from quad_dynamics.model import QuadrotorDynamics, initial_state
from swarm_bringup.mission import load_mission
from swarm_bringup.simulator import simulate
from swarm_interfaces.airframe import DEFAULT_AIRFRAME
from swarm_interfaces.state import Setpoint


@pytest.mark.parametrize(
    "weights",
    [LqrWeights(), LqrWeights(integral=0.5), LqrWeights(position=20.0, velocity=1.0, tilt=10.0)],
)
def test_lqr_gain_solves_riccati_and_is_stable(weights):
    design = design_axis_lqr(weights)
    assert design.riccati_residual() < 1e-8
    closed = design.A - design.B @ design.K
    assert np.all(np.linalg.eigvals(closed).real < 0)
    np.testing.assert_allclose(
        np.sort_complex(np.linalg.eigvals(closed)), np.sort_complex(design.poles), atol=1e-9
    )


@pytest.mark.parametrize("integral", [0.0, 0.5])
def test_the_lqr_design_is_python_controls(integral):
    """``solve_lqr`` gives the gain, Riccati solution and poles of python-control's ``lqr``
    (an independent implementation; the stack no longer imports it, 1.3 s a run)."""
    import control

    design = design_axis_lqr(LqrWeights(integral=integral))
    K, P, poles = control.lqr(design.A, design.B, design.Q, design.R)
    np.testing.assert_allclose(design.K, K, rtol=1e-12)
    np.testing.assert_allclose(design.P, P, rtol=1e-12)
    np.testing.assert_allclose(np.sort_complex(design.poles), np.sort_complex(poles), rtol=1e-12)


def test_default_lqr_is_the_stated_critically_damped_design():
    design = design_axis_lqr()
    np.testing.assert_allclose(design.K[0] * 9.81, [2.0, 2.8], rtol=1e-9)


def test_lqr_gain_is_designed_once_not_per_step(monkeypatch):
    import quad_controller.controller as ctl

    calls = []
    original = ctl.design_axis_lqr
    monkeypatch.setattr(
        ctl, "design_axis_lqr", lambda *a, **k: calls.append(1) or original(*a, **k)
    )
    controller = ctl.LqrSmcController([DEFAULT_AIRFRAME])
    dyn = QuadrotorDynamics(DEFAULT_AIRFRAME, initial_state(np.array([[0, 0, 1.0]])))
    for k in range(20):
        controller.compute(dyn.odometry(k * 0.01), Setpoint.hold(0.0, [[1.0, 0.0, 1.0]]))
    assert len(calls) == 1


DESIGN_IN_A_NODE = r"""
import json, sys
import quad_controller.lqr as lqr
from swarm_bringup.mission import load_mission
solved, solve = [], lqr.solve_lqr
lqr.solve_lqr = lambda *args: solved.append(1) or solve(*args)
design = load_mission("fire").make_fault_tolerant_controller([1]).controller.design
print(json.dumps({
    "designed": len(solved),
    "K": design.K.tolist(), "P": design.P.tolist(),
    "poles": [[p.real, p.imag] for p in design.poles],
}))
"""


def _design_in_a_fresh_process(designs_file) -> dict:
    import json
    import os
    import subprocess
    import sys

    from quad_controller.lqr import DESIGNS_ENV

    env = {k: v for k, v in os.environ.items() if k != DESIGNS_ENV}
    if designs_file is not None:
        env[DESIGNS_ENV] = str(designs_file)
    out = subprocess.run(
        [sys.executable, "-c", DESIGN_IN_A_NODE],
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
        env=env,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_controller_processes_take_the_orchestrators_lqr_design_bit_for_bit(tmp_path):
    """The orchestrator designs the LQR once (``Mission.save_lqr_designs``); a controller
    process given the file builds the same controller without designing it (nor loading the
    Riccati solver's scipy); without the file it designs the same gain itself."""
    mission = load_mission("fire")
    path = mission.save_lqr_designs(tmp_path / "lqr_designs.json")
    expected = design_axis_lqr(mission.controller_config().lqr, mission.airframe(1).gravity_m_s2)
    given = _design_in_a_fresh_process(path)
    alone = _design_in_a_fresh_process(None)
    assert given["designed"] == 0
    assert alone["designed"] == 1
    for result in (given, alone):
        assert result["K"] == expected.K.tolist()
        assert result["P"] == expected.P.tolist()
        assert result["poles"] == [[p.real, p.imag] for p in expected.poles]


@pytest.mark.parametrize("b,d", [(1.0, 0.0), (1 / 0.03, 0.0024 / 0.03), (1 / 1.4, 0.1 / 1.4)])
def test_smc_converges(b, d):
    """Simulate q̈ = b u - d q̇ with the derived law; e and s must go to zero (eq 23-25)."""
    gains = SmcGains(slope=3.0, switching_gain=5.0, boundary_layer=0.2)
    q, dq, dt = 0.0, 0.0, 1e-3
    for k in range(8000):
        t = k * dt
        ref, dref, ddref = np.sin(t), np.cos(t), -np.sin(t)
        acc = sliding_acceleration(np.array(ref - q), np.array(dref - dq), np.array(ddref), gains)
        u = (acc + d * dq) / b
        ddq = b * u - d * dq
        dq += ddq * dt
        q += dq * dt
    assert abs(np.sin(t) - q) < 2e-3
    assert abs((np.cos(t) - dq) + gains.slope * (np.sin(t) - q)) < gains.boundary_layer


def test_smc_reaching_condition_outside_boundary_layer():
    gains = SmcGains(slope=2.0, switching_gain=4.0, boundary_layer=0.5)
    e, de = np.array([3.0, -3.0]), np.array([1.0, -1.0])
    acc = sliding_acceleration(e, de, np.zeros(2), gains)
    # With q̈ = acc exactly, ṡ = -k sgn(s): s·ṡ = -k|s| (eq 25 with η = k).
    s = de + gains.slope * e
    s_dot = 0.0 - acc + gains.slope * de
    np.testing.assert_allclose(s * s_dot, -gains.switching_gain * np.abs(s))


def test_tilt_reference_respects_limit():
    controller = LqrSmcController([DEFAULT_AIRFRAME], ControllerConfig(max_tilt_rad=0.3))
    dyn = QuadrotorDynamics(DEFAULT_AIRFRAME, initial_state(np.array([[0, 0, 5.0]])))
    controller.compute(dyn.odometry(0.0), Setpoint.hold(0.0, [[50.0, -50.0, 5.0]]))
    assert np.all(np.abs(controller.attitude_reference[:, :2]) <= 0.3 + 1e-12)


@pytest.mark.parametrize("name", ["ellipse", "figure8"])
def test_tracking_rms_after_transient(name):
    mission = load_mission(name)
    result = simulate(mission)
    err = np.linalg.norm(result.odom_position[:, 0] - result.setpoint_position[:, 0], axis=1)
    settled = result.time_s >= 10.0
    rms = np.sqrt(np.mean(err[settled] ** 2))
    assert rms < 0.05
    assert result.time_s[-1] - 10.0 >= mission.reference().period - 1e-9  # a full lap is scored


def test_ellipse_is_eq27_at_two_metres_per_second_or_more():
    ref = load_mission("ellipse").reference()
    assert ref.peak_speed >= 2.0
    speeds = [np.linalg.norm(ref.sample(t).velocity) for t in np.linspace(0, 60, 601)]
    assert max(speeds) == pytest.approx(ref.peak_speed, rel=1e-3)


def test_hover_altitude_error_below_a_millimetre():
    result = simulate(load_mission("hover"))
    settled = result.time_s >= 10.0
    alt_err = np.abs(result.odom_position[settled, 0, 2] - 2.0)
    assert alt_err.max() < 1e-3


@pytest.mark.parametrize("condition", ["clamped", "natural", "start_velocity", "free_start"])
def test_timed_path_samples_the_cubic_spline_and_its_derivatives(condition):
    """TimedPath evaluates its spline's pieces by hand: equal to scipy's CubicSpline and its
    first and second derivatives, at the knots, between them and at both ends (held)."""
    from scipy.interpolate import CubicSpline

    from quad_controller.references import TimedPath

    rng = np.random.default_rng(7)
    t = np.cumsum(rng.uniform(0.5, 3.0, 9))
    points = rng.normal(scale=10.0, size=(9, 3))
    start = np.array([1.0, -2.0, 0.5])
    kwargs, bc = {}, condition
    if condition == "start_velocity":
        kwargs, bc = {"start_velocity": start}, ((1, start), (1, np.zeros(3)))
    elif condition == "free_start":
        kwargs, bc = {"free_start": True}, ((2, np.zeros(3)), (1, np.zeros(3)))
    boundary = condition if condition in ("clamped", "natural") else "clamped"
    path = TimedPath(t, points, boundary=boundary, **kwargs)
    spline = CubicSpline(t, points, axis=0, bc_type=bc)
    for when in np.concatenate([np.linspace(t[0] + 1e-9, t[-1] - 1e-9, 501), t[1:-1]]):
        p, v, a = path.kinematics(float(when))
        np.testing.assert_allclose(p, spline(when), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(v, spline(when, 1), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(a, spline(when, 2), rtol=1e-12, atol=1e-11)
    for when, end in ((t[0] - 1.0, points[0]), (t[-1] + 1.0, points[-1])):
        p, v, a = path.kinematics(float(when))
        assert np.array_equal(p, end) and not v.any() and not a.any()


@pytest.mark.parametrize("count", [2, 3, 200])
def test_the_spline_pieces_equal_scipys_for_few_and_many_knots(count):
    """``cubic_spline_pieces`` (written out: scipy.interpolate costs a process 49 MB) equals
    scipy's CubicSpline coefficients for the shortest paths (2 and 3 knots, where the boundary
    rows meet) and a long one, under each pair of end conditions."""
    from scipy.interpolate import CubicSpline

    from quad_controller.references import cubic_spline_pieces

    rng = np.random.default_rng(count)
    t = np.cumsum(rng.uniform(0.2, 3.0, count))
    points = rng.normal(scale=30.0, size=(count, 3))
    ends = [(1, rng.normal(size=3)), (2, rng.normal(size=3)), (1, np.zeros(3)), (2, np.zeros(3))]
    for start in ends:
        for end in ends:
            pieces = cubic_spline_pieces(t, points, start, end)
            reference = np.moveaxis(CubicSpline(t, points, axis=0, bc_type=(start, end)).c, 0, 1)
            assert pieces.shape == (count - 1, 4, 3)
            np.testing.assert_allclose(pieces, reference, rtol=1e-11, atol=1e-11)
    with pytest.raises(ValueError, match="boundary order must be 1 or 2, got 3"):
        cubic_spline_pieces(t, points, (3, np.zeros(3)), ends[0])


def test_path_hand_over_keeps_position_velocity_and_acceleration_continuous():
    """continue_path: a new path taking over from a moving reference (offset by 1 m) leaves
    no step in position, velocity or acceleration at either end of the hand-over."""
    from quad_controller.references import PATH_BLEND_S, BlendedReference, TimedPath, continue_path

    t = np.linspace(0.0, 40.0, 81)
    old = TimedPath(t, np.column_stack([t, np.zeros_like(t), np.full_like(t, 5.0)]))
    new_points = np.column_stack([t, np.ones_like(t), np.full_like(t, 5.0)])
    ref = continue_path(old, t, new_points, t_apply=10.0)
    assert isinstance(ref, BlendedReference)
    for edge in (10.0, 10.0 + PATH_BLEND_S):
        before, after = ref.kinematics(edge - 1e-6), ref.kinematics(edge + 1e-6)
        for a, b in zip(before, after, strict=True):
            np.testing.assert_allclose(a, b, atol=1e-4)
    # Before the hand-over the old path, after it the new one.
    np.testing.assert_allclose(ref.kinematics(9.0)[0], old.kinematics(9.0)[0])
    np.testing.assert_allclose(ref.kinematics(25.0)[0][1], 1.0, atol=1e-9)
    # The lateral shift of 1 m takes the whole hand-over, with bounded acceleration.
    ay = [abs(ref.kinematics(s)[2][1]) for s in np.linspace(10.0, 10.0 + PATH_BLEND_S, 400)]
    assert max(ay) < 2.0 * 7.5 / PATH_BLEND_S**2  # septic step peak |w''| = 7.5 / T²


def test_a_hand_over_computed_per_axis_equals_its_vector_form_bit_for_bit():
    """BlendedReference computes in floats per axis (numpy's cost on 3-vectors was most of a
    sample); the numbers are those of the docstring's vector form in numpy, bit for bit, and
    the sample's arrays are the kinematics' floats."""
    import math

    from quad_controller.references import PATH_BLEND_S, TimedPath, continue_path

    t = np.linspace(0.0, 40.0, 81)
    old = TimedPath(t, np.column_stack([t, np.sin(t), np.full_like(t, 5.0)]), yaw="velocity")
    ref = continue_path(old, t + 0.3, np.column_stack([t, np.cos(t), 5.0 + 0.1 * t]), 10.0)
    for s in np.linspace(9.0, 11.0 + PATH_BLEND_S, 157):
        u = (s - 10.0) / PATH_BLEND_S
        p0, v0, a0 = ref.previous.kinematics(s)
        p1, v1, a1 = ref.new.kinematics(s)
        if 0.0 < u < 1.0:
            w = u**4 * (35 - 84 * u + 70 * u**2 - 20 * u**3)
            dw = 140 * u**3 * (1 - u) ** 3 / PATH_BLEND_S
            ddw = 420 * u**2 * (1 - u) ** 2 * (1 - 2 * u) / PATH_BLEND_S**2
            dp, dv = p1 - p0, v1 - v0
            want = (p0 + w * dp, v0 + w * dv + dw * dp, a0 + w * (a1 - a0) + 2 * dw * dv + ddw * dp)
        else:
            want = (p0, v0, a0) if u <= 0.0 else (p1, v1, a1)
        got = ref.kinematics(s)
        sample = ref.sample(s)
        arrays = (sample.position, sample.velocity, sample.acceleration)
        for a, b, c in zip(got, want, arrays, strict=True):
            np.testing.assert_array_equal(a, b)
            np.testing.assert_array_equal(c, b)
        assert sample.yaw == math.atan2(want[1][1], want[1][0])  # libm's, as the sample's
