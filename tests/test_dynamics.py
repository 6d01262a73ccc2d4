"""Quadrotor model of eq (1)-(2): closed forms, ground contact, mixing, faults."""

import numpy as np
import pytest

from quad_dynamics.model import (
    QuadrotorDynamics,
    initial_state,
    inputs_from_rotor_forces,
    mixing_matrix,
    odometry_from_state,
    rotor_forces_from_inputs,
)
from swarm_interfaces.airframe import DEFAULT_AIRFRAME, Airframe
from swarm_interfaces.state import (
    body_rates_to_euler_rates,
    euler_rates_to_body_rates,
    euler_to_quaternion,
    quaternion_to_euler,
)

AF = DEFAULT_AIRFRAME
DT = 0.01


def hover_inputs(n=1, airframe=AF):
    return np.tile([airframe.hover_thrust_n, 0.0, 0.0, 0.0], (n, 1))


def test_hover_thrust_holds_position_for_10_s():
    dyn = QuadrotorDynamics(AF, initial_state(np.array([[1.0, -2.0, 5.0]]), yaw=0.3))
    start = dyn.state.copy()
    for _ in range(1000):
        dyn.step(hover_inputs(), DT)
    assert np.max(np.abs(dyn.state[:, :3] - start[:, :3])) < 1e-9
    assert np.max(np.abs(dyn.state[:, 6:])) < 1e-9


def test_free_fall_matches_closed_form():
    airframe = AF.with_overrides(drag_x_n_s_m=0.0, drag_y_n_s_m=0.0, drag_z_n_s_m=0.0)
    dyn = QuadrotorDynamics(airframe, initial_state(np.array([[0.0, 0.0, 100.0]])))
    for k in range(1, 301):
        dyn.step(np.zeros((1, 4)), DT)
        t = k * DT
        assert dyn.state[0, 2] == pytest.approx(100.0 - 0.5 * AF.gravity_m_s2 * t * t, abs=1e-9)
        assert dyn.state[0, 8] == pytest.approx(-AF.gravity_m_s2 * t, abs=1e-9)


def test_ground_contact_holds_a_uav_that_does_not_lift_off():
    dyn = QuadrotorDynamics(AF, initial_state(np.array([[2.0, 3.0, 0.0]])))
    weak = np.array([[0.5 * AF.hover_thrust_n, 0.1, -0.1, 0.02]])
    for _ in range(200):
        dyn.step(weak, DT)
        assert dyn.state[0, 2] == 0.0
    np.testing.assert_array_equal(dyn.state[0, :2], [2.0, 3.0])
    np.testing.assert_array_equal(dyn.state[0, 6:9], 0.0)


def test_ground_stops_a_falling_uav_at_z_zero_and_lift_off_works():
    dyn = QuadrotorDynamics(AF, initial_state(np.array([[0.0, 0.0, 1.0]])))
    for _ in range(100):
        dyn.step(np.zeros((1, 4)), DT)
    assert dyn.state[0, 2] == 0.0 and dyn.state[0, 8] == 0.0
    for _ in range(100):
        dyn.step(np.array([[1.2 * AF.hover_thrust_n, 0, 0, 0]]), DT)
    assert dyn.state[0, 2] > 0.5


def test_mixing_matrix_round_trips():
    rng = np.random.default_rng(1)
    forces = rng.uniform(0, AF.rotor_thrust_max_n, size=(50, 4))
    L, K = AF.arm_length_m, AF.yaw_moment_per_thrust_m
    inputs = inputs_from_rotor_forces(forces, L, K)
    np.testing.assert_allclose(inputs, forces @ mixing_matrix(AF).T, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rotor_forces_from_inputs(inputs, L, K), forces, atol=1e-12)
    np.testing.assert_allclose(np.linalg.inv(mixing_matrix(AF)) @ inputs[0], forces[0], atol=1e-12)


