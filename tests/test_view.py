"""Tests for swarm_analysis.rerun_view: a run's bag as a rerun recording.

Every check reads the ``.rrd`` back with rerun-sdk (``rerun.chunk.RrdReader``) and compares the
numbers with the bag's (``load_run``). Rerun stores positions as float32, so positions are
compared with the float32 value of the bag's float64 (exact to 1e-9 after that rounding).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from swarm_analysis.bagdata import load_run
from swarm_analysis.formation import aligned_positions, formation_errors
from swarm_analysis.rerun_view import write_recording
from swarm_bringup.mission import load_mission
from swarm_bringup.simulator import simulate, write_run_bag

TIMELINE = "sim_time"


@dataclass
class Entity:
    """What one entity holds: static components and the temporal rows, sorted by time."""

    static: dict = field(default_factory=dict)
    batches: list = field(default_factory=list)
    times_ns: np.ndarray = field(default_factory=lambda: np.array([], dtype=np.int64))
    columns: dict = field(default_factory=dict)

    @property
    def num_rows(self) -> int:
        return len(self.times_ns)

    def rows(self, component: str) -> list:
        """One python list of instances per row."""
        return self.columns[component].to_pylist()

    def values(self, component: str, width: int | None = None) -> np.ndarray:
        """The instances of every row, flattened (rows of one instance each: one per row)."""
        flat = self.columns[component].flatten()
        if width is not None:
            return np.asarray(flat.flatten().to_numpy(zero_copy_only=False)).reshape(-1, width)
        return np.asarray(flat.to_numpy(zero_copy_only=False))


@dataclass
class Recording:
    application_id: str
    recording_id: str
    timelines: set
    entities: dict


def read_rrd(path) -> Recording:
    reader = RrdReader(path)
    (entry,) = reader.recordings()
    entities: dict[str, Entity] = {}
    timelines: set = set()
    for chunk in reader.store().stream():
        batch = chunk.to_record_batch()
        timelines |= set(chunk.timeline_names)
        ent = entities.setdefault(chunk.entity_path.lstrip("/"), Entity())
        if TIMELINE in batch.schema.names:
            ent.batches.append(batch)
        else:
            for name in batch.schema.names:
                if "RowId" not in name:
                    ent.static[name] = batch.column(name).to_pylist()[-1]
    for ent in entities.values():
        if not ent.batches:
            continue
        names = [n for n in ent.batches[0].schema.names if n != TIMELINE]
        assert all(b.schema.names == ent.batches[0].schema.names for b in ent.batches)
        times = np.concatenate(
            [b.column(TIMELINE).cast(pa.int64()).to_numpy() for b in ent.batches]
        )
        row_ids = [bytes(r) for b in ent.batches for r in b.column(0).to_pylist()]
        order = sorted(range(len(times)), key=lambda i: (times[i], row_ids[i]))
        ent.times_ns = times[order]
        take = pa.array(order)
        for name in names:
            ent.columns[name] = pa.concat_arrays([b.column(name) for b in ent.batches]).take(take)
    return Recording(entry.application_id, entry.recording_id, timelines, entities)


@pytest.fixture(scope="module")
def fire(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fire-fault")
    bag = write_run_bag(simulate(load_mission("fire-fault").with_duration(80.0)), tmp / "bag")
    data = load_run(bag)
    path = write_recording(data, tmp / "run.rrd")
    return data, read_rrd(path), tmp


@pytest.fixture(scope="module")
def diamond(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("diamond")
    bag = write_run_bag(simulate(load_mission("diamond").with_duration(20.0)), tmp / "bag")
    data = load_run(bag)
    return data, read_rrd(write_recording(data, tmp / "run.rrd"))


def test_entities_and_timeline(fire):
    """Every documented entity is there, on the sim_time timeline only (no log_time), with a
    recording id derived from the run's folder."""
    data, rec, tmp = fire
    assert data.uav_names == ["uav0", "uav1", "uav2"]
    expected = {
        "world",
        "events",
        "world/formation/edges",
        "world/fire/front",
        "world/fire/detections",
        "world/leader_path",
        "plots/gamma_injected/uav1/rotor1",
        "plots/formation_error/uav1",
        "plots/formation_error/uav2",
    }
    for name in data.uav_names:
        expected |= {f"world/uavs/{name}", f"world/uavs/{name}/body", f"world/trails/{name}"}
        expected |= {f"plots/gamma/{name}/rotor{k}" for k in range(1, 5)}
    assert expected <= set(rec.entities)
    assert "plots/formation_error/uav0" not in rec.entities  # the leader has no error
    assert rec.timelines == {TIMELINE}
    assert rec.application_id == "firefly_swarm"
    assert rec.recording_id == tmp.name
    assert rec.entities["world/uavs/uav0/body"].static["Boxes3D:labels"] == ["uav0"]
    # Trails are beside the UAVs, not under them (a child would inherit the transform).
    for path, ent in rec.entities.items():
        if path.startswith("world/uavs/"):
            assert not any("LineStrips3D" in c for c in [*ent.static, *ent.columns])


