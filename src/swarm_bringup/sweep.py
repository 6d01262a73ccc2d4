"""Parameter sweeps and Monte Carlo runs on the in-process simulator (``swarm sweep``).

A sweep is the cartesian product of ``--set PATH=V1,V2,...`` assignments (``PATH`` a dotted path
into the mission, list items by index: ``uavs.1.airframe.mass_kg``, ``faults.0.gamma``,
``noise.turbulence.force_n``) times ``--seeds`` seeds. Seed ``k`` sets ``noise.seed`` (wind and
sensor noise) and, in a fire mission, ``fire.sensors.seed`` (detection misses and false alarms).
Every case is validated before anything runs, then flown on the in-process simulator, recorded to
a bag in a scratch folder and scored from it exactly as ``swarm sim`` scores a run (so a row of
the sweep equals the summary of a single run of that case). Cases run on a process pool
(``--jobs``, default every core) or, given ``--cluster ADDRESS``, on a Dask distributed cluster:
Dask because it is pure Python, installs from PyPI in seconds, and starts a local cluster in a
test; Ray would bring a 60 MB native runtime for the same map over independent cases.

Results: ``sweep.csv`` and ``sweep.parquet`` (one row per case, sorted by case index) and
``sweep.png`` (each metric but the real-time factor against the first swept parameter, every
seed a point, the median a line).
"""

from __future__ import annotations

import copy
import csv
import itertools
import os
import tempfile
from pathlib import Path

import yaml

from swarm_bringup.mission import Mission, parse_mission
from swarm_bringup.schema import MissionError

METRICS = (
    "passed",
    "failed_checks",
    "tracking_rms_m",
    "formation_max_m",
    "min_separation_m",
    "detection_latency_s",
    "reform_s",
    "real_time_factor",
)
"""The columns each case reports besides its parameters and seed."""


def parse_assignment(text: str) -> tuple[str, list]:
    """``"PATH=V1,V2"`` -> ``(PATH, [V1, V2])``; values are YAML scalars (``1.5``, ``true``)."""
    path, sep, values = text.partition("=")
    if not sep or not path.strip() or not values.strip():
        raise MissionError(f"--set {text!r}: expected PATH=V1,V2,... (e.g. faults.0.gamma=0.2,0.5)")
    parsed = []
    for v in values.split(","):
        try:
            parsed.append(yaml.safe_load(v))
        except yaml.YAMLError:
            raise MissionError(f"--set {path}: {v!r} is not a value") from None
    return path.strip(), parsed


def set_path(data: dict, path: str, value) -> None:
    """Set ``data[path]`` for a dotted path (list items by index). Every step but the last must
    exist in the mission (defaults filled in); a new last key is checked by the mission schema,
    so a typo is an error either way, never a silent no-op."""
    keys = path.split(".")
    node = data
    for depth, key in enumerate(keys):
        where = ".".join(keys[: depth + 1])
        last = depth == len(keys) - 1
        if isinstance(node, list):
            if not key.isdigit() or int(key) >= len(node):
                raise MissionError(f"--set {path}: {where}: no item {key} (list of {len(node)})")
            key = int(key)
        elif not isinstance(node, dict) or (key not in node and not last):
            raise MissionError(f"--set {path}: {where}: no such field in the mission")
        if last:
            node[key] = value
        else:
            node = node[key]


def sweep_cases(mission: Mission, assignments: list[tuple[str, list]], seeds: int) -> list[dict]:
    """Every case: ``{"case", "params": {path: value}, "seed"}``; each case's mission is
    validated here (a bad value fails before anything runs)."""
    if seeds < 1:
        raise MissionError(f"--seeds: must be at least 1 (got {seeds})")
    paths = [p for p, _ in assignments]
    cases = []
    for values in itertools.product(*[v for _, v in assignments]):
        for seed in range(seeds):
            case = {
                "case": len(cases),
                "params": dict(zip(paths, values, strict=True)),
                "seed": seed,
            }
            case_mission(mission, case)  # validates
            cases.append(case)
    return cases


def case_mission(mission: Mission, case: dict) -> Mission:
    """The mission of one case: its parameters and its seed applied, validated."""
    data = copy.deepcopy(mission.data)
    for path, value in case["params"].items():
        set_path(data, path, value)
    data["noise"]["seed"] = int(case["seed"])
    if data.get("fire"):
        data["fire"]["sensors"]["seed"] = int(case["seed"])
    label = ", ".join(f"{p}={v}" for p, v in case["params"].items()) or "no parameters"
    return parse_mission(data, f"{mission.name} ({label}, seed {case['seed']})")


