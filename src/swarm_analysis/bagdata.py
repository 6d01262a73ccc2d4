"""Read a run's bag into numpy arrays (needs only the bag and swarm_interfaces, no running node).

Works on any bag the stack recorded, in-process or ROS, lockstep or realtime, including one cut
short by a crash (``RunData.warning`` then says so).
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from formation_controller.graph import Formation, GraphError
from swarm_interfaces import cdr, topics
from swarm_interfaces.bag import BagReader, message_class
from swarm_interfaces.conversions import (
    MalformedMessageError,
    event_fields,
    msg_to_fault,
    msg_to_formation,
    msg_to_path,
    msg_to_polygon,
)
from swarm_interfaces.state import POSITION_LIMIT_M

_UAV_TOPIC = re.compile(r"^/([a-z][a-z0-9_]*)/(odom|setpoint|cmd)$")
_FAULT_TOPIC = re.compile(r"^/([a-z][a-z0-9_]*)/fault$")
_DECODED = {
    topics.FORMATION,
    topics.LEADER_PATH,
    topics.FIRE_FRONT,
    topics.FIRE_DETECTIONS,
    topics.EVENTS,
    topics.DIAGNOSTICS,
}
_TRACK_KEYS = (
    "odom_ns",
    "odom_sent",
    "pos",
    "quat",
    "sp_ns",
    "sp_pos",
    "cmd_ns",
    "cmd",
    "cmd_sent",
)


@dataclass
class UavTrack:
    """Time histories of one UAV, each sorted by stamp [ns]."""

    odom_ns: np.ndarray
    position: np.ndarray
    orientation: np.ndarray
    setpoint_ns: np.ndarray
    setpoint_position: np.ndarray
    cmd_ns: np.ndarray
    cmd: np.ndarray
    odom_sent_ns: np.ndarray
    """When each odometry sample was sent [ns, wall clock]: the bag's publish time, which a
    realtime run's recorder takes from the DDS source timestamp; a lockstep bag (and an
    in-process one) has the stamp there."""
    cmd_sent_ns: np.ndarray
    """When each command was sent [ns], as :attr:`odom_sent_ns`."""


@dataclass(frozen=True)
class Plan:
    """A formation plan from ``/swarm/formation``: its tick stamp, version, graph, slots."""

    stamp_ns: int
    version: int
    graph: np.ndarray
    slots: np.ndarray
    leader_path_stamp_ns: int = -1
    active: np.ndarray | None = None
    speed_factor: float = 1.0

    @property
    def leader(self) -> int:
        """The active UAV nobody is controlled relative to (the first root when the team has
        no active UAV left)."""
        sums = self.graph.sum(axis=0)
        active = np.ones(len(sums), bool) if self.active is None else self.active
        roots = np.flatnonzero((sums == 0) & active)
        return int(roots[0] if len(roots) else np.flatnonzero(sums == 0)[0])


@dataclass(frozen=True)
class FaultReports:
    """``/uavN/fault`` of one UAV: stamps [ns], γ_j (eq 21) and each rotor's estimate."""

    stamp_ns: np.ndarray
    gamma: np.ndarray
    rotor_gamma: np.ndarray


@dataclass(frozen=True)
class LeaderPath:
    """A path from ``/swarm/leader_path``: the tick that published it, times [s], points [m]."""

    stamp_ns: int
    times_s: np.ndarray
    points: np.ndarray