def test_uav_transforms_are_the_odometry(fire):
    """One Transform3D per odometry sample: same stamps (so the same time range), positions
    and orientations as the bag."""
    data, rec, _ = fire
    t0 = min(int(t.odom_ns[0]) for t in data.uavs.values())
    assert t0 == 0
    for name in data.uav_names:
        track, ent = data.uavs[name], rec.entities[f"world/uavs/{name}"]
        assert ent.num_rows == len(track.odom_ns) > 0
        np.testing.assert_array_equal(ent.times_ns, track.odom_ns - t0)
        assert (ent.times_ns[0], ent.times_ns[-1]) == (0, 80_000_000_000)
        np.testing.assert_allclose(
            ent.values("Transform3D:translation", 3),
            track.position.astype(np.float32),
            rtol=0,
            atol=1e-9,
        )
        np.testing.assert_allclose(
            ent.values("Transform3D:quaternion", 4),
            track.orientation.astype(np.float32),
            rtol=0,
            atol=1e-9,
        )
    # uav1 fell: its last position is on the ground, far below where it flew.
    assert rec.entities["world/uavs/uav1"].values("Transform3D:translation", 3)[-1, 2] < 0.5


def test_trails_are_the_last_seconds_at_rate(fire):
    """At 10 Hz, each trail ends at the UAV's position and spans the last 10 s (101 points)."""
    data, rec, _ = fire
    for name in data.uav_names:
        track, ent = data.uavs[name], rec.entities[f"world/trails/{name}"]
        assert ent.num_rows == 801
        np.testing.assert_array_equal(ent.times_ns, np.arange(801) * 100_000_000)
        strips = ent.rows("LineStrips3D:strips")
        assert [len(s) for s in strips] == [1] * 801
        lengths = [len(s[0]) for s in strips]
        assert lengths[:101] == list(range(1, 102)) and set(lengths[100:]) == {101}
        last = np.array(strips[-1][0])
        at = np.searchsorted(track.odom_ns, [70_000_000_000, 80_000_000_000])
        np.testing.assert_allclose(last[[0, -1]], track.position[at].astype(np.float32), atol=1e-9)


def test_formation_edges_follow_the_plan(fire):
    """Edges parent -> child between current positions: uav0 -> uav1, uav2 until uav1 is lost,
    then uav0 -> uav2 only."""
    data, rec, _ = fire
    ent = rec.entities["world/formation/edges"]
    assert ent.num_rows == 801
    stamps, pos, _ = aligned_positions(data)
    strips = ent.rows("LineStrips3D:strips")
    k_before = int(np.searchsorted(ent.times_ns, 60_000_000_000))
    idx = int(np.searchsorted(stamps, ent.times_ns[k_before]))
    want = pos[idx, [[0, 1], [0, 2]]].astype(np.float32)
    np.testing.assert_allclose(np.array(strips[k_before]), want, atol=1e-9)
    idx = int(np.searchsorted(stamps, ent.times_ns[-1]))
    np.testing.assert_allclose(
        np.array(strips[-1]), pos[idx, [[0, 2]]].astype(np.float32), atol=1e-9
    )
    loss = next(e["stamp_ns"] for e in data.events if e["kind"] == "ftcc.lost")
    counts = np.array([len(s) for s in strips])
    assert set(counts[ent.times_ns < loss]) == {2}
    assert set(counts[ent.times_ns > loss + 200_000_000]) == {1}


