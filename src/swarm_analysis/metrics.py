"""Mission metrics computed from a bag alone (what ``summary.json`` holds)."""

from __future__ import annotations

import numpy as np

from swarm_analysis.bagdata import RunData, UavTrack
from swarm_analysis.formation import formation_errors, min_separation


def tracking_error(track: UavTrack) -> tuple[np.ndarray, np.ndarray]:
    """``(stamps_ns, p - p_r)`` at every stamp that has both odometry and a setpoint."""
    common, i_odom, i_sp = np.intersect1d(track.odom_ns, track.setpoint_ns, return_indices=True)
    return common, track.position[i_odom] - track.setpoint_position[i_sp]


def uav_metrics(track: UavTrack, transient_s: float) -> dict:
    stamps, error = tracking_error(track)
    out = {"samples": int(len(stamps))}
    if len(stamps) == 0:
        return out
    err = np.linalg.norm(error, axis=1)
    alt_err = np.abs(error[:, 2])
    settled = (stamps - stamps[0]) / 1e9 >= transient_s
    out.update(
        tracking_rms_m=float(np.sqrt(np.mean(err[settled] ** 2))) if settled.any() else None,
        tracking_max_m=float(np.max(err[settled])) if settled.any() else None,
        altitude_error_max_m=float(np.max(alt_err[settled])) if settled.any() else None,
        final_position_m=[float(v) for v in track.position[-1]],
    )
    if len(track.cmd_ns):
        latency = (track.cmd_log_ns - track.cmd_ns) / 1e6
        out["cmd_latency_ms_p50"] = float(np.percentile(latency, 50))
        out["cmd_latency_ms_p99"] = float(np.percentile(latency, 99))
    return out


def rejected_inputs(data: RunData) -> dict[str, int]:
    """Rejected-input counters of each node's last diagnostics report."""
    last: dict[str, dict] = {}
    for d in data.diagnostics:
        last[d["source"]] = d["values"]
    return {node: int(values.get("rejected", "0")) for node, values in sorted(last.items())}


def _check(name: str, value: float, limit: float, at_least: bool = False) -> dict:
    passed = value >= limit if at_least else value < limit
    return {
        "name": name,
        "value": value,
        "limit": limit,
        "passed": bool(passed),
        "kind": ">=" if at_least else "<",
    }


RECOVERY_S = 10.0


def formation_metrics(data: RunData, tolerances: dict, gusts: list[tuple[float, float]]) -> tuple:
    """Per-follower formation error figures and their checks; ``gusts`` are (start, end) [s]."""
    stamps, errors = formation_errors(data)
    if not errors:
        return {}, []
    t = (stamps - stamps[0]) / 1e9
    settle = float(tolerances.get("formation_settle_s", 15.0))
    tol = float(tolerances.get("formation_error_m", 0.05))
    quiet = t >= settle
    for start, end in gusts:
        quiet &= ~((t >= start) & (t < end + RECOVERY_S))
    # Each reconfiguration (a new plan version) gets RECOVERY_S to settle, like a gust.
    t0 = stamps[0]
    for prev, plan in zip(data.plans[:-1], data.plans[1:], strict=True):
        if plan.version != prev.version:
            start = (plan.stamp_ns - t0) / 1e9
            quiet &= ~((t >= start) & (t < start + RECOVERY_S))
    out, checks = {}, []
    for name, err in errors.items():
        m = {
            "rms_after_settle_m": float(np.sqrt(np.mean(err[t >= settle] ** 2)))
            if np.any(t >= settle)
            else None
        }
        if np.any(quiet):
            m["max_outside_gusts_m"] = float(np.max(err[quiet]))
            checks.append(
                _check(
                    f"{name} formation error from {settle:g} s on, outside changes [m]",
                    m["max_outside_gusts_m"],
                    tol,
                )
            )
        for start, end in gusts:
            during = (t >= start) & (t < end + RECOVERY_S)
            if not np.any(during):
                continue
            after = t >= end
            above = np.flatnonzero(after & (err >= tol))
            last_above = t[above[-1]] if len(above) else end
            m.setdefault("gusts", []).append(
                {
                    "start_s": start,
                    "end_s": end,
                    "peak_m": float(np.max(err[during])),
                    "recovered_after_s": float(max(0.0, last_above - end)),
                }
            )
            checks.append(
                _check(
                    f"{name} back under {tol:g} m after the gust ending at {end:g} s [s]",
                    float(max(0.0, last_above - end)),
                    RECOVERY_S,
                )
            )
        out[name] = m
    return out, checks


def mission_metrics(
    data: RunData, tolerances: dict, hover: bool = False, gusts: list[tuple[float, float]] = ()
) -> dict:
    """Metrics and pass/fail checks; ``hover`` adds the altitude-hold check of a hover mission,
    ``gusts`` the (start, end) [s] of disturbances (excluded from, and checked for recovery)."""
    transient = float(tolerances.get("transient_s", 10.0))
    per_uav = {uav: uav_metrics(data.uavs[uav], transient) for uav in data.uav_names}
    checks = []
    rms_tol = tolerances.get("tracking_rms_m")
    alt_tol = tolerances.get("hover_altitude_error_m")
    leader = data.uav_names[0] if data.uav_names else None
    for uav, m in per_uav.items():
        # Tracking is scored for the leader (it follows the mission's reference); followers are
        # scored by their formation error.
        if uav == leader and rms_tol is not None and m.get("tracking_rms_m") is not None:
            name = f"{uav} tracking RMS after {transient:g} s [m]"
            checks.append(_check(name, m["tracking_rms_m"], rms_tol))
        if hover and alt_tol is not None and m.get("altitude_error_max_m") is not None:
            name = f"{uav} hover altitude error after {transient:g} s [m]"
            checks.append(_check(name, m["altitude_error_max_m"], alt_tol))
    formation, formation_checks = formation_metrics(data, tolerances, list(gusts))
    checks += formation_checks
    separation = min_separation(data) if len(data.uavs) > 1 else None
    if separation is not None and "min_separation_m" in tolerances:
        checks.append(
            _check(
                "minimum separation between UAVs [m]",
                separation["distance_m"],
                float(tolerances["min_separation_m"]),
                at_least=True,
            )
        )
    stamps = [t.odom_ns for t in data.uavs.values() if len(t.odom_ns)]
    duration = float(max(s[-1] for s in stamps) - min(s[0] for s in stamps)) / 1e9 if stamps else 0
    return {
        "duration_s": duration,
        "topics": data.counts,
        "uavs": per_uav,
        "formation": formation,
        "min_separation": separation,
        "rejected_inputs": rejected_inputs(data),
        "events": [
            {
                "t_s": e["stamp_ns"] / 1e9,
                "kind": e["kind"],
                "source": e["source"],
                "message": e["message"],
            }
            for e in data.events
        ],
        "checks": checks,
        "passed": all(c["passed"] for c in checks),
        "truncated": data.truncated,
    }
