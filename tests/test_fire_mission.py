"""The fire mission of appendix B.3 in the in-process simulator: phases, two-sensor
confirmation, the leader on its planned orbit, separation, and suppression that measurably
slows the fire. (Formation error after each reconfiguration is not yet within 5 cm in the
orbit's tight turns: see the notes of issue 4.)"""

import numpy as np
import pytest
import yaml

from fire_gcs.fire_model import polygon_area
from swarm_analysis.bagdata import load_run
from swarm_analysis.formation import min_separation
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
    result, data = fire_run
    times = phase_times(data.events)
    t = result.time_s
    leader = result.odom_position[:, 0, :2]
    worst = 0.0
    plans = [(step / 100, plan.path) for step, plan in result.plans if plan.path is not None]
    for (start, path), (next_start, _) in zip(plans[:-1], plans[1:], strict=True):
        if not times["observation"] <= start < times["fighting"]:
            continue
        _, path_t, path_p, _ = path
        seg_a, seg_b = path_p[1:-1, :2], path_p[2:, :2]  # the orbit (after the join)
        # From 2 s after joining the orbit until the next plan (or the fighting phase).
        end = min(path_t[-1], next_start, times["fighting"])
        window = (t >= path_t[1] + 2.0) & (t < end)
        for p in leader[window][::10]:
            d = seg_b - seg_a
            u = np.clip(np.sum((p - seg_a) * d, 1) / np.maximum(np.sum(d * d, 1), 1e-12), 0, 1)
            worst = max(worst, float(np.min(np.linalg.norm(seg_a + u[:, None] * d - p, axis=1))))
    assert 0.0 < worst < 0.5


def test_minimum_separation_from_the_bag(fire_run):
    _, data = fire_run
    assert min_separation(data)["distance_m"] >= 0.5


def test_suppression_slows_the_fire(fire_run):
    result, _ = fire_run
    data = yaml.safe_load(builtin_missions()["fire"].read_text())
    del data["fire"]["fighting"]
    data["duration_s"] = 140.0  # fighting runs 94-134 s; compare just after it
    free = simulate(parse_mission(data, "fire-unfought.yaml"))
    step, free_plan = free.plans[-1]
    fought_plan = dict(result.plans)[step]
    assert polygon_area(fought_plan.front) < 0.97 * polygon_area(free_plan.front)
