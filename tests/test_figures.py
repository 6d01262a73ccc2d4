"""The figures of a run read back from the matplotlib objects, each series checked against a
computation done here from the raw bag data: the formation error components of eq (15)
(Figures 6(b), 7(b), 8(b)), the tracking figure (Figure 5), the commands figure, the marks of
phases, formation changes and faults, and the PNG files written for each kind of mission."""

import dataclasses

import matplotlib.image
import matplotlib.pyplot as plt
import numpy as np
import pytest

from swarm_analysis.bagdata import load_run
from swarm_analysis.figures import (
    commands_figure,
    formation_error_figure,
    tracking_figure,
    write_figures,
)
from swarm_analysis.formation import formation_error_components, formation_errors
from swarm_bringup.mission import load_mission
from swarm_bringup.simulator import simulate, write_run_bag


def _run(tmp_path_factory, mission: str, duration_s: float):
    result = simulate(load_mission(mission).with_duration(duration_s))
    return load_run(write_run_bag(result, tmp_path_factory.mktemp(mission) / "bag"))


@pytest.fixture(scope="module")
def diamond(tmp_path_factory):
    return _run(tmp_path_factory, "diamond", 30.0)


@pytest.fixture(scope="module")
def single(tmp_path_factory):
    return _run(tmp_path_factory, "ellipse", 20.0)


@pytest.fixture(scope="module")
def partial_fault(tmp_path_factory):
    return _run(tmp_path_factory, "diamond-partial-fault", 30.0)


@pytest.fixture(scope="module")
def fire(tmp_path_factory):
    """The fire mission up to just after the fire is found and confirmed (phase changes and
    the first reconfiguration)."""
    return _run(tmp_path_factory, "fire", 42.0)


@pytest.fixture(scope="module")
def triangle_ll(tmp_path_factory):
    return _run(tmp_path_factory, "triangle-ll", 15.0)


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def start_ns(data) -> int:
    return min(int(t.odom_ns[0]) for t in data.uavs.values())


def lines_by_label(ax) -> dict:
    return {line.get_label(): line for line in ax.lines}


def mark_times(ax) -> list[float]:
    return sorted(
        float(line.get_xdata()[0]) for line in ax.lines if line.get_label().startswith("_mark")
    )


def plan_at(data, stamp_ns: int):
    """The latest plan stamped before ``stamp_ns`` (the first plan before the first tick)."""
    before = [p for p in data.plans if p.stamp_ns < stamp_ns]
    return before[-1] if before else data.plans[0]


def yaw_of(q) -> float:
    x, y, z, w = q
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def sample(track, stamp_ns: int) -> int:
    k = int(np.searchsorted(track.odom_ns, stamp_ns))
    assert track.odom_ns[k] == stamp_ns
    return k


def eq15(data, follower: str, stamp_ns: int) -> np.ndarray | None:
    """``d^d - d`` of an l-ψ follower at a stamp, from the two UAVs' odometry and the slots of
    the plan in force; None when it has not exactly one parent then."""
    names = data.uav_names
    plan = plan_at(data, stamp_ns)
    m = names.index(follower)
    parents = np.flatnonzero(plan.graph[:, m])
    if len(parents) != 1:
        return None
    parent = names[parents[0]]
    f, p = data.uavs[follower], data.uavs[parent]
    i, j = sample(f, stamp_ns), sample(p, stamp_ns)
    rel = f.position[i] - p.position[j]
    psi = yaw_of(p.orientation[j])
    d = np.array(
        [
            np.cos(psi) * rel[0] + np.sin(psi) * rel[1],
            -np.sin(psi) * rel[0] + np.cos(psi) * rel[1],
            rel[2],
        ]
    )
    return (plan.slots[m] - plan.slots[parents[0]]) - d


def assert_png(path):
    assert path.exists() and path.stat().st_size > 0
    image = matplotlib.image.imread(path)
    assert image.shape[0] > 300 and image.shape[1] > 1000
    assert image.std() > 0.05  # not a blank canvas


