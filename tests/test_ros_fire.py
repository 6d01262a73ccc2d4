"""The fire mission through the ROS 2 stack (one process per node, the ground station among
them) equals the in-process run: same odometry to the bit, same messages on every topic."""

import json

import numpy as np

from helpers import max_position_difference, swarm
from swarm_analysis.bagdata import load_run

DURATION_S = "38"  # search, detection (32.8 s), in-line reconfiguration, confirmation (34.4 s)


def test_lockstep_fire_reproduces_in_process_run(tmp_path):
    common = ("--duration", DURATION_S, "--no-progress", "--no-figures")
    swarm("run", "fire", "--out", str(tmp_path / "ros"), *common)
    swarm("sim", "fire", "--out", str(tmp_path / "sim"), *common)
    ros_bag, sim_bag = tmp_path / "ros" / "bag", tmp_path / "sim" / "bag"
    assert max_position_difference(ros_bag, sim_bag) < 1e-9
    ros, sim = load_run(ros_bag), load_run(sim_bag)
    # Every topic carries the same number of messages (diagnostics exist only in ROS runs).
    counts = {k: v for k, v in ros.counts.items() if k != "/diagnostics"}
    assert counts == {k: v for k, v in sim.counts.items() if k != "/diagnostics"}
    assert counts["/swarm/formation"] == 381 and counts["/fire/front"] == 39

    def gcs_events(data):
        return [
            (e["stamp_ns"], e["kind"], e["values"])
            for e in data.events
            if e["source"] == "ground_station"
        ]

    assert gcs_events(ros) == gcs_events(sim)
    kinds = [k for _, k, _ in gcs_events(ros)]
    for kind in ("phase.detection", "phase.confirmation", "fire.confirmed", "phase.observation"):
        assert kind in kinds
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
