"""Mission metrics computed from a bag alone (what ``summary.json`` holds)."""

from __future__ import annotations

import numpy as np

from swarm_analysis.bagdata import RunData, UavTrack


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


def _check(name: str, value: float, limit: float) -> dict:
    return {"name": name, "value": value, "limit": limit, "passed": bool(value < limit)}


def mission_metrics(data: RunData, tolerances: dict, hover: bool = False) -> dict:
    """Metrics and pass/fail checks; ``hover`` adds the altitude-hold check of a hover mission."""
    transient = float(tolerances.get("transient_s", 10.0))
    per_uav = {uav: uav_metrics(data.uavs[uav], transient) for uav in data.uav_names}
    checks = []
    rms_tol = tolerances.get("tracking_rms_m")
    alt_tol = tolerances.get("hover_altitude_error_m")
    for uav, m in per_uav.items():
        if rms_tol is not None and m.get("tracking_rms_m") is not None:
            name = f"{uav} tracking RMS after {transient:g} s [m]"
            checks.append(_check(name, m["tracking_rms_m"], rms_tol))
        if hover and alt_tol is not None and m.get("altitude_error_max_m") is not None:
            name = f"{uav} hover altitude error after {transient:g} s [m]"
            checks.append(_check(name, m["altitude_error_max_m"], alt_tol))
    stamps = [t.odom_ns for t in data.uavs.values() if len(t.odom_ns)]
    duration = float(max(s[-1] for s in stamps) - min(s[0] for s in stamps)) / 1e9 if stamps else 0
    return {
        "duration_s": duration,
        "topics": data.counts,
        "uavs": per_uav,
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
