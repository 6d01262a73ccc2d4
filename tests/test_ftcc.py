"""Fault-tolerant cooperative control (section 4.4): the supervisor's rules, the N-1 shape and
the Hungarian assignment, the leader hand-over, and the fault missions end to end (in-process,
figures read back from the bag)."""

import math

import numpy as np
import pytest

from formation_controller.graph import FollowerSpec, Formation, GraphError, formation_from_specs
from ftcc_supervisor.onboard import landing_fault_factor
from ftcc_supervisor.supervisor import (
    FtccSupervisor,
    min_cost_assignment,
    reparent,
    slot_groups,
)
from helpers import swarm
from quad_controller.leader import SPEED_RAMP_S, LeaderReference
from quad_controller.references import PATH_BLEND_S, Ellipse
from quad_dynamics.faults import FaultSchedule, RotorFault
from swarm_analysis.bagdata import load_run
from swarm_analysis.faults import injected_faults, team_changes
from swarm_analysis.figures import fault_figure
from swarm_analysis.formation import formation_errors, min_separation
from swarm_bringup.mission import MissionError, load_mission, parse_mission
from swarm_interfaces.airframe import DEFAULT_AIRFRAME
from swarm_interfaces.conversions import msg_to_formation, plan_to_msg

NAMES = ["uav0", "uav1", "uav2", "uav3"]


def in_line(count=3, gaps=(1.0, 3.0)) -> Formation:
    """Leader + followers in file behind it (l-ψ on the leader), at cumulative ``gaps``."""
    specs, x = {}, 0.0
    for m in range(1, count):
        x -= gaps[m - 1]
        specs[m] = FollowerSpec(parents=(0,), offset=(x, 0.0, 0.0))
    return formation_from_specs(count, 0, specs, version=3)


def diamond() -> Formation:
    specs = {
        1: FollowerSpec(parents=(0,), offset=(-2.0, -2.0, 0.0)),
        2: FollowerSpec(parents=(0,), offset=(0.0, -4.0, 0.0)),
        3: FollowerSpec(parents=(0,), offset=(2.0, -2.0, 0.0)),
    }
    return formation_from_specs(4, 0, specs, version=1)


def test_landing_threshold_is_where_a_rotor_cannot_carry_its_share():
    gamma = landing_fault_factor(DEFAULT_AIRFRAME)
    # (1 - γ) F_max = 1.15 m g / 4 exactly at the threshold: 1 - 1.15 * 1.4 * 9.81 / 28.
    assert gamma == pytest.approx(1 - 1.15 * 1.4 * 9.81 / (4 * 7.0), abs=1e-12)
    remaining = (1 - gamma) * DEFAULT_AIRFRAME.rotor_thrust_max_n
    assert remaining == pytest.approx(1.15 * DEFAULT_AIRFRAME.hover_thrust_n / 4, rel=1e-12)
    assert landing_fault_factor(DEFAULT_AIRFRAME, margin=0.0) == pytest.approx(
        1 - 1.4 * 9.81 / 28.0, abs=1e-12
    )


def test_fault_schedule_step_ramp_and_compounding():
    schedule = FaultSchedule(
        (
            RotorFault(1, 2, 0.4, 10.0, ramp_s=4.0),
            RotorFault(1, 2, 0.5, 20.0),
            RotorFault(0, 0, 1.0, 5.0),
        )
    )
    assert schedule.at(4.99, [0, 1]).tolist() == [[0.0] * 4, [0.0] * 4]
    assert schedule.at(5.0, [0, 1])[0].tolist() == [1.0, 0.0, 0.0, 0.0]
    assert schedule.at(12.0, [1])[0, 2] == pytest.approx(0.2, abs=1e-15)
    assert schedule.at(15.0, [1])[0, 2] == pytest.approx(0.4, abs=1e-15)
    # Two faults on one rotor leave (1 - 0.4)(1 - 0.5) of its thrust.
    assert schedule.at(25.0, [1])[0, 2] == pytest.approx(1 - 0.6 * 0.5, abs=1e-15)


def test_inactive_uavs_have_no_edges_and_no_role():
    f = in_line()
    graph = reparent(f.graph, [1], 0)
    active = np.array([True, False, True])
    ok = Formation(graph, f.slots, 1001, active)
    ok.validate(["uav0", "uav1", "uav2"])
    assert ok.roles() == ["leader", "inactive", "l-psi"] and ok.leader == 0
    with pytest.raises(GraphError, match="uav1 has left the team but an edge touches it"):
        Formation(f.graph, f.slots, 1001, active).validate(["uav0", "uav1", "uav2"])
    with pytest.raises(GraphError, match="speed factor"):
        Formation(graph, f.slots, 1001, active, speed_factor=0.0).validate()