def test_formation_error_lines_are_eq15_from_the_odometry(diamond):
    """Figure 6(b): each follower's plotted x, y, z errors equal d^d - d computed here from its
    and the leader's odometry (rotated into the leader's yaw) and the plan's slots, and they
    converge to zero."""
    data = diamond
    fig = formation_error_figure(data)
    axes = fig.axes[:3]
    assert [ax.get_ylabel()[:5] for ax in axes] == ["$e_x$", "$e_y$", "$e_z$"]
    t0 = start_ns(data)
    for follower in ("uav1", "uav2", "uav3"):
        plotted = [lines_by_label(ax)[follower].get_xydata() for ax in axes]
        t = plotted[0][:, 0]
        for xy in plotted[1:]:
            np.testing.assert_array_equal(xy[:, 0], t)
        checked = 0
        for k in range(0, len(t), 97):
            stamp = int(round(t[k] * 1e9)) + t0
            want = eq15(data, follower, stamp)
            got = [xy[k, 1] for xy in plotted]
            np.testing.assert_allclose(got, want, atol=1e-9, rtol=0)
            checked += 1
        assert checked >= 25
        settled = t >= 15.0
        assert np.count_nonzero(settled) > 1000
        for xy in plotted:
            assert np.max(np.abs(xy[settled, 1])) < 0.05, follower
    # The initial offsets are large (the followers start far from their slots).
    assert np.max(np.abs(lines_by_label(axes[1])["uav3"].get_ydata()[:10])) > 1.0


def test_formation_errors_are_the_norm_of_the_components(diamond):
    stamps, comps = formation_error_components(diamond)
    stamps2, norms = formation_errors(diamond)
    np.testing.assert_array_equal(stamps, stamps2)
    assert set(comps) == set(norms) == {"uav1", "uav2", "uav3"}
    for name, c in comps.items():
        assert c.shape == (len(stamps), 3)
        np.testing.assert_allclose(norms[name], np.linalg.norm(c, axis=1), rtol=1e-12, atol=0)


def test_formation_error_marks_the_fault_and_bounds_the_limits(partial_fault):
    """Figure 7(b) with a fault: one labelled mark at the injected fault's time on every panel;
    the errors stay small through it."""
    data = partial_fault
    fig = formation_error_figure(data)
    t0 = start_ns(data)
    injected = [(e["stamp_ns"] - t0) / 1e9 for e in data.events if e["kind"] == "fault.injected"]
    assert injected == [pytest.approx(20.0)]
    for ax in fig.axes[:3]:
        assert mark_times(ax) == pytest.approx(injected, abs=1e-9)
    labels = [text.get_text() for text in fig.axes[0].texts]
    assert any("uav2" in s and "rotor 3" in s for s in labels)
    for ax in fig.axes[:3]:
        t, e = lines_by_label(ax)["uav2"].get_xydata().T
        assert np.max(np.abs(e[t >= 20.0])) < 0.2  # degraded, still in formation


def test_formation_error_marks_phases_and_reconfigurations(fire):
    """Figure 8(b): the marks fall at the phase starts and at the plan version changes of the
    bag (marks within the merge distance share a line at the earliest time)."""
    data = fire
    fig = formation_error_figure(data)
    t0 = start_ns(data)
    phases = sorted(
        {(e["stamp_ns"] - t0) / 1e9 for e in data.events if e["kind"].startswith("phase.")}
    )
    changes = [
        (q.stamp_ns - t0) / 1e9
        for p, q in zip(data.plans, data.plans[1:], strict=False)
        if q.version != p.version
    ]
    assert len(phases) >= 2 and len(changes) >= 1  # found, confirmed, reconfigured
    span = (data.uavs["uav0"].odom_ns[-1] - t0) / 1e9
    merge = max(1.0, 0.015 * span)
    for ax in fig.axes[:3]:
        marks = mark_times(ax)
        assert marks
        for when in phases + changes:
            # on a line at its time, or merged into the line just before it
            assert any(0.0 <= when - m < merge for m in marks), when
        for m in marks:
            assert any(abs(m - w) < 1e-9 for w in phases + changes), m
    text = "\n".join(t.get_text() for t in fig.axes[0].texts)
    assert "detection" in text and "confirmation" in text
    assert f"formation v{data.plans[-1].version}" in text
    # The followers' errors, on both panels, come back to zero after the reconfiguration.
    for ax in fig.axes[:2]:
        for name in ("uav1", "uav2"):
            t, e = lines_by_label(ax)[name].get_xydata().T
            window = (t > 25.0) & (t < changes[0] - 0.5)
            assert np.count_nonzero(window) > 100 and np.max(np.abs(e[window])) < 0.05