def test_fire_front_and_detections(fire):
    """One closed polygon at z = 0 per /fire/front message (the last one is the last front);
    one point per detection, at its position and time, classed genuine."""
    data, rec, _ = fire
    front = rec.entities["world/fire/front"]
    assert front.num_rows == len(data.fronts) > 0
    np.testing.assert_array_equal(front.times_ns, [s for s, _ in data.fronts])
    last = np.array(front.rows("LineStrips3D:strips")[-1][0])
    vertices = data.fronts[-1][1]
    assert last.shape == (len(vertices) + 1, 3)
    np.testing.assert_allclose(last[:-1, :2], vertices.astype(np.float32), atol=1e-9)
    np.testing.assert_array_equal(last[-1], last[0])
    assert np.all(last[:, 2] == 0.0)

    det = rec.entities["world/fire/detections"]
    positions = det.values("Points3D:positions", 3)
    assert len(positions) == len(data.detections) > 0
    want = np.array([[float(d["values"]["x"]), float(d["values"]["y"])] for d in data.detections])
    np.testing.assert_allclose(positions[:, :2], want.astype(np.float32), atol=1e-9)
    counts = [len(r) for r in det.rows("Points3D:positions")]
    per_row = np.repeat(det.times_ns, counts)
    np.testing.assert_array_equal(per_row, [d["stamp_ns"] for d in data.detections])
    assert set(det.values("Points3D:class_ids")) == {1}  # every detection here is genuine


def test_leader_paths(fire):
    data, rec, _ = fire
    ent = rec.entities["world/leader_path"]
    assert ent.num_rows == len(data.leader_paths) > 0
    np.testing.assert_array_equal(ent.times_ns, [p.stamp_ns for p in data.leader_paths])
    np.testing.assert_allclose(
        np.array(ent.rows("LineStrips3D:strips")[-1][0]),
        data.leader_paths[-1].points.astype(np.float32),
        atol=1e-9,
    )


def test_formation_error_scalars(fire):
    """uav2's formation error is formation_errors() on its non-NaN samples; uav1's ends when
    it leaves the team."""
    data, rec, _ = fire
    stamps, errors = formation_errors(data)
    for name in ("uav1", "uav2"):
        ent = rec.entities[f"plots/formation_error/{name}"]
        keep = ~np.isnan(errors[name])
        np.testing.assert_array_equal(ent.times_ns, stamps[keep])
        np.testing.assert_allclose(ent.values("Scalars:scalars"), errors[name][keep], atol=1e-9)
    assert rec.entities["plots/formation_error/uav2"].num_rows == len(stamps)
    loss = next(e["stamp_ns"] for e in data.events if e["kind"] == "ftcc.lost")
    assert rec.entities["plots/formation_error/uav1"].times_ns[-1] <= loss


