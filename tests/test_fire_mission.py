"""The fire mission of appendix B.3 in the in-process simulator: phases, two-sensor
confirmation, the leader on its planned orbit, separation, and suppression that measurably
slows the fire, formation error after each reconfiguration."""

import numpy as np
import pytest
import yaml

from fire_gcs.fire_model import polygon_area
from helpers import swarm
from quad_controller.references import PATH_BLEND_S
from swarm_analysis.bagdata import load_run
from swarm_analysis.figures import (
    FRONT_SNAPSHOTS,
    distance_angle_figure,
    paths_figure,
    phase_starts,
)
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
    assert checked > 500  # samples (every 0.1 s) of observation and fighting checked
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
    """From the start of the fighting phase to the end of the mission the fought fire grows
    measurably less than the same mission's fire left alone, and its head lags behind."""
    result, data = fire_run
    mission = yaml.safe_load(builtin_missions()["fire"].read_text())
    del mission["fire"]["fighting"]
    free = simulate(parse_mission(mission, "fire-unfought.yaml"))
    fighting = phase_times(data.events)["fighting"]
    start, last = int(round(fighting * 100)), result.plans[-1][0]
    fought, left_alone = dict(result.plans), dict(free.plans)
    np.testing.assert_array_equal(fought[start].front, left_alone[start].front)
    grown = polygon_area(fought[last].front) - polygon_area(fought[start].front)
    grown_free = polygon_area(left_alone[last].front) - polygon_area(left_alone[start].front)
    assert grown < 0.8 * grown_free  # measured: 68 m² against 104 m²
    head = np.max(fought[last].front[:, 1])  # the wind blows toward +y
    assert head < np.max(left_alone[last].front[:, 1]) - 1.0  # measured: 2.1 m behind


def test_path_figure_draws_the_bag_data(fire_run):
    """Figure 8: each UAV's plotted top-view track is its odometry; the fronts drawn are fronts
    of the bag, the last one included."""
    _, data = fire_run
    fig = paths_figure(data)
    top = fig.axes[0]
    lines = {line.get_label(): line for line in top.lines}
    for name in data.uav_names:
        np.testing.assert_array_equal(lines[name].get_xydata(), data.uavs[name].position[:, :2])
    fronts = [line for label, line in lines.items() if label.startswith("fire front")]
    assert len(fronts) == FRONT_SNAPSHOTS
    np.testing.assert_allclose(fronts[-1].get_xydata()[:-1], data.fronts[-1][1])
    # One phase marker per distinct phase start, on the leader's track.
    markers = [line for line in top.lines if line.get_marker() == "^"]
    assert len(markers) == len(phase_starts(data)) >= 4
    assert top.get_title() == "Paths over the fire front (top view; ▲ phase starts)"


def test_distance_angle_figure_matches_an_independent_computation(fire_run):
    """Figure 9: uav1's plotted distance and angle to uav0 equal eq (14) computed here from
    the raw odometry, while uav0 is its parent."""
    _, data = fire_run
    fig = distance_angle_figure(data)
    dist = {line.get_label(): line for line in fig.axes[0].lines}
    ang = {line.get_label(): line for line in fig.axes[1].lines}
    t_plot, d_plot = dist["uav1 d"].get_xydata().T
    _, a_plot = ang["uav1 α"].get_xydata().T
    lead, follower = data.uavs["uav0"], data.uavs["uav1"]
    checked = 0
    for k in range(0, len(t_plot), 997):
        stamp = int(round(t_plot[k] * 1e9)) + int(lead.odom_ns[0])
        i, j = np.searchsorted(lead.odom_ns, stamp), np.searchsorted(follower.odom_ns, stamp)
        rel = follower.position[j, :2] - lead.position[i, :2]
        x, y, z, w = lead.orientation[i]
        yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        ahead = np.cos(yaw) * rel[0] + np.sin(yaw) * rel[1]
        left = -np.sin(yaw) * rel[0] + np.cos(yaw) * rel[1]
        assert d_plot[k] == pytest.approx(np.hypot(*rel), abs=1e-9)
        assert a_plot[k] == pytest.approx(np.degrees(np.arctan2(left, ahead)) % 360, abs=1e-6)
        checked += 1
    assert checked >= 15
    # 10 s after each reconfiguration the follower sits on its desired distance and angle.
    d_want = dist["uav1 d desired"].get_xydata()[:, 1]
    a_want = ang["uav1 α desired"].get_xydata()[:, 1]
    t0 = int(lead.odom_ns[0])
    changes = [
        (q.stamp_ns - t0) / 1e9
        for p, q in zip(data.plans, data.plans[1:], strict=False)
        if q.version != p.version
    ]
    settled = np.zeros(len(t_plot), dtype=bool)
    for start, end in zip(changes, changes[1:] + [np.inf], strict=True):
        settled |= (t_plot >= start + 10.0) & (t_plot < end)
    assert np.count_nonzero(settled) > 10000
    assert np.max(np.abs(d_plot[settled] - d_want[settled])) < 0.05
    assert np.max(np.abs(a_plot[settled] - a_want[settled])) < 1.0  # degrees


def test_swarm_plot_writes_the_figures_of_a_bag(fire_run, tmp_path):
    import matplotlib.image

    _, data = fire_run
    proc = swarm("plot", str(data.bag_dir), "--out", str(tmp_path / "figs"), timeout=120)
    written = sorted(p.name for p in (tmp_path / "figs").glob("*.png"))
    assert written == [
        "commands.png",
        "formation_distance_angle.png",
        "formation_errors.png",
        "paths.png",
        "tracking.png",
    ]
    assert "paths.png" in proc.stdout
    for name in written:
        image = matplotlib.image.imread(tmp_path / "figs" / name)
        assert image.shape[0] > 500 and image.shape[1] > 1000
        assert image.std() > 0.05  # not a blank canvas