def test_ll_follower_distance_errors_in_a_fourth_panel(triangle_ll):
    """The l-l follower (two parents) has no x/y/z lines; its two distance errors
    d^d - |p_F - p_parent| (horizontal, d^d from the slots) are in a fourth panel."""
    data = triangle_ll
    fig = formation_error_figure(data)
    panels = [ax for ax in fig.axes if ax.get_xlabel() or ax.get_ylabel()]
    assert len(panels) == 4
    assert "uav2" not in lines_by_label(panels[0]) and "uav1" in lines_by_label(panels[0])
    ll = lines_by_label(panels[3])
    assert set(ll) >= {"uav2 to uav0", "uav2 to uav1"}
    t0 = start_ns(data)
    names = data.uav_names
    for parent in ("uav0", "uav1"):
        t, e = ll[f"uav2 to {parent}"].get_xydata().T
        for k in range(0, len(t), 53):
            stamp = int(round(t[k] * 1e9)) + t0
            plan = plan_at(data, stamp)
            m, p = names.index("uav2"), names.index(parent)
            want = np.hypot(*(plan.slots[m, :2] - plan.slots[p, :2]))
            f, q = data.uavs["uav2"], data.uavs[parent]
            have = np.hypot(*(f.position[sample(f, stamp), :2] - q.position[sample(q, stamp), :2]))
            assert e[k] == pytest.approx(want - have, abs=1e-9)


def test_a_falling_follower_does_not_set_the_limits(diamond):
    """After a follower leaves the team (here: a made-up termination at 25 s and a fall of
    40 m), its curve is drawn but the y limits stay those of the flying team."""
    data = diamond
    t0 = start_ns(data)
    track = data.uavs["uav3"]
    after = track.odom_ns - t0 >= 25e9
    fallen = track.position.copy()
    fallen[after, 2] -= np.linspace(0.0, 40.0, np.count_nonzero(after))
    falling = dataclasses.replace(
        data,
        uavs={**data.uavs, "uav3": dataclasses.replace(track, position=fallen)},
        events=[
            *data.events,
            {
                "stamp_ns": t0 + 25_000_000_000,
                "kind": "fault.terminated",
                "values": {"uav": "uav3"},
            },
        ],
        cache={},
    )
    fig = formation_error_figure(falling)
    z_ax = fig.axes[2]
    t, e = lines_by_label(z_ax)["uav3"].get_xydata().T
    assert np.max(e) > 30.0  # the fall is plotted ...
    lo, hi = z_ax.get_ylim()
    assert hi < 5.0 and lo > -5.0  # ... but does not squash the others
    before = t < 25.0
    assert hi >= np.max(e[before]) and lo <= np.min(e[before])


def test_tracking_figure_single_uav(single, tmp_path):
    """Figure 5: the reference drawn is the setpoints, the actual path the odometry, the error
    |p - p_r| at common stamps and the altitude against z_r; the error settles."""
    data = single
    fig = tracking_figure(data, tmp_path / "tracking.png")
    assert_png(tmp_path / "tracking.png")
    track = data.uavs["uav0"]
    top, err_ax, alt_ax = fig.axes[:3]
    top_lines = lines_by_label(top)
    np.testing.assert_array_equal(
        top_lines["uav0 reference"].get_xydata(), track.setpoint_position[:, :2]
    )
    np.testing.assert_array_equal(top_lines["uav0 actual"].get_xydata(), track.position[:, :2])
    t0 = start_ns(data)
    t, err = lines_by_label(err_ax)["uav0 |p - p_r|"].get_xydata().T
    assert err_ax.get_yscale() == "log"
    common = np.intersect1d(track.odom_ns, track.setpoint_ns)
    assert len(t) == len(common) > 1500
    for k in range(0, len(t), 41):
        stamp = int(round(t[k] * 1e9)) + t0
        i = int(np.searchsorted(track.odom_ns, stamp))
        j = int(np.searchsorted(track.setpoint_ns, stamp))
        assert track.odom_ns[i] == stamp == track.setpoint_ns[j]
        want = np.linalg.norm(track.position[i] - track.setpoint_position[j])
        assert err[k] == pytest.approx(want, rel=1e-12, abs=1e-15)
    assert err[0] > 1.0  # starts on the ground, away from the curve
    assert np.max(err[t >= 10.0]) < 0.05  # then tracks it
    alt = lines_by_label(alt_ax)
    np.testing.assert_array_equal(alt["uav0 z"].get_ydata(), track.position[:, 2])
    np.testing.assert_array_equal(alt["uav0 $z_r$"].get_ydata(), track.setpoint_position[:, 2])
    np.testing.assert_allclose(alt["uav0 $z_r$"].get_xdata(), (track.setpoint_ns - t0) / 1e9)


