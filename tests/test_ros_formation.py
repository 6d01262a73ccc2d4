"""The diamond of appendix B.2 through the ROS 2 stack equals the in-process run."""

import json

from helpers import max_position_difference, swarm
from swarm_analysis.bagdata import load_run


def test_lockstep_diamond_gust_reproduces_in_process_run(tmp_path):
    # 36 s: take-off, formation, the gust at 20-22 s and the 10 s recovery it is checked for.
    common = ("--duration", "36", "--no-progress", "--no-figures")
    swarm("run", "diamond-gust", "--out", str(tmp_path / "ros"), *common)
    swarm("sim", "diamond-gust", "--out", str(tmp_path / "sim"), *common)
    assert max_position_difference(tmp_path / "ros" / "bag", tmp_path / "sim" / "bag") < 1e-9
    ros = load_run(tmp_path / "ros" / "bag")
    assert len(ros.plans) == 361  # one plan per planner tick (10 Hz over 36 s, ticks 0..360)
    summary = json.loads((tmp_path / "ros" / "summary.json").read_text())
    assert summary["processes"] == 15
    assert summary["metrics"]["passed"], summary["metrics"]["checks"]
    assert summary["metrics"]["min_separation"]["distance_m"] >= 0.5
