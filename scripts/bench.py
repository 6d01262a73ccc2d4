"""``make bench``: the speed targets of the stack, measured in one run on this machine.

Prints each target with its measured figure and pass/short, and writes its section of
``docs/performance.md`` (other sections, e.g. the fault sweeps, are kept): the in-process
simulator (3-UAV ``fire``, 100 and 1,000 UAVs in one formation), ROS 2 lockstep one process per
node and ``--single-process`` (3-UAV ``fire``, 5 and 20 UAVs), ROS 2 realtime (5 UAVs, one
process per node and ``--process-per-uav``: missed control deadlines, odometry-to-command latency
from the bag's stamps), peak memory per node process, bag size per UAV-minute; the scaling
curves (``docs/img/scaling.png``: simulated seconds per wall second against N, the in-process
step split into physics, control, formation, planner and recording, and the CPU of a ROS 2
lockstep step split into the same parts plus messaging); the per-step cost of controller and
dynamics; the controller comparison. Each figure is the median of ``--repeats`` runs with its
spread (min..max). RotorPy's one-quadrotor figure is measured in the same run when it is
installed (the ``bench`` extra, which ``make bench`` installs); the other peers (RotorPy's
batched torch mode, crazyflow, gym-pybullet-drones, Crazyswarm2) are quoted from the issue's
measurements on this machine. The host's pace (two fixed loops, pure Python and small numpy
operations, timed at the start and the end) is in the table: this host's speed moves twofold
by the hour, and a figure read against another bench's needs it. So does a figure read against
the same bench's: the host has halved its speed halfway through one (2026-12-21, 18:18), so each
row's "host" column gives the pace just before and just after that figure was measured
(:func:`host_probe_us`).
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def median_spread(values: list[float]) -> tuple[float, float, float]:
    return statistics.median(values), min(values), max(values)


def bench_controller_us(calls: int, repeats: int) -> list[float]:
    from quad_controller.controller import LqrSmcController
    from quad_controller.references import Ellipse
    from quad_dynamics.model import QuadrotorDynamics, initial_state
    from swarm_interfaces.airframe import DEFAULT_AIRFRAME

    ctrl = LqrSmcController([DEFAULT_AIRFRAME])
    dyn = QuadrotorDynamics(DEFAULT_AIRFRAME, initial_state(np.array([[16.0, 0.0, 2.0]])))
    odom = dyn.odometry(0.0)
    sp = Ellipse().setpoint(0.0)
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            ctrl.compute(odom, sp)
        out.append((time.perf_counter() - t0) / calls * 1e6)
    return out


def host_probe_us() -> float:
    """The host's pace now [µs]: the median of three timings of 2,000 controller steps (LQR +
    SMC, one UAV, compiled), about 25 ms. The same compiled code read 1.6 µs a step in the
    benches of 2026-12-21 until 16:41 and 3.2 µs at the end of the 18:18 one, while the
    host-pace loops at its start and end moved 12 %."""
    return statistics.median(bench_controller_us(2000, 3))


def bench_dynamics_us(calls: int, repeats: int) -> list[float]:
    from quad_dynamics.model import QuadrotorDynamics, initial_state
    from swarm_interfaces.airframe import DEFAULT_AIRFRAME

    dyn = QuadrotorDynamics(DEFAULT_AIRFRAME, initial_state(np.array([[0.0, 0.0, 2.0]])))
    cmd = np.array([[DEFAULT_AIRFRAME.hover_thrust_n, 0.0, 0.0, 0.0]])
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            dyn.step(cmd, 0.01)
        out.append((time.perf_counter() - t0) / calls * 1e6)
    return out


def controller_comparison(repeats: int) -> list[dict]:
    """Each controller type on ``ellipse`` and ``diamond-gust`` (in-process, metrics from the
    bag as in ``summary.json``), plus its cost per step for one UAV."""
    import yaml

    from quad_controller.references import Ellipse
    from quad_controller.variants import CONTROLLER_TYPES, make_controller
    from quad_dynamics.model import QuadrotorDynamics, initial_state
    from swarm_analysis.bagdata import load_run
    from swarm_analysis.metrics import mission_metrics
    from swarm_bringup.mission import builtin_missions, parse_mission
    from swarm_bringup.simulator import simulate, write_run_bag
    from swarm_interfaces.airframe import DEFAULT_AIRFRAME

    rows = []
    for kind in CONTROLLER_TYPES:
        ctrl = make_controller(kind, [DEFAULT_AIRFRAME], None, 0.01)
        dyn = QuadrotorDynamics(DEFAULT_AIRFRAME, initial_state(np.array([[16.0, 0.0, 2.0]])))
        odom, sp = dyn.odometry(0.0), Ellipse().setpoint(0.0)
        costs = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            for _ in range(3000):
                ctrl.compute(odom, sp)
            costs.append((time.perf_counter() - t0) / 3000 * 1e6)
        for name in ("ellipse", "diamond-gust"):
            data = yaml.safe_load(builtin_missions()[name].read_text())
            data.setdefault("controller", {})["type"] = kind
            mission = parse_mission(data, f"{name}.yaml")
            result = simulate(mission)
            with tempfile.TemporaryDirectory() as tmp:
                bag = write_run_bag(result, Path(tmp) / "bag")
                gusts = [
                    (g["start_s"], g["start_s"] + g["duration_s"])
                    for g in mission.data["disturbances"]
                ]
                metrics = mission_metrics(load_run(bag), mission.data["tolerances"], gusts=gusts)
            formation = metrics["formation"]
            u = result.cmd[:, :, 1:3]
            chatter = float(np.abs(np.diff(u, axis=0)).sum(axis=(0, 2)).mean() / result.time_s[-1])
            rows.append(
                {
                    "mission": name,
                    "controller": kind,
                    "tracking_rms_m": metrics["uavs"]["uav0"]["tracking_rms_m"],
                    "formation_max_m": max(
                        (f.get("max_outside_gusts_m", 0.0) for f in formation.values()),
                        default=None,
                    ),
                    "gust_peak_m": max(
                        (g["peak_m"] for f in formation.values() for g in f.get("gusts", [])),
                        default=None,
                    ),
                    "chattering_n_m_per_s": chatter,
                    "cost_us": statistics.median(costs),
                }
            )
            print(
                f"{name:14s} {kind:9s} tracking {rows[-1]['tracking_rms_m']:.4f} m"
                f"  chattering {chatter:.4f} N m/s  cost {rows[-1]['cost_us']:.1f} µs",
                flush=True,
            )
    return rows


def comparison_lines(rows: list[dict]) -> list[str]:
    def fmt(v, spec):
        return "-" if v is None else format(v, spec)

    lines = [
        "## Controller comparison",
        "",
        "The source claims LQR (position) + SMC (attitude) is as accurate and robust as a full SMC"
        " with less computation and less chattering. The same missions under each controller"
        " (in-process, identical gains inside the boundary layers, see"
        " `src/quad_controller/variants.py`): leader tracking RMS after 10 s, worst follower"
        " formation error from 15 s on outside the gust window, peak formation error under the"
        " gust, chattering as the total variation of U2 and U3 per second (mean over UAVs), and"
        " the controller's cost per step for one UAV.",
        "",
        "| mission | controller | tracking RMS [m] | formation max [m] | gust peak [m] |"
        " chattering [N m/s] | cost [µs/step] |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['mission']} | {r['controller']} | {fmt(r['tracking_rms_m'], '.4f')} |"
            f" {fmt(r['formation_max_m'], '.4f')} | {fmt(r['gust_peak_m'], '.3f')} |"
            f" {fmt(r['chattering_n_m_per_s'], '.4f')} | {fmt(r['cost_us'], '.1f')} |"
        )
    best = {}
    for r in rows:
        for key in ("tracking_rms_m", "chattering_n_m_per_s", "cost_us", "gust_peak_m"):
            if r[key] is not None:
                cur = best.get((r["mission"], key))
                if cur is None or r[key] < cur[1]:
                    best[(r["mission"], key)] = (r["controller"], r[key])
    lines += ["", "Lowest per mission and figure (measured, whichever way it came out):", ""]
    for (mission, key), (ctrl, value) in sorted(best.items()):
        lines.append(f"- {mission}, {key}: {ctrl} ({value:.4g})")
    return lines + [""]


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, {platform.system()}"


# -- the targets ----------------------------------------------------------------------------------
def in_process(mission, repeats: int) -> tuple[list[float], dict]:
    """Simulated s per wall s of ``repeats`` in-process runs, and the last run's step split;
    after a run of 0.05 s of the same mission that loads (or compiles) its kernels, the team's
    own (a first run of 64 UAVs or more compiles its parallel physics), so that no repeat
    times the compiler (a bench from a fresh clone read 0.75x for one of three 100-UAV runs)."""
    from swarm_bringup.simulator import simulate

    simulate(mission.with_duration(0.05))
    rtfs, split = [], {}
    for _ in range(repeats):
        result = simulate(mission)
        rtfs.append(result.real_time_factor)
        split = {k: v / result.wall_time_s for k, v in result.step_wall_s.items()}
    return rtfs, split


def in_process_subprocess(n: int, duration: float, timeout: float) -> float | None:
    """One in-process run of ``grid_mission(n)`` in a child process with a wall-time limit,
    after a run of two steps that loads the compiled kernels (numba's cache) and builds the team;
    its real-time factor, or None when they did not finish in time."""
    code = (
        "from swarm_bringup.scale import grid_mission\n"
        "from swarm_bringup.simulator import simulate\n"
        f"simulate(grid_mission({n}, duration_s=0.02))\n"
        f"print(simulate(grid_mission({n}, duration_s={duration})).real_time_factor)\n"
    )
    try:
        proc = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout
        )
    except subprocess.TimeoutExpired:
        return None
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr)
    return float(proc.stdout.strip().splitlines()[-1])


def ros(
    mission,
    repeats: int,
    single_process: bool = False,
    realtime: bool = False,
    process_per_uav: bool = False,
) -> list:
    """``repeats`` ROS 2 runs: ``(real-time factor, outcome, bag metrics)`` each."""
    from swarm_analysis.bagdata import load_run
    from swarm_analysis.metrics import uav_metrics
    from swarm_bringup.orchestrator import Orchestrator

    out = []
    for i in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            run_dir = Path(tmp) / f"run{i}"
            outcome = Orchestrator(
                mission,
                run_dir,
                realtime=realtime,
                single_process=single_process,
                process_per_uav=process_per_uav,
                progress=False,
            ).run()
            if outcome.failure:
                print(f"  run failed: {outcome.failure}", flush=True)
                out.append((None, outcome, None))
                break  # one failure says it: the repeats would take as long for nothing
            data = load_run(run_dir / "bag")
            bag_bytes = sum(f.stat().st_size for f in (run_dir / "bag").glob("*.mcap"))
            info = {
                "bag_bytes": bag_bytes,
                "uavs": {u: uav_metrics(t, 0.0) for u, t in data.uavs.items()},
                "deadlines": missed_deadlines(data, mission.control_period_ns),
                "latency_p99_ms": latency_p99_ms(data),
                "dropped": dropped_samples(data, mission),
            }
            out.append((outcome.sim_time_s / outcome.stepping_wall_s, outcome, info))
    return out


def missed_deadlines(data, period_ns: int) -> tuple[int, int]:
    """``(missed, due)``: odometry samples whose command was sent more than one control period
    after the odometry was (the bag's publish times: DDS source timestamps), or never."""
    missed = due = 0
    for track in data.uavs.values():
        due += len(track.odom_ns)
        answered = dict(zip(track.cmd_ns.tolist(), track.cmd_sent_ns.tolist(), strict=True))
        for stamp, sent in zip(track.odom_ns.tolist(), track.odom_sent_ns.tolist(), strict=True):
            cmd_sent = answered.get(stamp)
            if cmd_sent is None or cmd_sent - sent > period_ns:
                missed += 1
    return missed, due


def latency_p99_ms(data) -> float | None:
    """p99 of the odometry-to-command latency over every UAV's answered samples [ms]."""
    from swarm_analysis.metrics import command_latency_ms

    parts = [command_latency_ms(t) for t in data.uavs.values()]
    parts = [p for p in parts if p is not None]
    return float(np.percentile(np.concatenate(parts), 99)) if parts else None


def dropped_samples(data, mission) -> int:
    """Per-step samples missing from the bag (lockstep: every UAV has steps 0..K on odometry,
    setpoint and command)."""
    want = mission.step_count + 1
    return sum(
        max(0, want - len(t.odom_ns))
        + max(0, want - len(t.setpoint_ns))
        + max(0, want - len(t.cmd_ns))
        for t in data.uavs.values()
    )


def host_pace_s(repeats: int = 3) -> dict[str, list[float]]:
    """Wall time [s] of two fixed loops, ``repeats`` times each: 3 million pure-Python additions,
    and 50,000 rounds of numpy operations on 3-vectors (an addition, a norm, a division: the
    stack's per-step Python is mostly such calls). The host's pace when the bench ran, roughly:
    these loops are short and move with the moment as well as the hour (the Python loop read
    0.108 s and 0.17 s a minute apart on 2026-12-21 at 16:25). Neither they nor RotorPy's
    figure (:func:`rotorpy_rtf`) track the stack exactly: they are the hour's context."""
    out: dict[str, list[float]] = {"python": [], "numpy": []}
    a, b = np.array([1.0, 2.0, 3.0]), np.array([0.5, -1.0, 0.25])
    for _ in range(repeats):
        started = time.perf_counter()
        total = 0
        for i in range(3_000_000):
            total += i
        out["python"].append(time.perf_counter() - started)
        started = time.perf_counter()
        for _ in range(50_000):
            v = a + b
            v = v / np.linalg.norm(v)
        out["numpy"].append(time.perf_counter() - started)
    return out


def rotorpy_rtf(duration_s: float, repeats: int) -> tuple[str, list[float]] | None:
    """RotorPy's own simulator, if installed: one quadrotor (its Hummingbird parameters, its
    SE3 controller) flying a 2 m circle at 100 Hz for ``duration_s``, ``repeats`` times;
    ``(version, simulated s per wall s)``, or None without RotorPy. It integrates its model with
    scipy's ``solve_ivp`` every step; its default sensors (IMU, motion capture) run too."""
    try:
        from importlib.metadata import version

        from rotorpy.controllers.quadrotor_control import SE3Control
        from rotorpy.environments import Environment
        from rotorpy.trajectories.circular_traj import ThreeDCircularTraj
        from rotorpy.vehicles.hummingbird_params import quad_params
        from rotorpy.vehicles.multirotor import Multirotor
    except ImportError:
        return None
    rtfs = []
    for _ in range(repeats):
        env = Environment(
            vehicle=Multirotor(quad_params),
            controller=SE3Control(quad_params),
            trajectory=ThreeDCircularTraj(radius=np.array([2.0, 2.0, 0.0])),
            sim_rate=100,
        )
        started = time.perf_counter()
        result = env.run(t_final=duration_s, plot=False, animate_bool=False, verbose=False)
        wall = time.perf_counter() - started
        rtfs.append(float(result["time"][-1]) / wall)
    return version("rotorpy"), rtfs


PEERS = {
    "fire3": "RotorPy 1 UAV ~5x; crazyflow 1 drone ~30x",
    "grid100": "RotorPy (torch) 100 ~1x; crazyflow 100 ~19x; gym-pybullet-drones 100 ~0.5x",
    "ros5": "Crazyswarm2 sim 5 drones through ROS ~0.07x",
}
"""The peers' figures measured on this machine, quoted from the issue (RotorPy's one-vehicle
figure is measured in the run instead when it is installed: :func:`rotorpy_rtf`)."""


STEP_PARTS = ("physics", "control", "formation", "planner", "recording")


def ros_step_split(outcome, mission, in_process_split_ms: dict) -> dict:
    """CPU per lockstep step [ms] of all a ROS run's processes, split into the step's own work
    (physics, control, formation, planner, recording: what the same step costs in the in-process
    simulator) and the rest, ``messaging`` (DDS, executors, serialisation); ``wall`` the wall time
    per step [ms]."""
    steps = outcome.sim_time_s * 1e9 / mission.control_period_ns
    cpu_ms = sum(outcome.stepping_cpu_s.values()) / steps * 1e3
    work = {k: in_process_split_ms.get(k, 0.0) for k in STEP_PARTS}
    return {
        **work,
        "messaging": max(0.0, cpu_ms - sum(work.values())),
        "wall": outcome.stepping_wall_s / steps * 1e3,
    }


def scaling_figure(
    in_proc: dict, ros_lockstep: dict, splits: dict, ros_splits: dict, path: Path
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx, cx) = plt.subplots(1, 3, figsize=(18, 5))
    for label, series, style in (
        ("in-process simulator", in_proc, "o-"),
        ("ROS 2 lockstep, one process per node", ros_lockstep, "s-"),
    ):
        if series:
            ns = sorted(series)
            ax.plot(ns, [series[n] for n in ns], style, label=label)
    ax.axhline(1.0, color="0.5", lw=0.8, ls=":")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("UAVs in one formation N")
    ax.set_ylabel("simulated s per wall s")
    ax.set_title("Speed against team size (this machine)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    colours = {part: cycle[i] for i, part in enumerate((*STEP_PARTS, "messaging"))}

    def stacked(axes, split: dict, parts) -> None:
        ns = sorted(split)
        bottom = np.zeros(len(ns))
        for part in parts:
            values = np.array([split[n].get(part, 0.0) for n in ns])
            axes.bar([str(n) for n in ns], values, bottom=bottom, label=part, color=colours[part])
            bottom += values
        axes.legend()
        axes.grid(True, axis="y", alpha=0.3)

    stacked(bx, splits, STEP_PARTS)
    bx.set_xlabel("UAVs in one formation N (in-process)")
    bx.set_ylabel("wall time per control step [ms]")
    bx.set_title("Where an in-process step goes")
    if ros_splits:
        stacked(cx, ros_splits, (*STEP_PARTS, "messaging"))
        ns = sorted(ros_splits)
        cx.plot([str(n) for n in ns], [ros_splits[n]["wall"] for n in ns], "kD", label="wall time")
        cx.legend()
    cx.set_xlabel("UAVs in one formation N (ROS 2 lockstep, one process per node)")
    cx.set_ylabel("CPU per control step, all processes [ms]")
    cx.set_title("Where a ROS 2 lockstep step goes")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_section(path: Path, name: str, body: str) -> None:
    """Replace (or append) the ``<!-- name -->`` ... ``<!-- /name -->`` section of ``path``."""
    begin, end = f"<!-- {name} -->", f"<!-- /{name} -->"
    section = f"{begin}\n{body.rstrip()}\n{end}\n"
    text = path.read_text() if path.exists() else "# Performance\n"
    if begin in text:
        text = re.sub(re.escape(begin) + ".*?" + re.escape(end) + "\n?", section, text, flags=re.S)
    else:
        text = text.rstrip("\n") + "\n\n" + section
    path.write_text(text)


def main() -> int:
    from swarm_bringup.mission import load_mission
    from swarm_bringup.scale import grid_mission

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="one repeat, short runs")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "performance.md")
    parser.add_argument("--no-ros", action="store_true", help="in-process figures only")
    args = parser.parse_args()
    repeats = 1 if args.quick else args.repeats
    scale = 0.25 if args.quick else 1.0
    rows = []
    probe = {"last": host_probe_us(), "bracket": "-"}

    def mark() -> None:
        """The host's pace just before the next figure's measurement."""
        probe["last"] = host_probe_us()

    def add(name, values, unit, target=None, at_least=True, fmt="{:.2f}", peer="-", host="after"):
        """One figure; ``target`` a number (>= or < it passes) or ``"runs"`` (finishing
        passes). ``host``: ``"after"`` brackets the figure with the pace taken at the last
        :func:`mark` (or figure) and one taken now; ``"same"`` repeats the last figure's
        bracket (a figure of the same runs); ``None`` leaves it out."""
        if host == "after":
            now = host_probe_us()
            probe["bracket"] = f"{probe['last']:.1f}..{now:.1f}"
            probe["last"] = now
        bracket = probe["bracket"] if host is not None else "-"
        values = [v for v in values if v is not None]
        if target == "runs":
            goal = "runs"
        else:
            goal = "-" if target is None else f"{'>=' if at_least else '<'} {target:g}"
        if not values:
            rows.append((name, "-", "-", unit, goal, "short (did not finish)", bracket, peer))
            print(f"{name:62s} did not finish", flush=True)
            return None
        med, lo, hi = median_spread(values)
        verdict = "-"
        if target == "runs":
            verdict = "pass"
        elif target is not None:
            verdict = "pass" if (med >= target if at_least else med < target) else "short"
        rows.append(
            (
                name,
                fmt.format(med),
                f"{fmt.format(lo)}..{fmt.format(hi)}",
                unit,
                goal,
                verdict,
                bracket,
                peer,
            )
        )
        print(
            f"{name:62s} {fmt.format(med):>9s} {unit:16s} {goal:>8s}  {verdict:5s}  host {bracket}",
            flush=True,
        )
        return med

    from swarm_bringup import kernel_cache

    # Every node kind's kernels compiled or loaded first, as a ROS run does before its nodes
    # start: from a fresh clone the first in-process repeat timed the compiler too.
    kernel_cache.ensure_warm(Path(tempfile.gettempdir()) / "firefly-bench-kernel-fill.log")
    pace = host_pace_s()
    rotorpy = rotorpy_rtf(20.0 * scale, repeats)
    fire_peer = PEERS["fire3"]
    if rotorpy is not None:
        fire_peer = (
            f"RotorPy {rotorpy[0]} 1 UAV {median_spread(rotorpy[1])[0]:.1f}x (measured in this"
            " run, below); crazyflow 1 drone ~30x"
        )
    fire = load_mission("fire").with_duration(200.0 * scale)
    rtfs, fire_split = in_process(fire, repeats)
    add("in-process, fire (3 UAVs, 200 s)", rtfs, "sim s / wall s", 100.0, peer=fire_peer)
    if rotorpy is not None:
        add(
            f"  peer: RotorPy {rotorpy[0]}, 1 quadrotor at 100 Hz (its own simulator)",
            rotorpy[1],
            "sim s / wall s",
            peer="measured in this run",
            host="same",
        )
    rtfs, split100 = in_process(grid_mission(100, duration_s=5.0 * scale), repeats)
    med100 = add(
        "in-process, 100 UAVs in one formation", rtfs, "sim s / wall s", 20.0, peer=PEERS["grid100"]
    )
    if med100:
        add(
            "in-process, 100 UAVs: vehicle-seconds per wall second",
            [100 * r for r in rtfs],
            "UAV s / wall s",
            2000.0,
            fmt="{:.0f}",
            host="same",
        )
    mark()
    rtf1000 = in_process_subprocess(1000, 0.2, timeout=60.0 if args.quick else 900.0)
    add(
        "in-process, 1,000 UAVs in one formation (0.2 s, warm)",
        [rtf1000],
        "sim s / wall s",
        "runs",
    )

    in_proc_curve, splits = {}, {}
    for n in (1, 3, 10, 30, 100):
        mission = grid_mission(n, duration_s=(10.0 if n <= 30 else 5.0) * scale)
        r, split = in_process(mission, 1)
        in_proc_curve[n] = r[0]
        steps = mission.step_count + 1
        splits[n] = {k: v * (mission.duration_s / r[0]) / steps * 1e3 for k, v in split.items()}
    ros_curve, ros_splits = {}, {}
    if not args.no_ros:
        # The whole mission (``fire``), as in-process: its fighting phase (the ground
        # station's heaviest ticks) is part of the figure (its first 40 s ran ~1.5x faster).
        mark()
        runs = ros(fire, repeats)
        add(
            "ROS 2 lockstep, fire (3 UAVs, 200 s), one process per node",
            [r for r, _, _ in runs],
            "sim s / wall s",
            2.0,
        )
        _, outcome, info = next((r for r in reversed(runs) if r[2] is not None), runs[-1])
        add(
            "  peak memory of the largest node process",
            [max(outcome.peak_rss_mb.values())],
            "MB",
            100.0,
            at_least=False,
            fmt="{:.0f}",
            host="same",
        )
        minutes = fire.duration_s / 60.0
        add(
            "  bag size per UAV-minute (fire)",
            [info["bag_bytes"] / 1e6 / (3 * minutes)],
            "MB",
            fmt="{:.2f}",
            host="same",
        )
        add(
            "  per-step samples dropped",
            [float(info["dropped"])],
            "samples",
            1.0,
            at_least=False,
            fmt="{:.0f}",
            host="same",
        )
        for n, target, dur in ((5, 1.5, 10.0), (20, 0.3, 5.0)):
            runs = ros(grid_mission(n, duration_s=dur * scale * 2), repeats)
            med = add(
                f"ROS 2 lockstep, {n} UAVs, one process per node",
                [r for r, _, _ in runs],
                "sim s / wall s",
                target,
                peer=PEERS["ros5"] if n == 5 else "-",
            )
            ros_curve[n] = med
        runs = ros(fire, repeats, single_process=True)
        add(
            "ROS 2 lockstep --single-process, fire (3 UAVs, 200 s)",
            [r for r, _, _ in runs],
            "sim s / wall s",
            10.0,
        )
        for n, target, dur in ((5, 6.0, 10.0), (20, 1.5, 5.0)):
            runs = ros(grid_mission(n, duration_s=dur * scale * 2), repeats, single_process=True)
            add(
                f"ROS 2 lockstep --single-process, {n} UAVs",
                [r for r, _, _ in runs],
                "sim s / wall s",
                target,
            )
        for n in (1, 3, 10):
            mission = grid_mission(n, duration_s=10.0 * scale)
            runs = ros(mission, 1)
            ros_curve[n] = runs[0][0]
            if runs[0][0] is not None:
                ros_splits[n] = ros_step_split(runs[0][1], mission, splits[n])
        mark()
        # one process per UAV is `swarm run --realtime`'s layout; one per node for comparison
        for per_uav, how in ((True, ""), (False, " --process-per-node")):
            runs = ros(
                grid_mission(5, duration_s=20.0 * scale),
                repeats,
                realtime=True,
                process_per_uav=per_uav,
            )
            runs = [r for r in runs if r[2] is not None]
            missed = [100.0 * i["deadlines"][0] / max(1, i["deadlines"][1]) for _, _, i in runs]
            add(
                f"ROS 2 realtime{how}, 5 UAVs at 100 Hz: odometry samples no command answered",
                missed,
                "%",
                0.1,
                at_least=False,
                fmt="{:.3f}",
            )
            # From the DDS source timestamps the recorder keeps as publish times.
            latencies = [i["latency_p99_ms"] for _, _, i in runs if i["latency_p99_ms"] is not None]
            name = f"ROS 2 realtime{how}, 5 UAVs: odometry-to-command latency p99"
            if latencies:
                add(name, latencies, "ms", 5.0, at_least=False, fmt="{:.2f}", host="same")
            else:
                rows.append((name, "-", "-", "ms", "< 5", "not measured", "-", "-"))
                print(f"{name:62s} not measured", flush=True)
    mark()
    add(
        "controller step (LQR + SMC, 1 UAV)", bench_controller_us(5000, repeats), "µs", fmt="{:.1f}"
    )
    add(
        "dynamics step (10 RK4 sub-steps, 1 UAV)",
        bench_dynamics_us(2000, repeats),
        "µs",
        fmt="{:.1f}",
    )
    scaling_figure(
        in_proc_curve, ros_curve, splits, ros_splits, args.out.parent / "img" / "scaling.png"
    )
    comparison = [] if args.quick else controller_comparison(repeats)
    pace_end = host_pace_s()
    for loop, name in (
        ("python", "3 million Python additions (at the start and the end)"),
        ("numpy", "50,000 numpy operations on 3-vectors (start and end)"),
    ):
        add(f"host pace: {name}", pace[loop] + pace_end[loop], "s", fmt="{:.3f}", host=None)
    names = {"formation": "formation (the leaders' references and the formation layer)"}
    split_text = ", ".join(f"{names.get(k, k)} {100 * v:.0f} %" for k, v in fire_split.items())
    lines = [
        "## Speed targets (`make bench`)",
        "",
        "Written by `make bench` (`scripts/bench.py`); each figure is the median of "
        f"{repeats} runs, with min..max. ROS runs exclude process start-up (measured from "
        "the run's start event to its end). 'grid' missions: one leader and N - 1 l-ψ followers"
        " in rows behind it (`swarm_bringup/scale.py`). 'host': the host's pace just before and"
        " just after the figure was measured, as the time of one compiled controller step"
        " (LQR + SMC, one UAV) in µs: 1.6 in 2026-12-21's benches until 16:41; twice that is a"
        " host at half its speed, and the figures measured then read about that much lower.",
        "",
        f"Machine: {machine()}. Measured {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.",
        "",
        "| figure | median | spread | unit | target | verdict | host µs | peers on this machine |",
        "|---|---:|---:|---|---:|---|---:|---|",
        *[f"| {' | '.join(row)} |" for row in rows],
        "",
        f"Where the in-process `fire` run's wall time goes: {split_text}.",
        *(["", "ROS 2 figures: not measured in this run (`--no-ros`)."] if args.no_ros else []),
        "",
        "![scaling](img/scaling.png)",
        "",
    ]
    write_section(args.out, "bench", "\n".join(lines))
    if comparison:
        write_section(args.out, "controller-comparison", "\n".join(comparison_lines(comparison)))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
