"""The ROS 2 stack on wall-clock timers: a realtime hover takes off and holds; a realtime team
goes on without a follower whose process is killed; a follower hearing its leader through the
transport harness (lost and late messages) keeps its formation, and one that hears nothing holds
and reports it. Each run holds the machine alone while it
flies (``helpers.machine``); the module runs first in the suite."""

import json
import signal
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
IMPAIRED_RMS_M = 0.15
IMPAIRED_MAX_M = 0.3
HOLD_DRIFT_M = 0.2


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
    data = load_run(tmp_path / "rt" / "bag")
    track = data.uavs["uav0"]
    span = (track.odom_ns[-1] - track.odom_ns[0]) / 1e9
    # The recorder took every message the nodes sent (their final counters; the controller
    # may still answer an odometry sample in flight after its final report).
    counters = {d["source"]: d["values"] for d in data.diagnostics}
    assert int(counters["uav0_dynamics"]["odometry published"]) == len(track.odom_ns)
    assert int(counters["uav0_controller"]["commands published"]) <= len(track.cmd_ns)
    # Nodes are ready only once their readers matched the writers: the controller answers from
    # the first samples (it once sent nothing for 2.6 s, its odometry reader matched late).
    assert (track.cmd_ns[0] - track.odom_ns[0]) / 1e9 <= 0.1
    assert span == pytest.approx(8.0, abs=0.5)
    # 100 Hz on wall-clock timers; the count depends on load (deadline misses are benchmarked,
    # not tested): at least half the nominal samples, and physics kept up with the wall clock.
    assert len(track.odom_ns) >= 0.5 * 100 * span
    assert abs(track.position[-1, 2] - 2.0) < 0.05
    summary = json.loads((tmp_path / "rt" / "summary.json").read_text())
    assert_stopped_cleanly(summary)
    # realtime's default layout: the UAV's nodes in one process, beside the clock and recorder
    assert summary["process_per_uav"] is True and summary["processes"] == 3
    assert sorted(summary["exit_codes"]) == [
        "clock",
        "recorder",
        "uav0/dynamics+uav0/controller+uav0/reference",
    ]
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
        # one process per node: the controller dies alone, the UAV's other nodes fly on
        proc = start_run(out, str(mission), "--realtime", "--process-per-node")
        info = signal_when_recorded(out, "uav1/controller", 150_000, proc)
        _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    summary = assert_lost(out, err, {"uav1": "uav1/controller"}, info)
    assert summary["lost_uavs"]["uav1"]["declared_by"] == "swarm_orchestrator"

    data = load_run(out / "bag")
    follower, leader = data.uavs["uav1"], data.uavs["uav0"]
    (lost,) = events_of(data, "uav.lost")  # the clock's liveliness watch did not repeat it
    assert lost["values"]["uav"] == "uav1" and lost["source"] == "swarm_orchestrator"
    # The orchestrator sees the exit within its 50 ms poll: the loss is declared at once, well
    # inside the lease (0.5 s; the clock's liveliness path takes two). The span also holds the
    # time from the follower's last command to the kill (0.31 s once under the suite's load).
    assert 0.0 <= (lost["stamp_ns"] - int(follower.cmd_ns[-1])) / 1e9 <= 0.5
    (ftcc_lost,) = events_of(data, "ftcc.lost")
    assert ftcc_lost["values"]["uav"] == "uav1"
    assert 0.0 <= (ftcc_lost["stamp_ns"] - lost["stamp_ns"]) / 1e9 <= 0.3
    # The leader flew the mission to its end, alone.
    assert (leader.odom_ns[-1] - data.start_ns) / 1e9 > 9.0
    assert data.plans[-1].active.tolist() == [True, False]


def test_a_frozen_follower_in_realtime_is_declared_lost_by_the_clock(tmp_path):
    """SIGSTOP uav1's process (its three nodes: realtime's layout) mid-flight. It does not
    exit, so the orchestrator sees nothing; its DDS liveliness lapses, and its health reports
    (sent with a command every planner tick: the clock's sign that its commands flow) stop with
    it. The clock declares it lost within a few leases, the orchestrator stops the process, and
    the leader flies the mission to its end."""
    mission = _pair_mission(tmp_path / "pair.yaml")
    out = tmp_path / "run"
    uav1 = "uav1/dynamics+uav1/controller+uav1/formation"
    # Alone: the time to the loss is the clock's and Fast DDS's scheduling, and the other
    # worker's tests stretched it to 4.31 s in one fresh-clone CI run (0.9-1.1 s here with both
    # cores kept busy by two spinning loops, 3 runs).
    with machine(alone=True):
        proc = start_run(out, str(mission), "--realtime")
        info = signal_when_recorded(out, uav1, 150_000, proc, signal.SIGSTOP)
        _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    summary = assert_lost(out, err, {"uav1": None}, info)
    assert summary["lost_uavs"]["uav1"]["declared_by"] == "lockstep_clock"
    assert "uav1 declared lost by lockstep_clock (liveliness)" in err

    data = load_run(out / "bag")
    follower, leader = data.uavs["uav1"], data.uavs["uav0"]
    (lost,) = events_of(data, "uav.lost")
    assert lost["values"]["uav"] == "uav1" and lost["source"] == "lockstep_clock"
    # liveliness lapses a lease (0.5 s) after the freeze; the clock looks again a lease later
    # and finds no health report for a lease: 1-1.5 s, more on a loaded host (0.89-0.99 s
    # alone here, 0.88-1.0 s beside 4 and 8 busy loops; fresh-clone CI runs read 3.19, 4.31,
    # 4.04 and 4.01 s the way this was measured before, and the 4.01 s was 0.95 s). Its commands
    # may resume for a moment after (the SIGCONT that lets it stop lets it answer what queued
    # up first), or not at all: the freeze began with the last command before the loss (the
    # largest gap between commands, as taken before, is some 10 ms gap of the first seconds
    # when none follow).
    cmd_ns = np.asarray(follower.cmd_ns, dtype=np.int64)
    frozen_ns = int(cmd_ns[cmd_ns < lost["stamp_ns"]].max())
    frozen_for_s = (lost["stamp_ns"] - frozen_ns) / 1e9
    assert 0.5 <= frozen_for_s <= 4.0, frozen_for_s
    assert (frozen_ns - data.start_ns) / 1e9 < 9.0  # frozen mid-flight
    assert np.diff(cmd_ns[cmd_ns <= frozen_ns]).max() < 0.5e9  # its commands flowed till then
    assert (leader.odom_ns[-1] - data.start_ns) / 1e9 > 9.0
    assert data.plans[-1].active.tolist() == [True, False]


