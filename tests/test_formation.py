"""Formation control: eq (14) geometry, control graphs, l-psi and l-l followers, reconfiguration,
separation, and the diamond missions of appendix B.2 (in-process; the ROS run is compared in
test_ros_formation.py)."""

import numpy as np
import pytest
import yaml

from formation_controller.formation import FormationController, FormationGains
from formation_controller.geometry import (
    distance_angle_to_offset,
    leader_frame_to_world,
    offset_to_distance_angle,
    side_of,
    world_to_leader_frame,
)
from formation_controller.graph import (
    FollowerSpec,
    Formation,
    GraphError,
    formation_from_specs,
    roles,
    transition,
    transition_steps,
    validate_graph,
)
from helpers import swarm
from quad_dynamics.model import initial_state, odometry_from_state
from swarm_analysis.bagdata import load_run
from swarm_analysis.formation import formation_errors, min_separation
from swarm_bringup.mission import builtin_missions, load_mission, parse_mission
from swarm_bringup.simulator import simulate


def test_eq14_round_trips_with_distance_and_angle():
    rng = np.random.default_rng(5)
    leader = rng.uniform(-50, 50, (200, 2))
    yaw = rng.uniform(-np.pi, np.pi, 200)
    d = rng.uniform(0.5, 20, 200)
    alpha = rng.uniform(0, 2 * np.pi, 200)
    offset = distance_angle_to_offset(d, alpha)
    world = leader_frame_to_world(offset, leader, yaw)
    np.testing.assert_allclose(world_to_leader_frame(world, leader, yaw), offset, atol=1e-12)
    d2, a2 = offset_to_distance_angle(offset)
    np.testing.assert_allclose(d2, d, rtol=1e-12)
    np.testing.assert_allclose(np.cos(a2 - alpha), 1.0, atol=1e-12)
    # eq (14) written out, as the source prints it
    XL, YL, XF, YF = leader[:, 0], leader[:, 1], world[:, 0], world[:, 1]
    dx = -(XL - XF) * np.cos(yaw) - (YL - YF) * np.sin(yaw)
    dy = (XL - XF) * np.sin(yaw) - (YL - YF) * np.cos(yaw)
    np.testing.assert_allclose(np.stack([dx, dy], 1), offset, atol=1e-9)


def test_150_and_210_degrees_are_behind_left_and_behind_right():
    left = distance_angle_to_offset(5.0, np.radians(150))
    right = distance_angle_to_offset(5.0, np.radians(210))
    assert left[0] < 0 and left[1] > 0 and right[0] < 0 and right[1] < 0
    np.testing.assert_allclose(left, [-5 * np.cos(np.radians(30)), 2.5], atol=1e-12)


NAMES = ["uav0", "uav1", "uav2", "uav3"]


