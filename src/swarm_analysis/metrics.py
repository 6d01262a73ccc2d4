"""Mission metrics computed from a bag alone (what ``summary.json`` holds)."""

from __future__ import annotations

import numpy as np

from swarm_analysis.bagdata import RunData, UavTrack
from swarm_analysis.faults import injected_faults, team_changes
from swarm_analysis.formation import (
    formation_errors,
    lost_with_processes,
    min_separation,
    plan_index,
)
from swarm_interfaces.compiled import LATE_COMPILES


def tracking_error(track: UavTrack) -> tuple[np.ndarray, np.ndarray]:
    """``(stamps_ns, p - p_r)`` at every stamp that has both odometry and a setpoint."""
    common, i_odom, i_sp = np.intersect1d(track.odom_ns, track.setpoint_ns, return_indices=True)
    return common, track.position[i_odom] - track.setpoint_position[i_sp]


def command_latency_ms(track: UavTrack) -> np.ndarray | None:
    """Odometry-to-command latency [ms] of every answered sample: when the command was sent
    minus when the odometry it answers (same stamp) was sent, both DDS source timestamps
    (wall clock) from the bag's publish times. None when the bag has no send times (lockstep
    and in-process bags carry the stamps there)."""
    common, i_odom, i_cmd = np.intersect1d(track.odom_ns, track.cmd_ns, return_indices=True)
    if not len(common):
        return None
    odom_sent, cmd_sent = track.odom_sent_ns[i_odom], track.cmd_sent_ns[i_cmd]
    if np.array_equal(odom_sent, common) and np.array_equal(cmd_sent, common):
        return None
    return (cmd_sent - odom_sent) / 1e6


def uav_metrics(track: UavTrack, transient_s: float, scored=None) -> dict:
    """Tracking figures of one UAV after ``transient_s``; ``scored(stamps) -> bool mask``
    limits them to the samples that count (e.g. while the UAV leads)."""
    stamps, error = tracking_error(track)
    out = {"samples": int(len(stamps))}
    latency = command_latency_ms(track)
    if latency is not None:  # realtime
        out["cmd_latency_ms_p50"] = float(np.percentile(latency, 50))
        out["cmd_latency_ms_p99"] = float(np.percentile(latency, 99))
        out["cmd_latency_ms_max"] = float(np.max(latency))
    if len(stamps) == 0:  # realtime: setpoints and odometry are stamped by different timers
        return out
    err = np.linalg.norm(error, axis=1)
    alt_err = np.abs(error[:, 2])
    settled = (stamps - stamps[0]) / 1e9 >= transient_s
    if scored is not None:
        settled &= scored(stamps)
    out.update(
        tracking_rms_m=float(np.sqrt(np.mean(err[settled] ** 2))) if settled.any() else None,
        tracking_max_m=float(np.max(err[settled])) if settled.any() else None,
        altitude_error_max_m=float(np.max(alt_err[settled])) if settled.any() else None,
        final_position_m=[float(v) for v in track.position[-1]],
    )
    return out


def _last_counters(data: RunData) -> dict[str, dict]:
    """Each node's counters from its last diagnostics report, by node name."""
    last: dict[str, dict] = {}
    for d in data.diagnostics:
        last[d["source"]] = d["values"]
    return dict(sorted(last.items()))


def rejected_inputs(data: RunData) -> dict[str, int]:
    """Rejected-input counters of each node's last diagnostics report."""
    return {node: int(v.get("rejected", "0")) for node, v in _last_counters(data).items()}


def late_compiles(data: RunData) -> dict[str, int]:
    """Per node, the numba kernels it compiled after announcing ready (each one stalled a step;
    ``swarm_interfaces.compiled``), from its last diagnostics report; nodes with none left out."""
    counts = {node: int(v.get(LATE_COMPILES, "0")) for node, v in _last_counters(data).items()}
    return {node: n for node, n in counts.items() if n}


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


