"""Fault metrics from a bag: what was injected, when each UAV detected it and how well it
estimated it, and what the team did (who left, who took over, how fast it re-formed).

Everything comes from the bag: the ``fault.*`` and ``ftcc.*`` events on ``/swarm/events``, the
UAVs' own reports on ``/uavN/fault``, the plans on ``/swarm/formation`` and the odometry.
Times are seconds from the first odometry sample.
"""

from __future__ import annotations

import numpy as np

from swarm_analysis.bagdata import RunData
from swarm_analysis.formation import formation_errors
from swarm_interfaces import topics


def _t(data: RunData, stamp_ns: int) -> float:
    return (int(stamp_ns) - data.start_ns) / 1e9


def _events(data: RunData, kind: str) -> list[dict]:
    return [e for e in data.events if e["kind"] == kind]


def injected_faults(data: RunData) -> list[dict]:
    """Every rotor fault onset, with its detection and the UAV's final estimate.

    ``latency_s``: from the onset to the UAV's own ``fault.detected`` of that rotor;
    ``estimate_error``: |γ̂ - γ| of that rotor in the UAV's last ``/uavN/fault`` report made
    while it still flew (before it landed or terminated), else None."""
    out = []
    seen = set()
    for e in _events(data, "fault.injected"):
        v = e["values"]
        uav, rotor, gamma = v.get("uav"), int(v.get("rotor", 0)), float(v.get("gamma", 0))
        if (uav, rotor) in seen or gamma <= 0.0:
            continue
        seen.add((uav, rotor))
        t0 = _t(data, e["stamp_ns"])
        item = {"uav": uav, "rotor": rotor, "gamma": gamma, "injected_s": t0}
        detected = [
            _t(data, d["stamp_ns"])
            for d in _events(data, "fault.detected")
            if d["values"].get("uav") == uav and int(d["values"].get("rotor", 0)) == rotor
        ]
        detected = [t for t in detected if t >= t0]
        item["detected_s"] = detected[0] if detected else None
        item["latency_s"] = detected[0] - t0 if detected else None
        ended = [
            _t(data, d["stamp_ns"])
            for kind in ("fault.landed", "fault.terminated")
            for d in _events(data, kind)
            if d["values"].get("uav") == uav
        ]
        reports = data.faults.get(uav)
        item["estimate"] = item["estimate_error"] = None
        if reports is not None and len(reports.stamp_ns):
            times = np.array([_t(data, s) for s in reports.stamp_ns])
            flying = times < (min(ended) if ended else np.inf)
            if flying.any():
                est = float(reports.rotor_gamma[np.flatnonzero(flying)[-1], rotor - 1])
                item["estimate"] = est
                item["estimate_error"] = abs(est - gamma)
        item["outcome"] = next(
            (
                k.split(".")[1]
                for k in ("fault.terminated", "fault.landed", "fault.landing", "fault.degraded")
                for d in _events(data, k)
                if d["values"].get("uav") == uav
            ),
            "undetected" if not detected else "nominal",
        )
        out.append(item)
    return out


def team_changes(data: RunData, reform_error_m: float = 0.1, window_s: float = 60.0) -> list:
    """Every UAV the team lost: when, who led before and after, and how each remaining
    follower re-formed: ``reform_s`` (from the loss to the last time its formation error was
    at or above ``reform_error_m``, within ``window_s`` or until the next plan change) and its
    peak error in that window."""
    stamps, errors = formation_errors(data)
    t = (stamps - stamps[0]) / 1e9 if len(stamps) else np.array([])
    plan_t = np.array([_t(data, p.stamp_ns) for p in data.plans])
    versions = np.array([p.version for p in data.plans])
    out = []
    for e in _events(data, "ftcc.lost"):
        t_lost = _t(data, e["stamp_ns"])
        uav = e["values"].get("uav")
        k = int(np.searchsorted(plan_t, t_lost, side="left"))
        before = data.plans[max(k - 1, 0)] if data.plans else None
        after = data.plans[min(k, len(data.plans) - 1)] if data.plans else None
        names = data.uav_names
        item = {
            "uav": uav,
            "lost_s": t_lost,
            "leader_before": names[before.leader] if before else None,
            "leader_after": names[after.leader] if after else None,
        }
        # Until the next plan version after this one (a phase change re-forms again).
        later = np.flatnonzero(
            (plan_t > t_lost + 0.5) & (versions != versions[min(k, len(versions) - 1)])
        )
        end = min(t_lost + window_s, plan_t[later[0]] if len(later) else np.inf)
        item["window_end_s"] = float(end) if np.isfinite(end) else None
        item["followers"] = {}
        for name, err in errors.items():
            w = (t >= t_lost) & (t < end) & np.isfinite(err)
            if not w.any() or name in (uav, item["leader_after"]):
                continue
            above = np.flatnonzero(w & (err >= reform_error_m))
            item["followers"][name] = {
                "reform_s": float(t[above[-1]] - t_lost) if len(above) else 0.0,
                "peak_error_m": float(np.max(err[w])),
                "final_error_m": float(err[np.flatnonzero(w)[-1]]),
            }
        out.append(item)
    for e in _events(data, "ftcc.leader"):
        t_new = _t(data, e["stamp_ns"])
        old = e["values"].get("previous")
        # A fault the UAV detects itself, or its processes' loss the clock declares.
        detected = [
            _t(data, d["stamp_ns"])
            for d in _events(data, "fault.detected") + _events(data, topics.UAV_LOST)
            if d["values"].get("uav") == old and _t(data, d["stamp_ns"]) <= t_new
        ]
        detected.sort()
        for item in out:
            if item["uav"] == old:
                item["promoted"] = e["values"].get("uav")
                item["promoted_after_detection_s"] = t_new - detected[-1] if detected else None
                item["reference_jump_m"] = _reference_jump(data, old, item["promoted"], t_new)
                item["spacing_m"] = _spacing(data, old, item["promoted"], t_new)
    return out


def _reference_jump(data: RunData, old: str, new: str, t_new: float) -> float | None:
    """Distance between the old leader's last setpoint before the take-over and the new
    leader's first setpoint after it (the team's reference stream)."""
    a, b = data.uavs.get(old), data.uavs.get(new)
    if a is None or b is None or not len(a.setpoint_ns) or not len(b.setpoint_ns):
        return None
    ta = np.array([_t(data, s) for s in a.setpoint_ns])
    tb = np.array([_t(data, s) for s in b.setpoint_ns])
    # The new leader flies the reference from the step after the plan that promoted it.
    i = np.flatnonzero(ta <= t_new)
    j = np.flatnonzero(tb > t_new)
    if not len(i) or not len(j):
        return None
    return float(np.linalg.norm(b.setpoint_position[j[0]] - a.setpoint_position[i[-1]]))


def _spacing(data: RunData, old: str, new: str, t_new: float) -> float | None:
    """Distance between the two UAVs' slots in the plan in force before the take-over."""
    names = data.uav_names
    before = [p for p in data.plans if _t(data, p.stamp_ns) < t_new]
    if not before:
        return None
    slots = before[-1].slots
    return float(np.linalg.norm(slots[names.index(new)] - slots[names.index(old)]))
