"""The ROS 2 stack end to end: lockstep equals in-process, bags, isolation, Ctrl-C (realtime:
``test_ros_realtime``).

Every run gets its own DDS domain with localhost-only discovery (the orchestrator allocates it),
starts its own processes and stops every one of them; waits are on conditions with deadlines.
"""

import json
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader

from helpers import (
    SWARM,
    assert_stopped_cleanly,
    machine,
    max_position_difference,
    pid_alive,
    positions_by_stamp,
    run_processes,
    signal_when_recorded,
    start_run,
    swarm,
    wait_for,
)
from swarm_analysis.bagdata import load_run
from swarm_analysis.metrics import late_compiles
from swarm_bringup.orchestrator import run_start_monotonic
from swarm_interfaces.bag import BagReader
from swarm_interfaces.compiled import NUMBA_LOADED


def mcap_counts(bag_dir):
    (path,) = bag_dir.glob("*.mcap")
    counts = {}
    with open(path, "rb") as f:
        for _schema, channel, _message in make_reader(f).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


@pytest.fixture(scope="module")
def ellipse_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("ellipse")
    # Half a lap of eq (27) (30 s of the 60 s period): take-off, transient, tracking.
    swarm("run", "ellipse", "--duration", "30", "--out", str(root / "ros"), "--no-progress")
    swarm(
        "sim",
        "ellipse",
        "--duration",
        "30",
        "--out",
        str(root / "sim"),
        "--no-progress",
        "--no-figures",
    )
    return root / "ros", root / "sim"


def test_lockstep_ros_run_reproduces_in_process_run(ellipse_runs):
    ros, sim = ellipse_runs
    assert max_position_difference(ros / "bag", sim / "bag") < 1e-9
    ros_data = load_run(ros / "bag")
    assert len(ros_data.uavs["uav0"].odom_ns) == 3001  # 30 s at 100 Hz, steps 0..3000
    summary = json.loads((ros / "summary.json").read_text())
    assert summary["metrics"]["uavs"]["uav0"]["tracking_rms_m"] < 0.05
    assert_stopped_cleanly(summary)
    # `swarm run` writes the figures and the report of its run, and says so in the summary.
    assert "paths.png" in {Path(f).name for f in summary["figures"]}
    assert (ros / "figures" / "paths.png").stat().st_size > 20_000
    report = (ros / "report.md").read_text()
    assert report.startswith("# ellipse: PASS") and "| runner | ros2 (lockstep) |" in report
    assert summary["report"] == [str(ros / "report.md"), str(ros / "report.html")]
    # The bag carries the mission it flew: inspect finds the tolerances in the bag alone.
    assert load_run(ros / "bag").mission_yaml == (ros / "mission.yaml").read_text()


def test_bag_counts_match_metadata_and_mcap(ellipse_runs):
    for run in ellipse_runs:
        bag = run / "bag"
        meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        declared = {
            t["topic_metadata"]["name"]: t["message_count"]
            for t in meta["topics_with_message_count"]
        }
        counted = mcap_counts(bag)
        assert {k: v for k, v in declared.items() if v} == counted
        assert meta["message_count"] == sum(counted.values())
        for topic in ("/clock", "/uav0/odom", "/uav0/setpoint", "/uav0/cmd"):
            assert counted[topic] == 3001


def test_bag_decodes_with_independent_readers(ellipse_runs):
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    ros, _ = ellipse_runs
    bag = ros / "bag"
    (path,) = bag.glob("*.mcap")
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        first = None
        for _s, _c, _m, msg in reader.iter_decoded_messages(topics=["/uav0/odom"]):
            first = first or msg
    assert first.pose.pose.position.x == pytest.approx(17.0)
    assert first.child_frame_id == "uav0/base_link"
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == "/uav0/cmd"]
        thrust = [
            reader.deserialize(raw, c.msgtype).wrench.force.z
            for c, _t, raw in reader.messages(connections=conns)
        ]
    assert len(thrust) == 3001
    assert np.mean(thrust[-1000:]) == pytest.approx(1.4 * 9.81, rel=0.05)


def test_two_runs_at_once_equal_each_alone(tmp_path):
    """Also: the second run starts its node processes afresh (``SWARM_FORK_SERVER=0``), the
    first forks them from its fork server; both equal the in-process run."""
    args = ["figure8", "--duration", "6", "--no-progress", "--no-figures"]
    procs = [
        subprocess.Popen(
            [*SWARM, "run", *args, "--out", str(tmp_path / f"run{i}")],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=dict(os.environ, SWARM_FORK_SERVER=str(1 - i)),
        )
        for i in range(2)
    ]
    for p in procs:
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    swarm("sim", *args, "--out", str(tmp_path / "alone"), "--no-figures")
    domains = {
        json.loads((tmp_path / f"run{i}" / "summary.json").read_text())["domain_id"]
        for i in range(2)
    }
    assert len(domains) == 2
    forked = [(tmp_path / f"run{i}" / "logs" / "fork_server.log").exists() for i in range(2)]
    assert forked == [True, False]
    for i in range(2):
        assert (
            max_position_difference(tmp_path / f"run{i}" / "bag", tmp_path / "alone" / "bag") < 1e-9
        )


