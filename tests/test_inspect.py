"""`swarm inspect`, the run report and the progress line, on a real run (`fire-fault`, 80 s:
search, detection, confirmation, observation, and follower uav1 losing a rotor at 70 s).

Every number `inspect` prints is checked against a computation made here from the raw MCAP
messages, decoded with the independent `mcap` / `mcap-ros2-support` readers."""

import json
import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory

from helpers import swarm
from swarm_interfaces.conversions import msg_to_formation

DURATION_S = 80.0


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("inspect") / "fire-fault"
    proc = swarm("sim", "fire-fault", "--duration", str(DURATION_S), "--out", str(out))
    return out, proc


@pytest.fixture(scope="module")
def raw(run):
    """The bag decoded with mcap-ros2-support: {topic: [(log_time_ns, message)]}."""
    out, _ = run
    wanted = {"/uav0/odom", "/uav1/odom", "/uav2/odom", "/swarm/formation", "/swarm/events"}
    found: dict[str, list] = {t: [] for t in wanted}
    counts: dict[str, int] = {}
    with open(next((out / "bag").glob("*.mcap")), "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        f.seek(0)
        for _, channel, message, decoded in reader.iter_decoded_messages(topics=sorted(wanted)):
            found[channel.topic].append((message.log_time, decoded))
    return found, counts


@pytest.fixture(scope="module")
def inspected(run):
    out, _ = run
    return json.loads(swarm("inspect", str(out / "bag"), "--json").stdout)


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _odometry(raw_topics, uav):
    rows = raw_topics[f"/{uav}/odom"]
    stamps = np.array([_stamp(m) for _, m in rows])
    pos = np.array(
        [[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z] for _, m in rows]
    )
    q = np.array(
        [
            [
                m.pose.pose.orientation.x,
                m.pose.pose.orientation.y,
                m.pose.pose.orientation.z,
                m.pose.pose.orientation.w,
            ]
            for _, m in rows
        ]
    )
    return stamps, pos, q


def _events(raw_topics):
    return [
        (_stamp(m), s.name, {kv.key: kv.value for kv in s.values})
        for _, m in raw_topics["/swarm/events"]
        for s in m.status
    ]


def test_topics_counts_and_rates_equal_the_raw_file(inspected, raw):
    _, counts = raw
    table = {t["topic"]: t for t in inspected["topics"]}
    assert {t: row["count"] for t, row in table.items() if row["count"]} == counts
    assert inspected["duration_s"] == pytest.approx(DURATION_S)
    assert table["/uav0/odom"]["rate_hz"] == pytest.approx(100.0, rel=1e-3)
    assert table["/swarm/formation"]["rate_hz"] == pytest.approx(10.0, rel=1e-3)
    assert table["/uav0/odom"]["type"] == "nav_msgs/msg/Odometry"
    assert inspected["mission"] == "fire-fault"  # read from the bag's own mission record


def test_timeline_holds_every_event_and_formation_change(inspected, raw):
    topics, _ = raw
    events = _events(topics)
    timeline = inspected["timeline"]
    from_events = [(e["t_s"], e["kind"]) for e in timeline if e["kind"] != "formation.version"]
    assert from_events == [(s / 1e9, kind) for s, kind, _ in events]
    kinds = [k for _, k in from_events]
    for kind in ("phase.search", "phase.detection", "phase.observation", "fault.injected"):
        assert kind in kinds
    # A formation change per new version on /swarm/formation.
    versions = [msg_to_formation(m).version for _, m in topics["/swarm/formation"]]
    changes = sum(1 for a, b in zip(versions, versions[1:], strict=False) if a != b)
    assert changes == sum(1 for e in timeline if e["kind"] == "formation.version") >= 2


def _plan_in_force(plans, stamps):
    ticks = np.array([p.stamp_ns for p in plans])
    return np.maximum(np.searchsorted(ticks, stamps, side="left") - 1, 0)


def test_per_phase_formation_error_equals_eq15_from_raw_odometry(inspected, raw):
    """uav2's formation RMS and peak in each phase, recomputed here: e = d^d - d with d the
    offset in its parent's yaw frame (eq 14), parent and d^d from the plan in force."""
    topics, _ = raw
    plans = [msg_to_formation(m) for _, m in topics["/swarm/formation"]]
    odo = {u: _odometry(topics, u) for u in ("uav0", "uav1", "uav2")}
    stamps = odo["uav2"][0]
    assert all(np.array_equal(stamps, odo[u][0]) for u in odo)  # lockstep: common stamps
    names = plans[0].uavs
    m = names.index("uav2")
    which = _plan_in_force(plans, stamps)
    err = np.full(len(stamps), np.nan)
    for k, plan in enumerate(plans):
        rows = np.flatnonzero(which == k)
        parents = np.flatnonzero(plan.graph[:, m])
        if not len(rows) or len(parents) != 1:
            continue
        p = names[parents[0]]
        _, pp, qp = odo[p]
        x, y, z, w = qp[rows].T
        yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        rel = odo["uav2"][1][rows] - pp[rows]
        d = np.stack(
            [
                np.cos(yaw) * rel[:, 0] + np.sin(yaw) * rel[:, 1],
                -np.sin(yaw) * rel[:, 0] + np.cos(yaw) * rel[:, 1],
                rel[:, 2],
            ],
            1,
        )
        want = plan.slots[m] - plan.slots[parents[0]]
        err[rows] = np.linalg.norm(d - want, axis=1)
    t = (stamps - stamps[0]) / 1e9
    phases = inspected["phases"]
    assert [p["name"] for p in phases] == ["search", "detection / confirmation", "observation"]
    for n, phase in enumerate(phases):
        last = n == len(phases) - 1
        w = (t >= phase["start_s"]) & ((t <= phase["end_s"]) if last else (t < phase["end_s"]))
        e = err[w & np.isfinite(err)]
        got = phase["followers"]["uav2"]
        assert got["samples"] == len(e)
        assert got["rms_m"] == pytest.approx(np.sqrt(np.mean(e**2)), rel=1e-9)
        assert got["peak_m"] == pytest.approx(np.max(e), rel=1e-9)
    # After convergence in observation, before the fault, uav2 flies within 5 cm.
    obs = phases[2]
    quiet = (t >= obs["start_s"] + 10.0) & (t < 70.0)
    assert np.nanmax(err[quiet]) < 0.05


def test_per_phase_minimum_separation_equals_brute_force(inspected, raw):
    topics, _ = raw
    odo = {u: _odometry(topics, u) for u in ("uav0", "uav1", "uav2")}
    t = (odo["uav0"][0] - odo["uav0"][0][0]) / 1e9
    pairs = [("uav0", "uav1"), ("uav0", "uav2"), ("uav1", "uav2")]
    dist = np.stack([np.linalg.norm(odo[a][1] - odo[b][1], axis=1) for a, b in pairs], 1)
    for n, phase in enumerate(inspected["phases"]):
        last = n == len(inspected["phases"]) - 1
        w = (t >= phase["start_s"]) & ((t <= phase["end_s"]) if last else (t < phase["end_s"]))
        k, j = np.unravel_index(np.argmin(dist[w]), dist[w].shape)
        sep = phase["min_separation"]
        assert sep["distance_m"] == pytest.approx(dist[w][k, j], rel=1e-12)
        assert sep["pair"] == list(pairs[j])
        assert sep["t_s"] == pytest.approx(t[w][k])


def test_fault_detection_and_reformation_from_the_events(inspected, raw):
    topics, _ = raw
    events = _events(topics)
    injected = next(s for s, kind, _ in events if kind == "fault.injected")
    detected = next(s for s, kind, v in events if kind == "fault.detected" and v["uav"] == "uav1")
    (fault,) = inspected["metrics"]["faults"]
    assert fault["uav"] == "uav1" and fault["gamma"] == 1.0
    assert fault["latency_s"] == pytest.approx((detected - injected) / 1e9)
    assert fault["latency_s"] < 1.0
    (change,) = inspected["metrics"]["team_changes"]
    assert change["uav"] == "uav1" and change["followers"]["uav2"]["reform_s"] < 15.0
    # The re-formation after the loss: back within 5 cm (held 2 s) in under 15 s.
    lost = next(r for r in inspected["reformations"] if r["t_s"] == pytest.approx(change["lost_s"]))
    assert lost["settled_after_s"] is not None and lost["settled_after_s"] < 15.0
    assert inspected["metrics"]["passed"]
    # The fire's detection: the first alarm and the confirmation, as the events say.
    alarm = next(s for s, kind, _ in events if kind == "fire.alarm")
    confirmed = next(s for s, kind, _ in events if kind == "fire.confirmed")
    fire = inspected["fire"]
    assert fire["detected_s"] == pytest.approx(alarm / 1e9) and fire["detected_by"] == "uav0"
    assert fire["confirmed_s"] == pytest.approx(confirmed / 1e9) and fire["confirmed_by"] == "uav2"
    assert fire["confirmed_s"] > fire["detected_s"] > 10.0 and fire["false_alarms"] == 0


def test_inspect_text_names_phases_faults_and_checks(run):
    out, _ = run
    text = swarm("inspect", str(out)).stdout  # the run folder works too
    assert "mission:   fire-fault" in text
    for phase in ("search (", "detection / confirmation (", "observation ("):
        assert phase in text
    assert re.search(r"fault: +uav1 rotor 1 gamma 1 at 70\.00 s, detected 0\.\d+ s", text)
    assert re.search(
        r"fire: +detected at \d+\.\d+ s by uav0, confirmed at \d+\.\d+ s by uav2", text
    )
    assert text.count("  pass  ") >= 4 and "result:    pass" in text


def test_inspect_of_a_bag_cut_mid_chunk(run, tmp_path):
    """A recorder killed mid-write leaves an MCAP without summary or footer and no
    metadata.yaml: inspect reports the complete messages, with a warning, and exits 0."""
    out, _ = run
    source = next((out / "bag").glob("*.mcap"))
    cut = tmp_path / "crashed"
    cut.mkdir()
    data = source.read_bytes()
    (cut / source.name).write_bytes(data[: int(len(data) * 0.55)])
    complete: dict[str, int] = {}
    with open(cut / source.name, "rb") as f:
        channels = {}
        try:
            for record in StreamReader(f).records:
                if type(record).__name__ == "Channel":
                    channels[record.id] = record.topic
                elif type(record).__name__ == "Message":
                    topic = channels[record.channel_id]
                    complete[topic] = complete.get(topic, 0) + 1
        except Exception:  # the torn chunk
            pass
    proc = swarm("inspect", str(cut), "--json")
    assert "Traceback" not in proc.stderr
    assert re.search(r"^warning: .*truncated", proc.stderr, re.M)
    report = json.loads(proc.stdout)
    assert report["truncated"]
    assert {t["topic"]: t["count"] for t in report["topics"] if t["count"]} == complete
    assert 10.0 < report["duration_s"] < DURATION_S
    assert report["mission"] == "fire-fault"  # the mission record precedes the messages
    text = swarm("inspect", str(cut))
    assert "phases:" in text.stdout and "warning:" in text.stdout


def test_inspect_refuses_what_is_not_a_bag(tmp_path):
    proc = swarm("inspect", str(tmp_path), check=False)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"error: {tmp_path}: not a bag (no metadata.yaml or .mcap file)"
    ]


