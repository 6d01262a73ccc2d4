"""PNG figures of a run, from its bag alone (matplotlib, no display needed).

* :func:`paths_figure` — the source's Figure 8: every UAV's path in 2-D (top view) and 3-D, with
  the fire front at several times and where each mission phase began;
* :func:`distance_angle_figure` — the source's Figure 9: each follower's distance ``d`` and
  angle ``α`` to its parent (eq 14) against the desired values, phase changes marked;
* :func:`fault_figure` — runs with a fault: each faulty UAV's rotor estimates γ̂ (from its own
  ``/uavN/fault`` reports) against the injected γ, detection and mode changes marked, and the
  formation error of every follower with the team changes marked;
* :func:`formation_error_figure` — the source's Figures 6(b), 7(b), 8(b): the x, y and z
  components of each l-ψ follower's formation error ``e = d^d - d`` (eq 15, in its parent's yaw
  frame) against time, and, when the run has l-l followers, their two distance errors in a fourth
  panel; phase starts, formation changes and faults marked;
* :func:`tracking_figure` — the source's Figure 5: the leading UAV(s)' reference (setpoints) and
  actual path from above, the tracking error ``|p - p_r|`` and the altitude against the reference;
* :func:`commands_figure` — each UAV's commands: thrust U1 and the torques U2, U3, U4.

Each function returns the figure (tests read the plotted data back) and writes it when given a
path. :func:`write_figures` writes every figure that applies to the run into a folder.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from swarm_analysis.bagdata import RunData
from swarm_analysis.formation import (
    distance_angle,
    formation_error_components,
    formation_errors,
    ll_distance_errors,
)

FRONT_SNAPSHOTS = 6
"""Fire fronts drawn on the path figure (evenly spread over the run)."""


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def phase_starts(data: RunData) -> list[tuple[float, str]]:
    """``(t [s], phase)`` of every phase change in the events; phases entered at the same
    time share one label (``detection / confirmation``)."""
    out: list[tuple[float, str]] = []
    for e in data.events:
        if not e["kind"].startswith("phase."):
            continue
        t, phase = e["stamp_ns"] / 1e9, e["kind"][len("phase.") :]
        if out and out[-1][0] == t:
            out[-1] = (t, f"{out[-1][1]} / {phase}")
        else:
            out.append((t, phase))
    return out


def front_snapshots(data: RunData, count: int = FRONT_SNAPSHOTS) -> list[tuple[float, np.ndarray]]:
    """Up to ``count`` fronts evenly spread over the run, the last one included."""
    if not data.fronts:
        return []
    picks = np.unique(np.linspace(0, len(data.fronts) - 1, count).round().astype(int))
    return [(data.fronts[i][0] / 1e9, data.fronts[i][1]) for i in picks]


def paths_figure(data: RunData, path: Path | None = None):
    plt = _pyplot()
    fig = plt.figure(figsize=(13, 6))
    top = fig.add_subplot(1, 2, 1)
    side = fig.add_subplot(1, 2, 2, projection="3d")
    snapshots = front_snapshots(data)
    reds = plt.cm.Reds(np.linspace(0.35, 0.95, max(1, len(snapshots))))
    for (t, front), color in zip(snapshots, reds, strict=False):
        ring = np.vstack([front, front[:1]])
        top.fill(ring[:, 0], ring[:, 1], color=color, alpha=0.25, lw=0)
        top.plot(ring[:, 0], ring[:, 1], color=color, lw=1.2, label=f"fire front t = {t:.0f} s")
        side.plot(ring[:, 0], ring[:, 1], np.zeros(len(ring)), color=color, lw=1.0)
    colors = plt.cm.tab10(np.arange(len(data.uav_names)) % 10)
    starts = phase_starts(data)
    for name, color in zip(data.uav_names, colors, strict=True):
        track = data.uavs[name]
        if not len(track.position):
            continue
        p = track.position
        top.plot(p[:, 0], p[:, 1], color=color, lw=1.4, label=name)
        top.plot(p[0, 0], p[0, 1], "o", color=color, ms=5)
        side.plot(p[:, 0], p[:, 1], p[:, 2], color=color, lw=1.2, label=name)
    if starts and data.uav_names:
        lead = data.uavs[data.uav_names[0]]
        t = lead.odom_ns / 1e9
        for when, phase in starts:
            k = min(int(np.searchsorted(t, when)), len(t) - 1)
            top.plot(*lead.position[k, :2], "k^", ms=6)
            top.annotate(phase, lead.position[k, :2], textcoords="offset points", xytext=(4, 4))
    top.set_xlabel("x (east) [m]")
    top.set_ylabel("y (north) [m]")
    top.set_aspect("equal", adjustable="datalim")
    top.grid(True, alpha=0.3)
    top.legend(loc="best", fontsize=8)
    title = "Paths over the fire front" if snapshots else "Paths"
    top.set_title(f"{title} (top view{'; ▲ phase starts' if starts else ''})")
    side.set_xlabel("x [m]")
    side.set_ylabel("y [m]")
    side.set_zlabel("z (up) [m]")
    side.set_title("Paths in 3-D")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def distance_angle_figure(data: RunData, path: Path | None = None):
    plt = _pyplot()
    series = distance_angle(data)
    fig, axes = plt.subplots(2, 1, figsize=(11, 7), sharex=True, squeeze=True)
    colors = plt.cm.tab10(np.arange(len(data.uav_names)) % 10)
    color_of = dict(zip(data.uav_names, colors, strict=True))
    t0 = min((s["stamps_ns"][0] for s in series.values()), default=0)
    for name, s in series.items():
        t = (s["stamps_ns"] - t0) / 1e9
        c = color_of[name]
        axes[0].plot(t, s["distance_m"], color=c, lw=1.3, label=f"{name} d")
        axes[0].plot(
            t, s["desired_distance_m"], color=c, lw=1.0, ls="--", label=f"{name} d desired"
        )
        axes[1].plot(t, s["angle_deg"], color=c, lw=1.3, label=f"{name} α")
        axes[1].plot(t, s["desired_angle_deg"], color=c, lw=1.0, ls="--", label=f"{name} α desired")
    for ax in axes:
        for when, _phase in phase_starts(data):
            ax.axvline(when - t0 / 1e9, color="0.5", lw=0.8, ls=":")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8, ncol=2)
    for when, phase in phase_starts(data):
        axes[0].annotate(
            phase,
            (when - t0 / 1e9, 1.0),
            xycoords=("data", "axes fraction"),
            fontsize=8,
            rotation=90,
            va="top",
            ha="right",
        )
    axes[0].set_ylabel("distance to parent d [m]")
    axes[1].set_ylabel("angle in parent's frame α [deg]")
    axes[1].set_xlabel("time [s]")
    axes[0].set_title("Followers: distance and angle to their parent (eq 14) vs desired")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def _marks(ax, marks: list[tuple[float, str]], color, merge_s: float = 2.0) -> None:
    """Vertical lines at ``marks``; labels of marks closer than ``merge_s`` share one line."""
    merged: list[list] = []
    for when, label in sorted(marks):
        if merged and when - merged[-1][0] < merge_s:
            if label not in merged[-1][1]:
                merged[-1][1].append(label)
        else:
            merged.append([when, [label]])
    for when, labels in merged:
        ax.axvline(when, color=color, lw=0.8, ls=":")
        ax.annotate(
            ", ".join(labels),
            (when, 0.98),
            xycoords=("data", "axes fraction"),
            fontsize=8,
            rotation=90,
            va="top",
            ha="right",
        )


def fault_figure(data: RunData, path: Path | None = None):
    """γ̂ of every rotor of each UAV with a fault against the injected γ (dashed steps from the
    ``fault.injected`` events); below, each follower's formation error with losses marked."""
    plt = _pyplot()
    faulty = sorted(
        {e["values"].get("uav") for e in data.events if e["kind"] == "fault.injected"} - {None},
        key=lambda n: (len(n), n),
    )
    fig, axes = plt.subplots(len(faulty) + 1, 1, figsize=(11, 3.2 * (len(faulty) + 1)))
    axes = np.atleast_1d(axes)
    first, end = data.start_ns, data.end_ns
    rotor_colors = plt.cm.tab10(np.arange(4))
    for ax, uav in zip(axes, faulty, strict=False):
        reports = data.faults.get(uav)
        if reports is not None:
            t = (reports.stamp_ns - first) / 1e9
            for r in range(4):
                ax.plot(
                    t,
                    reports.rotor_gamma[:, r],
                    color=rotor_colors[r],
                    lw=1.3,
                    label=f"rotor {r + 1} γ̂",
                )
        for r in range(4):
            steps = [
                ((e["stamp_ns"] - first) / 1e9, float(e["values"]["gamma"]))
                for e in data.events
                if e["kind"] == "fault.injected"
                and e["values"].get("uav") == uav
                and int(e["values"].get("rotor", 0)) == r + 1
            ]
            if steps:
                xs = [0.0] + [x for x, _ in steps] + [(end - first) / 1e9]
                ys = [0.0] + [y for _, y in steps] + [steps[-1][1]]
                ax.step(
                    xs,
                    ys,
                    where="post",
                    color=rotor_colors[r],
                    ls="--",
                    lw=1.0,
                    label=f"rotor {r + 1} γ injected",
                )
        _marks(
            ax,
            [
                ((e["stamp_ns"] - first) / 1e9, e["kind"][len("fault.") :])
                for e in data.events
                if e["kind"].startswith("fault.")
                and e["kind"] != "fault.injected"
                and e["values"].get("uav") == uav
            ],
            "0.4",
        )
        ax.set_ylim(-0.05, 1.05)
        ax.set_ylabel(f"{uav}: fault factor γ [-]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="center left", fontsize=8, ncol=2)
    ax = axes[-1]
    stamps, errors = formation_errors(data)
    for name, err in errors.items():
        ax.plot((stamps - first) / 1e9, err, lw=1.2, label=name)
    short = {"ftcc.lost": "lost", "ftcc.leader": "leads", "ftcc.degraded": "degraded"}
    _marks(
        ax,
        [
            ((e["stamp_ns"] - first) / 1e9, f"{e['values'].get('uav')} {short[e['kind']]}")
            for e in data.events
            if e["kind"] in short
        ],
        "tab:red",
    )
    ax.set_yscale("log")
    ax.set_ylim(1e-4, None)
    ax.set_ylabel("formation error |d^d - d| [m]")
    ax.set_xlabel("time [s]")
    ax.grid(True, alpha=0.3, which="both")
    if ax.get_legend_handles_labels()[0]:  # a team: one curve per follower
        ax.legend(loc="lower right", fontsize=8)
    axes[0].set_title("Faults: each UAV's own estimates vs what was injected; the team's response")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


MARK_STYLE = {
    "phase": ("0.35", ":"),
    "formation": ("indigo", "--"),
    "fault": ("darkred", "-."),
}
"""Colour and line style of the vertical marks of each kind (priority fault > formation >
phase when marks of several kinds share one line)."""


def formation_changes(data: RunData) -> list[tuple[float, int]]:
    """``(t [s], version)`` of every plan whose version differs from the plan before it."""
    return [
        (q.stamp_ns / 1e9, q.version)
        for p, q in zip(data.plans, data.plans[1:], strict=False)
        if q.version != p.version
    ]


def fault_marks(data: RunData) -> list[tuple[float, str]]:
    """``(t [s], label)`` of every injected fault and every UAV the supervisor took out."""
    out = []
    for e in data.events:
        uav = e["values"].get("uav", "?")
        if e["kind"] == "fault.injected":
            out.append((e["stamp_ns"] / 1e9, f"{uav} rotor {e['values'].get('rotor', '?')} fault"))
        elif e["kind"] == "ftcc.lost":
            out.append((e["stamp_ns"] / 1e9, f"{uav} lost"))
    return out


def event_marks(data: RunData, kinds=("phase", "formation", "fault")) -> list[tuple]:
    """``(t [s], label, kind)`` of the marks of the given kinds: phase starts, formation changes
    (plan version changes) and faults (``fault.injected``, ``ftcc.lost``); absolute stamps."""
    out = []
    if "phase" in kinds:
        out += [(t, label, "phase") for t, label in phase_starts(data)]
    if "formation" in kinds:
        out += [(t, f"formation v{v}", "formation") for t, v in formation_changes(data)]
    if "fault" in kinds:
        out += [(t, label, "fault") for t, label in fault_marks(data)]
    return sorted(out)


def _kind_marks(
    axes, marks: list[tuple], t0_s: float, merge_s: float, label_ax=None, fontsize: float = 7.5
) -> None:
    """Vertical lines at ``marks`` (``(t, label, kind)``, ``t`` absolute [s]) on every axis of
    ``axes``, labelled on ``label_ax``; marks closer than ``merge_s`` share one line (the
    earliest time), styled after the most important kind among them. Each line's label is
    ``_mark <text>`` (not in legends, found by tests)."""
    priority = {"fault": 0, "formation": 1, "phase": 2}
    merged: list[list] = []
    for when, label, kind in sorted(marks):
        if merged and when - merged[-1][0] < merge_s:
            if label not in merged[-1][1]:
                merged[-1][1].append(label)
            merged[-1][2] = min(merged[-1][2], kind, key=priority.get)
        else:
            merged.append([when, [label], kind])
    for when, labels, kind in merged:
        color, ls = MARK_STYLE[kind]
        x = when - t0_s
        text = "\n".join(labels)
        for ax in axes:
            ax.axvline(x, color=color, lw=0.9, ls=ls, label=f"_mark {text}")
        if label_ax is not None:
            label_ax.annotate(
                text,
                (x, 0.98),
                xycoords=("data", "axes fraction"),
                xytext=(-2, 0),
                textcoords="offset points",
                fontsize=fontsize,
                color=color,
                rotation=90,
                va="top",
                ha="right",
                bbox={"boxstyle": "square,pad=0.1", "fc": "white", "ec": "none", "alpha": 0.7},
            )


def _merge_s(span_s: float) -> float:
    return max(1.0, 0.015 * span_s)


def _robust_limits(values: list[np.ndarray], pad: float = 0.08, floor: float = 1e-3):
    """``(lo, hi)`` covering every finite value in ``values`` plus a margin, and at least
    ``±floor`` around the middle (a flat line stays readable)."""
    finite = [v[np.isfinite(v)] for v in values]
    finite = [v for v in finite if len(v)]
    if not finite:
        return None
    lo = min(float(v.min()) for v in finite)
    hi = max(float(v.max()) for v in finite)
    mid, half = 0.5 * (lo + hi), max(0.5 * (hi - lo) * (1 + pad), floor)
    return mid - half, mid + half


def _clipped_limits(values: np.ndarray, q=(0.2, 99.8), pad: float = 0.6, floor: float = 1e-3):
    """``(lo, hi)``: the ``q`` percentiles of ``values`` widened by ``pad`` of their half
    range on each side (and to all values if that is not much wider), at least ``±floor``."""
    finite = values[np.isfinite(values)]
    if not len(finite):
        return -floor, floor
    lo, hi = (float(x) for x in np.percentile(finite, q))
    mid, half = 0.5 * (lo + hi), max(0.5 * (hi - lo) * (1 + pad), floor)
    full = _robust_limits([finite], pad=0.05, floor=floor)
    if full[1] - full[0] < 1.5 * 2 * half:
        return full
    return mid - half, mid + half


def _departures(data: RunData) -> dict[str, float]:
    """When each UAV stopped flying with the team [s]: its first ``fault.terminated``,
    ``fault.landing`` or ``ftcc.lost`` event (its curves after that do not set the y limits)."""
    out: dict[str, float] = {}
    for e in data.events:
        if e["kind"] in ("fault.terminated", "fault.landing", "ftcc.lost"):
            uav = e["values"].get("uav")
            if uav is not None:
                out.setdefault(uav, e["stamp_ns"] / 1e9)
    return out


def _legend_outside(ax, **kwargs) -> None:
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, borderaxespad=0, **kwargs)