@dataclass
class RunData:
    bag_dir: Path
    topics: dict[str, str]
    counts: dict[str, int]
    uavs: dict[str, UavTrack]
    events: list[dict] = field(default_factory=list)
    diagnostics: list[dict] = field(default_factory=list)
    plans: list[Plan] = field(default_factory=list)
    leader_paths: list[LeaderPath] = field(default_factory=list)
    fronts: list[tuple[int, np.ndarray]] = field(default_factory=list)
    """``(stamp_ns, vertices (M, 2))`` of every ``/fire/front`` message."""
    detections: list[dict] = field(default_factory=list)
    """Every ``/fire/detections`` status: stamp_ns, source (the UAV), values x, y, genuine."""
    faults: dict[str, FaultReports] = field(default_factory=dict)
    """What each UAV reported on ``/uavN/fault``."""
    metadata: dict | None = None
    mission_yaml: str | None = None
    """The mission the bag recorded, as YAML (``topics.MISSION_RECORD``; None for bags of
    other recorders)."""
    truncated: bool = False
    warning: str | None = None
    non_finite_odometry: int = 0
    """Odometry samples on the wire with NaN/inf values or positions beyond physical limits
    (left out of ``uavs``)."""
    foreign_frame_odometry: int = 0
    """Odometry samples on ``/uavN/odom`` in frames other than ``world`` / ``uavN/base_link``
    (another publisher's; the stack's nodes reject them; left out of ``uavs``)."""
    refused_plan_messages: int = 0
    """Plans, leader paths and fault reports in the bag that the stack's nodes would refuse
    (malformed, an invalid graph, another team's UAVs): recorded, left out of the analysis."""
    unreadable_messages: int = 0
    """Per-step messages whose bytes could not be read (left out)."""
    cache: dict = field(default_factory=dict, repr=False, compare=False)
    """Derived series computed once per run (see ``swarm_analysis.formation``)."""

    @property
    def start_ns(self) -> int:
        """The run's time origin: the first odometry stamp of any UAV [ns] (0 without any).
        Every time in seconds the analysis reports is counted from here."""
        firsts = [int(t.odom_ns[0]) for t in self.uavs.values() if len(t.odom_ns)]
        return min(firsts, default=0)

    @property
    def end_ns(self) -> int:
        """The last odometry stamp of any UAV [ns] (0 without any)."""
        lasts = [int(t.odom_ns[-1]) for t in self.uavs.values() if len(t.odom_ns)]
        return max(lasts, default=0)

    @property
    def uav_names(self) -> list[str]:
        return sorted(self.uavs, key=lambda n: (len(n), n))

    def event_uav(self, event: dict) -> str | None:
        """The UAV an event names (its ``uav`` value): the ground station's fire events give
        the UAV's index, the others its name; None when the event names none."""
        value = event["values"].get("uav")
        if value is None:
            return None
        value = str(value)
        names = self.uav_names
        if value.isdigit() and int(value) < len(names):
            return names[int(value)]
        return value


def _sorted(stamps: np.ndarray, *arrays: np.ndarray) -> tuple:
    """``stamps`` sorted (stable), and each array in the same order."""
    order = np.argsort(stamps, kind="stable")
    return (stamps[order], *(a[order] for a in arrays))


def _joined(key: str, parts: list) -> np.ndarray:
    """One track column from its pieces (arrays, or lists of samples read one by one): int64
    stamps (epoch nanoseconds do not survive float64), float64 ``(n, width)`` values."""
    if key.endswith(("_ns", "_sent")):
        return np.concatenate([np.asarray(p, dtype=np.int64) for p in parts] or [[]]).astype(
            np.int64
        )
    width = {"pos": 3, "quat": 4, "sp_pos": 3, "cmd": 4}[key]
    return np.concatenate(
        [np.asarray(p, dtype=float).reshape(-1, width) for p in parts] or [np.zeros((0, width))]
    )


def _read_track_sample(rec: dict, uav: str, kind: str, data: bytes, sent_ns: int) -> bool:
    """Append one per-step sample to ``rec``; False for odometry in a foreign frame."""
    if kind == "odom":
        if cdr.frame_ids(data, child=True) != (topics.WORLD_FRAME, topics.base_link(uav)):
            return False
        stamp, p, q = cdr.odometry_pose(data)
        rec["odom_ns"].append(stamp)
        rec["odom_sent"].append(sent_ns)
        rec["pos"].append(p)
        rec["quat"].append(q)
    elif kind == "setpoint":
        stamp, p = cdr.setpoint_position(data)
        if p is not None:
            rec["sp_ns"].append(stamp)
            rec["sp_pos"].append(p)
    elif kind == "cmd":
        stamp, values = cdr.wrench(data)
        rec["cmd_ns"].append(stamp)
        rec["cmd"].append(values)
        rec["cmd_sent"].append(sent_ns)
    return True