def test_paths_figure_without_a_fire_names_no_fire(diamond):
    """A mission without a fire or phases: no fronts drawn, and the title says paths only."""
    from swarm_analysis.figures import paths_figure

    top = paths_figure(diamond).axes[0]
    assert not [line for line in top.lines if line.get_label().startswith("fire front")]
    assert top.get_title() == "Paths (top view)"


def test_tracking_figure_of_a_formation_shows_the_leader_only(diamond):
    fig = tracking_figure(diamond)
    labels = {line.get_label() for ax in fig.axes for line in ax.lines}
    assert "uav0 reference" in labels and "uav0 |p - p_r|" in labels
    assert not any(label.startswith(("uav1", "uav2", "uav3")) for label in labels)


def test_commands_figure_lines_are_the_commands(partial_fault):
    """Each UAV's thrust line is cmd[:, 0] and its torque lines cmd[:, 1:4] against the command
    stamps; the fault is marked on every panel."""
    data = partial_fault
    fig = commands_figure(data)
    lines = {line.get_label(): line for ax in fig.axes for line in ax.lines}
    t0 = start_ns(data)
    for name in data.uav_names:
        track = data.uavs[name]
        t = (track.cmd_ns - t0) / 1e9
        thrust = lines[f"{name} U1 thrust"]
        np.testing.assert_array_equal(thrust.get_ydata(), track.cmd[:, 0])
        np.testing.assert_allclose(thrust.get_xdata(), t)
        for k, torque in enumerate(("U2 roll", "U3 pitch", "U4 yaw")):
            np.testing.assert_array_equal(
                lines[f"{name} {torque}"].get_ydata(), track.cmd[:, k + 1]
            )
    panels = [ax for ax in fig.axes if ax.get_ylabel()]
    assert len(panels) == 2 * len(data.uav_names)
    for ax in panels:
        assert mark_times(ax) == pytest.approx([20.0], abs=1e-9)
    # uav2 compensates its weak rotor 3: its roll torque after the fault is far from zero and
    # inside the panel's limits.
    t, roll = lines["uav2 U2 roll"].get_xydata().T
    late = roll[t > 25.0]
    ax = next(a for a in panels if lines["uav2 U2 roll"] in a.lines)
    lo, hi = ax.get_ylim()
    assert np.min(np.abs(late)) > 0.1 and lo <= late.min() and late.max() <= hi


@pytest.mark.parametrize(
    "run, expected",
    [
        ("single", ["commands.png", "paths.png", "tracking.png"]),
        (
            "diamond",
            [
                "commands.png",
                "formation_distance_angle.png",
                "formation_errors.png",
                "paths.png",
                "tracking.png",
            ],
        ),
        (
            "partial_fault",
            [
                "commands.png",
                "faults.png",
                "formation_distance_angle.png",
                "formation_errors.png",
                "paths.png",
                "tracking.png",
            ],
        ),
    ],
)
def test_write_figures_writes_every_figure_that_applies(run, expected, request, tmp_path):
    data = request.getfixturevalue(run)
    written = write_figures(data, tmp_path / "figs")
    assert sorted(p.name for p in written) == expected
    assert sorted(p.name for p in (tmp_path / "figs").glob("*.png")) == expected
    for path in written:
        assert_png(path)
