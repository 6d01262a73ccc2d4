"""``make bench``: speed of the stack, measured in one run on this machine.

Prints and writes ``docs/performance.md``: simulated seconds per wall second for the in-process
simulator and for the ROS 2 lockstep run of ``ellipse`` (one process per node, and composed in
one process), and the per-step cost of the controller and of the dynamics in microseconds.
Each figure is the median of several repetitions, with its spread (min..max).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def median_spread(values: list[float]) -> tuple[float, float, float]:
    return statistics.median(values), min(values), max(values)


def bench_in_process(duration: float, repeats: int) -> list[float]:
    from swarm_bringup.mission import load_mission
    from swarm_bringup.simulator import simulate

    mission = load_mission("ellipse").with_duration(duration)
    return [simulate(mission).real_time_factor for _ in range(repeats)]


def bench_ros(duration: float, repeats: int, single_process: bool) -> list[float]:
    from swarm_bringup.mission import load_mission
    from swarm_bringup.orchestrator import Orchestrator

    mission = load_mission("ellipse").with_duration(duration)
    out = []
    for i in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            outcome = Orchestrator(
                mission, Path(tmp) / f"run{i}", single_process=single_process, progress=False
            ).run()
            if outcome.failure:
                raise RuntimeError(outcome.failure)
            out.append(outcome.sim_time_s / outcome.stepping_wall_s)
    return out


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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--duration", type=float, default=10.0, help="simulated s per ROS run")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "performance.md")
    args = parser.parse_args()

    rows = []

    def add(name, values, unit, fmt="{:.2f}"):
        med, lo, hi = median_spread(values)
        rows.append((name, fmt.format(med), f"{fmt.format(lo)}..{fmt.format(hi)}", unit))
        print(
            f"{name:58s} {fmt.format(med):>10s} {unit}  ({fmt.format(lo)}..{fmt.format(hi)})",
            flush=True,
        )

    add(
        "in-process simulator, ellipse (1 UAV)",
        bench_in_process(20.0, args.repeats),
        "sim s / wall s",
    )
    add(
        "ROS 2 lockstep, ellipse, one process per node (5 processes)",
        bench_ros(args.duration, args.repeats, single_process=False),
        "sim s / wall s",
    )
    add(
        "ROS 2 lockstep, ellipse, --single-process",
        bench_ros(args.duration, args.repeats, single_process=True),
        "sim s / wall s",
    )
    add(
        "controller step (LQR + SMC, 1 UAV)",
        bench_controller_us(5000, args.repeats),
        "µs",
        "{:.1f}",
    )
    add(
        "dynamics step (10 RK4 sub-steps, 1 UAV)",
        bench_dynamics_us(2000, args.repeats),
        "µs",
        "{:.1f}",
    )
    comparison = controller_comparison(args.repeats)

    lines = [
        "# Performance",
        "",
        "Written by `make bench` (`scripts/bench.py`); each figure is the median of "
        f"{args.repeats} runs, with min..max. ROS runs exclude process start-up (measured from "
        "the run's start event to its end).",
        "",
        f"Machine: {machine()}. Measured {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.",
        "",
        "| figure | median | spread | unit |",
        "|---|---:|---:|---|",
        *[f"| {n} | {m} | {s} | {u} |" for n, m, s, u in rows],
        "",
        *comparison_lines(comparison),
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