def test_gamma_estimates_and_injected_step(fire):
    """uav1's own γ̂ of each rotor as reported; the injected γ of rotor 1 is a step from 0 to
    1.0 at 70 s, and the estimate of rotor 1 follows it."""
    data, rec, _ = fire
    reports = data.faults["uav1"]
    for k in range(1, 5):
        ent = rec.entities[f"plots/gamma/uav1/rotor{k}"]
        np.testing.assert_array_equal(ent.times_ns, reports.stamp_ns)
        np.testing.assert_allclose(
            ent.values("Scalars:scalars"), reports.rotor_gamma[:, k - 1], atol=1e-9
        )
    step = rec.entities["plots/gamma_injected/uav1/rotor1"]
    assert step.static["SeriesLines:interpolation_mode"] == [2]  # StepAfter
    values = step.values("Scalars:scalars")
    at_70 = step.times_ns == 70_000_000_000
    assert at_70.any() and values[at_70][-1] == 1.0
    assert np.all(values[step.times_ns < 70_000_000_000] == 0.0)
    assert step.times_ns[-1] == 80_000_000_000 and values[-1] == 1.0
    estimate = rec.entities["plots/gamma/uav1/rotor1"]
    late = estimate.values("Scalars:scalars")[estimate.times_ns >= 71_000_000_000]
    assert np.all(late > 0.9)
    assert not any(e.startswith("plots/gamma_injected/uav0") for e in rec.entities)


def test_events_text_log(fire):
    """Every event, in time order, WARN for fault.* and ftcc.* kinds."""
    data, rec, _ = fire
    ent = rec.entities["events"]
    assert ent.num_rows == len(data.events) > 0
    np.testing.assert_array_equal(ent.times_ns, [e["stamp_ns"] for e in data.events])
    texts = [r[0] for r in ent.rows("TextLog:text")]
    levels = [r[0] for r in ent.rows("TextLog:level")]
    for e, text, level in zip(data.events, texts, levels, strict=True):
        assert text == f"{e['kind']}: {e['message']}"
        assert level == ("WARN" if e["kind"].startswith(("fault.", "ftcc.")) else "INFO")
    assert "WARN" in levels and "INFO" in levels


def test_run_without_fire(diamond):
    """A formation-only run: no fire or leader-path entities; the diamond's 3 edges from the
    leader to each follower at every tick, drawn between the current positions."""
    data, rec = diamond
    assert not any(e.startswith("world/fire") for e in rec.entities)
    assert "world/leader_path" not in rec.entities
    assert {f"world/uavs/uav{i}" for i in range(4)} <= set(rec.entities)
    ent = rec.entities["world/formation/edges"]
    assert ent.num_rows == 201
    strips = ent.rows("LineStrips3D:strips")
    assert {len(s) for s in strips} == {3}
    stamps, pos, _ = aligned_positions(data)
    for k in (0, 100, 200):
        idx = int(np.searchsorted(stamps, ent.times_ns[k]))
        want = pos[idx, [[0, 1], [0, 2], [0, 3]]].astype(np.float32)
        np.testing.assert_allclose(np.array(strips[k]), want, atol=1e-9)
    assert rec.timelines == {TIMELINE}


def test_swarm_view_writes_the_recording_of_a_run_folder(fire, tmp_path):
    """`swarm view RUN` writes <run>/run.rrd by default; --out names it; --spawn without a
    display writes the file and says how to open it, exit 0; a wrong suffix is refused."""
    import os
    import shutil

    from helpers import swarm

    data, _, tmp = fire
    run = tmp_path / "myrun"
    shutil.copytree(data.bag_dir, run / "bag")
    proc = swarm("view", str(run))
    assert proc.stdout.strip() == str(run / "run.rrd")
    again = read_rrd(run / "run.rrd")
    assert again.recording_id == "myrun"
    assert again.entities["world/uavs/uav0"].num_rows == len(data.uavs["uav0"].odom_ns)
    env_display = {k: os.environ.pop(k) for k in ("DISPLAY", "WAYLAND_DISPLAY") if k in os.environ}
    try:
        proc = swarm("view", str(run / "bag"), "--out", str(tmp_path / "x.rrd"), "--spawn")
    finally:
        os.environ.update(env_display)
    assert (tmp_path / "x.rrd").stat().st_size > 100_000
    assert "no display here" in proc.stderr
    bad = swarm("view", str(run), "--out", str(tmp_path / "x.mcap"), check=False)
    assert bad.returncode == 2 and "a rerun recording ends in .rrd" in bad.stderr
