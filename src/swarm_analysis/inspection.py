"""What ``swarm inspect`` reports about a bag, computed from the bag alone.

* :func:`topic_table` — every topic with its type, message count and mean rate [Hz];
* :func:`timeline` — the run's events (phases, fire alarms, faults, FTCC decisions) and every
  change of the formation plan, in time order;
* :func:`phase_intervals` / :func:`phase_metrics` — the run cut into its mission phases (the
  ``phase.*`` events of a fire mission; the formation versions of a formation mission; else one
  interval) and, per phase: each follower's formation error RMS and peak (and the peak once
  ``SETTLE_S`` into the phase), the leader's tracking error, the minimum separation;
* :func:`reformations` — after every change of the formation, how long until every follower is
  back within the tolerance;
* :func:`inspect_run` — all of it together with :func:`~swarm_analysis.metrics.mission_metrics`
  (the pass/fail checks), as one JSON-ready dict; :func:`format_inspection` renders it as text.

Times are seconds from the first odometry sample (the figures' t = 0).
"""

from __future__ import annotations

import numpy as np

from swarm_analysis.bagdata import RunData
from swarm_analysis.figures import phase_starts
from swarm_analysis.formation import aligned_positions, formation_errors, plan_index, present
from swarm_analysis.metrics import mission_metrics, tracking_error
from swarm_interfaces import topics

SETTLE_S = 10.0
"""Time [s] a phase gets before its ``peak_after_settle_m`` counts (a reconfiguration's
transient)."""
HOLD_S = 2.0
"""A formation has re-formed when every follower stays within the tolerance this long [s]."""


def topic_table(data: RunData) -> list[dict]:
    """``[{topic, type, count, rate_hz}]``: the mean rate is (count - 1) / run duration (a
    periodic topic has a sample at both ends)."""
    first, last = data.start_ns, data.end_ns
    duration = (last - first) / 1e9
    return [
        {
            "topic": name,
            "type": msg_type,
            "count": int(data.counts.get(name, 0)),
            "rate_hz": max(0, data.counts.get(name, 0) - 1) / duration if duration > 0 else None,
        }
        for name, msg_type in sorted(data.topics.items())
    ]


def _leader_names(data: RunData) -> list[str]:
    names = data.uav_names
    return [names[p.leader] for p in data.plans]


def timeline(data: RunData) -> list[dict]:
    """Events and formation changes: ``[{t_s, kind, source, message}]`` sorted by time."""
    first = data.start_ns
    items = [
        {
            "t_s": (e["stamp_ns"] - first) / 1e9,
            "kind": e["kind"],
            "source": e["source"],
            "message": e["message"],
        }
        for e in data.events
    ]
    leaders = _leader_names(data)
    for k in range(1, len(data.plans)):
        prev, plan = data.plans[k - 1], data.plans[k]
        if plan.version == prev.version:
            continue
        active = plan.active if plan.active is not None else np.ones(len(plan.graph), bool)
        items.append(
            {
                "t_s": (plan.stamp_ns - first) / 1e9,
                "kind": "formation.version",
                "source": topics.FORMATION,
                "message": f"version {plan.version}: {int(active.sum())} UAVs led by {leaders[k]}",
            }
        )
    return sorted(items, key=lambda e: e["t_s"])


def phase_intervals(data: RunData) -> list[dict]:
    """``[{name, start_s, end_s}]`` covering the run.

    Fire missions: one interval per ``phase.*`` start (phases entered at the same instant
    share one). Formation missions: one per formation version. Otherwise the whole run."""
    first, last = data.start_ns, data.end_ns
    end = (last - first) / 1e9
    starts = [(t - first / 1e9, name) for t, name in phase_starts(data)]
    if not starts and data.plans:
        for k, plan in enumerate(data.plans):
            if k == 0 or plan.version != data.plans[k - 1].version:
                t = 0.0 if k == 0 else (plan.stamp_ns - first) / 1e9
                starts.append((t, f"formation v{plan.version}"))
    if not starts:
        return [{"name": "run", "start_s": 0.0, "end_s": end}]
    if starts[0][0] > 0.0:
        starts.insert(0, (0.0, "start"))
    bounds = [t for t, _ in starts[1:]] + [end]
    return [
        {"name": name, "start_s": float(t), "end_s": float(stop)}
        for (t, name), stop in zip(starts, bounds, strict=True)
        if stop > t or stop == end
    ]


def _stats(err: np.ndarray) -> dict:
    err = err[np.isfinite(err)]
    if not len(err):
        return {}
    return {
        "rms_m": float(np.sqrt(np.mean(err**2))),
        "peak_m": float(np.max(err)),
        "samples": int(len(err)),
    }


