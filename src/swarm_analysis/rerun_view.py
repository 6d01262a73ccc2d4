"""One run's bag as a rerun recording (``.rrd``, rerun-sdk 0.41), for ``swarm view``.

Application id ``firefly_swarm``, recording id the run's name (the bag folder's, or its parent's
for the usual ``runs/<run>/bag``). One timeline, ``sim_time``: a duration, seconds since the
first odometry stamp of the run (t = 0 of the figures); no ``log_time``. World frame ENU [m].

Entities (positions [m], γ [-]; "static" ones are timeless):

* ``world`` — static view coordinates: right-handed, z up.
* ``world/uavs/<name>`` — Transform3D at every odometry sample: translation = position,
  quaternion (xyzw) = orientation.
* ``world/uavs/<name>/body``, ``.../heading``, ``.../rotors`` — static, in the body frame: the two
  arms (2 L across) and hub, labelled with the name; an arrow along body +x; rotors 1-4 at
  -x, +x, +y, -y (the mixing of eq 2).
* ``world/trails/<name>`` — LineStrips3D: the last ``trail_s`` of the path, at ``rate_hz``.
* ``world/formation/edges`` — LineStrips3D parent → child of the plan in force between the
  current positions, at ``rate_hz``.
* ``world/fire/front`` — closed LineStrips3D at z = 0, one per ``/fire/front`` message.
* ``world/fire/detections`` — Points3D at z = 0, one per detection (class 1 genuine, 0 false).
* ``world/leader_path`` — LineStrips3D, one per planned leader path.
* ``events`` — TextLog ``kind: message``; WARN for ``fault.*`` and ``ftcc.*``, else INFO.
* ``plots/formation_error/<name>`` — Scalars: each follower's formation error [m].
* ``plots/gamma/<name>/rotor<k>`` — Scalars: the UAV's own estimate γ̂ of rotor k = 1..4.
* ``plots/gamma_injected/<name>/rotor<k>`` — Scalars: the injected γ, a step from 0.

Fire and leader-path entities are written only when the bag has them. A default blueprint (3-D
view of ``world`` keeping past detections, plots, event log) is saved with the recording.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from swarm_analysis.bagdata import RunData
from swarm_analysis.formation import aligned_positions, formation_errors, plan_index
from swarm_interfaces.airframe import DEFAULT_AIRFRAME

APPLICATION_ID = "firefly_swarm"
TIMELINE = "sim_time"

# matplotlib's tab10, in the order the figures use (UAV index).
PALETTE = [
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
]
ROTOR_COLORS = PALETTE[:4]
FRONT_COLOR = (230, 60, 20)
GENUINE_COLOR = (255, 140, 0)
FALSE_COLOR = (160, 80, 255)
EDGE_COLOR = (220, 220, 220)
PATH_COLOR = (240, 200, 40)


def recording_id(data: RunData) -> str:
    """The run's name: the bag folder's, or its parent's when the folder is called ``bag``."""
    bag = Path(data.bag_dir).resolve()
    return bag.parent.name if bag.name == "bag" and bag.parent.name else bag.name


