"""Fault sweep over a mission: which UAV fails, when, and how badly.

For every UAV of the mission (``fire`` by default), every onset time and every γ in 0.1 steps,
rotor 1 of that UAV loses γ of its thrust (a step) and the mission runs on, in-process, for
``--after`` seconds. Each row of the table is read back from the run's bag: the UAV's own
detection latency and final estimate, what happened to it (degraded, landed, terminated), who
led afterwards, how long the remaining team took to re-form (formation error back under
0.1 m), the peak and final formation error of the UAVs still in the team, and the minimum
separation of all UAVs (the failing one included). Runs in parallel on all cores; writes the
table into ``docs/performance.md`` (one section per mission).

    python scripts/fault_sweep.py [--mission fire] [--onsets 50 100] [--after 30] [--jobs N]
"""

from __future__ import annotations

import argparse
import os
import re
import tempfile
import time
from multiprocessing import Pool
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def run_case(case: tuple[str, str, float, float, float]) -> dict:
    from swarm_analysis.bagdata import load_run
    from swarm_analysis.faults import injected_faults, team_changes
    from swarm_analysis.formation import formation_errors, min_separation
    from swarm_bringup.mission import load_mission, parse_mission
    from swarm_bringup.simulator import simulate, write_run_bag

    name, uav, onset, gamma, after = case
    data = dict(load_mission(name).data)
    data["faults"] = [{"uav": uav, "rotor": 1, "gamma": gamma, "start_s": onset}]
    data["duration_s"] = onset + after
    mission = parse_mission(data, f"{name}+{uav}@{onset:g}s/gamma{gamma:g}")
    with tempfile.TemporaryDirectory() as tmp:
        write_run_bag(simulate(mission), Path(tmp) / "bag")
        run = load_run(Path(tmp) / "bag")
    (fault,) = injected_faults(run) or [None]
    changes = team_changes(run)
    stamps, errors = formation_errors(run)
    t = (stamps - stamps[0]) / 1e9
    lost = {c["uav"] for c in changes}
    leader = changes[0]["leader_after"] if changes else run.uav_names[0]
    window = t >= onset
    team = [n for n in errors if n not in lost and n != leader]
    peak = max((float(np.nanmax(errors[n][window])) for n in team), default=float("nan"))
    final = max((float(errors[n][-1]) for n in team), default=float("nan"))
    reform = max((r["reform_s"] for c in changes for r in c["followers"].values()), default=None)
    return {
        "uav": uav,
        "onset_s": onset,
        "gamma": gamma,
        "latency_s": None if fault is None else fault["latency_s"],
        "estimate_error": None if fault is None else fault["estimate_error"],
        "outcome": "undetected" if fault is None else fault["outcome"],
        "leader_after": leader,
        "reform_s": reform,
        "peak_error_m": peak,
        "final_error_m": final,
        "min_separation_m": min_separation(run)["distance_m"],
    }


def _fmt(value, spec: str) -> str:
    return (
        "-"
        if value is None or (isinstance(value, float) and np.isnan(value))
        else format(value, spec)
    )


def table(rows: list[dict]) -> str:
    head = (
        "| UAV | onset [s] | γ | detected after [s] | |γ̂ - γ| | outcome | leader after |"
        " re-formed after [s] | peak error [m] | final error [m] | min separation [m] |\n"
        "|---|---:|---:|---:|---:|---|---|---:|---:|---:|---:|\n"
    )
    lines = [
        f"| {r['uav']} | {r['onset_s']:g} | {r['gamma']:.1f} | {_fmt(r['latency_s'], '.2f')} |"
        f" {_fmt(r['estimate_error'], '.3f')} | {r['outcome']} | {r['leader_after']} |"
        f" {_fmt(r['reform_s'], '.1f')} | {_fmt(r['peak_error_m'], '.3f')} |"
        f" {_fmt(r['final_error_m'], '.3f')} | {_fmt(r['min_separation_m'], '.2f')} |"
        for r in rows
    ]
    return head + "\n".join(lines) + "\n"


def main() -> None:
    from swarm_bringup.mission import load_mission

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--mission", default="fire", help="built-in mission or file")
    parser.add_argument("--onsets", type=float, nargs="+", default=[50.0, 100.0])
    parser.add_argument("--after", type=float, default=30.0, help="seconds flown after the fault")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "performance.md")
    args = parser.parse_args()
    gammas = [round(0.1 * k, 1) for k in range(1, 11)]
    cases = [
        (args.mission, uav, onset, g, args.after)
        for uav in load_mission(args.mission).uav_names
        for onset in args.onsets
        for g in gammas
    ]
    started = time.perf_counter()
    with Pool(args.jobs) as pool:
        rows = pool.map(run_case, cases, chunksize=1)
    wall = time.perf_counter() - started
    ok = [
        r
        for r in rows
        if r["min_separation_m"] >= 0.5
        and (r["reform_s"] is None or r["reform_s"] < 15.0)
        and (r["outcome"] != "degraded" or r["peak_error_m"] < 0.2)
    ]
    begin, end = f"<!-- fault-sweep {args.mission} -->", f"<!-- /fault-sweep {args.mission} -->"
    onsets = ", ".join(f"{o:g} s" for o in args.onsets)
    section = (
        f"{begin}\n## Fault sweep: `{args.mission}`"
        f" (`python scripts/fault_sweep.py --mission {args.mission}`)\n\n"
        f"Rotor 1 of one UAV loses γ of its thrust (a step) at {onsets}, and the mission flies"
        f" on for {args.after:g} s; in-process, every row read back from its bag ({len(rows)}"
        f" runs in {wall:.0f} s on {args.jobs} processes). γ >= 0.44 (the rotor can no longer"
        f" carry its quarter of the weight with a 15 % margin) costs the team the UAV; below,"
        f" the UAV compensates and the team slows down. 'peak' and 'final' error are the"
        f" largest formation error among the followers still in the team from the onset on,"
        f" and at the end."
        f" {len(ok)} of {len(rows)} runs keep every UAV at least 0.5 m apart, re-form within"
        f" 15 s and keep a degraded UAV within 0.2 m.\n\n" + table(rows) + f"{end}\n"
    )
    text = args.out.read_text() if args.out.exists() else "# Performance\n"
    if begin in text:
        text = re.sub(re.escape(begin) + ".*?" + re.escape(end) + "\n?", section, text, flags=re.S)
    else:
        text = text.rstrip("\n") + "\n\n" + section
    args.out.write_text(text)
    print(table(rows))
    print(f"{len(ok)}/{len(rows)} runs pass; written to {args.out}")


if __name__ == "__main__":
    main()
