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
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
