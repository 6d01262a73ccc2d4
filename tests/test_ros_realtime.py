"""The ROS 2 stack on wall-clock timers: a realtime hover takes off and holds; a realtime team
goes on without a follower whose process is killed. Each run holds the machine alone while it
flies (``helpers.machine``); the module runs first in the suite."""

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from helpers import (
    assert_lost,
    assert_stopped_cleanly,
    events_of,
    machine,
    signal_when_recorded,
    start_run,
    swarm,
)
from swarm_analysis.bagdata import load_run
from swarm_analysis.metrics import command_latency_ms
from swarm_bringup.mission import builtin_missions

DIAMOND = yaml.safe_load(builtin_missions()["diamond"].read_text())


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


def _pair_mission(path: Path) -> Path:
    """The diamond's leader and one follower (realtime on 2 cores keeps up with two UAVs)."""
    mission = dict(DIAMOND, name="pair", duration_s=10.0, uavs=DIAMOND["uavs"][:2])
    first = dict(DIAMOND["formation"]["schedule"][0])
    first["followers"] = {"uav1": first["followers"]["uav1"]}
    mission["formation"] = dict(DIAMOND["formation"], schedule=[first])
    path.write_text(yaml.safe_dump(mission))
    return path


def test_killing_a_follower_in_realtime_is_declared_at_once(tmp_path):
    mission = _pair_mission(tmp_path / "pair.yaml")
    out = tmp_path / "run"
    with machine(exclusive=True):
        proc = start_run(out, str(mission), "--realtime")
        info = signal_when_recorded(out, "uav1/controller", 150_000, proc)
        _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    summary = assert_lost(out, err, {"uav1": "uav1/controller"}, info)
    assert summary["lost_uavs"]["uav1"]["declared_by"] == "swarm_orchestrator"

    data = load_run(out / "bag")
    follower, leader = data.uavs["uav1"], data.uavs["uav0"]
    (lost,) = events_of(data, "uav.lost")  # the clock's liveliness watch did not repeat it
    assert lost["values"]["uav"] == "uav1" and lost["source"] == "swarm_orchestrator"
    # The orchestrator sees the exit within its 50 ms poll: the loss is declared at once.
    assert 0.0 <= (lost["stamp_ns"] - int(follower.cmd_ns[-1])) / 1e9 <= 0.3
    (ftcc_lost,) = events_of(data, "ftcc.lost")
    assert ftcc_lost["values"]["uav"] == "uav1"
    assert 0.0 <= (ftcc_lost["stamp_ns"] - lost["stamp_ns"]) / 1e9 <= 0.3
    # The leader flew the mission to its end, alone.
    assert (leader.odom_ns[-1] - data.start_ns) / 1e9 > 9.0
    assert data.plans[-1].active.tolist() == [True, False]