def formation_metrics(
    data: RunData, tolerances: dict, gusts: list[tuple[float, float]], faults: dict | None = None
) -> tuple:
    """Per-follower formation error figures and their checks; ``gusts`` are (start, end) [s];
    ``faults`` ({"lost": [(uav, injected_s, lost_s)]}) are left out: from the onset of a fault
    that costs the team a UAV until ``reform_s`` after the loss (checked separately), and
    the lost UAV from its fault on."""
    stamps, errors = formation_errors(data)
    if not errors:
        return {}, []
    t = (stamps - stamps[0]) / 1e9
    settle = float(tolerances.get("formation_settle_s", 15.0))
    tol = float(tolerances.get("formation_error_m", 0.05))
    reform = float(tolerances.get("reform_s", 15.0))
    quiet = t >= settle
    gone_from = {}
    for uav, onset, lost in (faults or {}).get("lost", []):
        quiet &= ~((t >= onset) & (t < lost + reform))
        gone_from[uav] = min(onset, gone_from.get(uav, np.inf))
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
        flying = np.isfinite(err) & (t < gone_from.get(name, np.inf))
        here = quiet & flying
        after = (t >= settle) & flying
        m = {
            "rms_after_settle_m": float(np.sqrt(np.mean(err[after] ** 2))) if after.any() else None
        }
        if np.any(here):
            m["max_outside_gusts_m"] = float(np.max(err[here]))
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
            after = (t >= end) & flying
            tail = np.flatnonzero(after)
            above = np.flatnonzero(after & (err >= tol))
            # Still above at its last sample (or no sample after the gust): it did not get
            # back under within the run (None), whatever time was left (a run cut 2 s after
            # the gust used to "recover in 2 s").
            still_above = len(tail) == 0 or err[tail[-1]] >= tol
            last_above = t[above[-1]] if len(above) else end
            recovered = None if still_above else float(max(0.0, last_above - end))
            m.setdefault("gusts", []).append(
                {
                    "start_s": start,
                    "end_s": end,
                    "peak_m": float(np.max(err[during])),
                    "recovered_after_s": recovered,
                }
            )
            what = f"{name} back under {tol:g} m after the gust ending at {end:g} s [s]"
            if recovered is not None:
                checks.append(_check(what, recovered, RECOVERY_S))
            elif len(tail):
                checks.append(
                    _check(f"{what}, not by the run's end", float(t[tail[-1]] - end), 0.0)
                )
        out[name] = m
    return out, checks


REALTIME_MIN_SAMPLES = 0.5
"""Fraction of the nominal odometry samples a realtime run must record (wall-clock timers lose
ticks under load; lockstep and in-process runs record every one)."""


def process_losses(data: RunData) -> dict[str, float]:
    """UAVs lost with their processes: the time [s] of their last odometry sample, when they
    died."""
    out = {}
    for uav in lost_with_processes(data):
        track = data.uavs.get(uav)
        if track is not None and len(track.odom_ns):
            out[uav] = (int(track.odom_ns[-1]) - data.start_ns) / 1e9
    return out


def odometry_checks(
    data: RunData, rate_hz: float, duration_s: float, uav_rates: dict | None = None
) -> list[dict]:
    """One check per UAV: it recorded every odometry sample of the run (steps 0..N on simulated
    time; at least :data:`REALTIME_MIN_SAMPLES` of them on wall-clock stamps). ``uav_rates``:
    the odometry rate [Hz] of UAVs whose samples come at another rate (a bridged drone's
    driver)."""
    wall_clock = data.start_ns > 10**17  # stamps since 1973, not simulated time from 0
    share = REALTIME_MIN_SAMPLES if wall_clock else 1.0
    lost = process_losses(data)
    checks = []
    for uav, track in data.uavs.items():
        rate_hz_uav = (uav_rates or {}).get(uav, rate_hz)
        nominal = int(round(duration_s * rate_hz_uav)) + 1
        if uav in lost and len(track.odom_ns):
            # A UAV whose processes died: every sample up to its last one, none missing.
            since_start_s = (int(track.odom_ns[-1]) - (data.start_ns if wall_clock else 0)) / 1e9
            need = int(share * (int(round(since_start_s * rate_hz_uav)) + 1))
            name = f"{uav} odometry samples recorded until it was lost"
        else:
            need, name = int(share * nominal), f"{uav} odometry samples recorded"
        checks.append(_check(name, len(track.odom_ns), need, at_least=True))
    return checks


def mission_metrics(
    data: RunData,
    tolerances: dict,
    hover: bool = False,
    gusts: list[tuple[float, float]] = (),
    odometry: tuple[float, float] | None = None,
) -> dict:
    """Metrics and pass/fail checks; ``hover`` adds the altitude-hold check of a hover mission,
    ``gusts`` the (start, end) [s] of disturbances (excluded from, and checked for recovery),
    ``odometry`` ``(rate [Hz], duration [s])`` the check that every sample was recorded."""
    transient = float(tolerances.get("transient_s", 10.0))
    faults = injected_faults(data)
    changes = team_changes(data, float(tolerances.get("reform_error_m", 0.1)))
    lost = []
    died = process_losses(data)
    for change in changes:
        onsets = [f["injected_s"] for f in faults if f["uav"] == change["uav"]]
        if change["uav"] in died:
            onsets.append(died[change["uav"]])
        lost.append((change["uav"], min(onsets, default=change["lost_s"]), change["lost_s"]))
    names = data.uav_names
    scorers = {uav: _leading(data, names.index(uav), transient, lost) for uav in names}
    per_uav = {uav: uav_metrics(data.uavs[uav], transient, scorers[uav]) for uav in names}
    checks = odometry_checks(data, *odometry) if odometry is not None else []
    rms_tol = tolerances.get("tracking_rms_m")
    alt_tol = tolerances.get("hover_altitude_error_m")
    leaders = {names[p.leader] for p in data.plans} if data.plans else set(names[:1])
    for uav, m in per_uav.items():
        # Tracking is scored for the leader (it follows the mission's reference) while it leads;
        # followers are scored by their formation error.
        if uav in leaders and rms_tol is not None and m.get("tracking_rms_m") is not None:
            name = f"{uav} tracking RMS after {transient:g} s [m]"
            checks.append(_check(name, m["tracking_rms_m"], rms_tol))
        if hover and alt_tol is not None and m.get("altitude_error_max_m") is not None:
            name = f"{uav} hover altitude error after {transient:g} s [m]"
            checks.append(_check(name, m["altitude_error_max_m"], alt_tol))
    formation, formation_checks = formation_metrics(data, tolerances, list(gusts), {"lost": lost})
    checks += formation_checks
    checks += fault_checks(data, tolerances, faults, changes)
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
    duration = (data.end_ns - data.start_ns) / 1e9
    return {
        "duration_s": duration,
        "topics": data.counts,
        "uavs": per_uav,
        "formation": formation,
        "min_separation": separation,
        "faults": faults,
        "team_changes": changes,
        "rejected_inputs": rejected_inputs(data),
        "kernels_compiled_after_ready": late_compiles(data),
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
        "passed": bool(data.uavs) and all(c["passed"] for c in checks),
        "truncated": data.truncated,
    }


