"""PNG figures of a run, from its bag alone (matplotlib, no display needed).

* :func:`paths_figure` — the source's Figure 8: every UAV's path in 2-D (top view) and 3-D, with
  the fire front at several times and where each mission phase began;
* :func:`distance_angle_figure` — the source's Figure 9: each follower's distance ``d`` and
  angle ``α`` to its parent (eq 14) against the desired values, phase changes marked;
* :func:`fault_figure` — runs with a fault: each faulty UAV's rotor estimates γ̂ (from its own
  ``/uavN/fault`` reports) against the injected γ, detection and mode changes marked, and the
  formation error of every follower with the team changes marked.

Each function returns the figure (tests read the plotted data back) and writes it when given a
path. :func:`write_figures` writes every figure that applies to the run into a folder.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from swarm_analysis.bagdata import RunData
from swarm_analysis.formation import distance_angle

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
    top.set_title("Paths over the fire front (top view; ▲ phase starts)")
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
    from swarm_analysis.formation import formation_errors

    plt = _pyplot()
    faulty = sorted(
        {e["values"].get("uav") for e in data.events if e["kind"] == "fault.injected"} - {None},
        key=lambda n: (len(n), n),
    )
    fig, axes = plt.subplots(len(faulty) + 1, 1, figsize=(11, 3.2 * (len(faulty) + 1)))
    axes = np.atleast_1d(axes)
    first = min((int(t.odom_ns[0]) for t in data.uavs.values() if len(t.odom_ns)), default=0)
    end = max((int(t.odom_ns[-1]) for t in data.uavs.values() if len(t.odom_ns)), default=0)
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
    ax.legend(loc="lower right", fontsize=8)
    axes[0].set_title("Faults: each UAV's own estimates vs what was injected; the team's response")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def write_figures(data: RunData, folder: Path) -> list[Path]:
    """Every figure that applies to the run, as PNG files in ``folder``; returns their paths."""
    plt = _pyplot()
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    fig = paths_figure(data, folder / "paths.png")
    plt.close(fig)
    written.append(folder / "paths.png")
    if distance_angle(data):
        fig = distance_angle_figure(data, folder / "formation_distance_angle.png")
        plt.close(fig)
        written.append(folder / "formation_distance_angle.png")
    if any(e["kind"] == "fault.injected" for e in data.events):
        fig = fault_figure(data, folder / "faults.png")
        plt.close(fig)
        written.append(folder / "faults.png")
    return written
