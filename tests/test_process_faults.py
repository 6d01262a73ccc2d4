"""Software faults of a running mission: a UAV's process SIGKILLed or frozen (SIGSTOP), in
lockstep (the realtime case is in ``test_ros_realtime.py``, which holds the machine alone).

The UAV is lost (gamma = 1): declared by the orchestrator when it sees the process exit, by the
clock from the processes' DDS liveliness when it does not; the supervisor re-forms the team
without it, lockstep goes on to the end (no deadlock), the orchestrator says which process died
and when, and the bag holds every sample the UAV sent.
"""

import json
import signal

from helpers import (
    assert_lost,
    events_of,
    machine,
    pid_alive,
    signal_when_recorded,
    start_run,
    wait_for,
)
from swarm_analysis.bagdata import load_run


def test_lockstep_goes_on_without_a_killed_leader_and_a_frozen_follower(tmp_path):
    """SIGKILL the leader's dynamics at ~4 s: the orchestrator sees the exit and declares it
    lost, uav1 leads. SIGSTOP uav3's formation node at ~7 s: it does not exit, so only its DDS
    liveliness tells; the clock declares it lost and the orchestrator stops its processes.
    Lockstep runs to the end with the two that are left."""
    out = tmp_path / "run"
    with machine():
        proc = start_run(out, "diamond", "--duration", "10")
        # A diamond bag grows ~80 kB per simulated second (less with fewer UAVs).
        info = signal_when_recorded(out, "uav0/dynamics", 320_000, proc)
        signal_when_recorded(out, "uav3/formation", 500_000, proc, signal.SIGSTOP)
        _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    summary = assert_lost(out, err, {"uav0": "uav0/dynamics", "uav3": None}, info)
    assert summary["lost_uavs"]["uav0"]["declared_by"] == "swarm_orchestrator"
    assert summary["lost_uavs"]["uav3"]["declared_by"] == "lockstep_clock"
    assert "uav3 declared lost by lockstep_clock (liveliness)" in err

    data = load_run(out / "bag")
    assert data.counts["/clock"] == 1001  # lockstep ran to the end without them
    for uav in ("uav1", "uav2"):
        assert len(data.uavs[uav].odom_ns) == 1001
    leader = data.uavs["uav0"]
    died_s = leader.odom_ns[-1] / 1e9
    assert 2.0 < died_s < 9.0
    # Every sample it sent is in the bag: steps 0 .. its last, none missing.
    assert len(leader.odom_ns) == round(died_s * 100) + 1
    lost = {e["values"]["uav"]: e for e in events_of(data, "uav.lost")}
    assert set(lost) == {"uav0", "uav3"} and len(events_of(data, "uav.lost")) == 2
    assert lost["uav0"]["source"] == "swarm_orchestrator"
    assert lost["uav3"]["source"] == "lockstep_clock"
    # Stamped with the last step the recorder acknowledged, at most RECORDER_WINDOW_STEPS
    # (0.5 s) behind the clock.
    assert -0.5 <= lost["uav0"]["stamp_ns"] / 1e9 - died_s <= 0.0
    promoted = events_of(data, "ftcc.leader")
    assert [e["values"]["uav"] for e in promoted] == ["uav1"]
    # The barrier waited for it (simulated time stood still): the supervisor acted at the
    # first planner tick after its last step.
    assert 0.0 < promoted[0]["stamp_ns"] / 1e9 - died_s <= 0.1 + 1e-9  # one tick, in floats
    # The frozen one: the clock stamps the loss with the step it waited at. (Its last setpoint
    # may come later: SIGCONT lets it answer what queued up before it sees the stop.)
    frozen_s = data.uavs["uav3"].setpoint_ns[-1] / 1e9
    assert died_s < lost["uav3"]["stamp_ns"] / 1e9 <= frozen_s + 0.02
    assert [e["values"]["uav"] for e in events_of(data, "ftcc.lost")] == ["uav0", "uav3"]
    assert data.plans[-1].active.tolist() == [False, True, True, False]


def test_a_run_that_loses_every_uav_fails(tmp_path):
    """SIGKILL the only UAV's dynamics of a lockstep hover: the UAV is lost, the clock runs to
    the end with no one left, and the run fails saying so (it exited 0 before), its bag
    closed with the UAV's samples up to its death."""
    out = tmp_path / "run"
    with machine():
        proc = start_run(out, "hover", "--duration", "10")
        info = signal_when_recorded(out, "uav0/dynamics", 90_000, proc)  # ~3 s flown
        _, err = proc.communicate(timeout=600)
    assert proc.returncode == 1, err
    failure = [line for line in err.splitlines() if line.startswith("error: ")]
    assert failure == [
        "error: every UAV was lost (uav0): none flew the mission to its end (t = 10.00 s)"
    ], err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failure"] == failure[0][len("error: ") :]
    assert summary["lost_uavs"]["uav0"]["process"] == "uav0/dynamics"
    assert summary["exit_codes"].pop("uav0/dynamics") == -signal.SIGKILL
    assert set(summary["exit_codes"].values()) == {0}  # the others were stopped cleanly
    for pid in info["processes"].values():
        wait_for(lambda pid=pid: not pid_alive(pid), 30, f"process {pid} to end")
    data = load_run(out / "bag")
    died_s = data.uavs["uav0"].odom_ns[-1] / 1e9
    assert 1.0 < died_s < 9.0
    assert len(data.uavs["uav0"].odom_ns) == round(died_s * 100) + 1
