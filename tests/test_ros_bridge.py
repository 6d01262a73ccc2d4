"""A mixed fleet through the ROS 2 stack in real time: simulated UAVs with one flown by a
stand-in drone behind the adapter (MAVROS-like velocity setpoints; a Crazyswarm2 Crazyflie on
attitude and thrust), the stand-in going silent (held, landed, lost to the team), and the
pre-flight checks refusing a drone that is not there, stale, in NED, or outside the geofence.
Each run holds the machine alone while it flies (``helpers.machine``)."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import yaml

from helpers import events_of, machine, start_run, swarm, wait_until_recorded
from swarm_analysis.bagdata import load_run
from swarm_bringup.domains import allocate_domain
from swarm_bringup.mission import builtin_missions
from swarm_bringup.node_process import TEARDOWN_SIGNAL

MAVROS = yaml.safe_load(builtin_missions()["diamond-mavros"].read_text())
BRIDGED_ERROR_M = 0.15
"""The issue's bound on the bridged follower's formation error after convergence."""
CRAZYFLIE_MEDIAN_M, CRAZYFLIE_ERROR_M = 0.2, 0.5
"""The bounds for the Crazyflie on attitude and thrust, its velocity estimated from poses, a
loop closed through two processes at 100 Hz: alone on the machine, 0.07-0.08 m median and
0.11-0.18 m at most on the 1.5 m/s leg; in the suite, with in-process tests on the other core,
0.12 m median and 0.34 m at most once. (A wrong sign or frame diverges by metres.)"""


def _follower_error(data, uav: str, from_s: float, to_s: float = np.inf) -> np.ndarray:
    from swarm_analysis.formation import formation_errors

    stamps, errors = formation_errors(data)
    t = (stamps - data.start_ns) / 1e9
    err = errors[uav]
    return err[(t >= from_s) & (t < to_s) & np.isfinite(err)]


def _pair(path: Path, bridge: dict, name: str = "pair-bridged", **extra) -> Path:
    """The diamond's leader and uav3, bridged as given (4 UAVs in real time overload 2 cores
    when anything else runs)."""
    mission = {
        "extends": "diamond",
        "name": name,
        "uavs": [MAVROS["uavs"][0], {**MAVROS["uavs"][3], "bridge": bridge}],
        "formation": {
            "rate_hz": 10.0,
            "schedule": [
                {"at_s": 0.0, "followers": {"uav3": {"parent": "uav0", "offset": [2.0, -2.0, 0.0]}}}
            ],
        },
        "tolerances": {"formation_error_m": BRIDGED_ERROR_M},
        **extra,
    }
    path.write_text(yaml.safe_dump(mission))
    return path


def _counters(data, source: str) -> dict:
    return [d for d in data.diagnostics if d["source"] == source][-1]["values"]


def test_a_bridged_follower_flies_in_formation_with_a_simulated_leader(tmp_path):
    """The diamond's leader (simulated) and uav3 behind the adapter, its stand-in MAVROS drone
    taking velocity setpoints (first-order response 0.3 s, 20 ms odometry latency, 5 mm
    noise): uav3's odometry is recorded on /uav3/odom and its formation error stays under
    0.15 m once converged, along the first leg (up to 1.5 m/s) and into the turn."""
    mission = _pair(tmp_path / "pair.yaml", MAVROS["uavs"][3]["bridge"])
    out = tmp_path / "run"
    # alone: with in-process tests on the other core, the stand-in's odometry reached the bag
    # at 37 Hz of its 50 (a CI run on a slow host)
    swarm(
        "run",
        str(mission),
        "--realtime",
        "--duration",
        "26",
        "--out",
        str(out),
        "--no-figures",
        alone=True,
    )
    data = load_run(out / "bag")
    settled = _follower_error(data, "uav3", 15.0)
    assert len(settled) > 0.5 * 50 * 10
    assert settled.max() < BRIDGED_ERROR_M, settled.max()
    counts = data.counts
    assert counts["/uav3/odom"] >= 0.8 * 50 * 26  # the stand-in's 50 Hz, republished
    assert counts["/uav3/mavros/setpoint_velocity/cmd_vel"] >= 0.8 * 50 * 26
    assert counts["/uav3/mavros/local_position/odom"] >= 0.8 * 50 * 26
    assert "/uav3/cmd" not in counts  # no simulated dynamics or controller for it
    adapter = _counters(data, "uav3_adapter")
    assert int(adapter["rejected"]) == 0
    assert int(adapter["drone setpoints sent"]) >= 0.8 * 50 * 26
    bridge_events = [e["kind"] for e in data.events if e["kind"].startswith("bridge.")]
    assert bridge_events == ["bridge.following"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failure"] is None and summary["lost_uavs"] == {}
    failed = [c for c in summary["metrics"]["checks"] if not c["passed"]]
    assert failed == [], failed


FULL_MISSION_MEDIAN_M = 0.1
STALLS, STALL_S, STALL_SPACING_S = 10, 0.35, 0.5
"""The full mission's stalls: uav3's process (its adapter and formation node) stopped (SIGSTOP)
0.35 s each, 0.5 s apart (inside the 0.5 s lease), as a loaded host or a late packet does to a
real bridge. Before the adapter moved a late setpoint on by its velocity and the formation node
moved each UAV's latest sample on to the step's time, uav3 reached 0.150 m in this test (0.05 m
since); without stalls on purpose, two CI runs of 8 on a slow host lost it to 0.25 and 0.6 m."""


def _stall_in_turn(out: Path, roles: list[str], proc: subprocess.Popen) -> list[int]:
    """Stop ``roles`` in turn for ``STALL_S`` each, ``STALL_SPACING_S`` apart, ``STALLS`` in
    all, once the bag holds 7 s or so of the run (the sleeps are the stalls' timing); the wall
    time [ns] each stall began."""
    info = wait_until_recorded(out, 450_000, proc)
    began = []
    for k in range(STALLS):
        pid = info["processes"][roles[k % len(roles)]]
        began.append(time.time_ns())
        os.kill(pid, signal.SIGSTOP)
        try:
            time.sleep(STALL_S)
        finally:
            os.kill(pid, signal.SIGCONT)
        time.sleep(STALL_SPACING_S)
    return began


def test_diamond_mavros_runs_through_the_whole_stack(tmp_path):
    """The built-in mixed fleet, three simulated quadrotors and uav3 behind the adapter, one
    process per drone (``--process-per-uav``, as on their onboard computers), with uav3's
    process stalled (``STALLS``): the run starts its stand-in, passes the pre-flight, flies to
    the end and records uav3 like any other UAV, within the issue's 0.15 m of its slot from 10 s
    on through the stalls. (One process per node, 15 processes in real time, saturate the 2
    cores of a slow host: the recorder heard the odometry 0.1-0.25 s late, uav3's formation node
    answered 12-47 of its 50 samples a second, and uav3 left its slot by 0.34 m in a CI run.)"""
    out = tmp_path / "run"
    uav3 = "uav3/adapter+uav3/formation"
    with machine(alone=True):  # 4 UAVs and a stand-in in real time need both cores
        proc = start_run(
            out,
            "diamond-mavros",
            "--realtime",
            "--process-per-uav",
            "--duration",
            "20",
            "--no-figures",
        )
        try:
            began_ns = _stall_in_turn(out, [uav3], proc)
        finally:
            _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    data = load_run(out / "bag")
    assert data.uav_names == ["uav0", "uav1", "uav2", "uav3"]
    # the stalls fell on the flight, at least two in the window judged (the run's wall clock)
    began_s = (np.array(began_ns) - data.start_ns) / 1e9
    assert began_s.min() > 5.0 and began_s.max() < 20.0 - STALL_S, began_s
    assert np.count_nonzero(began_s >= 10.0) >= STALLS // 2, began_s
    settled = _follower_error(data, "uav3", 10.0)
    assert len(settled) > 0.5 * 50 * 10
    assert np.median(settled) < FULL_MISSION_MEDIAN_M, np.median(settled)
    assert settled.max() < BRIDGED_ERROR_M, settled.max()
    # the stand-in's 50 Hz, republished while the adapter ran (3.5 s of the 20 stopped)
    assert data.counts["/uav3/odom"] >= 0.8 * 50 * (20 - STALLS * STALL_S)
    # uav3's stack odometry is the run's, as a simulated UAV's (it went on for 3 s after it)
    for uav in data.uav_names:
        assert (data.uavs[uav].odom_ns.max() - data.start_ns) / 1e9 < 20.2, uav
    assert int(_counters(data, "uav3_adapter")["rejected"]) == 0
    # no node stopped mid-flight to compile a kernel (a realtime-only signature once did)
    final = [d for d in data.diagnostics if d["values"].get("final") == "1"]
    assert len(final) >= 14
    assert all(d["values"]["kernels compiled after ready"] == "0" for d in final), final
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failure"] is None and summary["lost_uavs"] == {}
    assert (out / "standin_uav3.npz").exists()
    assert summary["exit_codes"][uav3] in (0, -TEARDOWN_SIGNAL)  # stopped, not killed


def test_a_silent_standin_is_held_landed_and_lost_to_the_team(tmp_path):
    """``diamond-mavros`` with its stand-in going silent 6 s after its first setpoint: the
    adapter holds (0.5 s later), declares uav3 lost (the supervisor takes it out of the plan,
    the simulated followers fly on in their slots), lands it after the 2 s hold, blind, and
    says so; the drone comes down where it was."""
    uavs = [dict(u) for u in MAVROS["uavs"]]
    bridge = uavs[3]["bridge"] = {**uavs[3]["bridge"]}
    bridge["standin"] = {**bridge["standin"], "silent_after_s": 6.0}
    mission = tmp_path / "silent.yaml"
    mission.write_text(
        yaml.safe_dump({"extends": "diamond-mavros", "name": "diamond-mavros-silent", "uavs": uavs})
    )
    out = tmp_path / "run"
    swarm("run", str(mission), "--realtime", "--duration", "20", "--out", str(out), "--no-figures")
    data = load_run(out / "bag")
    assert data.uav_names == ["uav0", "uav1", "uav2", "uav3"]
    kinds = [e["kind"] for e in data.events if e["kind"].startswith("bridge.")]
    assert kinds == ["bridge.following", "bridge.holding", "bridge.landing", "bridge.landed"]
    holding = events_of(data, "bridge.holding")[0]
    landing = events_of(data, "bridge.landing")[0]
    landed = events_of(data, "bridge.landed")[0]
    assert holding["values"]["reason"] == "drone"
    (lost,) = events_of(data, "uav.lost")
    assert lost["values"]["uav"] == "uav3" and lost["source"] == "uav3_adapter"
    assert (landing["stamp_ns"] - holding["stamp_ns"]) / 1e9 == pytest.approx(2.0, abs=0.1)
    hold_z = float(holding["values"]["z"])
    blind_s = hold_z / 0.5 + 2.0
    assert (landed["stamp_ns"] - landing["stamp_ns"]) / 1e9 == pytest.approx(blind_s, abs=0.1)
    # the supervisor took uav3 out of the plan
    assert events_of(data, "ftcc.lost")
    assert data.plans[-1].active.tolist() == [True, True, True, False]
    (reform,) = events_of(data, "ftcc.reform")
    assert "uav1 to uav1's slot, uav2 to uav3's slot" in reform["message"]
    # the simulated followers re-formed without it: back within the bound by the end (uav1's
    # slot passes where uav3 was last heard, and the safety layer lifts it over that point)
    for uav in ("uav1", "uav2"):
        end = _follower_error(data, uav, 18.0)
        assert len(end) > 0.5 * 50 * 2 and end.max() < BRIDGED_ERROR_M, (uav, end.max())
    # the drone, as the stand-in flew it: silent from 6 s after the first setpoint, held,
    # then down on the ground below where it was held
    truth = np.load(out / "standin_uav3.npz")
    silent = ~truth["publishing"]
    went_silent_s = truth["t"][np.argmax(silent)] - data.start_ns / 1e9
    # The adapter sends its first setpoint when it follows: the stack's first setpoint after
    # the run's start, which needs every UAV's odometry (0.03-0.5 s, and 2.4 s once in a full
    # suite on a loaded host: the silence is counted from that setpoint, not the run's start)
    following = events_of(data, "bridge.following")[0]
    after_first_setpoint_s = went_silent_s - (following["stamp_ns"] - data.start_ns) / 1e9
    assert silent.any() and 6.0 <= after_first_setpoint_s <= 6.0 + 0.3, after_first_setpoint_s
    last_heard = np.asarray(data.uavs["uav3"].position)[-1]
    for uav in ("uav0", "uav1", "uav2"):  # none came near the drone as it held and landed,
        odom_s = np.asarray(data.uavs[uav].odom_ns) / 1e9  # nor near where it was last heard
        drone = np.column_stack(
            [np.interp(odom_s, truth["t"], truth["position"][:, k]) for k in range(3)]
        )
        position = np.asarray(data.uavs[uav].position)
        after = odom_s >= truth["t"][np.argmax(silent)]
        assert np.linalg.norm(position - drone, axis=1)[after].min() > 0.5, uav
        assert np.linalg.norm(position - last_heard, axis=1)[after].min() > 0.5, uav
    # The hold comes the odometry timeout (0.5 s) after the last sample the adapter read, never
    # sooner; later by as long as the adapter's process waited for the CPU (its silence watch
    # skips ticks it was starved for): 0.99 s after the silence in one CI run on a slow host,
    # beside another worker's in-process runs, 0.5-0.6 s on a quiet one.
    held_after_s = (holding["stamp_ns"] - data.start_ns) / 1e9 - went_silent_s
    assert 0.5 - 0.15 <= held_after_s <= 0.5 + 0.7, held_after_s
    hold = np.array([float(holding["values"][k]) for k in "xyz"])
    assert truth["position"][-1, 2] < 0.05
    # it flew on for the timeout (0.5 s) at its speed when it fell silent, then stopped within
    # its response time (0.3 s): that far from the last position the adapter heard, no farther
    speed = np.linalg.norm(truth["velocity"][np.argmax(silent), :2])
    drift = np.linalg.norm(truth["position"][-1, :2] - hold[:2])
    assert drift < speed * (0.5 + 0.3) + 0.1, (drift, speed)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failure"] is None
    assert summary["lost_uavs"]["uav3"]["declared_by"] == "uav3_adapter"
    # the adapter stayed to land it (realtime's default layout: uav3's adapter and formation
    # node in one process, which the orchestrator left running to the end)
    assert summary["exit_codes"]["uav3/adapter+uav3/formation"] in (0, -TEARDOWN_SIGNAL)


@contextmanager
def _drone(mission: Path, domain_id: int, *args: str, log: Path | None = None):
    """A stand-in drone started by hand, as a user's real drone driver would be: on domain
    ``domain_id``, discovery on this host."""
    from swarm_bringup.domains import localhost_discovery_env

    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
    localhost_discovery_env(env)
    cmd = [
        sys.executable,
        "-m",
        "drone_bridge.standin_node",
        "--mission",
        str(mission),
        "--uav",
        "uav3",
        *args,
    ]
    if log is not None:
        cmd += ["--log", str(log)]
    proc = subprocess.Popen(
        cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        # A driver is up before the run that relies on it (the pre-flight listens for 3 s; a
        # stand-in still importing on a loaded machine once missed that).
        deadline, line = time.monotonic() + 120.0, ""
        while "publishing" not in line:
            assert proc.poll() is None and time.monotonic() < deadline, f"no stand-in: {line}"
            if select.select([proc.stdout], [], [], 0.5)[0]:
                line = proc.stdout.readline()
        yield proc
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        assert proc.returncode == 0, proc.stdout.read()


def _real_pair(tmp_path: Path, interface: str, error_m: float = BRIDGED_ERROR_M, **bridge) -> Path:
    """The pair with uav3 a real drone (no stand-in block): the test runs its driver; the
    mission's formation tolerance is ``error_m``."""
    base = {
        "interface": interface,
        "limits": {
            "geofence": {"min": [-10.0, -15.0], "max": [30.0, 20.0]},
            "altitude_ceiling_m": 10.0,
        },
        "preflight": {"timeout_s": 3.0},
        **bridge,
    }
    return _pair(
        tmp_path / f"real-{interface}.yaml",
        base,
        f"real-{interface}",
        tolerances={"formation_error_m": error_m},
    )


@pytest.mark.parametrize(
    ("drone_args", "reason"),
    [
        (None, "no publisher found within 10 s (is the driver running"),
        (("--stamp-lag", "2.0"), "stale, the newest stamp is 2.0"),
        (
            ("--frame", "ned", "--body", "frd"),
            "read as ned it is where expected; is the odometry ned, not enu?",
        ),
        (("--position", "35,-4,0"), "outside the geofence (x -10..30, y -15..20, z <= 10)"),
    ],
    ids=["no-odometry", "stale", "ned-for-enu", "outside-geofence"],
)
def test_preflight_refuses_a_drone_that_may_not_fly(tmp_path, drone_args, reason):
    """Each bad drone is refused before any node of the stack starts: one line on stderr, exit
    2, no run folder left."""
    mission = _real_pair(tmp_path, "mavros", odometry={"rate_hz": 50.0})
    out = tmp_path / "run"
    with allocate_domain() as lease:  # swarm() holds the machine for the run
        args = [
            "run",
            str(mission),
            "--realtime",
            "--domain",
            str(lease.domain_id),
            "--out",
            str(out),
            "--no-progress",
        ]
        if drone_args is None:
            proc = swarm(*args, check=False)
        else:
            # alone on the machine, from the stand-in's start: one starved by other tests
            # sends at a fraction of its rate, and the pre-flight rightly refuses that first
            # (18.8 Hz of 50 once; 18.3 Hz once when only the run held the machine)
            with machine(alone=True), _drone(mission, lease.domain_id, *drone_args):
                proc = swarm(*args, check=False, machine_held=True)
    assert proc.returncode == 2, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, proc.stderr
    assert errors[0].startswith(
        "error: pre-flight check failed: uav3: odometry /uav3/mavros/local_position/odom: "
    )
    assert reason in errors[0], errors[0]
    assert not out.exists()


def test_a_real_crazyswarm2_drone_on_the_users_domain_flies_in_formation(tmp_path):
    """uav3 as a Crazyflie behind Crazyswarm2 (poses in, roll/pitch/yaw-rate/thrust out on
    cmd_vel_legacy), its driver started outside the run on the user's domain (``--domain``):
    it passes the pre-flight, follows its leader, and the adapter estimates its velocity from
    the poses."""
    mission = _real_pair(
        tmp_path,
        "crazyswarm2",
        CRAZYFLIE_ERROR_M,  # the mission's check: the bound below
        namespace="/cf3",
        odometry={"rate_hz": 100.0},
    )
    out = tmp_path / "run"
    with allocate_domain() as lease:
        with (
            # alone: with in-process tests on the other core, 797 of the 1,000 setpoints
            # expected were recorded once (the adapter's timer skips the ticks it misses)
            machine(alone=True),
            _drone(mission, lease.domain_id, "--rate", "100", log=tmp_path / "cf3.npz"),
        ):
            cmd = [sys.executable, "-m", "swarm_bringup.cli", "run", str(mission), "--realtime"]
            cmd += ["--domain", str(lease.domain_id), "--duration", "20", "--out", str(out)]
            cmd += ["--no-figures", "--no-progress"]
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    data = load_run(out / "bag")
    settled = _follower_error(data, "uav3", 12.0)
    assert len(settled) > 400
    assert np.median(settled) < CRAZYFLIE_MEDIAN_M, np.median(settled)
    assert settled.max() < CRAZYFLIE_ERROR_M, settled.max()
    assert data.counts["/cf3/cmd_vel_legacy"] >= 0.8 * 50 * 20
    assert int(_counters(data, "uav3_adapter")["rejected"]) == 0
