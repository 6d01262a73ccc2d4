"""The ROS 2 stack on wall-clock timers: a realtime hover takes off and holds. It holds the
machine alone while it flies (``helpers.machine``) and runs first in the suite."""

import json

import numpy as np
import pytest

from helpers import assert_stopped_cleanly, swarm
from swarm_analysis.bagdata import load_run
from swarm_analysis.metrics import command_latency_ms


def test_realtime_hover_takes_off_and_holds(tmp_path):
    swarm(
        "run",
        "hover",
        "--duration",
        "8",
        "--realtime",
        "--out",
        str(tmp_path / "rt"),
        "--no-figures",
    )
    track = load_run(tmp_path / "rt" / "bag").uavs["uav0"]
    span = (track.odom_ns[-1] - track.odom_ns[0]) / 1e9
    assert span == pytest.approx(8.0, abs=0.5)
    # 100 Hz on wall-clock timers; the count depends on load (deadline misses are benchmarked,
    # not tested): at least half the nominal samples, and physics kept up with the wall clock.
    assert len(track.odom_ns) >= 0.5 * 100 * span
    assert abs(track.position[-1, 2] - 2.0) < 0.05
    summary = json.loads((tmp_path / "rt" / "summary.json").read_text())
    assert_stopped_cleanly(summary)
    assert summary["metrics"]["kernels_compiled_after_ready"] == {}
    # The bag's publish times are the DDS source timestamps: each command was sent after the
    # odometry it answers, and no later than the control period on most samples (the benchmark
    # measures the tail).
    latency = command_latency_ms(track)
    assert latency is not None and len(latency) >= 0.5 * len(track.odom_ns)
    assert latency.min() > 0.0 and np.median(latency) < 10.0
    assert np.all(track.odom_sent_ns >= track.odom_ns)