def phase_metrics(data: RunData) -> list[dict]:
    """Per phase interval: ``followers`` {name: rms_m, peak_m, peak_after_settle_m},
    ``tracking`` {leader: rms_m, peak_m} and ``min_separation_m`` (with the pair)."""
    first = data.start_ns
    f_stamps, errors = formation_errors(data)
    f_t = (f_stamps - first) / 1e9
    a_stamps, pos, _ = aligned_positions(data)
    a_t = (a_stamps - first) / 1e9
    here = present(data, a_stamps)
    names = data.uav_names
    out = []
    intervals = phase_intervals(data)
    for n, phase in enumerate(intervals):
        start, end = phase["start_s"], phase["end_s"]

        last = n == len(intervals) - 1

        def within(t, start=start, end=end, last=last):
            return (t >= start) & ((t <= end) if last else (t < end))

        item = dict(phase, followers={}, tracking={})
        w = within(f_t)
        for name, err in errors.items():
            stats = _stats(err[w])
            if stats:
                settled = err[w & (f_t >= start + SETTLE_S)]
                settled = settled[np.isfinite(settled)]
                stats["peak_after_settle_m"] = float(np.max(settled)) if len(settled) else None
                item["followers"][name] = stats
        for name in names:
            stamps, err = tracking_error(data.uavs[name])
            if not len(stamps):
                continue
            mask = within((stamps - first) / 1e9)
            if data.plans:
                leads = np.array([names[p.leader] == name for p in data.plans])
                mask &= leads[plan_index(data.plans, stamps)]
            elif name != names[0]:
                continue
            stats = _stats(np.linalg.norm(err[mask], axis=1))
            if stats:
                item["tracking"][name] = stats
        w = within(a_t)
        best = None
        for i in range(len(names)):
            for j in range(i + 1, len(names)):
                both = w & here[:, i] & here[:, j]
                if not both.any():
                    continue
                d = np.linalg.norm(pos[both, i] - pos[both, j], axis=1)
                k = int(np.argmin(d))
                if best is None or d[k] < best["distance_m"]:
                    best = {
                        "distance_m": float(d[k]),
                        "t_s": float(a_t[both][k]),
                        "pair": [names[i], names[j]],
                    }
        item["min_separation"] = best
        out.append(item)
    return out


def reformations(data: RunData, tolerance_m: float) -> list[dict]:
    """After each formation change: ``{t_s, version, settled_after_s, peak_m}``.

    ``settled_after_s``: from the change until every follower's error is below
    ``tolerance_m`` and stays there for ``HOLD_S`` (or until the next change, if sooner); None
    if that never happens. ``peak_m``: the largest follower error in between."""
    first = data.start_ns
    stamps, errors = formation_errors(data)
    if not errors:
        return []
    t = (stamps - first) / 1e9
    stacked = np.vstack(list(errors.values()))
    flying = np.isfinite(stacked).any(axis=0)
    worst = np.where(flying, np.nanmax(np.where(np.isfinite(stacked), stacked, -1.0), 0), np.nan)
    changes = [
        (k, (p.stamp_ns - first) / 1e9)
        for k, p in enumerate(data.plans)
        if k > 0 and p.version != data.plans[k - 1].version
    ]
    out = []
    for n, (k, t_change) in enumerate(changes):
        t_next = changes[n + 1][1] if n + 1 < len(changes) else np.inf
        w = np.flatnonzero((t >= t_change) & (t < t_next) & np.isfinite(worst))
        if not len(w):
            continue
        above = w[worst[w] >= tolerance_m]
        settled = None
        for i in w[worst[w] < tolerance_m]:
            j = np.searchsorted(above, i)
            hold_until = min(t[i] + HOLD_S, t[w[-1]])
            if j == len(above) or t[above[j]] > hold_until:
                settled = float(t[i] - t_change)
                break
        out.append(
            {
                "t_s": float(t_change),
                "version": int(data.plans[k].version),
                "settled_after_s": settled,
                "peak_m": float(np.max(worst[w])),
            }
        )
    return out


def fire_summary(data: RunData) -> dict | None:
    """The fire's detection from the events: when the first alarm came and from whom, when it
    was confirmed and by whom, and how many alarms were false (None without a fire)."""
    first = data.start_ns
    events = [e for e in data.events if e["kind"].startswith("fire.")]
    if not events:
        return None
    alarms = [e for e in events if e["kind"] == "fire.alarm"]
    confirmed = next((e for e in events if e["kind"] == "fire.confirmed"), None)
    ignition = next((e for e in events if e["kind"] == "fire.ignition"), None)

    return {
        "ignition_s": None if ignition is None else (ignition["stamp_ns"] - first) / 1e9,
        "detected_s": (alarms[0]["stamp_ns"] - first) / 1e9 if alarms else None,
        "detected_by": data.event_uav(alarms[0]) if alarms else None,
        "confirmed_s": None if confirmed is None else (confirmed["stamp_ns"] - first) / 1e9,
        "confirmed_by": None if confirmed is None else data.event_uav(confirmed),
        "alarms": len(alarms),
        "false_alarms": sum(1 for e in alarms if e["values"].get("genuine") == "False"),
    }