def test_dead_rotor_produces_no_thrust_and_partial_loss_scales():
    dyn = QuadrotorDynamics(AF, count=1)
    cmd = hover_inputs()
    healthy = rotor_forces_from_inputs(
        dyn.produced_inputs(cmd), AF.arm_length_m, AF.yaw_moment_per_thrust_m
    )
    dyn.rotor_effectiveness_loss[0] = [1.0, 0.0, 0.3, 0.0]
    produced = dyn.produced_inputs(cmd)
    forces = rotor_forces_from_inputs(produced, AF.arm_length_m, AF.yaw_moment_per_thrust_m)
    assert forces[0, 0] == pytest.approx(0.0, abs=1e-12)
    assert forces[0, 2] == pytest.approx(0.7 * healthy[0, 2], rel=1e-12)
    assert produced[0, 0] == pytest.approx(AF.hover_thrust_n * (1 - 0.25 - 0.25 * 0.3), rel=1e-12)


def test_rotor_thrust_is_clipped_to_limits_before_faults():
    dyn = QuadrotorDynamics(AF, count=1)
    produced = dyn.produced_inputs(np.array([[100.0, 0.0, 0.0, 0.0]]))
    assert produced[0, 0] == pytest.approx(4 * AF.rotor_thrust_max_n)
    produced = dyn.produced_inputs(np.array([[-10.0, 0.0, 0.0, 0.0]]))
    assert produced[0, 0] == 0.0


def test_disturbance_force_accelerates_as_f_over_m():
    airframe = AF.with_overrides(drag_x_n_s_m=0.0)
    dyn = QuadrotorDynamics(airframe, initial_state(np.array([[0.0, 0.0, 10.0]])))
    dyn.disturbance_force[0] = [2.8, 0.0, 0.0]
    for _ in range(100):
        dyn.step(hover_inputs(), DT)
    assert dyn.state[0, 0] == pytest.approx(0.5 * 2.8 / AF.mass_kg * 1.0**2, rel=1e-9)


def test_vectorised_equals_one_vehicle_at_a_time():
    rng = np.random.default_rng(7)
    airframes = [AF, AF.with_overrides(mass_kg=1.1), AF.with_overrides(inertia_xx_kg_m2=0.02)]
    starts = initial_state(rng.uniform(1, 5, size=(3, 3)), yaw=rng.uniform(-1, 1, 3))
    batch = QuadrotorDynamics(airframes, starts)
    singles = [QuadrotorDynamics([a], starts[i : i + 1]) for i, a in enumerate(airframes)]
    for _ in range(50):
        cmd = np.column_stack([rng.uniform(10, 16, 3), rng.uniform(-0.1, 0.1, (3, 3))])
        batch.step(cmd, DT)
        for i, single in enumerate(singles):
            single.step(cmd[i : i + 1], DT)
    for i, single in enumerate(singles):
        np.testing.assert_allclose(batch.state[i], single.state[0], rtol=0, atol=1e-12)


def test_odometry_conversions_round_trip():
    rng = np.random.default_rng(3)
    euler = rng.uniform([-1, -1.2, -3], [1, 1.2, 3], size=(100, 3))
    np.testing.assert_allclose(quaternion_to_euler(euler_to_quaternion(euler)), euler, atol=1e-12)
    rates = rng.normal(size=(100, 3))
    body = euler_rates_to_body_rates(euler, rates)
    np.testing.assert_allclose(body_rates_to_euler_rates(euler, body), rates, atol=1e-10)
    state = np.zeros((100, 12))
    state[:, 3:6], state[:, 6:9] = euler, rng.normal(size=(100, 3))
    odom = odometry_from_state(state, 0.0)
    np.testing.assert_allclose(odom.world_velocity(), state[:, 6:9], atol=1e-12)


def test_few_rows_convert_compiled_where_kernels_run_with_the_row_paths_bits(monkeypatch):
    """A process that runs compiled kernels converts a few rows compiled too; the row path
    (a process without kernels) gives the same bits, NaN for garbage alike."""
    from swarm_interfaces import kernels, state

    if state.BACKEND != "numba":
        pytest.skip("SWARM_BACKEND=numpy: only the row path exists")
    rng = np.random.default_rng(8)
    euler = rng.uniform([-3, -1.5, -7], [3, 1.5, 7], size=(300, 3))
    euler[7] = np.nan
    euler[8, 2] = np.inf

    def convert():
        with np.errstate(invalid="ignore"):
            out = []
            for i in range(0, 300, 3):
                q = euler_to_quaternion(euler[i : i + 3])
                q[1] *= 1.0 + 1e-9  # not quite unit
                out += [q, quaternion_to_euler(q), state.quaternion_to_yaw(q)]
                out.append(state.yaw_to_quaternion(euler[i : i + 3, 2]))
                out.append(state.yaw_through_quaternion(euler[i, 2]))
            out.append(state.quaternion_to_yaw(np.zeros((2, 4))))  # unset: heading 0
            return out

    kernels.warm_up()  # this process runs kernels (numba's JIT)
    assert state._runs_compiled()
    compiled = convert()
    monkeypatch.setattr(state, "_runs_compiled", lambda: False)
    rows = convert()
    for a, b in zip(compiled, rows, strict=True):
        np.testing.assert_array_equal(a, b)
    assert np.isnan(compiled[2 * 5 + 1][1]).all()  # the NaN row (row 7: group 2, row 1)
    np.testing.assert_array_equal(compiled[-1], 0.0)