def _uav_colors(data: RunData, plt) -> dict:
    colors = plt.cm.tab10(np.arange(len(data.uav_names)) % 10)
    return dict(zip(data.uav_names, colors, strict=True))


def formation_error_figure(data: RunData, path: Path | None = None):
    """Figures 6(b), 7(b), 8(b) of the source: each l-ψ follower's formation error
    ``e = d^d - d`` (eq 15) per component against time — x ahead of and y to the left of its
    parent in the parent's yaw frame, z the height difference — from
    :func:`~swarm_analysis.formation.formation_error_components`. l-l followers (two parents)
    have no x/y/z error of that kind: when the run has any, a fourth panel shows their two
    distance errors ``d^d - |p_F - p_parent|`` instead. Phase starts, formation changes and
    faults are marked; the y limits cover every sample except those of a UAV after it left
    the team (terminated, landing or lost)."""
    plt = _pyplot()
    stamps, comps = formation_error_components(data)
    _, ll = ll_distance_errors(data)
    panels = 4 if ll else 3
    fig, axes = plt.subplots(
        panels, 1, figsize=(12, 2.6 * panels + 0.8), sharex=True, layout="constrained"
    )
    t0 = data.start_ns
    t = (stamps - t0) / 1e9
    color_of = _uav_colors(data, plt)
    gone = _departures(data)
    limit_values: list[list[np.ndarray]] = [[] for _ in range(panels)]
    for name, c in comps.items():
        keep = t < gone.get(name, np.inf) - t0 / 1e9
        for k in range(3):
            axes[k].plot(t, c[:, k], color=color_of[name], lw=1.2, label=name)
            limit_values[k].append(c[keep, k])
    styles = ["-", "--"]
    for name, by_parent in ll.items():
        keep = t < gone.get(name, np.inf) - t0 / 1e9
        for i, (parent, err) in enumerate(by_parent.items()):
            axes[3].plot(
                t,
                err,
                color=color_of[name],
                lw=1.2,
                ls=styles[i % 2],
                label=f"{name} to {parent}",
            )
            limit_values[3].append(err[keep])
    labels = [
        "$e_x$ (ahead of parent) [m]",
        "$e_y$ (left of parent) [m]",
        "$e_z$ (height) [m]",
        "l-l distance error\n$d^d - |p_F - p_{parent}|$ [m]",
    ]
    end = float(t[-1]) if len(t) else 1.0
    for k, ax in enumerate(axes):
        ax.axhline(0.0, color="0.6", lw=0.6, label="_zero")
        lim = _robust_limits(limit_values[k])
        if lim is not None:
            ax.set_ylim(*lim)
        ax.set_ylabel(labels[k])
        ax.grid(True, alpha=0.3)
    _kind_marks(axes, event_marks(data), t0 / 1e9, _merge_s(end), label_ax=axes[0])
    if comps:
        _legend_outside(axes[0], title="follower")
    if ll:
        _legend_outside(axes[3], title="l-l follower")
    if len(t):
        axes[-1].set_xlim(t[0], t[-1])
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title(
        "Formation error $e = d^d - d$ (eq 15) of each follower in its parent's yaw frame "
        "(marks: phase ···, formation change - -, fault -·-)"
    )
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def leading_uavs(data: RunData) -> list[str]:
    """The UAVs that lead at some time: the leader of every plan in order; without plans,
    every UAV (a single-UAV mission). Only UAVs with setpoints and odometry."""
    names = data.uav_names
    if data.plans:
        order: list[str] = []
        for plan in data.plans:
            if names[plan.leader] not in order:
                order.append(names[plan.leader])
    else:
        order = list(names)
    return [n for n in order if len(data.uavs[n].setpoint_ns) and len(data.uavs[n].odom_ns)]


