"""Lost and late messages between UAVs, measured: ``python scripts/lost_messages.py``.

The diamond's leader and one follower fly in realtime while the follower's formation node hears
the leader's odometry through the stack's transport harness (:mod:`swarm_interfaces.impairment`,
``SWARM_IMPAIR``): a share of the messages lost, the others late. Each row is one run, read back
from its bag: the follower's formation error once settled, how many of the leader's messages the
follower's node dropped and delayed (its diagnostics), its ``formation.leader_silent`` reports.
The last row cuts the leader off for 3 s: the follower holds and reports it, then re-joins.
Writes its section of ``docs/reliability.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
CASES = [
    {"loss": 0.0, "delay_s": 0.0},
    {"loss": 0.05, "delay_s": 0.02},
    {"loss": 0.05, "delay_s": 0.1},
    {"loss": 0.2, "delay_s": 0.02},
    {"loss": 0.2, "delay_s": 0.1},
    {"loss": 0.5, "delay_s": 0.02},
    {"loss": 0.5, "delay_s": 0.1},
    {"loss": 1.0, "delay_s": 0.0, "start_s": 10.0, "end_s": 13.0},
]
SETTLE_S = 8.0


def pair_mission(path: Path, duration_s: float) -> Path:
    """The diamond's leader and its first follower (realtime keeps up with two UAVs here)."""
    from swarm_bringup.mission import builtin_missions

    diamond = yaml.safe_load(builtin_missions()["diamond"].read_text())
    mission = dict(diamond, name="pair", duration_s=duration_s, uavs=diamond["uavs"][:2])
    first = dict(diamond["formation"]["schedule"][0])
    first["followers"] = {"uav1": first["followers"]["uav1"]}
    mission["formation"] = dict(diamond["formation"], schedule=[first])
    path.write_text(yaml.safe_dump(mission))
    return path


def settled_error(data, from_s: float) -> np.ndarray:
    """The follower's formation error [m] from ``from_s`` on (the stamps it was computed at)."""
    from swarm_analysis.formation import formation_errors

    stamps, errors = formation_errors(data)
    t = (stamps - data.start_ns) / 1e9
    err = errors["uav1"]
    return err[(t >= from_s) & np.isfinite(err)]


def follower_counters(data) -> dict:
    final = [d for d in data.diagnostics if d["source"] == "uav1_formation"]
    return final[-1]["values"] if final else {}


def one_run(mission: Path, out: Path, case: dict) -> dict:
    from swarm_analysis.bagdata import load_run

    env = dict(os.environ, SWARM_IMPAIR=json.dumps({"uav": "uav0", "seed": 1, **case}))
    proc = subprocess.run(
        [sys.executable, "-m", "swarm_bringup.cli", "run", str(mission), "--realtime",
         "--out", str(out), "--no-progress", "--no-figures"],
        capture_output=True, text=True, timeout=900, env=env,
    )  # fmt: skip
    row = {**case, "exit": proc.returncode}
    if not (out / "bag").exists():
        row["error"] = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "no bag"
        return row
    data = load_run(out / "bag")
    quiet = settled_error(data, SETTLE_S)
    if "start_s" in case:  # the cut: its own window, and the rest
        t_cut = case["start_s"]
        quiet = settled_error(data, t_cut + 6.0)
    counters = follower_counters(data)
    row.update(
        rms_m=float(np.sqrt(np.mean(quiet**2))) if len(quiet) else None,
        max_m=float(np.max(quiet)) if len(quiet) else None,
        dropped=int(float(counters.get("impairment dropped", 0))),
        delayed=int(float(counters.get("impairment delayed", 0))),
        silent=[e for e in data.events if e["kind"] == "formation.leader_silent"],
        heard=[e for e in data.events if e["kind"] == "formation.leader_heard"],
        start_ns=data.start_ns,
    )
    return row


def table(rows: list[dict], duration: float) -> list[str]:
    stamp = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    lines = [
        "## Lost and late messages (`python scripts/lost_messages.py`)",
        "",
        f"Realtime, the diamond's leader and one follower for {duration:g} s on this machine; the"
        " follower's formation node hears the leader's odometry through the transport harness"
        " (`SWARM_IMPAIR`): each message lost with the given probability, the others delivered"
        " late by the given delay. Follower formation error from"
        f" {SETTLE_S:g} s on (for the cut, from 6 s after it); messages the follower's node"
        " dropped and delayed (its diagnostics); `formation.leader_silent` / `leader_heard`"
        f" reports (timeout: the mission's lease, 0.5 s). Measured {stamp}, one run per row.",
        "",
        "| loss | delay [ms] | window [s] | exit | follower RMS [m] | follower max [m] |"
        " dropped | delayed | silent / heard (s after the start) |",
        "|---:|---:|---|---:|---:|---:|---:|---:|---|",
    ]

    def f(v, spec=".3f"):
        return "-" if v is None else format(v, spec)

    for r in rows:
        window = f"{r['start_s']:g}-{r['end_s']:g}" if "start_s" in r else "all"
        head = f"| {r['loss']:g} | {r['delay_s'] * 1e3:g} | {window} | {r['exit']} |"
        if "error" in r:
            lines.append(f"{head} {r['error']} | | | | |")
            continue
        reports = ", ".join(
            f"{e['kind'].split('_')[-1]} {(e['stamp_ns'] - r['start_ns']) / 1e9:.2f}"
            for e in sorted(r["silent"] + r["heard"], key=lambda e: e["stamp_ns"])
        )
        lines.append(
            f"{head} {f(r['rms_m'])} | {f(r['max_m'])} | {r['dropped']} | {r['delayed']} |"
            f" {reports or 'none'} |"
        )
    return lines + [""]


def write_section(lines: list[str], path: Path) -> None:
    text = path.read_text()
    block = "<!-- lost-messages -->\n" + "\n".join(lines) + "<!-- /lost-messages -->"
    pattern = r"<!-- lost-messages -->.*?<!-- /lost-messages -->"
    if "<!-- lost-messages -->" in text:
        text = re.sub(pattern, lambda _m: block, text, flags=re.S)
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    path.write_text(text)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "reliability.md")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        mission = pair_mission(Path(tmp) / "pair.yaml", args.duration)
        for k, case in enumerate(CASES):
            row = one_run(mission, Path(tmp) / f"run{k}", case)
            print({k: v for k, v in row.items() if k not in ("silent", "heard")}, flush=True)
            rows.append(row)
    write_section(table(rows, args.duration), args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