def test_plan_message_round_trips_team_and_speed():
    f = in_line()
    plan = Formation(reparent(f.graph, [1], 0), f.slots, 1001, np.array([True, False, True]), 0.7)
    back = msg_to_formation(plan_to_msg(plan, 123_000_000, ["uav0", "uav1", "uav2"], 42))
    assert back.active.tolist() == [True, False, True] and back.speed_factor == 0.7
    np.testing.assert_array_equal(back.graph, plan.graph)
    assert (back.stamp_ns, back.version, back.leader_path_stamp_ns) == (123_000_000, 1001, 42)


def test_reparenting_hands_a_lost_uavs_followers_to_its_parent():
    # A chain 0 -> 1 -> 2 -> 3: losing 1 makes 2 follow 0; losing the leader makes 1 the root.
    chain = np.zeros((4, 4), dtype=int)
    chain[0, 1] = chain[1, 2] = chain[2, 3] = 1
    g = reparent(chain, [1], 0)
    assert g[0, 2] == 1 and g[2, 3] == 1 and not g[1].any() and not g[:, 1].any()
    g = reparent(chain, [0], 1)
    assert not g[:, 1].any() and g[1, 2] == 1 and g[2, 3] == 1
    # A star around the leader: losing the leader re-parents everyone to the promoted one.
    star = np.zeros((4, 4), dtype=int)
    star[0, 1:] = 1
    g = reparent(star, [0], 2)
    assert g[2, 1] == 1 and g[2, 3] == 1 and not g[:, 2].any()


def test_n_minus_1_shape_closes_the_file_and_keeps_the_wedge():
    # In line at 1 m and 4 m: whichever follower is lost, the other flies 1 m behind.
    f = in_line()
    for lost in (1, 2):
        sup = FtccSupervisor(NAMES[:3], [DEFAULT_AIRFRAME] * 3)
        positions = np.array([[0.0, 0, 6], [-1.0, 0, 6], [-4.0, 0, 6]])
        gamma = np.zeros(3)
        gamma[lost] = 1.0
        sup.update_team(70.0, gamma, f)
        out, events = sup.adapt(70.0, f, positions, np.zeros(3))
        other = 3 - lost
        np.testing.assert_allclose(out.slots[other], [-1.0, 0.0, 0.0])
        assert out.active.tolist() == [i != lost for i in range(3)]
        assert out.version == f.version + 1000
        assert [e["kind"] for e in events] == ["ftcc.reform"]
    # The diamond's followers all sit right of the leader (y < 0), nearest first (ties by
    # index): losing any one keeps the two nearest slots, uav1's and uav3's.
    assert slot_groups(diamond().slots, 0, [1, 2, 3]) == {-1: [1, 3, 2]}
    # A wedge with one follower on each side loses the slot on the side that lost a UAV.
    wedge = formation_from_specs(
        3,
        0,
        {1: FollowerSpec((0,), (-4.33, 2.5, 0.0)), 2: FollowerSpec((0,), (-4.33, -2.5, 0.0))},
    )
    sup = FtccSupervisor(NAMES[:3], [DEFAULT_AIRFRAME] * 3)
    sup.update_team(5.0, np.array([0.0, 1.0, 0.0]), wedge)
    out, _ = sup.adapt(5.0, wedge, np.vstack([[0.0, 0, 6], wedge.slots[1:] + 6.0]), np.zeros(3))
    np.testing.assert_allclose(out.slots[2], [-4.33, -2.5, 0.0])


def test_hungarian_assignment_minimises_travel():
    """Diamond losing uav1: the kept slots are uav1's and uav3's; least total travel puts uav2
    into uav1's slot (2.83 m) and leaves uav3 where it is, not uav3 into uav1's slot and uav2
    into uav3's (6.83 m)."""
    f = diamond()
    sup = FtccSupervisor(NAMES, [DEFAULT_AIRFRAME] * 4)
    positions = np.vstack([[0.0, 0, 2], f.slots[1:] + [0.0, 0, 2]])
    sup.update_team(20.0, np.array([0.0, 1.0, 0.0, 0.0]), f)
    out, _ = sup.adapt(20.0, f, positions, np.zeros(4))
    kept = {tuple(out.slots[m]) for m in (2, 3)}
    travel = sum(np.linalg.norm(out.slots[m] - f.slots[m]) for m in (2, 3))
    # All followers sit on one side (y < 0): the group keeps its two nearest slots.
    assert kept == {(-2.0, -2.0, 0.0), (2.0, -2.0, 0.0)}
    assert travel == pytest.approx(math.hypot(2.0, 2.0), abs=1e-12)
    np.testing.assert_allclose(out.slots[3], [2.0, -2.0, 0.0])