def test_sigint_stops_every_process_and_finalises_the_bag(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [*SWARM, "run", "ellipse", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    # Progress lines on a non-terminal stderr arrive every 10 % of simulated time (the first
    # sample the orchestrator sees past 7 s: 7.00, or later under load).

    def past_10_percent() -> bool:
        found = re.search(r"(\d+\.\d+)/70\.00 s sim", proc.stderr.readline())
        return found is not None and float(found.group(1)) >= 7.0

    wait_for(past_10_percent, 240, "10 % progress")
    pids = json.loads((out / "processes.json").read_text())["processes"]
    assert len(pids) == 5
    proc.send_signal(signal.SIGINT)
    interrupted_at = time.monotonic()
    wait_for(lambda: not any(pid_alive(p) for p in pids.values()), 5.0, "children to exit")
    assert time.monotonic() - interrupted_at < 5.0
    proc.communicate(timeout=60)
    assert proc.returncode == 130
    reader = BagReader(out / "bag")
    assert not reader.truncated
    counts = reader.message_counts()
    assert counts["/uav0/odom"] >= 700
    assert (out / "bag" / "metadata.yaml").exists()
    assert json.loads((out / "summary.json").read_text())["interrupted"] is True


def _thread_policies(pid: int) -> dict[str, int]:
    """Scheduling policy of each thread of process ``pid`` (``name/tid``: policy)."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        name = Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
        out[f"{name}/{tid}"] = os.sched_getscheduler(int(tid))
    return out


@pytest.mark.parametrize(
    ("mode", "policy"), [("lockstep", os.SCHED_BATCH), ("realtime", os.SCHED_OTHER)]
)
def test_node_processes_run_under_their_modes_scheduling_policy(tmp_path, mode, policy):
    """Lockstep's node processes run without wakeup preemption (``SCHED_BATCH``), every thread
    of them (rclpy's and Fast DDS's, numpy's in the forked ones); realtime's under the usual
    policy (``swarm_bringup.scheduling``)."""
    out = tmp_path / "run"
    with machine():
        proc = start_run(out, "hover", "--duration", "30", *(["--realtime"] * (mode == "realtime")))
        info = run_processes(out)
        # The run is under way once the bag holds some seconds (hover: ~30 kB a second).
        mcap = out / "bag" / "bag_0.mcap"
        wait_for(lambda: mcap.exists() and mcap.stat().st_size > 60_000, 180, "a flushed bag")
        policies = {label: _thread_policies(pid) for label, pid in info["processes"].items()}
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=120)
    assert proc.returncode == 130
    uav = ["uav0/dynamics", "uav0/controller", "uav0/reference"]
    # realtime composes a UAV's nodes into one process (its default layout)
    uav = uav if mode == "lockstep" else ["+".join(uav)]
    assert sorted(policies) == sorted(["clock", "recorder", *uav])
    for label, threads in policies.items():
        # the node's own threads and Fast DDS's (dds.ev, dds.udp.*, dds.asyn) are there
        assert sum(name.startswith("dds.") for name in threads) >= 3, (label, threads)
        assert set(threads.values()) == {policy}, (label, threads)


def test_single_process_equals_in_process(tmp_path):
    """All nodes in one process give the in-process numbers, with random wind and sensor noise
    (each DynamicsNode draws its vehicle's own stream, as the simulator does). The nodes share
    one reader per topic there (``ros.share_readers``): each follower's formation node and
    controller are handed the same odometry samples, parsed once."""
    mission = tmp_path / "noisy-diamond.yaml"
    mission.write_text(
        "extends: diamond\nname: noisy-diamond\n"
        "noise: {seed: 7, turbulence: {force_n: 0.3},"
        " odometry: {position_m: 0.003, velocity_m_s: 0.01, attitude_rad: 0.002}}\n"
    )
    common = ("--duration", "5", "--no-figures")
    swarm("run", str(mission), "--single-process", "--out", str(tmp_path / "one"), *common)
    swarm("sim", str(mission), "--out", str(tmp_path / "sim"), *common)
    assert max_position_difference(tmp_path / "one" / "bag", tmp_path / "sim" / "bag") < 1e-9
    summary = json.loads((tmp_path / "one" / "summary.json").read_text())
    assert summary["processes"] == 1
    # The noise is there: the reported hover wanders by millimetres, not 1e-6.
    z = load_run(tmp_path / "sim" / "bag").uavs["uav0"].position[300:, 2]
    assert 1e-3 < np.std(z) < 0.05


def test_the_run_starts_when_its_start_event_was_sent_not_when_it_was_heard():
    """Stepping time counts from the clock's ``wall_start_ns``: an event heard 1.8 s late
    (the one busy process of a ``--single-process`` run) moves the start back by 1.8 s; a
    stamp from a clock ahead or far behind this host's is kept within the spawn and the
    hearing."""
    now_wall = 1_800_000_000_000_000_000
    # sent 1.8 s before it was heard, 6 s after the spawn
    assert run_start_monotonic(now_wall - 1_800_000_000, 100.0, now_wall, 94.0) == 98.2
    # a clock ahead of this one: no earlier than heard
    assert run_start_monotonic(now_wall + 500_000_000, 100.0, now_wall, 94.0) == 100.0
    # a clock 1 h behind: no earlier than the spawn
    assert run_start_monotonic(now_wall - 3_600_000_000_000, 100.0, now_wall, 94.0) == 94.0
    # not stamped: when heard
    assert run_start_monotonic(0, 100.0, now_wall, 94.0) == 100.0


def test_a_process_per_uav_equals_in_process_and_loses_only_its_uav(tmp_path):
    """Each UAV's nodes composed in one process (``--process-per-uav``, one per drone as on its
    onboard computer): one process per UAV beside the clock, recorder and planner, each named
    by its roles in ``processes.json``; the diamond flies the in-process numbers until uav2's
    process is killed, then uav2 alone is lost and the run goes on without it."""
    common = ("--duration", "6", "--no-figures")
    out = tmp_path / "per-uav"
    uav2 = "uav2/dynamics+uav2/controller+uav2/formation"
    with machine():
        proc = start_run(out, "diamond", "--process-per-uav", *common)
        try:
            info = signal_when_recorded(out, uav2, 250_000, proc)
        finally:
            _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    # 7 processes, the orchestrator and the spare ids: the ids the run announces itself to
    assert info["peer_range"] == 7 + 1 + 8
    assert sorted(info["processes"]) == sorted(
        [
            "clock",
            "recorder",
            "planner",
            "uav0/dynamics+uav0/controller+uav0/reference",
            uav2.replace("2", "1"),
            uav2,
            uav2.replace("2", "3"),
        ]
    )
    assert sorted(p.name for p in (out / "logs").iterdir()) == sorted(
        ["clock.log", "recorder.log", "planner.log", *(f"uav{i}.log" for i in range(4))]
        + ["fork_server.log"]  # the server the processes were forked from
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["processes"] == 7 and summary["failure"] is None
    assert list(summary["lost_uavs"]) == ["uav2"]
    assert summary["lost_uavs"]["uav2"]["process"] == uav2
    killed_ns = int(summary["lost_uavs"]["uav2"]["t_s"] * 1e9)
    assert killed_ns > 1e9
    swarm("sim", "diamond", "--out", str(tmp_path / "sim"), *common)
    ros, sim = positions_by_stamp(out / "bag"), positions_by_stamp(tmp_path / "sim" / "bag")
    for uav in ("uav0", "uav1", "uav2", "uav3"):
        (stamps, positions), (sim_stamps, sim_positions) = ros[uav], sim[uav]
        before = stamps < killed_ns - 100_000_000  # the steps before the kill
        assert np.count_nonzero(before) >= 100, uav
        np.testing.assert_array_equal(stamps[before], sim_stamps[: np.count_nonzero(before)])
        assert np.abs(positions[before] - sim_positions[: len(positions[before])]).max() < 1e-9
    # no step waited for the compiler, counted per process from the run's start (at each node's
    # ready, the nodes warmed up after it in the same process counted: 3-8 per node)
    data = load_run(out / "bag")
    assert late_compiles(data) == {}
    # every node ran the kernels compiled ahead of time: no process imported numba
    last = {d["source"]: d["values"] for d in data.diagnostics}
    assert len(last) >= 12 and {v[NUMBA_LOADED] for v in last.values()} == {"0"}
    # the others flew to the end, uav2 stopped where its process died
    assert all(ros[u][0].max() >= 5.9e9 for u in ("uav0", "uav1", "uav3"))
    assert ros["uav2"][0].max() <= killed_ns + 200_000_000
    # composing one way excludes the other, refused before anything starts
    refused = swarm(
        "run",
        "diamond",
        "--process-per-uav",
        "--single-process",
        "--out",
        str(tmp_path / "both"),
        check=False,
    )
    assert refused.returncode == 2 and not (tmp_path / "both").exists()
    assert "--single-process and --process-per-uav exclude each other" in refused.stderr
