"""The diamond of appendix B.2 through the ROS 2 stack equals the in-process run, even with its
formation planner killed on the way (the orchestrator starts it again, and the restart recovers
its state from the topics)."""

import json
import signal

import numpy as np

from helpers import (
    assert_stopped_cleanly,
    machine,
    max_position_difference,
    signal_when_recorded,
    start_run,
    swarm,
)
from swarm_analysis.bagdata import load_run


def test_lockstep_diamond_gust_reproduces_in_process_run_through_a_planner_restart(tmp_path):
    # 28 s: take-off, formation, the gust at 20-22 s and the recovery (4.1 s).
    common = ("--duration", "28", "--no-progress", "--no-figures")
    out = tmp_path / "ros"
    with machine():
        proc = start_run(out, "diamond-gust", *common)
        # ~80 kB per simulated second: the planner dies at about 5 s.
        info = signal_when_recorded(out, "planner", 400_000, proc)
        _, err = proc.communicate(timeout=900)
    assert proc.returncode == 0, err
    swarm("sim", "diamond-gust", "--out", str(tmp_path / "sim"), *common)
    assert max_position_difference(out / "bag", tmp_path / "sim" / "bag") < 1e-9

    summary = json.loads((out / "summary.json").read_text())
    assert summary["processes"] == 15
    assert summary["metrics"]["passed"], summary["metrics"]["checks"]
    assert summary["metrics"]["min_separation"]["distance_m"] >= 0.5
    assert summary["failure"] is None and summary["lost_uavs"] == {}, err
    (respawn,) = summary["respawns"]
    assert respawn["process"] == "planner" and respawn["exit_code"] == -signal.SIGKILL
    assert 2.0 < respawn["t_s"] < 30.0
    assert "process planner exited with code -9 at t = " in err and "started again (1 of 3)" in err
    assert summary["exit_codes"]["planner"] == 0  # the restart stopped cleanly at the end
    # the others too, or after their files were closed (the teardown watchdog, with a note: a
    # controller's rclpy logging teardown once hung 4 s on a loaded host)
    assert_stopped_cleanly(summary, other_notes=1)
    assert (out / "logs" / "planner.1.log").is_file()
    restarted = json.loads((out / "processes.json").read_text())["processes"]["planner"]
    assert restarted != info["processes"]["planner"]

    ros = load_run(out / "bag")
    # One plan per planner tick (10 Hz over 28 s, ticks 0..280); a tick both planners
    # published carries the same plan.
    assert sorted({p.stamp_ns for p in ros.plans}) == [k * 100_000_000 for k in range(281)]
    by_tick = {}
    for plan in ros.plans:
        first = by_tick.setdefault(plan.stamp_ns, plan)
        assert plan.version == first.version and np.array_equal(plan.graph, first.graph)
        assert np.array_equal(plan.slots, first.slots)
    # The restart repeats its predecessor's last second of plans (a SIGKILLed planner's last
    # plans once reached the followers and not the recorder: 4 ticks were missing).
    repeats = len(ros.plans) - len(by_tick)
    assert 1 <= repeats <= 11
    # Reading the writers' older history is not garbage: nothing rejected anywhere.
    assert all(v == 0 for v in summary["metrics"]["rejected_inputs"].values())
    (recovered,) = [e for e in ros.events if e["kind"] == "plan.recovered"]
    # It publishes from the clock's step it has heard when its first tick runs: never after
    # the death (no tick skipped), earlier when the clock's history reached it after the
    # odometry's (then it republishes plans its predecessor sent, equal as checked above).
    assert 0.0 < recovered["stamp_ns"] / 1e9 <= respawn["t_s"] + 0.6