def _track_layout(uav: str, kind: str) -> tuple[cdr.FramedLayout, slice]:
    """The layout the stack writes a UAV's per-step topic in, and which of its float64s the
    track keeps (odometry: position, orientation; setpoint: position; command: U1..U4)."""
    if kind == "odom":
        return cdr.odometry_layout(topics.WORLD_FRAME, topics.base_link(uav)), slice(0, 7)
    if kind == "setpoint":
        return cdr.setpoint_layout(topics.WORLD_FRAME, uav), slice(0, 3)
    return cdr.wrench_layout(topics.base_link(uav)), slice(2, 6)


_TRACK_COLUMNS = {
    "odom": ("odom_ns", ("pos", "quat"), "odom_sent"),
    "setpoint": ("sp_ns", ("sp_pos",), None),
    "cmd": ("cmd_ns", ("cmd",), "cmd_sent"),
}


def _read_track_columns(rec: dict, uav: str, kind: str, cols) -> tuple[int, int]:
    """Append a per-step topic's samples to ``rec``: the messages in the stack's layout all at
    once (``FramedLayout.read_rows``), any other one by one. ``(foreign, unreadable)``."""
    stamp_key, value_keys, sent_key = _TRACK_COLUMNS[kind]
    others = range(len(cols))
    if cols.rows is not None:
        layout, kept = _track_layout(uav, kind)
        fits, stamps, doubles = layout.read_rows(cols.rows)
        rec[stamp_key].append(stamps[fits])
        values = doubles[fits][:, kept]
        if kind == "odom":
            rec["pos"].append(values[:, :3])
            rec["quat"].append(values[:, 3:])
        else:
            rec[value_keys[0]].append(values)
        if sent_key is not None:
            rec[sent_key].append(cols.publish_time_ns[fits])
        others = np.flatnonzero(~fits).tolist()
    one = {k: [] for k in _TRACK_KEYS}
    foreign = unreadable = 0
    for i in others:
        try:
            foreign += not _read_track_sample(
                one, uav, kind, cols.data(i), int(cols.publish_time_ns[i])
            )
        except (struct.error, ValueError):
            unreadable += 1
    for key in (stamp_key, *value_keys, *([sent_key] if sent_key else [])):
        if one[key]:
            rec[key].append(one[key])
    return foreign, unreadable


def _check_graph(p) -> None:
    """The checks a formation node makes of a plan it reads (one leader, no cycle, every
    follower reachable); GraphError otherwise."""
    Formation(
        graph=p.graph.astype(int),
        slots=p.slots,
        version=p.version,
        active=p.active,
        speed_factor=p.speed_factor,
    ).validate(p.uavs or [f"uav{i}" for i in range(len(p.graph))], min_separation=0.0)