@pytest.mark.parametrize(
    "graph,message",
    [
        (
            np.array([[0, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 1], [0, 0, 0, 0]]),
            "exactly one leader needed (column sum 0), got 2: uav0, uav2",
        ),
        (
            np.array([[0, 1, 0, 0], [0, 0, 1, 0], [0, 1, 0, 0], [1, 0, 0, 0]]),
            "cycle: uav1 -> uav2 -> uav1",
        ),
        (np.array([[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [0, 0, 1, 0]]), "cycle: "),
        (
            np.array([[0, 1, 1, 1], [0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]])[:3, :3],
            "size mismatch: graph is 3x3 for 4 UAVs",
        ),
        (
            np.array([[0, 1, 1, 1], [0, 0, 1, 1], [0, 0, 0, 1], [0, 0, 0, 0]]),
            "column sum 3 for uav3",
        ),
        (np.array([[0, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 2], [0, 0, 0, 0]]), "entries must be 0"),
    ],
)
def test_graph_validation_names_the_defect(graph, message):
    with pytest.raises(GraphError, match=message.replace("(", r"\(").replace(")", r"\)")):
        validate_graph(graph, NAMES)


def test_unreachable_follower_and_cycle_are_named():
    # uav2 and uav3 follow each other: a cycle cut off from the leader.
    g = np.array([[0, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0]])
    with pytest.raises(GraphError, match=r"cycle: .*\(uav2, uav3 cannot reach the leader uav0\)"):
        validate_graph(g, NAMES)


def test_roles_from_column_sums_and_transition_matrix():
    # G: uav1, uav2 follow uav0 (l-psi); uav3 follows uav1 and uav2 (l-l).
    G = np.array([[0, 1, 1, 0], [0, 0, 0, 1], [0, 0, 0, 1], [0, 0, 0, 0]])
    assert roles(G) == ["leader", "l-psi", "l-psi", "l-l"]
    # H: an in-line chain uav0 -> uav1 -> uav2 -> uav3.
    H = np.array([[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [0, 0, 0, 0]])
    T = transition(G, H)
    # Worked by hand: uav2 leaves uav0 for uav1; uav3 keeps uav2 and drops uav1.
    expected = np.array([[0, 0, -1, 0], [0, 0, 1, -1], [0, 0, 0, 0], [0, 0, 0, 0]])
    np.testing.assert_array_equal(T, expected)
    assert sorted(transition_steps(T, NAMES)) == [
        ("break", "uav0", "uav2"),
        ("break", "uav1", "uav3"),
        ("make", "uav1", "uav2"),
    ]
    assert roles(H) == ["leader", "l-psi", "l-psi", "l-psi"]


def test_colliding_offsets_and_infeasible_distances_are_rejected():
    with pytest.raises(GraphError, match="offsets collide: uav1 and uav2 are 0.200 m apart"):
        formation_from_specs(
            3,
            0,
            {1: FollowerSpec((0,), (-2, 0, 0)), 2: FollowerSpec((0,), (-2, 0.2, 0))},
            names=NAMES[:3],
        )
    with pytest.raises(GraphError, match="distances 1 m and 1 m cannot reach parents 5.000 m"):
        formation_from_specs(
            3,
            0,
            {1: FollowerSpec((0,), (-5, 0, 0)), 2: FollowerSpec((0, 1), distances=(1.0, 1.0))},
            names=NAMES[:3],
        )


def _errors_from_bag(tmp_path, mission_name, **overrides):
    out = tmp_path / mission_name
    swarm(
        "sim",
        mission_name,
        "--out",
        str(out),
        "--no-progress",
        "--no-figures",
        *overrides.get("args", []),
    )
    data = load_run(out / "bag")
    stamps, errors = formation_errors(data)
    return data, (stamps - stamps[0]) / 1e9, errors


def test_diamond_formation_error_below_5cm_from_15_s(tmp_path):
    data, t, errors = _errors_from_bag(tmp_path, "diamond")
    assert set(errors) == {"uav1", "uav2", "uav3"}
    for err in errors.values():
        assert np.max(err[t >= 15.0]) < 0.05
    assert min_separation(data)["distance_m"] >= 0.5


def test_diamond_gust_recovers_within_10_s_and_reports_peak(tmp_path):
    data, t, errors = _errors_from_bag(tmp_path, "diamond-gust")
    for err in errors.values():
        assert np.max(err[(t >= 15.0) & (t < 20.0)]) < 0.05
        peak = np.max(err[(t >= 20.0) & (t < 32.0)])
        assert peak > 0.1  # the gust does push the followers out
        assert np.max(err[t >= 32.0]) < 0.05  # back under 5 cm within 10 s after it ends
    import json

    summary = json.loads((tmp_path / "diamond-gust" / "summary.json").read_text())
    gust = summary["metrics"]["formation"]["uav1"]["gusts"][0]
    assert gust["peak_m"] == pytest.approx(np.max(errors["uav1"][(t >= 20) & (t < 32)]))
    last_above = t[np.flatnonzero((t >= 22.0) & (errors["uav1"] >= 0.05))[-1]]
    assert gust["recovered_after_s"] == pytest.approx(last_above - 22.0) and last_above < 32.0
    assert min_separation(data)["distance_m"] >= 0.5
    # Cut 2 s after the gust, still outside 5 cm: not recovered, and the check says so.
    cut_run = swarm(
        "sim",
        "diamond-gust",
        "--duration",
        "24",
        "--out",
        str(tmp_path / "cut"),
        "--no-figures",
        check=False,
    )
    assert cut_run.returncode == 3 and "3 of 12 checks failed" in cut_run.stderr, cut_run.stderr
    cut = json.loads((tmp_path / "cut" / "summary.json").read_text())["metrics"]
    assert errors["uav1"][np.searchsorted(t, 24.0)] >= 0.05
    assert cut["formation"]["uav1"]["gusts"][0]["recovered_after_s"] is None
    (gust_check,) = [c for c in cut["checks"] if c["name"].startswith("uav1 back under")]
    assert not gust_check["passed"] and "not by the run's end" in gust_check["name"]
    assert not cut["passed"]


def test_l_l_follower_holds_both_distances_on_its_side(tmp_path):
    data, t, errors = _errors_from_bag(tmp_path, "triangle-ll")
    assert np.max(errors["uav2"][t >= 15.0]) < 0.05
    from swarm_analysis.formation import aligned_positions

    _, pos, _ = aligned_positions(data)
    late = t >= 15.0
    for parent in (0, 1):
        dist = np.linalg.norm(pos[late, 2, :2] - pos[late, parent, :2], axis=1)
        assert np.max(np.abs(dist - 4.0)) < 0.05
    assert np.all(side_of(pos[late, 2, :2], pos[late, 0, :2], pos[late, 1, :2]) > 0)  # left
    assert min_separation(data)["distance_m"] >= 0.5


def _mission(extra: dict, base: str = "diamond") -> dict:
    data = yaml.safe_load(builtin_missions()[base].read_text())
    data.update(extra)
    return data


def test_turning_leader_does_not_shear_the_formation():
    """Leader on a 5 m circle at 0.3 rad/s facing its velocity; followers 5 m at 150°/210°."""
    period = 2 * np.pi / 0.3
    data = _mission(
        {
            "name": "turning",
            "duration_s": 45.0,
            "uavs": [
                {"name": "uav0", "initial_position": [5.0, 0.0, 0.0]},
                {"name": "uav1", "initial_position": [2.0, 3.0, 0.0]},
                {"name": "uav2", "initial_position": [2.0, -3.0, 0.0]},
            ],
            "reference": {
                "type": "ellipse",
                "centre": [0.0, 0.0, 2.0],
                "semi_axes": [5.0, 5.0],
                "period": float(period),
                "yaw": "velocity",
            },
            "formation": {
                "schedule": [
                    {
                        "at_s": 0.0,
                        "followers": {
                            "uav1": {"parent": "uav0", "distance": 5.0, "angle_deg": 150.0},
                            "uav2": {"parent": "uav0", "distance": 5.0, "angle_deg": 210.0},
                        },
                    }
                ]
            },
        }
    )
    mission = parse_mission(data, "turning.yaml")
    result = simulate(mission)
    t = result.time_s
    yaw = np.unwrap(
        np.arctan2(result.odom_orientation[:, 0, 2], result.odom_orientation[:, 0, 3]) * 2
    )
    rate = np.gradient(yaw, t)
    assert np.median(rate[t > 20]) == pytest.approx(0.3, rel=0.02)
    for f, angle in ((1, 150.0), (2, 210.0)):
        off = distance_angle_to_offset(5.0, np.radians(angle))
        have = world_to_leader_frame(
            result.odom_position[:, f, :2], result.odom_position[:, 0, :2], yaw
        )
        err = np.linalg.norm(have - off, axis=1)
        assert np.max(err[t >= 25.0]) < 0.1


def test_reconfiguration_is_smooth_and_keeps_uavs_apart():
    data = _mission({"name": "reconfigure", "duration_s": 60.0})
    data["formation"]["schedule"].append(
        {
            "at_s": 25.0,
            "followers": {
                "uav1": {"parent": "uav0", "distance": 2.0, "angle_deg": 180.0},
                "uav2": {"parent": "uav1", "distance": 2.0, "angle_deg": 180.0},
                "uav3": {"parent": "uav2", "distance": 2.0, "angle_deg": 180.0},
            },
        }
    )
    mission = parse_mission(data, "reconfigure.yaml")
    result = simulate(mission)
    t = result.time_s
    sp = result.setpoint_position[:, 1:]
    step = np.linalg.norm(np.diff(sp, axis=0), axis=2)
    # No step in the reference: the largest per-step move stays within the leader's peak speed
    # (1.5 m/s) plus the reconfiguration limit (0.6 m/s) once per link of the chain (3 deep).
    assert np.max(step[t[1:] > 1.0]) < (1.5 + 3 * 0.6 + 0.1) * 0.01
    pos = result.odom_position
    for i in range(4):
        for j in range(i + 1, 4):
            assert np.min(np.linalg.norm(pos[:, i] - pos[:, j], axis=1)) >= 0.5
    final = mission.formation_schedule().at(60.0)
    for m in (1, 2, 3):
        (p,) = final.parents(m)
        want = final.edge_offset(m)
        have = pos[:, m] - pos[:, p]  # heading stays 0 in this mission
        err = np.linalg.norm(have - want, axis=1)
        assert np.max(err[t >= 50.0]) < 0.05


def test_safety_layer_never_commands_closer_than_min_separation():
    f = formation_from_specs(
        3, 0, {1: FollowerSpec((0,), (-2, 0, 0)), 2: FollowerSpec((0,), (2, 0, 0))}, names=NAMES[:3]
    )
    positions = np.array([[0.0, 0.0, 2.0], [-2.0, 0.0, 2.0], [-1.8, 0.1, 2.0]])  # uav2 astray
    ctrl = FormationController([1], positions, FormationGains(min_transition_s=0.01))
    odom = odometry_from_state(initial_state(positions), 0.0)
    ctrl.set_formation(f, 0.0, odom)
    sp = ctrl.compute(1.0, odom)
    assert np.linalg.norm(sp.position[0] - positions[2]) >= 0.5 - 1e-12
    toward = (positions[2] - sp.position[0]) @ sp.velocity[0]
    assert toward <= 1e-12


@pytest.mark.parametrize("backend", ["numpy", "numba"])
@pytest.mark.parametrize("height_m", [0.0, 0.3, -0.6])
def test_a_follower_whose_slot_sweeps_through_a_uav_that_left_passes_over_it(backend, height_m):
    """uav1 flies 2 m behind a leader at 1.5 m/s, its slot straight through the point where
    uav2, which has left the team, was last heard (a silent bridged drone held there): the
    safety layer lifts uav1 over it, never within the command separation (0.8 m; pushed
    straight out, its command flipped from behind uav2 to in front as the slot passed, and it
    flew by at 0.29 m), without a jump in the command, and it is back in its slot after."""
    graph = np.array([[0, 1, 0], [0, 0, 0], [0, 0, 0]])
    slots = np.array([[0.0, 0.0, 0.0], [-2.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    f = Formation(graph, slots, 0, np.array([True, True, False]))  # uav2 has left the team
    gone = np.array([3.0, 0.001, 2.0 + height_m])  # on uav1's path, as near as noise puts it
    positions = np.array([[0.0, 0.0, 2.0], [-2.0, 0.0, 2.0], gone])
    ctrl = FormationController([1], positions, backend=backend)
    state = initial_state(positions)
    ctrl.set_formation(f, 0.0, odometry_from_state(state, 0.0))
    dt, speed, closest, largest_step, previous = 0.01, 1.5, np.inf, 0.0, None
    for k in range(800):
        t = k * dt
        state[0, 0], state[0, 6] = speed * t, speed  # the leader
        sp = ctrl.compute(t, odometry_from_state(state, t))
        if previous is not None and t > 1.0:
            largest_step = max(largest_step, float(np.linalg.norm(sp.position[0] - previous)))
        previous = sp.position[0].copy()
        # uav1 tracks its setpoint as a first-order loop (0.5 s) would
        velocity = sp.velocity[0] + 2.0 * (sp.position[0] - state[1, :3])
        state[1, :3] += dt * velocity
        state[1, 6:9] = velocity
        closest = min(closest, float(np.linalg.norm(state[1, :3] - gone)))
    assert closest >= ctrl.gains.command_separation_m - 0.01, closest
    # the lift rises over 0.8 m of travel: at most 5 cm a step at 1.5 m/s (1.5 cm is the slot's)
    assert largest_step < 0.05, largest_step
    slot = state[0, :3] + np.array([-2.0, 0.0, 0.0])
    assert np.linalg.norm(state[1, :3] - slot) < 0.05


@pytest.mark.parametrize("backend", ["numpy", "numba"])
@pytest.mark.parametrize("role", ["l-psi", "l-l"])
def test_realtime_finite_differences_span_the_time_between_samples(backend, role):
    """Realtime, each UAV's latest sample is used at uneven times: jitter, a sample used twice
    (nothing new from the leader), a 0.4 s stall of the formation node. The leader's sample is
    moved on to the step's time by its velocity, and a leader accelerating at 0.5 m/s² is read
    as 0.5 m/s² at every step, with the follower on its target: the setpoint's acceleration is
    a* + (λ + k/ρ) ė (l-ψ: ė = 0; l-l, whose target velocity is a difference of positions,
    lags half a step). Over the nominal period the stall read 10 m/s²."""
    accel, period = 0.5, 0.02
    slots = np.array([[0.0, 0.0, 0.0], [-np.sqrt(3.0), -1.0, 0.0], [0.0, -2.0, 0.0]])
    if role == "l-psi":
        graph = np.array([[0, 1, 0], [0, 0, 0], [0, 0, 0]])
    else:  # uav1 at 2 m from uav0 and from uav2, which fly side by side
        graph = np.array([[0, 1, 1], [0, 0, 0], [0, 1, 0]])
    start = np.array([[0.0, 0.0, 2.0], [-np.sqrt(3.0), -1.0, 2.0], [0.0, -2.0, 2.0]])
    ctrl = FormationController([1], start, control_period_s=period, backend=backend)
    # in formation long before (the first formation's blend from the hold point is over)
    ctrl.set_formation(
        Formation(graph, slots, 0), -10.0, odometry_from_state(initial_state(start), -10.0)
    )
    rng = np.random.default_rng(3)
    times = np.cumsum(period + rng.uniform(-0.008, 0.008, 60))
    times[30:] += 0.4  # the stall
    leader_stamp = previous_stamp = None
    for k, t in enumerate(times):
        if k % 7 != 3 or leader_stamp is None:  # every 7th step: no new sample from the leader
            previous_stamp, leader_stamp = leader_stamp, t - 0.005
        x, v = 0.5 * accel * leader_stamp**2, accel * leader_stamp
        state = initial_state(np.zeros((3, 3)))
        for i, y in ((0, 0.0), (2, -2.0)):
            state[i, :3], state[i, 6] = (x, y, 2.0), v
        # the follower on its target (moved on from the leader's sample by the target's
        # velocity: l-l's is the mean over the time between the parents' samples), at the
        # leader's velocity (e = 0)
        half_step = 0.5 * (leader_stamp - previous_stamp) if k and role == "l-l" else 0.0
        target_velocity = v - accel * half_step
        moved_on = x + target_velocity * (t - leader_stamp)
        state[1, :3], state[1, 6] = (moved_on - np.sqrt(3.0), -1.0, 2.0), v
        odom = odometry_from_state(state, t)
        sp = ctrl.compute(t, odom, np.array([leader_stamp, t, leader_stamp]))
        lag = sp.velocity[0, 0] - v  # ė
        if k >= 3:
            np.testing.assert_allclose(ctrl.last_targets[0], state[1, :3], atol=1e-9)
            g = ctrl.gains.smc
            sliding = (g.slope + g.switching_gain / g.boundary_layer) * lag
            assert sp.acceleration[0, 0] == pytest.approx(accel + sliding, abs=1e-9), k
            assert np.abs(sp.acceleration[0, 1:]).max() < 1e-9
            assert lag == pytest.approx(-accel * half_step, abs=1e-9), k


def test_formation_versions_only_apply_once():
    f = formation_from_specs(2, 0, {1: FollowerSpec((0,), (-2, 0, 0))}, names=NAMES[:2])
    positions = np.array([[0.0, 0.0, 2.0], [-2.0, 0.0, 2.0]])
    ctrl = FormationController([1], positions)
    odom = odometry_from_state(initial_state(positions), 0.0)
    ctrl.set_formation(f, 0.0, odom)
    blend = ctrl.blends[1]
    ctrl.set_formation(Formation(f.graph, f.slots, f.version), 1.0, odom)
    assert ctrl.blends[1] is blend


def test_formation_mission_errors_name_the_field(tmp_path):
    data = _mission({})
    data["formation"]["schedule"][0]["followers"]["uav2"] = {"parent": "uav9", "offset": [0, -4, 0]}
    with pytest.raises(
        Exception,
        match=r"formation.schedule\[0\].followers.uav2.parent: "
        "unknown UAV 'uav9'",
    ):
        parse_mission(data, "bad.yaml")
    data = _mission({})
    data["formation"]["schedule"][0]["followers"]["uav2"]["offset"] = [-2.0, -2.1, 0.0]
    with pytest.raises(Exception, match="offsets collide: uav1 and uav2"):
        parse_mission(data, "bad.yaml")
    assert load_mission("triangle-ll").formation_schedule().initial.roles() == [
        "leader",
        "l-psi",
        "l-l",
    ]