def tracking_samples(data: RunData, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(stamps, p, p_r)`` of one UAV at its setpoint stamps within its odometry: the
    position there exact where odometry has that stamp, else interpolated linearly."""
    track = data.uavs[name]
    sp_ns, ref = track.setpoint_ns, track.setpoint_position
    inside = (sp_ns >= track.odom_ns[0]) & (sp_ns <= track.odom_ns[-1])
    sp_ns, ref = sp_ns[inside], ref[inside]
    idx = np.minimum(np.searchsorted(track.odom_ns, sp_ns), len(track.odom_ns) - 1)
    exact = track.odom_ns[idx] == sp_ns
    pos = track.position[idx].copy()
    if not np.all(exact):
        x = (track.odom_ns - track.odom_ns[0]).astype(float)
        at = (sp_ns[~exact] - track.odom_ns[0]).astype(float)
        for axis in range(3):
            pos[~exact, axis] = np.interp(at, x, track.position[:, axis])
    return sp_ns, pos, ref


def tracking_figure(data: RunData, path: Path | None = None):
    """Figure 5 of the source, for the UAV(s) that lead (:func:`leading_uavs`): from above, the
    reference (the UAV's setpoints) against the actual path; the tracking error ``|p - p_r|``
    against time (log scale); the altitude z against z_r. Leader changes and faults marked."""
    plt = _pyplot()
    leaders = leading_uavs(data)
    fig = plt.figure(figsize=(14, 6.5), layout="constrained")
    grid = fig.add_gridspec(2, 2, width_ratios=[1.0, 1.25])
    top = fig.add_subplot(grid[:, 0])
    err_ax = fig.add_subplot(grid[0, 1])
    alt_ax = fig.add_subplot(grid[1, 1], sharex=err_ax)
    color_of = _uav_colors(data, plt)
    t0 = data.start_ns
    gone = _departures(data)
    end = 1.0
    alt_values = []
    for name in leaders:
        track = data.uavs[name]
        c = color_of[name]
        dark = (*(0.45 * np.asarray(c[:3])), 1.0)
        ref, pos = track.setpoint_position, track.position
        top.plot(pos[:, 0], pos[:, 1], color=c, lw=3.0, alpha=0.55, label=f"{name} actual")
        top.plot(ref[:, 0], ref[:, 1], color=dark, lw=0.9, ls="--", label=f"{name} reference")
        top.plot(pos[0, 0], pos[0, 1], "o", color=c, ms=6, label=f"_{name} start")
        stamps, p, p_r = tracking_samples(data, name)
        t = (stamps - t0) / 1e9
        end = max(end, float(t[-1]) if len(t) else 0.0)
        err = np.linalg.norm(p - p_r, axis=1)
        err_ax.plot(t, err, color=c, lw=1.2, label=f"{name} |p - p_r|")
        t_odom = (track.odom_ns - t0) / 1e9
        alt_ax.plot(t_odom, pos[:, 2], color=c, lw=1.3, label=f"{name} z")
        t_ref = (track.setpoint_ns - t0) / 1e9
        alt_ax.plot(t_ref, ref[:, 2], color=dark, lw=1.0, ls="--", label=f"{name} $z_r$")
        keep = t_odom < gone.get(name, np.inf) - t0 / 1e9
        alt_values += [pos[keep, 2], ref[:, 2]]
    top.set_xlabel("x (east) [m]")
    top.set_ylabel("y (north) [m]")
    top.set_aspect("equal", adjustable="datalim")
    top.grid(True, alpha=0.3)
    top.set_title("Reference vs actual path (top view; ● start)")
    if leaders:
        top.legend(loc="best", fontsize=8)
    err_ax.set_yscale("log")
    positive = [ln.get_ydata() for ln in err_ax.lines]
    positive = np.concatenate(positive) if positive else np.array([])
    positive = positive[np.isfinite(positive) & (positive > 0)]
    if len(positive):
        err_ax.set_ylim(max(1e-4, 0.5 * float(positive.min())), 2.0 * float(positive.max()))
    err_ax.set_ylabel("tracking error $|p - p_r|$ [m]")
    err_ax.grid(True, alpha=0.3, which="both")
    err_ax.set_title("Tracking error and altitude of the leading UAV(s)")
    lim = _robust_limits(alt_values, pad=0.15, floor=0.25)
    if lim is not None:
        alt_ax.set_ylim(max(lim[0], -0.5), lim[1])
    alt_ax.set_ylabel("altitude z [m]")
    alt_ax.set_xlabel("time [s]")
    alt_ax.grid(True, alpha=0.3)
    leads = [
        (e["stamp_ns"] / 1e9, f"{e['values'].get('uav')} leads", "formation")
        for e in data.events
        if e["kind"] == "ftcc.leader"
    ]
    _kind_marks(
        [err_ax, alt_ax],
        event_marks(data, kinds=("fault",)) + leads,
        t0 / 1e9,
        _merge_s(end),
        label_ax=err_ax,
    )
    if leaders:
        _legend_outside(err_ax)
        _legend_outside(alt_ax)
    err_ax.set_xlim(0.0, end)
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


TORQUE_NAMES = ("U2 roll", "U3 pitch", "U4 yaw")


def commands_figure(data: RunData, path: Path | None = None):
    """Each UAV's commanded thrust U1 [N] (left) and torques U2, U3, U4 [N·m] (right) against
    time, one row per UAV, faults marked (labelled on the top row). The y limits of each
    panel (:func:`_clipped_limits`) cover all but the sharpest peaks (take-off, a step of the
    reference, a fault); when a peak is clipped the legend says so and gives its size."""
    plt = _pyplot()
    names = [n for n in data.uav_names if len(data.uavs[n].cmd_ns)]
    rows = max(1, len(names))
    fig, axes = plt.subplots(
        rows,
        2,
        figsize=(14, max(4.2, 2.3 * rows + 0.9)),
        sharex=True,
        squeeze=False,
        layout="constrained",
    )
    t0 = data.start_ns
    torque_colors = ("tab:blue", "tab:orange", "tab:green")
    end = max([1.0] + [(int(data.uavs[n].cmd_ns[-1]) - t0) / 1e9 for n in names])
    marks = event_marks(data, kinds=("fault",))
    for row, name in enumerate(names):
        track = data.uavs[name]
        t = (track.cmd_ns - t0) / 1e9
        thrust, torques = axes[row]
        thrust.plot(t, track.cmd[:, 0], color="k", lw=1.1, label=f"{name} U1 thrust")
        for k in range(3):
            torques.plot(
                t,
                track.cmd[:, k + 1],
                color=torque_colors[k],
                lw=1.0,
                label=f"{name} {TORQUE_NAMES[k]}",
            )
        notes = []
        for ax, values, unit in (
            (thrust, track.cmd[:, :1], "N"),
            (torques, track.cmd[:, 1:], "N·m"),
        ):
            lim = _clipped_limits(values)
            ax.set_ylim(*lim)
            if np.any((values < lim[0]) | (values > lim[1])):
                which = "U1" if values.shape[1] == 1 else "U2-U4"
                peak = float(np.max(np.abs(values)))
                notes.append(f"{which} peaks clipped\n(max |{which}| {peak:.3g} {unit})")
        thrust.set_ylabel(f"{name}\nthrust U1 [N]")
        torques.set_ylabel(f"{name}\ntorque [N·m]")
        for ax in (thrust, torques):
            ax.grid(True, alpha=0.3)
        blank = [plt.Line2D([], [], lw=0) for _ in notes]
        _legend_outside(
            torques, handles=[*torques.lines[:3], *blank], labels=[*TORQUE_NAMES, *notes]
        )
        _kind_marks(
            [thrust, torques],
            marks,
            t0 / 1e9,
            _merge_s(end),
            label_ax=thrust if row == 0 else None,
        )
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
        ax.set_xlim(0.0, end)
    axes[0, 0].set_title("Thrust command U1")
    axes[0, 1].set_title("Torque commands U2 (roll), U3 (pitch), U4 (yaw)")
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def write_figures(data: RunData, folder: Path) -> list[Path]:
    """Every figure that applies to the run, as PNG files in ``folder``; returns their paths."""
    plt = _pyplot()
    folder.mkdir(parents=True, exist_ok=True)
    figures = [
        ("paths.png", paths_figure, True),
        ("formation_distance_angle.png", distance_angle_figure, bool(distance_angle(data))),
        (
            "formation_errors.png",
            formation_error_figure,
            bool(formation_error_components(data)[1] or ll_distance_errors(data)[1]),
        ),
        ("tracking.png", tracking_figure, bool(leading_uavs(data))),
        ("commands.png", commands_figure, any(len(t.cmd_ns) for t in data.uavs.values())),
        ("faults.png", fault_figure, any(e["kind"] == "fault.injected" for e in data.events)),
    ]
    written = []
    for name, draw, applies in figures:
        if applies:
            plt.close(draw(data, folder / name))
            written.append(folder / name)
    return written