def _impaired_pair(tmp_path, monkeypatch, impairment: dict, duration_s: float):
    """The pair in realtime, the follower hearing the leader through the transport harness
    (``SWARM_IMPAIR``); the run's bag, loaded."""
    monkeypatch.setenv("SWARM_IMPAIR", json.dumps({"uav": "uav0", "seed": 1, **impairment}))
    mission = _pair_mission(tmp_path / "pair.yaml")
    out = tmp_path / "run"
    swarm("run", str(mission), "--realtime", "--duration", str(duration_s), "--out", str(out),
          "--no-figures")  # fmt: skip
    return load_run(out / "bag")


def _follower_error(data, from_s: float, to_s: float = np.inf) -> np.ndarray:
    from swarm_analysis.formation import formation_errors

    stamps, errors = formation_errors(data)
    t = (stamps - data.start_ns) / 1e9
    err = errors["uav1"]
    return err[(t >= from_s) & (t < to_s) & np.isfinite(err)]


def _follower_counters(data) -> dict:
    return [d for d in data.diagnostics if d["source"] == "uav1_formation"][-1]["values"]


def test_formation_holds_with_a_fifth_of_the_leaders_messages_lost_and_the_rest_late(
    tmp_path, monkeypatch
):
    """20 % of the leader's odometry lost on its way to the follower and the rest 50 ms late:
    the follower flies on stale samples, within bounds, and reports no silence."""
    data = _impaired_pair(tmp_path, monkeypatch, {"loss": 0.2, "delay_s": 0.05}, 14.0)
    settled = _follower_error(data, 8.0)
    assert len(settled) > 300
    assert np.sqrt(np.mean(settled**2)) < IMPAIRED_RMS_M
    assert settled.max() < IMPAIRED_MAX_M
    counters = _follower_counters(data)
    dropped, delayed = int(counters["impairment dropped"]), int(counters["impairment delayed"])
    assert 0.15 < dropped / (dropped + delayed) < 0.25
    assert not events_of(data, "formation.leader_silent")


def test_a_follower_that_hears_nothing_from_its_leader_holds_and_reports_it(tmp_path, monkeypatch):
    """Every leader message lost from 6 s to 9 s: the follower holds where it is within the
    lease (0.5 s) and says so, then re-joins its slot when it hears the leader again."""
    data = _impaired_pair(tmp_path, monkeypatch, {"loss": 1.0, "start_s": 6.0, "end_s": 9.0}, 14.0)
    (silent,) = events_of(data, "formation.leader_silent")
    (heard,) = events_of(data, "formation.leader_heard")
    assert silent["values"]["uav"] == "uav1" and silent["values"]["silent"] == "uav0"
    t_silent = (silent["stamp_ns"] - data.start_ns) / 1e9
    t_heard = (heard["stamp_ns"] - data.start_ns) / 1e9
    # (The run's start in the bag, its first odometry stamp, is a few ms off the start the
    # harness counts from.)
    assert 6.4 <= t_silent <= 6.5 + 0.3, t_silent
    assert 8.9 <= t_heard <= 9.0 + 0.3, t_heard
    hold = np.array([float(silent["values"][k]) for k in ("x", "y", "z")])
    follower = data.uavs["uav1"]
    holding = (follower.setpoint_ns > silent["stamp_ns"]) & (
        follower.setpoint_ns < heard["stamp_ns"]
    )
    assert holding.sum() >= 100  # 2.5 s at 100 Hz, whatever the load leaves of it
    np.testing.assert_array_equal(
        follower.setpoint_position[holding], np.tile(hold, (int(holding.sum()), 1))
    )
    still = (follower.odom_ns > silent["stamp_ns"] + 5 * 10**8) & (
        follower.odom_ns < heard["stamp_ns"]
    )
    assert np.max(np.linalg.norm(follower.position[still] - hold, axis=1)) < HOLD_DRIFT_M
    # Back to its slot: the leader flew on meanwhile; the error shrinks once it is heard.
    at_heard = _follower_error(data, t_heard, t_heard + 0.5).mean()
    last = _follower_error(data, 13.0).mean()
    print(f"error when heard {at_heard:.3f} m, in the last second {last:.3f} m")
    assert last < 0.5 * at_heard