def test_quaternion_row_path_equals_the_vectorised_path_to_an_ulp_and_maps_garbage_alike():
    """Up to ROW_PATH_MAX_ROWS vehicles the conversions compute row by row with math (the
    same arithmetic as the numba kernels); above, compiled with the same arithmetic (numba
    backend: the same bits) or with numpy (to an ulp). Per row independent of how many rows are
    converted together, and NaN out for NaN, inf or zero quaternions in (never an exception)."""
    from swarm_interfaces import state

    rng = np.random.default_rng(5)
    euler = rng.uniform([-3, -1.5, -7], [3, 1.5, 7], size=(600, 3))
    many = state.ROW_PATH_MAX_ROWS + 1
    q_rows = np.concatenate([euler_to_quaternion(euler[i : i + 3]) for i in range(0, 600, 3)])
    q_many = np.concatenate([euler_to_quaternion(euler[i : i + many]) for i in range(0, 600, many)])
    np.testing.assert_allclose(q_rows, q_many, rtol=0, atol=4.5e-16)
    e_rows = np.concatenate([quaternion_to_euler(q_rows[i : i + 3]) for i in range(0, 600, 3)])
    e_many = state._quaternion_to_euler_numpy(q_rows)
    np.testing.assert_allclose(e_rows, e_many, rtol=0, atol=1e-15)
    # A row's value does not depend on the rows converted with it.
    np.testing.assert_array_equal(quaternion_to_euler(q_rows[:1])[0], e_rows[0])
    np.testing.assert_array_equal(quaternion_to_euler(q_rows[0]), e_rows[0])
    yaw = euler[:, 2]
    y_rows = np.concatenate(
        [state.yaw_through_quaternion(yaw[i : i + 2]) for i in range(0, 600, 2)]
    )
    np.testing.assert_allclose(y_rows, np.arctan2(np.sin(yaw), np.cos(yaw)), rtol=0, atol=1e-15)
    if state.BACKEND == "numba":  # many rows: compiled, the row path's arithmetic with libm
        np.testing.assert_array_equal(q_many, q_rows)
        np.testing.assert_array_equal(quaternion_to_euler(q_rows), e_rows)
        np.testing.assert_array_equal(state.yaw_through_quaternion(yaw), y_rows)
        q3 = q_rows.reshape(200, 3, 4)  # leading axes kept
        np.testing.assert_array_equal(quaternion_to_euler(q3), e_rows.reshape(200, 3, 3))
    np.testing.assert_array_equal(state.yaw_to_quaternion(yaw[:4])[:, :2], 0.0)
    assert state.quaternion_to_yaw(np.zeros(4)) == 0.0  # unset
    bad = np.array([[np.nan, 0, 0, 1], [np.inf, 0, 0, 1], [0, 0, 0, 0], [1e-200, 0, 0, 1e-200]])
    for rows in (bad, np.tile(bad, (10, 1))):
        with np.errstate(invalid="ignore", divide="ignore"):
            assert np.isnan(quaternion_to_euler(rows)).all()
            assert np.isnan(euler_to_quaternion(np.full((len(rows), 3), np.inf))).all()
            assert np.isnan(state.yaw_to_quaternion(np.full(len(rows), np.nan))).all()
            assert np.isnan(state.quaternion_to_yaw(rows[[0, 1, 3]])).all()


def test_airframe_validation_names_the_field():
    problems = dict(Airframe(mass_kg=-1.0).validate())
    assert "mass_kg" in problems
    assert dict(Airframe(rotor_thrust_max_n=3.0).validate()).keys() == {"rotor_thrust_max_n"}
    assert Airframe().validate() == []