def case_row(summary: dict) -> dict:
    """The sweep's columns from a run's summary (``metrics`` as in ``summary.json``)."""
    metrics = summary["metrics"]
    tracking = [u["tracking_rms_m"] for u in metrics["uavs"].values() if u.get("tracking_rms_m")]
    formation = [
        f["max_outside_gusts_m"]
        for f in metrics["formation"].values()
        if "max_outside_gusts_m" in f
    ]
    latency = [f["latency_s"] for f in metrics["faults"] if f["latency_s"] is not None]
    reform = [r["reform_s"] for c in metrics["team_changes"] for r in c["followers"].values()]
    sep = metrics["min_separation"]
    return {
        "passed": bool(metrics["passed"]),
        "failed_checks": sum(1 for c in metrics["checks"] if not c["passed"]),
        "tracking_rms_m": min(tracking) if tracking else None,
        "formation_max_m": max(formation) if formation else None,
        "min_separation_m": sep["distance_m"] if sep else None,
        "detection_latency_s": max(latency) if latency else None,
        "reform_s": max((r for r in reform if r is not None), default=None),
        "real_time_factor": summary.get("real_time_factor"),
    }


def run_case(mission_yaml: str, case: dict) -> dict:
    """Fly one case in-process and score it from its bag; a top-level function, so that a
    process pool or a Dask worker can run it."""
    from swarm_analysis.bagdata import load_run
    from swarm_analysis.metrics import mission_metrics
    from swarm_bringup.simulator import simulate, write_run_bag

    base = parse_mission(yaml.safe_load(mission_yaml), "sweep")
    mission = case_mission(base, case)
    result = simulate(mission, physics_threads=1)  # the cases share the cores already
    with tempfile.TemporaryDirectory(prefix="swarm-sweep-") as tmp:
        data = load_run(write_run_bag(result, Path(tmp) / "bag"))
        metrics = mission_metrics(data, **mission.analysis_options())
    row = {"case": case["case"], **case["params"], "seed": case["seed"]}
    row.update(case_row({"metrics": metrics, "real_time_factor": result.real_time_factor}))
    return row


def run_sweep(
    mission: Mission, cases: list[dict], jobs: int | None, cluster: str | None, progress=None
) -> list[dict]:
    """Every case's row, sorted by case index; ``progress(done, total)`` after each."""
    text = mission.to_yaml()
    rows = []
    if cluster:
        from dask.distributed import Client, as_completed

        with Client(cluster, timeout="30s") as client:
            futures = client.map(run_case, [text] * len(cases), cases, pure=False)
            for future in as_completed(futures):
                rows.append(future.result())
                if progress:
                    progress(len(rows), len(cases))
    else:
        from concurrent.futures import ProcessPoolExecutor, as_completed

        jobs = jobs or os.cpu_count() or 1
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = [pool.submit(run_case, text, c) for c in cases]
            for future in as_completed(futures):
                rows.append(future.result())
                if progress:
                    progress(len(rows), len(cases))
    return sorted(rows, key=lambda r: r["case"])


def write_tables(rows: list[dict], out: Path) -> list[Path]:
    """``sweep.csv`` and ``sweep.parquet`` in ``out``."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns = list(rows[0]) if rows else ["case", "seed", *METRICS]
    with open(out / "sweep.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    pq.write_table(pa.Table.from_pylist(rows), out / "sweep.parquet")
    return [out / "sweep.csv", out / "sweep.parquet"]


def summary_figure(rows: list[dict], params: list[str], out: Path) -> Path:
    """Each metric against the first swept parameter (or the seed): points per seed, median."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    shown = [m for m in METRICS[2:-1] if any(r.get(m) is not None for r in rows)]
    x_key = params[0] if params else "seed"
    fig, axes = plt.subplots(1, max(1, len(shown)), figsize=(4.2 * max(1, len(shown)), 3.8))
    axes = np.atleast_1d(axes)
    xs = sorted({r[x_key] for r in rows}, key=lambda v: (isinstance(v, str), v))
    numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in xs)
    for ax, metric in zip(axes, shown, strict=False):
        pos = {v: (v if numeric else i) for i, v in enumerate(xs)}
        points = [(pos[r[x_key]], r[metric]) for r in rows if r.get(metric) is not None]
        if points:
            px, py = zip(*points, strict=True)
            ax.plot(px, py, "o", alpha=0.45, ms=4, label="one run")
            med = [np.median([y for x, y in points if x == pos[v]] or [np.nan]) for v in xs]
            ax.plot([pos[v] for v in xs], med, "-", lw=1.8, label="median")
        if not numeric:
            ax.set_xticks(range(len(xs)), [str(v) for v in xs], rotation=30)
        ax.set_xlabel(x_key)
        ax.set_ylabel(metric)
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    passed = sum(1 for r in rows if r["passed"])
    fig.suptitle(f"Sweep: {len(rows)} runs, {passed} pass every check")
    fig.tight_layout()
    fig.savefig(out / "sweep.png", dpi=110)
    plt.close(fig)
    return out / "sweep.png"