def write_recording(
    data: RunData, path: Path, *, trail_s: float = 10.0, rate_hz: float = 10.0
) -> Path:
    """Write ``data`` as a rerun recording to ``path`` (see the module docstring); returns it."""
    import rerun as rr

    if trail_s < 0 or rate_hz <= 0:
        raise ValueError("trail_s must be >= 0 and rate_hz > 0")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    run = recording_id(data)
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=run, send_properties=False)
    rr.set_log_time_enabled(False, recording=rec)
    rec.save(path, default_blueprint=_blueprint(data))
    rec.send_recording_name(run)
    t0 = data.start_ns
    if t0 > 10**18:  # wall-clock stamps (a realtime ROS run): the viewer shows the date
        rec.send_recording_start_time_nanos(t0)

    def when(stamps_ns) -> rr.TimeColumn:
        rel = np.asarray(stamps_ns, dtype=np.int64) - t0
        return rr.TimeColumn(TIMELINE, duration=rel.astype("timedelta64[ns]"))

    def scalars(entity: str, stamps_ns, values, **style) -> None:
        values = np.asarray(values, dtype=float)
        keep = np.isfinite(values)
        if not keep.any():
            return
        rec.log(entity, rr.SeriesLines(**style), static=True)
        stamps = np.asarray(stamps_ns, dtype=np.int64)[keep]
        rec.send_columns(entity, [when(stamps)], rr.Scalars.columns(scalars=values[keep]))

    dt_ns = max(1, round(1e9 / rate_hz))
    window = int(trail_s * 1e9) // dt_ns
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    names = data.uav_names
    for i, name in enumerate(names):
        track = data.uavs[name]
        color = PALETTE[i % len(PALETTE)]
        _log_body(rec, f"world/uavs/{name}", name, color)
        if not len(track.odom_ns):
            continue
        rec.send_columns(
            f"world/uavs/{name}",
            [when(track.odom_ns)],
            rr.Transform3D.columns(translation=track.position, quaternion=track.orientation),
        )
        grid = np.arange(int(track.odom_ns[0]), int(track.odom_ns[-1]) + 1, dt_ns)
        at = track.position[np.searchsorted(track.odom_ns, grid, side="right") - 1]
        strips = [at[max(0, k - window) : k + 1] for k in range(len(grid))]
        rec.log(
            f"world/trails/{name}",
            rr.LineStrips3D.from_fields(colors=[color], radii=[0.03]),
            static=True,
        )
        rec.send_columns(
            f"world/trails/{name}", [when(grid)], rr.LineStrips3D.columns(strips=strips)
        )

    stamps, pos, _ = aligned_positions(data)
    if data.plans and len(stamps):
        grid = np.arange(int(stamps[0]), int(stamps[-1]) + 1, dt_ns)
        at = pos[np.searchsorted(stamps, grid, side="right") - 1]
        edges = []
        for plan in data.plans:
            active = np.ones(len(names), bool) if plan.active is None else plan.active
            edges.append(
                [(p, c) for p, c in np.argwhere(plan.graph == 1) if active[p] and active[c]]
            )
        strips, lengths = [], []
        for k, which in enumerate(plan_index(data.plans, grid)):
            strips.extend(at[k, [p, c]] for p, c in edges[which])
            lengths.append(len(edges[which]))
        rec.log(
            "world/formation/edges",
            rr.LineStrips3D.from_fields(colors=[EDGE_COLOR], radii=[0.02]),
            static=True,
        )
        rec.send_columns(
            "world/formation/edges",
            [when(grid)],
            rr.LineStrips3D.columns(strips=strips).partition(lengths),
        )

    if data.fronts:
        rings = []
        for _, vertices in data.fronts:
            ring = np.zeros((len(vertices) + 1, 3))
            ring[:-1, :2] = vertices
            ring[-1, :2] = vertices[0] if len(vertices) else 0.0
            rings.append(ring)
        rec.log(
            "world/fire/front",
            rr.LineStrips3D.from_fields(colors=[FRONT_COLOR], radii=[0.06]),
            static=True,
        )
        rec.send_columns(
            "world/fire/front",
            [when([s for s, _ in data.fronts])],
            rr.LineStrips3D.columns(strips=rings),
        )

    if data.detections:
        _log_detections(rec, data.detections, when)

    if data.leader_paths:
        rec.log(
            "world/leader_path",
            rr.LineStrips3D.from_fields(colors=[PATH_COLOR], radii=[0.04]),
            static=True,
        )
        rec.send_columns(
            "world/leader_path",
            [when([p.stamp_ns for p in data.leader_paths])],
            rr.LineStrips3D.columns(strips=[p.points.reshape(-1, 3) for p in data.leader_paths]),
        )

    if data.events:
        warn = [e["kind"].startswith(("fault.", "ftcc.")) for e in data.events]
        rec.send_columns(
            "events",
            [when([e["stamp_ns"] for e in data.events])],
            rr.TextLog.columns(
                text=[f"{e['kind']}: {e['message']}" for e in data.events],
                level=[rr.TextLogLevel.WARN if w else rr.TextLogLevel.INFO for w in warn],
            ),
        )

    err_stamps, errors = formation_errors(data)
    for name, err in errors.items():
        color = PALETTE[names.index(name) % len(PALETTE)] if name in names else EDGE_COLOR
        scalars(f"plots/formation_error/{name}", err_stamps, err, names=name, colors=[color])

    for name, reports in sorted(data.faults.items(), key=lambda kv: (len(kv[0]), kv[0])):
        for r in range(reports.rotor_gamma.shape[1]):
            scalars(
                f"plots/gamma/{name}/rotor{r + 1}",
                reports.stamp_ns,
                reports.rotor_gamma[:, r],
                names=f"{name} rotor {r + 1} γ̂",
                colors=[ROTOR_COLORS[r % 4]],
            )
    end = max((int(t.odom_ns[-1]) for t in data.uavs.values() if len(t.odom_ns)), default=t0)
    for (name, rotor), steps in _injected(data).items():
        stamps_ns = [t0] + [s for s, _ in steps] + [max(end, steps[-1][0])]
        values = [0.0] + [g for _, g in steps] + [steps[-1][1]]
        scalars(
            f"plots/gamma_injected/{name}/rotor{rotor}",
            stamps_ns,
            values,
            names=f"{name} rotor {rotor} γ injected",
            colors=[ROTOR_COLORS[(rotor - 1) % 4]],
            widths=[1.0],
            interpolation_mode=rr.components.InterpolationMode.StepAfter,
        )

    rec.flush()
    rec.disconnect()
    return path