def test_images_are_finite_exactly_when_every_value_is_and_the_quaternion_is_unit():
    """``Odometry.is_finite`` / ``Setpoint.is_finite`` on one vehicle (the nodes' plain-float
    path) and on several (numpy) agree with the definition, NaN, ±inf and huge values
    included."""
    import math

    from swarm_interfaces.state import Odometry, Setpoint

    rng = np.random.default_rng(5)
    bad = [math.nan, math.inf, -math.inf, 1e200]
    seen = {True: 0, False: 0}
    for trial in range(2000):
        n = int(rng.integers(1, 4))
        q = rng.normal(size=(n, 4))
        if trial % 2:
            q /= np.linalg.norm(q, axis=1, keepdims=True)
        odom = Odometry(0.0, rng.normal(size=(n, 3)), q, *rng.normal(size=(2, n, 3)))
        sp = Setpoint(0.0, *rng.normal(size=(3, n, 3)), rng.normal(size=n), rng.normal(size=n))
        for arr in (*vars(odom).values(), *vars(sp).values()):
            if isinstance(arr, np.ndarray) and rng.random() < 0.2:
                arr.reshape(n, -1)[rng.integers(n), 0] = bad[rng.integers(len(bad))]
        for i in range(n):
            values = [v for f in list(vars(odom).values())[1:] for v in f[i]]
            unit = abs(math.sqrt(sum(v * v for v in q[i])) - 1.0) < 1e-3
            expected = all(math.isfinite(v) for v in values) and unit
            assert bool(odom.is_finite()[i]) is expected
            seen[expected] += 1
            sp_values = [*sp.position[i], *sp.velocity[i], *sp.acceleration[i]]
            sp_values += [sp.yaw[i], sp.yaw_rate[i]]
            assert bool(sp.is_finite()[i]) is all(math.isfinite(v) for v in sp_values)
        assert odom.is_finite().shape == (n,) and sp.is_finite().shape == (n,)
    assert min(seen.values()) > 500


def test_samples_beyond_physical_limits_are_told_apart_from_finite_ones():
    """A finite sample can still be garbage (1e300 m): ``row_problem`` passes it exactly up to
    each limit, on each field, for one vehicle as every node receives it."""
    from swarm_interfaces.state import (
        ACCEL_LIMIT_M_S2,
        POSITION_LIMIT_M,
        RATE_LIMIT_RAD_S,
        SPEED_LIMIT_M_S,
        WRENCH_LIMIT,
        Odometry,
        Setpoint,
        Wrench,
    )

    BEYOND = "beyond physical limits"

    def odom(field, value):
        o = Odometry.at_rest(0.0, np.zeros((1, 3)))
        getattr(o, field)[0, 1] = value
        return o

    for field, limit in (
        ("position", POSITION_LIMIT_M),
        ("linear_velocity", SPEED_LIMIT_M_S),
        ("angular_velocity", RATE_LIMIT_RAD_S),
    ):
        assert (
            odom(field, limit).row_problem() is None and odom(field, -limit).row_problem() is None
        )
        assert odom(field, np.nextafter(limit, np.inf)).row_problem() == BEYOND
        assert odom(field, -1e300).row_problem() == BEYOND and odom(field, 1e300).is_finite()[0]
    for field, limit in (
        ("position", POSITION_LIMIT_M),
        ("velocity", SPEED_LIMIT_M_S),
        ("acceleration", ACCEL_LIMIT_M_S2),
    ):
        sp = Setpoint.hold(0.0, np.zeros((1, 3)), np.zeros(1))
        getattr(sp, field)[0, 2] = limit
        assert sp.row_problem() is None
        getattr(sp, field)[0, 2] = 2 * limit
        assert sp.row_problem() == BEYOND and sp.is_finite()[0]
    sp = Setpoint.hold(0.0, np.zeros((1, 3)), np.zeros(1))
    sp.yaw_rate[0] = 2 * RATE_LIMIT_RAD_S
    assert sp.row_problem() == BEYOND
    assert Wrench(0.0, np.array([[WRENCH_LIMIT, 0.0, 0.0, -WRENCH_LIMIT]])).row_problem() is None
    assert Wrench(0.0, np.array([[1e300, 0.0, 0.0, 0.0]])).row_problem() == BEYOND
