"""The fire mission through the ROS 2 stack (one process per node, the ground station among
them) equals the in-process run: same odometry, same messages on every topic. The run loses its
leader early in the observation phase, so the on-board fault handling, the supervisor's leader
promotion and a follower's FormationNode taking over the ground station's path are all
exercised through ROS; and again with the ground station killed and started again on the way."""

import json
import signal

import numpy as np

from helpers import (
    FIRE_LEADER_FAULT_EARLY,
    FIRE_LEADER_FAULT_EARLY_S,
    assert_stopped_cleanly,
    events_of,
    machine,
    max_position_difference,
    signal_when_recorded,
    start_run,
    swarm,
)
from swarm_analysis.bagdata import load_run
from swarm_bringup.node_process import GROUND_STATION_CHECKPOINT

DURATION_S = str(FIRE_LEADER_FAULT_EARLY_S)


def test_lockstep_fire_reproduces_in_process_run(tmp_path):
    mission = tmp_path / "fire-leader-fault-early.yaml"
    mission.write_text(FIRE_LEADER_FAULT_EARLY)
    common = ("--duration", DURATION_S, "--no-progress", "--no-figures")
    swarm("run", str(mission), "--out", str(tmp_path / "ros"), *common)
    swarm("sim", str(mission), "--out", str(tmp_path / "sim"), *common)
    ros_bag, sim_bag = tmp_path / "ros" / "bag", tmp_path / "sim" / "bag"
    assert max_position_difference(ros_bag, sim_bag) < 1e-9
    ros, sim = load_run(ros_bag), load_run(sim_bag)
    # Every topic carries the same number of messages (diagnostics exist only in ROS runs).
    counts = {k: v for k, v in ros.counts.items() if k != "/diagnostics"}
    assert counts == {k: v for k, v in sim.counts.items() if k != "/diagnostics"}
    assert counts["/swarm/formation"] == 401 and counts["/fire/front"] == 41  # 10 Hz, 1 Hz
    assert counts["/uav1/fault"] == counts["/uav1/health"] == 401

    def stack_events(data):
        return sorted(
            (e["stamp_ns"], e["kind"], e["source"], tuple(sorted(e["values"].items())))
            for e in data.events
            if not e["kind"].startswith("run.")
        )

    assert stack_events(ros) == stack_events(sim)
    kinds = [k for _, k, _, _ in stack_events(ros)]
    for kind in (
        "phase.detection",
        "phase.confirmation",
        "fire.confirmed",
        "phase.observation",
        "fault.injected",
        "fault.detected",
        "ftcc.lost",
        "ftcc.leader",
        "ftcc.reform",
    ):
        assert kind in kinds
    # The plans after the take-over name uav1 the leader and uav0 out of the team.
    late = [p for p in ros.plans if p.stamp_ns > 34_300_000_000]
    assert late and all(p.leader == 1 and not p.active[0] for p in late)
    np.testing.assert_array_equal(ros.faults["uav0"].gamma, sim.faults["uav0"].gamma)
    # The leader's paths and the fire fronts are the same messages.
    assert len(ros.leader_paths) == len(sim.leader_paths) >= 2
    for a, b in zip(ros.leader_paths, sim.leader_paths, strict=True):
        assert a.stamp_ns == b.stamp_ns
        np.testing.assert_array_equal(a.times_s, b.times_s)
        np.testing.assert_array_equal(a.points, b.points)
    for (ta, fa), (tb, fb) in zip(ros.fronts, sim.fronts, strict=True):
        assert ta == tb
        np.testing.assert_array_equal(fa, fb)
    assert len(ros.detections) == len(sim.detections) > 0
    summary = json.loads((tmp_path / "ros" / "summary.json").read_text())
    assert summary["processes"] == 12  # clock, recorder, ground station, 3 nodes per UAV
    assert summary["metrics"]["passed"], summary["metrics"]["checks"]
    assert all(v == 0 for v in summary["metrics"]["rejected_inputs"].values())
    # Every node built its kernels before it said ready: no step waited for the compiler.
    assert summary["metrics"]["kernels_compiled_after_ready"] == {}
    assert_stopped_cleanly(summary)


def test_lockstep_fire_goes_on_through_a_ground_station_restart(tmp_path):
    """The ground station SIGKILLed in the observation phase: the orchestrator starts it
    again, the restart loads its saved state, re-runs the ticks since from the odometry
    history, and the mission is the in-process one: same flight to 1e-9 m, the same events
    (the orbit plan and the leader's take-over come after the restart), the same fronts,
    paths and plans, every tick's plan in the bag."""
    mission = tmp_path / "fire-leader-fault-early.yaml"
    mission.write_text(FIRE_LEADER_FAULT_EARLY)
    common = ("--duration", DURATION_S, "--no-progress", "--no-figures")
    out = tmp_path / "ros"
    with machine():
        proc = start_run(out, str(mission), *common)
        # about 90 kB per simulated second: the ground station dies at about 28 s
        info = signal_when_recorded(out, "planner", 2_500_000, proc)
        _, err = proc.communicate(timeout=900)
    assert proc.returncode == 0, err
    swarm("sim", str(mission), "--out", str(tmp_path / "sim"), *common)
    assert max_position_difference(out / "bag", tmp_path / "sim" / "bag") < 1e-9
    summary = json.loads((out / "summary.json").read_text())
    (respawn,) = summary["respawns"]
    assert respawn["process"] == "planner" and respawn["exit_code"] == -signal.SIGKILL
    assert 23.9 < respawn["t_s"] < 32.4, respawn  # observing, before the orbit plan
    assert "started again (1 of 3)" in err
    restarted = json.loads((out / "processes.json").read_text())["processes"]["planner"]
    assert restarted != info["processes"]["planner"]
    assert_stopped_cleanly(summary, other_notes=1)  # the restart's note
    assert not list(out.glob(GROUND_STATION_CHECKPOINT + "*"))  # removed at the end
    assert all(v == 0 for v in summary["metrics"]["rejected_inputs"].values())
    ros, sim = load_run(out / "bag"), load_run(tmp_path / "sim" / "bag")

    def stack_events(data):
        return sorted(
            (e["stamp_ns"], e["kind"], e["source"], tuple(sorted(e["values"].items())))
            for e in data.events
            if not e["kind"].startswith("run.") and e["kind"] != "plan.recovered"
        )

    assert stack_events(ros) == stack_events(sim)
    (recovered,) = events_of(ros, "plan.recovered")
    assert recovered["stamp_ns"] / 1e9 <= respawn["t_s"] + 0.6
    # Each tick's messages once, as in-process, and again for the last second the restart
    # repeats (at most 11 ticks).
    by_tick = {}
    for plan in ros.plans:
        first = by_tick.setdefault(plan.stamp_ns, plan)
        assert plan.version == first.version and np.array_equal(plan.slots, first.slots)
        assert plan.leader_path_stamp_ns == first.leader_path_stamp_ns
    assert sorted(by_tick) == sorted(p.stamp_ns for p in sim.plans)
    assert 1 <= len(ros.plans) - len(by_tick) <= 11
    fronts = dict(ros.fronts)
    assert sorted(fronts) == [t for t, _ in sim.fronts]
    for t, front in sim.fronts:
        np.testing.assert_array_equal(fronts[t], front)
    paths = {p.stamp_ns: p for p in ros.leader_paths}
    assert sorted(paths) == [p.stamp_ns for p in sim.leader_paths]
    for p in sim.leader_paths:
        np.testing.assert_array_equal(paths[p.stamp_ns].points, p.points)