def load_run(bag_dir: Path | str) -> RunData:
    from rclpy.serialization import deserialize_message

    reader = BagReader(bag_dir)
    raw: dict[str, dict[str, list]] = {}
    events, diagnostics, plans, paths, fronts, detections = [], [], [], [], [], []
    fault_rows: dict[str, list] = {}
    plan_uavs: list[list[str]] = []
    unreadable = foreign = refused = 0
    # The per-step topics are read as columns, straight from their CDR bytes (cdr.py).
    per_step = {
        name: _UAV_TOPIC.match(name).groups() for name in reader.topics if _UAV_TOPIC.match(name)
    }
    for name, cols in sorted(reader.columns(per_step).items()):
        uav, kind = per_step[name]
        rec = raw.setdefault(uav, {k: [] for k in _TRACK_KEYS})
        f, u = _read_track_columns(rec, uav, kind, cols)
        foreign, unreadable = foreign + f, unreadable + u
    others = [name for name in reader.topics if name not in per_step]
    for bm in reader.messages(others, log_time_order=False):  # sorted by stamp below
        fm = _FAULT_TOPIC.match(bm.topic)
        if not fm and bm.topic not in _DECODED:
            continue  # /clock, markers, health: not needed here
        msg = deserialize_message(bm.data, message_class(bm.msg_type))
        if fm:
            try:
                fault_rows.setdefault(fm.group(1), []).append(msg_to_fault(msg))
            except MalformedMessageError:
                refused += 1
            continue
        if bm.topic == topics.FORMATION:
            try:
                p = msg_to_formation(msg)
                _check_graph(p)
            except (MalformedMessageError, GraphError):
                refused += 1
                continue
            plan_uavs.append(p.uavs)
            plans.append(
                Plan(
                    p.stamp_ns,
                    p.version,
                    p.graph.astype(int),
                    p.slots,
                    p.leader_path_stamp_ns,
                    p.active,
                    p.speed_factor,
                )
            )
        elif bm.topic == topics.LEADER_PATH:
            try:
                paths.append(LeaderPath(*msg_to_path(msg)))
            except MalformedMessageError:
                refused += 1
                continue
        elif bm.topic == topics.FIRE_FRONT:
            fronts.append(msg_to_polygon(msg))
        elif bm.topic == topics.FIRE_DETECTIONS:
            detections.extend(event_fields(msg))
        elif bm.topic == topics.EVENTS:
            events.extend(event_fields(msg))
        elif bm.topic == topics.DIAGNOSTICS:
            diagnostics.extend(event_fields(msg))
    # A plan for another team (its UAV names are not this run's) is refused as the nodes do.
    team = sorted(raw, key=lambda n: (len(n), n))
    mine = [not names or names == team for names in plan_uavs]
    refused += mine.count(False)
    plans = [p for p, ok in zip(plans, mine, strict=True) if ok]
    uavs = {}
    dropped = 0
    for uav in team:
        rec = {key: _joined(key, parts) for key, parts in raw[uav].items()}
        # A sample the stack would reject (non-finite, or beyond physical limits) is on the
        # wire and in the bag, but not in the vehicle's history.
        p, q = rec["pos"], rec["quat"]
        keep = (
            np.all(np.isfinite(p), axis=1)
            & np.all(np.isfinite(q), axis=1)
            & np.all(np.abs(p) <= POSITION_LIMIT_M, axis=1)
        )
        dropped += int(np.count_nonzero(~keep))
        for key in ("odom_ns", "odom_sent", "pos", "quat"):
            rec[key] = rec[key][keep]
        odom_ns, pos, quat, odom_sent = _sorted(
            rec["odom_ns"], rec["pos"], rec["quat"], rec["odom_sent"]
        )
        sp_ns, sp_pos = _sorted(rec["sp_ns"], rec["sp_pos"])
        cmd_ns, cmd, cmd_sent = _sorted(rec["cmd_ns"], rec["cmd"], rec["cmd_sent"])
        uavs[uav] = UavTrack(
            odom_ns,
            pos.reshape(-1, 3),
            quat.reshape(-1, 4),
            sp_ns,
            sp_pos.reshape(-1, 3),
            cmd_ns,
            cmd.reshape(-1, 4),
            odom_sent.astype(np.int64),
            cmd_sent.astype(np.int64),
        )
    faults = {}
    for uav, rows in fault_rows.items():
        rows.sort(key=lambda r: r[0])
        faults[uav] = FaultReports(
            np.array([r[0] for r in rows], dtype=np.int64),
            np.array([r[1] for r in rows]),
            np.array([r[2] for r in rows]).reshape(-1, 4),
        )
    return RunData(
        bag_dir=Path(bag_dir),
        faults=faults,
        topics=reader.topics,
        counts=reader.message_counts(),
        uavs=uavs,
        events=sorted(events, key=lambda e: e["stamp_ns"]),
        plans=sorted(plans, key=lambda p: p.stamp_ns),
        leader_paths=sorted(paths, key=lambda p: p.stamp_ns),
        fronts=sorted(fronts, key=lambda f: f[0]),
        detections=sorted(detections, key=lambda d: d["stamp_ns"]),
        diagnostics=sorted(diagnostics, key=lambda d: d["stamp_ns"]),
        metadata=reader.metadata,
        mission_yaml=(reader.metadata_record(topics.MISSION_RECORD) or {}).get("yaml"),
        truncated=reader.truncated,
        warning=reader.warning,
        non_finite_odometry=dropped,
        foreign_frame_odometry=foreign,
        unreadable_messages=unreadable,
        refused_plan_messages=refused,
    )