def test_leader_promotion_is_the_follower_nearest_the_leaders_slot():
    f = in_line()
    sup = FtccSupervisor(NAMES[:3], [DEFAULT_AIRFRAME] * 3)
    events = sup.update_team(70.0, np.array([1.0, 0.0, 0.0]), f)
    assert sup.leader == 1
    assert [e["kind"] for e in events] == ["ftcc.lost", "ftcc.leader"]
    positions = np.array([[0.0, 0, 6], [-1.0, 0, 6], [-4.0, 0, 6]])
    out, _ = sup.adapt(70.0, f, positions, np.zeros(3))
    assert out.leader == 1 and out.graph[1, 2] == 1
    # The shape is centred on the new leader: uav2 keeps its place 3 m behind uav1.
    np.testing.assert_allclose(out.slots[2] - out.slots[1], [-3.0, 0.0, 0.0])
    # The diamond losing its leader: uav1 leads, nobody moves relative to it.
    d = diamond()
    sup = FtccSupervisor(NAMES, [DEFAULT_AIRFRAME] * 4)
    sup.update_team(30.0, np.array([1.0, 0.0, 0.0, 0.0]), d)
    out, _ = sup.adapt(30.0, d, np.vstack([[0.0, 0, 2], d.slots[1:] + [0.0, 0, 2]]), np.zeros(4))
    assert out.leader == 1
    for m in (2, 3):
        np.testing.assert_allclose(out.slots[m] - out.slots[1], d.slots[m] - d.slots[1])
    # Ties go to the lowest index: both wings of a symmetric wedge are as near; uav1 leads.
    sym = formation_from_specs(
        3,
        0,
        {1: FollowerSpec((0,), (-2.0, 1.0, 0.0)), 2: FollowerSpec((0,), (-2.0, -1.0, 0.0))},
    )
    sup = FtccSupervisor(NAMES[:3], [DEFAULT_AIRFRAME] * 3)
    sup.update_team(1.0, np.array([1.0, 0.0, 0.0]), sym)
    assert sup.leader == 1


@pytest.mark.parametrize(
    ("gamma", "speed"), [(0.0, 1.0), (0.05, 0.9), (0.24, 0.7), (0.3, 0.7), (0.42, 0.5)]
)
def test_degraded_uav_slows_the_team(gamma, speed):
    sup = FtccSupervisor(NAMES[:3], [DEFAULT_AIRFRAME] * 3)
    sup.update_team(1.0, np.array([0.0, gamma, 0.0]), in_line())
    assert sup.speed_factor == pytest.approx(speed, abs=1e-12)
    assert sup.active.all() and sup.leader == 0


def test_slowed_reference_is_continuous_and_flies_at_the_factor():
    ref = LeaderReference(Ellipse(), retime=True)
    dt = 1e-3
    before = [ref.sample(t) for t in (29.999, 30.0)]
    ref.set_speed(0.6, 30.0)
    after = ref.sample(30.0 + 1e-9)
    np.testing.assert_allclose(after.position, before[1].position, atol=1e-8)
    np.testing.assert_allclose(after.velocity, before[1].velocity, atol=1e-6)
    t = 30.0 + SPEED_RAMP_S + 3.0
    base = Ellipse()
    here = ref.sample(t)
    # Path time runs at 0.6 after the ramp: the speed is 0.6 of the base's at that path time.
    tau = 30.0 + 0.6 * (t - 30.0) + 0.4 * SPEED_RAMP_S / 2
    np.testing.assert_allclose(here.position, base.sample(tau).position, atol=1e-9)
    np.testing.assert_allclose(here.velocity, 0.6 * base.sample(tau).velocity, atol=1e-9)
    # Finite differences agree with the returned velocity.
    fd = (ref.sample(t + dt).position - ref.sample(t - dt).position) / (2 * dt)
    np.testing.assert_allclose(fd, here.velocity, atol=1e-5)


