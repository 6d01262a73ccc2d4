"""Soak: a long lockstep observation mission with 5 UAVs, ``python scripts/soak.py``.

The leader orbits the 16 m x 32 m ellipse of eq (27) (period 60 s, like a UAV circling a fire
front) with four l-psi followers in rows behind it (``swarm_bringup.scale.grid_offsets``), through
the ROS 2 stack in lockstep, one process per node, for ``--minutes`` of simulated time (30 by
default: about 70 minutes of wall time on 2 cores). While it flies, the resident memory of every
node process is read from ``/proc`` every ``--every`` seconds. Afterwards: each process's
growth from its first sample after the start-up minute to its last, the per-step samples in the
bag against the steps simulated (nothing dropped), and the bag's message counts against its
``metadata.yaml`` (bag complete). Writes its section of ``docs/reliability.md``; exits non-zero
when memory grew more than 10 %, a sample is missing or the bag is incomplete.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
GROWTH_LIMIT = 0.10


def soak_mission(path: Path, minutes: float) -> Path:
    """``grid_mission(5)`` with the leader on the ellipse of eq (27) instead of a straight leg."""
    import copy

    from swarm_bringup.scale import grid_mission

    data = copy.deepcopy(grid_mission(5, duration_s=60.0 * minutes, spacing_m=3.0).data)
    start = [17.0, -0.5, 0.0]
    for uav in data["uavs"]:
        x, y, z = uav["initial_position"]
        uav["initial_position"] = [start[0] + x, start[1] + y, z]
    data.update(
        name="soak-orbit-5",
        description="5 UAVs: the leader orbits eq (27), four l-psi followers behind it (soak)",
        reference={
            "type": "ellipse",
            "centre": [0.0, 0.0, 2.0],
            "semi_axes": [16.0, 32.0],
            "period": 60.0,
        },
    )
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def main() -> int:
    from swarm_analysis.bagdata import load_run
    from swarm_bringup.orchestrator import peak_rss_mb

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=30.0, help="simulated minutes")
    parser.add_argument("--every", type=float, default=30.0, help="memory sample period [s]")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "reliability.md")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        mission = soak_mission(Path(tmp) / "soak.yaml", args.minutes)
        run = Path(tmp) / "run"
        started = time.monotonic()
        proc = subprocess.Popen(
            [sys.executable, "-m", "swarm_bringup.cli", "run", str(mission), "--out", str(run),
             "--no-progress", "--no-figures"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        samples: dict[str, list[tuple[float, float]]] = {}
        while proc.poll() is None:
            info_file = run / "processes.json"
            if info_file.exists():
                for label, pid in json.loads(info_file.read_text())["processes"].items():
                    mb = peak_rss_mb(pid, "VmRSS")
                    if mb is not None:
                        samples.setdefault(label, []).append((time.monotonic() - started, mb))
            try:
                proc.wait(timeout=args.every)
            except subprocess.TimeoutExpired:
                pass
        out, err = proc.communicate()
        wall_s = time.monotonic() - started
        data = load_run(run / "bag")
        summary = json.loads((run / "summary.json").read_text())
        meta = yaml.safe_load((run / "bag" / "metadata.yaml").read_text())
        info = meta["rosbag2_bagfile_information"]
        meta_counts = {
            t["topic_metadata"]["name"]: t["message_count"]
            for t in info["topics_with_message_count"]
        }
    steps = int(round(60.0 * args.minutes * 100)) + 1
    missing = {
        uav: steps - min(len(t.odom_ns), len(t.setpoint_ns), len(t.cmd_ns))
        for uav, t in data.uavs.items()
    }
    complete = meta_counts == data.counts
    growth = {}
    for label, series in sorted(samples.items()):
        settled = [mb for t, mb in series if t >= 60.0] or [mb for _t, mb in series]
        growth[label] = (settled[0], max(settled), settled[-1])
    worst = max(((hi - first) / first for first, hi, _ in growth.values()), default=0.0)
    ok = proc.returncode == 0 and worst <= GROWTH_LIMIT and not any(missing.values()) and complete
    stamp = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    lines = [
        "## Soak (`python scripts/soak.py`)",
        "",
        f"5 UAVs in lockstep, one process per node: the leader orbits eq (27), four l-psi"
        f" followers; {args.minutes:g} simulated minutes in {wall_s / 60:.1f} wall minutes"
        f" ({summary.get('real_time_factor', 0):.2f}x), exit {proc.returncode}. Measured"
        f" {stamp}.",
        "",
        f"- Per-step samples missing from the bag (of {steps} per UAV and topic):"
        f" {sum(missing.values())}; bag complete (message counts equal `metadata.yaml`):"
        f" {'yes' if complete else 'no'}.",
        f"- Largest memory growth of a node process after its first minute: {worst * 100:.1f} %"
        f" (limit {GROWTH_LIMIT * 100:.0f} %).",
        "",
        "| process | RSS after 1 min [MB] | peak [MB] | at the end [MB] |",
        "|---|---:|---:|---:|",
    ]
    lines += [f"| {k} | {a:.0f} | {b:.0f} | {c:.0f} |" for k, (a, b, c) in growth.items()]
    text = args.out.read_text()
    block = "<!-- soak -->\n" + "\n".join(lines) + "\n<!-- /soak -->"
    if "<!-- soak -->" in text:
        text = re.sub(r"<!-- soak -->.*?<!-- /soak -->", lambda _m: block, text, flags=re.S)
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    args.out.write_text(text)
    print("\n".join(lines))
    if proc.returncode != 0:
        print(err, file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