def test_report_lists_every_check_and_embeds_the_figures(run):
    out, _ = run
    summary = json.loads((out / "summary.json").read_text())
    md = (out / "report.md").read_text()
    page = (out / "report.html").read_text()
    assert md.startswith("# fire-fault: PASS")
    for check in summary["metrics"]["checks"]:
        limit = f"{check['kind']} {check['limit']:g}"
        assert f"| {check['name']} | {check['value']:.4g} | {limit} | pass |" in md
    figures = [Path(f) for f in summary["figures"]]
    assert {f.name for f in figures} >= {"paths.png", "faults.png"}
    for f in figures:
        assert f"]({f.relative_to(out).as_posix()})" in md
    assert page.count("data:image/png;base64,") == len(figures)
    assert page.count('<td class="pass">pass</td>') == len(summary["metrics"]["checks"])
    # The mission as flown, with the tolerances the checks used.
    flown = yaml.safe_load(md.split("```yaml\n", 1)[1].split("```", 1)[0])
    assert flown["tolerances"] == yaml.safe_load((out / "mission.yaml").read_text())["tolerances"]
    assert "| uav1 | 1 | 1 | 70.00 |" in md  # the fault table
    assert f"The fire was detected at {summary['fire']['detected_s']:.2f} s by uav0" in md