def test_take_over_starts_where_the_new_leader_is_and_joins_the_path():
    ref = LeaderReference(Ellipse(), retime=True)
    here, moving = np.array([15.0, -1.0, 2.0]), np.array([0.2, 2.0, -0.3])
    ref.take_over(12.0, here, moving)
    first = ref.sample(12.0)
    np.testing.assert_allclose(first.position, here, atol=1e-12)
    np.testing.assert_allclose(first.velocity, moving, atol=1e-12)
    later = ref.sample(12.0 + PATH_BLEND_S + 0.5)
    np.testing.assert_allclose(later.position, Ellipse().sample(12.0 + PATH_BLEND_S + 0.5).position)


def test_fault_mission_input_errors_name_the_field():
    base = load_mission("diamond").data
    cases = [
        ({"uav": "uav9", "rotor": 1, "gamma": 0.3, "start_s": 1.0}, "faults[0].uav: unknown UAV"),
        ({"uav": "uav1", "rotor": 5, "gamma": 0.3, "start_s": 1.0}, "faults[0].rotor"),
        ({"uav": "uav1", "rotor": 1, "gamma": 1.5, "start_s": 1.0}, "faults[0].gamma"),
        ({"uav": "uav1", "rotor": 1, "gamma": 0.3, "start_s": 99.0}, "after the end"),
        (
            {"uav": "uav1", "rotor": 1, "gamma": 0.3, "start_s": 1.0, "profile": "ramp"},
            "faults[0].ramp_s: a ramp fault needs",
        ),
    ]
    for fault, message in cases:
        with pytest.raises(MissionError, match=message.replace("[", r"\[").replace("]", r"\]")):
            parse_mission(dict(base, faults=[fault]), "bad.yaml")


# -- the fault missions, in-process, read back from their bags ---------------------------------
def _run(tmp_path, mission: str, *args):
    out = tmp_path / mission.replace("/", "_")
    swarm("sim", mission, "--out", str(out), "--no-progress", "--no-figures", *args)
    return load_run(out / "bag")


def _phases(data):
    return [e["kind"] for e in data.events if e["kind"].startswith("phase.")]


def test_fire_fault_loses_a_follower_and_the_mission_goes_on(tmp_path):
    data = _run(tmp_path, "fire-fault")
    (fault,) = injected_faults(data)
    assert (fault["uav"], fault["rotor"], fault["gamma"]) == ("uav1", 1, 1.0)
    assert 0.0 < fault["latency_s"] < 1.0 and fault["outcome"] == "terminated"
    (change,) = team_changes(data)
    assert change["uav"] == "uav1" and change["leader_after"] == "uav0"
    reform = change["followers"]["uav2"]
    assert reform["reform_s"] < 15.0
    stamps, errors = formation_errors(data)
    t = (stamps - stamps[0]) / 1e9
    settled = (t >= change["lost_s"] + 15.0) & (t < change["window_end_s"])
    assert np.count_nonzero(settled) > 1000 and np.max(errors["uav2"][settled]) < 0.1
    # The lost UAV is on the ground, out of the team in every later plan.
    assert data.uavs["uav1"].position[-1, 2] == pytest.approx(0.0, abs=1e-9)
    late = [p for p in data.plans if (p.stamp_ns - stamps[0]) / 1e9 > change["lost_s"]]
    assert late and all(p.active.tolist() == [True, False, True] for p in late)
    # The mission continues: observing, fighting the head, observing again.
    assert _phases(data)[-3:] == ["phase.observation", "phase.fighting", "phase.observation"]
    assert min_separation(data)["distance_m"] >= 0.5
    kinds = [e["kind"] for e in data.events]
    for kind in (
        "fault.injected",
        "fault.detected",
        "fault.terminated",
        "ftcc.lost",
        "ftcc.reform",
    ):
        assert kind in kinds


def test_losing_the_other_follower_re_forms_too(tmp_path):
    mission = tmp_path / "fire-fault-uav2.yaml"
    mission.write_text(
        "extends: fire-fault\nname: fire-fault-uav2\n"
        "faults:\n  - {uav: uav2, rotor: 3, gamma: 1.0, start_s: 45.0}\n"
    )
    data = _run(tmp_path, str(mission), "--duration", "64")
    (change,) = team_changes(data)
    assert change["uav"] == "uav2"
    assert change["followers"]["uav1"]["reform_s"] < 15.0
    stamps, errors = formation_errors(data)
    t = (stamps - stamps[0]) / 1e9
    settled = t >= change["lost_s"] + 15.0
    assert np.max(errors["uav1"][settled]) < 0.1
    assert min_separation(data)["distance_m"] >= 0.5