def inspect_run(
    data: RunData,
    tolerances: dict | None = None,
    *,
    mission: str | None = None,
    hover: bool = False,
    gusts: list[tuple[float, float]] = (),
    odometry: tuple[float, float] | None = None,
) -> dict:
    """Everything ``swarm inspect`` shows, as a JSON-ready dict (``odometry``: see
    :func:`~swarm_analysis.metrics.mission_metrics`)."""
    tolerances = dict(tolerances or {})
    first, last = data.start_ns, data.end_ns
    size = (
        sum(p.stat().st_size for p in data.bag_dir.glob("*.mcap")) if data.bag_dir.is_dir() else 0
    )
    return {
        "bag": str(data.bag_dir),
        "mission": mission,
        "size_bytes": int(size),
        "duration_s": (last - first) / 1e9,
        "uavs": data.uav_names,
        "truncated": data.truncated,
        "warning": data.warning,
        "topics": topic_table(data),
        "timeline": timeline(data),
        "phases": phase_metrics(data),
        "fire": fire_summary(data),
        "reformations": reformations(data, float(tolerances.get("formation_error_m", 0.05))),
        "metrics": mission_metrics(
            data, tolerances, hover=hover, gusts=list(gusts), odometry=odometry
        ),
    }


def _m(value, unit: str = "m", digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}f} {unit}"


def format_inspection(report: dict) -> str:
    """``swarm inspect``'s text: bag, topics, timeline, phases, re-formations, checks."""
    lines = [
        f"bag:       {report['bag']} ({report['size_bytes'] / 1e6:.1f} MB)",
        f"mission:   {report['mission'] or '(not recorded in the bag)'}",
        f"duration:  {report['duration_s']:.2f} s, {len(report['uavs'])} UAVs"
        f" ({', '.join(report['uavs'])})",
    ]
    if report["warning"]:
        lines.append(f"warning:   {report['warning']}")
    lines.append("topics:")
    width = max((len(t["topic"]) for t in report["topics"]), default=10)
    type_width = max((len(t["type"]) for t in report["topics"]), default=10)
    for t in report["topics"]:
        rate = "" if t["rate_hz"] is None else f"{t['rate_hz']:9.2f} Hz"
        lines.append(f"  {t['topic']:<{width}}  {t['type']:<{type_width}}  {t['count']:8d} {rate}")
    lines.append("timeline:")
    for e in report["timeline"]:
        lines.append(f"  {e['t_s']:8.2f} s  {e['kind']:<20} {e['source']:<18} {e['message']}")
    lines.append("phases:")
    for p in report["phases"]:
        lines.append(f"  {p['name']} ({p['start_s']:.2f} - {p['end_s']:.2f} s)")
        for name, s in p["tracking"].items():
            lines.append(f"    {name} tracking error: RMS {_m(s['rms_m'])}, peak {_m(s['peak_m'])}")
        for name, s in p["followers"].items():
            lines.append(
                f"    {name} formation error: RMS {_m(s['rms_m'])}, peak {_m(s['peak_m'])},"
                f" peak after {SETTLE_S:g} s {_m(s['peak_after_settle_m'])}"
            )
        sep = p["min_separation"]
        if sep is not None:
            lines.append(
                f"    minimum separation {sep['distance_m']:.3f} m"
                f" ({' - '.join(sep['pair'])} at {sep['t_s']:.2f} s)"
            )
    metrics = report["metrics"]
    fire = report.get("fire")
    if fire and fire["detected_s"] is not None:
        confirmed = (
            "not confirmed"
            if fire["confirmed_s"] is None
            else f"confirmed at {fire['confirmed_s']:.2f} s by {fire['confirmed_by']}"
        )
        lines.append(
            f"fire:      detected at {fire['detected_s']:.2f} s by {fire['detected_by']}, "
            f"{confirmed} ({fire['alarms']} alarms, {fire['false_alarms']} false)"
        )
    if report["reformations"]:
        lines.append("formation changes:")
        for r in report["reformations"]:
            settled = (
                "not settled before the next change"
                if r["settled_after_s"] is None
                else f"every follower within tolerance after {r['settled_after_s']:.2f} s"
            )
            lines.append(
                f"  {r['t_s']:8.2f} s  version {r['version']}: {settled} (peak {r['peak_m']:.3f} m)"
            )
    for f in metrics["faults"]:
        latency = "not detected" if f["latency_s"] is None else f"detected {f['latency_s']:.2f} s"
        lines.append(
            f"fault:     {f['uav']} rotor {f['rotor']} gamma {f['gamma']:g} at"
            f" {f['injected_s']:.2f} s, {latency}, outcome {f.get('outcome') or '-'}"
        )
    for c in metrics["team_changes"]:
        reform = ", ".join(
            f"{n} re-formed in {_m(r['reform_s'], 's', 2)}" for n, r in c["followers"].items()
        )
        lines.append(f"team:      {c['uav']} lost at {c['lost_s']:.2f} s; {reform}")
    lines.append("checks:")
    for c in metrics["checks"]:
        verdict = "pass" if c["passed"] else "FAIL"
        lines.append(f"  {verdict}  {c['name']}: {c['value']:.4g} ({c['kind']} {c['limit']:g})")
    lines.append(f"result:    {'pass' if metrics['passed'] else 'FAIL'}")
    return "\n".join(lines)
