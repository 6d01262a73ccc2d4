"""The fire mission of appendix B.3 in the in-process simulator: phases, two-sensor
confirmation, the leader on its planned orbit, separation, and suppression that measurably
slows the fire, formation error after each reconfiguration."""

import numpy as np
import pytest
import yaml

from fire_gcs.fire_model import polygon_area
from quad_controller.references import PATH_BLEND_S
from swarm_analysis.bagdata import load_run
from swarm_analysis.formation import formation_errors, min_separation
from swarm_bringup.mission import builtin_missions, load_mission, parse_mission
from swarm_bringup.simulator import simulate, write_run_bag


@pytest.fixture(scope="module")
def fire_run(tmp_path_factory):
    result = simulate(load_mission("fire"))
    bag = write_run_bag(result, tmp_path_factory.mktemp("fire") / "bag")
    return result, load_run(bag)


def phase_times(events):
    """Time each phase is first entered [s]."""
    out = {}
    for e in events:
        if e["kind"].startswith("phase."):
            out.setdefault(e["kind"][len("phase.") :], e["stamp_ns"] / 1e9)
    return out


def test_every_phase_is_in_the_bag_in_order(fire_run):
    _, data = fire_run
    times = phase_times(data.events)
    order = ["detection", "confirmation", "observation", "fighting"]
    assert all(p in times for p in order)
    assert [times[p] for p in order] == sorted(times[p] for p in order)
    assert times["detection"] > 10.0  # found during the sweep, not at the start


def test_confirmation_needs_a_second_different_sensor(fire_run):
    _, data = fire_run
    alarms = [e for e in data.events if e["kind"] == "fire.alarm"]
    confirmed = [e for e in data.events if e["kind"] == "fire.confirmed"]
    assert alarms and len(confirmed) == 1
    first = alarms[0]
    assert confirmed[0]["values"]["uav"] != first["values"]["uav"]
    assert confirmed[0]["stamp_ns"] >= first["stamp_ns"]
    assert phase_times(data.events)["observation"] == confirmed[0]["stamp_ns"] / 1e9


def test_leader_stays_on_its_planned_orbit(fire_run):
    """Cross-track error of the leader to every path the ground station sent during
    observation and fighting, read from the bag, from the end of each hand-over."""
    _, data = fire_run
    times = phase_times(data.events)
    track = data.uavs["uav0"]
    t, xy = track.odom_ns / 1e9, track.position[:, :2]
    paths = data.leader_paths
    assert len(paths) >= 4  # search, orbit, re-plans, fighting, back to observing
    worst, checked = 0.0, 0
    for path, nxt in zip(paths, paths[1:] + [None], strict=True):
        start = path.stamp_ns / 1e9
        if start < times["observation"] - 10.0:
            continue  # the search sweep
        end = t[-1] if nxt is None else nxt.stamp_ns / 1e9
        a, b = path.points[:-1, :2], path.points[1:, :2]
        d = b - a
        for p in xy[(t >= start + PATH_BLEND_S) & (t < end)][::10]:
            u = np.clip(np.sum((p - a) * d, 1) / np.maximum(np.sum(d * d, 1), 1e-12), 0, 1)
            worst = max(worst, float(np.min(np.linalg.norm(a + u[:, None] * d - p, axis=1))))
            checked += 1
    assert checked > 1000
    assert worst < 0.1  # issue 4 asks < 0.5 m


def test_formation_error_within_5_cm_10_s_after_each_reconfiguration(fire_run):
    """Every follower, between 10 s after each reconfiguration (a new formation version in
    the bag) and the next one: the full offset error |d^d - d| of eq (15) (which bounds the
    distance error) stays under 5 cm, through orbit re-plans and the head pass."""
    _, data = fire_run
    stamps, errors = formation_errors(data)
    t = stamps / 1e9
    changes = [
        q.stamp_ns / 1e9
        for p, q in zip(data.plans, data.plans[1:], strict=False)
        if q.version != p.version
    ]
    assert len(changes) >= 3  # in-line, fighting, in-line again
    for start, end in zip(changes, changes[1:] + [t[-1] + 1.0], strict=True):
        window = (t >= start + 10.0) & (t < end)
        assert np.count_nonzero(window) > 300
        for name, err in errors.items():
            assert np.max(err[window]) < 0.05, (name, start)


def test_minimum_separation_from_the_bag(fire_run):
    _, data = fire_run
    assert min_separation(data)["distance_m"] >= 0.5


def test_suppression_slows_the_fire(fire_run):
    result, _ = fire_run
    data = yaml.safe_load(builtin_missions()["fire"].read_text())
    del data["fire"]["fighting"]
    fighting_done = [
        e["stamp_ns"] / 1e9 for e in fire_run[1].events if e["kind"] == "phase.observation"
    ][-1]
    data["duration_s"] = round(fighting_done + 2.0, 1)  # compare just after the head pass
    free = simulate(parse_mission(data, "fire-unfought.yaml"))
    step, free_plan = free.plans[-1]
    fought_plan = dict(result.plans)[step]
    assert polygon_area(fought_plan.front) < 0.97 * polygon_area(free_plan.front)