def test_report_marks_a_failed_check(run, tmp_path):
    """The same bag judged against a tolerance it cannot meet: FAIL in the report."""
    from swarm_analysis.report import write_report

    out, _ = run
    summary = json.loads((out / "summary.json").read_text())
    summary["metrics"]["checks"][0].update(limit=1e-6, passed=False)
    summary["metrics"]["passed"] = False
    md, page = write_report(tmp_path, summary, None, [])
    assert md.read_text().startswith("# fire-fault: FAIL")
    assert md.read_text().count("| **FAIL** |") == 1
    assert page.read_text().count('<td class="fail">FAIL</td>') == 1


def test_progress_line_shows_time_rate_phase_and_events(run, raw):
    """Without a terminal the bar prints a line every 10 %: simulated time, real-time factor,
    the phase and the events so far; the last line counts every event of the bag."""
    _, proc = run
    lines = [ln for ln in proc.stderr.splitlines() if " s sim " in ln]
    assert len(lines) == 11
    pattern = re.compile(
        r"(\d+\.\d+)/80\.00 s sim +(\d+\.\d+)x real time +(\d+) events(?: +phase (\S+))?"
    )
    parsed = [pattern.search(ln).groups() for ln in lines]
    assert [float(p[0]) for p in parsed] == pytest.approx(np.linspace(0, 80, 11))
    assert all(float(p[1]) > 0 for p in parsed[1:])
    assert parsed[2][3] == "search" and parsed[-1][3] == "observation"
    topics, _ = raw
    kinds = [kind for _, kind, _ in _events(topics)]
    assert int(parsed[-1][2]) == len(kinds) - 2  # all but run.start and run.done