def _injected(data: RunData) -> dict[tuple[str, int], list[tuple[int, float]]]:
    """``{(uav, rotor 1..4): [(stamp_ns, γ), ...]}`` of the ``fault.injected`` events."""
    out: dict[tuple[str, int], list[tuple[int, float]]] = {}
    for e in data.events:
        if e["kind"] != "fault.injected":
            continue
        values = e["values"]
        name = data.event_uav(e)
        try:
            rotor, gamma = int(values.get("rotor", 0)), float(values["gamma"])
        except (KeyError, ValueError):
            continue
        if name is not None and rotor >= 1:
            out.setdefault((name, rotor), []).append((int(e["stamp_ns"]), gamma))
    return out


def _log_body(rec, entity: str, name: str, color) -> None:
    import rerun as rr

    arm = DEFAULT_AIRFRAME.arm_length_m
    rec.log(
        f"{entity}/body",
        rr.Boxes3D(
            half_sizes=[[arm, 0.015, 0.01], [0.015, arm, 0.01], [0.05, 0.05, 0.025]],
            colors=[color],
            labels=[name],
            fill_mode="solid",
        ),
        static=True,
    )
    rec.log(
        f"{entity}/heading",
        rr.Arrows3D(vectors=[[1.5 * arm, 0.0, 0.0]], origins=[[0.0, 0.0, 0.03]], colors=[color]),
        static=True,
    )
    rec.log(
        f"{entity}/rotors",
        rr.Points3D(
            [[-arm, 0, 0.02], [arm, 0, 0.02], [0, arm, 0.02], [0, -arm, 0.02]],
            radii=[0.06],
            colors=[(60, 60, 60)],
            labels=[f"{name} rotor {k}" for k in range(1, 5)],
            show_labels=False,
        ),
        static=True,
    )


def _log_detections(rec, detections: list[dict], when) -> None:
    """One row per detection stamp, a point (class 1 genuine, 0 false) per detection."""
    import rerun as rr

    stamps, points, classes = [], [], []
    for d in detections:
        values = d["values"]
        try:
            x, y = float(values["x"]), float(values["y"])
        except (KeyError, ValueError):
            continue
        stamps.append(int(d["stamp_ns"]))
        points.append((x, y, 0.0))
        classes.append(1 if str(values.get("genuine", "")).lower() in ("true", "1") else 0)
    if not stamps:
        return
    rec.log(
        "world/fire/detections",
        rr.AnnotationContext([(1, "genuine", GENUINE_COLOR), (0, "false", FALSE_COLOR)]),
        static=True,
    )
    rec.log("world/fire/detections", rr.Points3D.from_fields(radii=[0.25]), static=True)
    unique, counts = np.unique(np.asarray(stamps, dtype=np.int64), return_counts=True)
    rec.send_columns(
        "world/fire/detections",
        [when(unique)],
        rr.Points3D.columns(positions=np.asarray(points), class_ids=classes).partition(counts),
    )


def _blueprint(data: RunData):
    import rerun.blueprint as rrb

    history = rrb.VisibleTimeRanges(
        rrb.VisibleTimeRange(
            TIMELINE,
            start=rrb.TimeRangeBoundary.infinite(),
            end=rrb.TimeRangeBoundary.cursor_relative(),
        )
    )
    plots = [rrb.TimeSeriesView(origin="plots/formation_error", name="formation error [m]")]
    if data.faults:
        plots.append(
            rrb.TimeSeriesView(
                origin="plots",
                contents=["plots/gamma/**", "plots/gamma_injected/**"],
                name="rotor γ̂ and injected γ [-]",
            )
        )
    plots.append(rrb.TextLogView(origin="events", name="events"))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(
                origin="world",
                name="swarm",
                overrides={"world/fire/detections": history} if data.detections else None,
            ),
            rrb.Vertical(*plots),
            column_shares=[3, 2],
        ),
    )