def test_fire_leader_fault_promotes_a_follower_that_continues_the_path(tmp_path):
    data = _run(tmp_path, "fire-leader-fault", "--duration", "100")
    (change,) = team_changes(data)
    assert change["uav"] == "uav0" and change["promoted"] == "uav1"
    assert change["promoted_after_detection_s"] < 2.0
    assert change["followers"]["uav2"]["reform_s"] < 15.0
    # The reference continues from where the new leader is: at most its slot's distance from
    # the old leader's (1 m), give or take the formation error it held.
    assert change["reference_jump_m"] <= change["spacing_m"] + 0.05
    # uav1 flies the ground station's orbit from then on (tracking its own setpoint), and the
    # mission still fights the fire and observes after it.
    t0 = data.uavs["uav1"].odom_ns[0]
    sp = data.uavs["uav1"]
    after = (sp.setpoint_ns - t0) / 1e9 > change["lost_s"] + 20.0
    common = np.searchsorted(sp.odom_ns, sp.setpoint_ns[after])
    err = np.linalg.norm(sp.position[common] - sp.setpoint_position[after], axis=1)
    assert np.sqrt(np.mean(err**2)) < 0.05
    stamps, errors = formation_errors(data)
    t = (stamps - stamps[0]) / 1e9
    assert np.max(errors["uav2"][t >= change["lost_s"] + 15.0]) < 0.1
    assert min_separation(data)["distance_m"] >= 0.5


def test_partial_fault_keeps_the_follower_in_formation(tmp_path):
    data = _run(tmp_path, "diamond-partial-fault")
    (fault,) = injected_faults(data)
    assert fault["outcome"] == "degraded" and fault["latency_s"] < 1.0
    assert fault["estimate_error"] < 0.05
    stamps, errors = formation_errors(data)
    t = (stamps - stamps[0]) / 1e9
    assert np.max(errors["uav2"][t >= 20.0]) < 0.2
    assert not team_changes(data)
    # The team slowed to 70 % for it: every plan after the detection says so.
    late = [p.speed_factor for p in data.plans if (p.stamp_ns - stamps[0]) / 1e9 > 21.0]
    assert late and set(late) == {0.7}
    assert min_separation(data)["distance_m"] >= 0.5
    # The fault figure draws exactly uav2's own reports and the injected step.
    fig = fault_figure(data, tmp_path / "faults.png")
    lines = {line.get_label(): line for line in fig.axes[0].get_lines()}
    reports = data.faults["uav2"]
    np.testing.assert_array_equal(lines["rotor 3 γ̂"].get_ydata(), reports.rotor_gamma[:, 2])
    np.testing.assert_array_equal(lines["rotor 3 γ injected"].get_ydata()[1:3], [0.3, 0.3])
    assert lines["rotor 3 γ injected"].get_xdata()[1] == pytest.approx(20.0)
    assert (tmp_path / "faults.png").stat().st_size > 20_000


@pytest.mark.parametrize("shape", [(1, 1), (4, 4), (7, 7), (3, 8), (9, 2), (25, 25)])
def test_the_slot_assignment_is_the_least_cost_one(shape):
    """``min_cost_assignment`` (written out: scipy.optimize costs a process 47 MB) finds what
    ``scipy.optimize.linear_sum_assignment`` finds on random costs (whose optimum is unique):
    the same pairs, so the same total, for square and both kinds of rectangular matrices; on
    costs with ties (integers) the same total; against every permutation for a small one."""
    import itertools

    from scipy.optimize import linear_sum_assignment

    rng = np.random.default_rng(sum(shape))
    for _ in range(20):
        cost = rng.uniform(0.0, 50.0, shape)
        rows, cols = min_cost_assignment(cost)
        expected_rows, expected_cols = linear_sum_assignment(cost)
        assert rows.tolist() == expected_rows.tolist() and cols.tolist() == expected_cols.tolist()
        ties = rng.integers(0, 4, shape).astype(float)
        rows, cols = min_cost_assignment(ties)
        assert len(set(rows.tolist())) == len(set(cols.tolist())) == min(shape)
        expected = linear_sum_assignment(ties)
        assert ties[rows, cols].sum() == ties[expected].sum()
    small = rng.uniform(0.0, 1.0, (5, 5))
    best = min(sum(small[i, p[i]] for i in range(5)) for p in itertools.permutations(range(5)))
    rows, cols = min_cost_assignment(small)
    assert small[rows, cols].sum() == pytest.approx(best, abs=1e-12)
    with pytest.raises(ValueError, match="NaN or infinite"):
        min_cost_assignment(np.array([[1.0, np.nan], [0.0, 1.0]]))