def _leading(data: RunData, index: int, transient_s: float, lost: list):
    """Mask function: the stamps at which UAV ``index`` leads (per the plan in force), from
    ``transient_s`` after it began leading, and before any fault that cost it its place."""
    name = data.uav_names[index]
    ends = [onset for uav, onset, _ in lost if uav == name]
    end_ns = None

    def scored(stamps: np.ndarray) -> np.ndarray:
        nonlocal end_ns
        first = stamps[0]
        mask = np.ones(len(stamps), dtype=bool)
        if ends:
            mask &= (stamps - first) / 1e9 < min(ends)
        if not data.plans:
            return mask if index == 0 else np.zeros(len(stamps), dtype=bool)
        leads = np.array([p.leader == index for p in data.plans])
        which = plan_index(data.plans, stamps)
        mask &= leads[which]
        if leads.any() and not leads[0]:
            since = data.plans[int(np.flatnonzero(leads)[0])].stamp_ns
            mask &= (stamps - since) / 1e9 >= transient_s
        return mask

    return scored


def fault_checks(data: RunData, tolerances: dict, faults: list, changes: list) -> list[dict]:
    """Checks of the fault handling (section 4.4): detection latency, re-formation time and
    error, leader hand-over, formation error of a degraded UAV."""
    checks = []
    reform_s = float(tolerances.get("reform_s", 15.0))
    reform_tol = float(tolerances.get("reform_error_m", 0.1))
    degraded_tol = float(tolerances.get("degraded_error_m", 0.2))
    for f in faults:
        latency = f["latency_s"] if f["latency_s"] is not None else float("inf")
        checks.append(
            _check(
                f"{f['uav']} rotor {f['rotor']} fault (gamma {f['gamma']:g}) detected after [s]",
                latency,
                1.0,
            )
        )
    for c in changes:
        for name, r in c["followers"].items():
            checks.append(
                _check(
                    f"{name} re-formed after losing {c['uav']} at {c['lost_s']:.1f} s"
                    f" (error < {reform_tol:g} m) [s]",
                    r["reform_s"],
                    reform_s,
                )
            )
        if "promoted" in c:
            checks.append(
                _check(
                    f"{c['promoted']} leads within [s] of {c['uav']}'s fault detection or loss",
                    c["promoted_after_detection_s"]
                    if c["promoted_after_detection_s"] is not None
                    else float("inf"),
                    2.0,
                )
            )
            if c.get("reference_jump_m") is not None and c.get("spacing_m") is not None:
                # The promoted UAV starts the reference from where it is: its slot's distance
                # from the old leader's, give or take the formation error it flew with.
                form_tol = float(tolerances.get("formation_error_m", 0.05))
                checks.append(
                    _check(
                        f"reference jump at {c['promoted']}'s take-over, spacing"
                        f" {c['spacing_m']:g} m + {form_tol:g} m [m]",
                        c["reference_jump_m"],
                        c["spacing_m"] + form_tol,
                    )
                )
    stamps, errors = formation_errors(data)
    t = (stamps - stamps[0]) / 1e9 if len(stamps) else stamps
    lost = {c["uav"] for c in changes}
    for f in faults:
        if f["uav"] in lost or f["uav"] not in errors or f["detected_s"] is None:
            continue
        w = (t >= f["injected_s"]) & np.isfinite(errors[f["uav"]])
        if w.any():
            checks.append(
                _check(
                    f"{f['uav']} formation error with its rotor {f['rotor']} degraded [m]",
                    float(np.max(errors[f["uav"]][w])),
                    degraded_tol,
                )
            )
    return checks
