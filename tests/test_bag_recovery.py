"""A bag whose writer died is recovered: complete messages rewritten into a valid, indexed MCAP
with a regenerated ``metadata.yaml``, readable by independent readers, losing under a second."""

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader

from helpers import machine, signal_when_recorded, start_run, swarm, wait_for
from swarm_interfaces.bag import METADATA_FILE, BagReader, BagWriter
from swarm_interfaces.bag_recovery import TORN_SUFFIX, RecoveryError, recover_bag

WRITER = """
import sys, time
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from swarm_interfaces.bag import BagWriter

bag = BagWriter(sys.argv[1], custom_data={"run": "killed"},
                metadata_records={"swarm.mission": {"yaml": "name: killed"}})
bag.add_topic("/uav0/odom", "nav_msgs/msg/Odometry")
bag.add_topic("/swarm/events", "std_msgs/msg/String")  # never written: still listed
i = 0
while True:
    msg = Odometry()
    msg.pose.pose.position.x = float(i)
    now = time.time_ns()
    bag.write("/uav0/odom", serialize_message(msg), now)
    i += 1
    print(i, now, flush=True)
    time.sleep(0.001)
"""


def _killed_writer(bag_dir: Path, messages: int) -> tuple[int, int]:
    """Start a writer, SIGKILL it once it has written ``messages``; (count, log time of the
    last message it reported written)."""
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(bag_dir)], stdout=subprocess.PIPE, text=True
    )
    try:
        last = wait_for(
            lambda: (line := proc.stdout.readline()) and int(line.split()[0]) >= messages and line,
            60,
            f"{messages} messages written",
            interval=0,
        )
    finally:
        proc.send_signal(signal.SIGKILL)
    rest = proc.stdout.read().split("\n")  # what it wrote before the signal landed
    proc.wait(10)
    complete = [line for line in rest if line.count(" ") == 1] or [last]
    count, log_ns = (int(v) for v in complete[-1].split())
    return count, log_ns


def test_a_killed_writer_loses_under_a_second_and_the_rest_reads_everywhere(tmp_path):
    bag = tmp_path / "bag"
    written, last_written_ns = _killed_writer(bag, 1500)
    torn = BagReader(bag)
    assert torn.truncated and not (bag / METADATA_FILE).exists()

    result = recover_bag(bag)
    assert not result.intact and result.problem.startswith("no footer")
    assert result.torn_file == bag / f"bag_0.mcap{TORN_SUFFIX}" and result.torn_file.is_file()
    # What survives is a prefix of what was written, losing less than a second.
    assert 0 < result.message_count <= written
    assert result.last_ns >= last_written_ns - 1_000_000_000
    assert result.counts == {"/uav0/odom": result.message_count, "/swarm/events": 0}

    # Our reader: indexed, every message in order, the records the writer put at the start.
    reader = BagReader(bag)
    assert not reader.truncated and reader.warning is None
    xs = [msg.pose.pose.position.x for _, msg in reader.decoded(["/uav0/odom"])]
    assert xs == [float(i) for i in range(result.message_count)]
    assert reader.metadata_record("swarm.mission") == {"yaml": "name: killed"}
    info = reader.metadata["rosbag2_bagfile_information"]
    assert info["message_count"] == result.message_count
    assert info["custom_data"] == {"run": "killed"}
    assert info["duration"]["nanoseconds"] == result.last_ns - result.first_ns
    # mcap's seeking reader (summary, statistics, chunk indexes).
    with open(reader.files[0], "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary.statistics.message_count == result.message_count
    assert summary.chunk_indexes
    # rosbags reads the folder through metadata.yaml.
    with AnyReader([bag]) as any_reader:
        counts = {c.topic: c.msgcount for c in any_reader.connections}
        last = None
        for connection, _, raw in any_reader.messages():
            last = any_reader.deserialize(raw, connection.msgtype)
    assert counts == {"/uav0/odom": result.message_count, "/swarm/events": 0}
    assert last.pose.pose.position.x == result.message_count - 1

    # A second recovery finds the bag intact and changes nothing.
    before = (bag / "bag_0.mcap").read_bytes()
    assert recover_bag(bag).intact
    assert (bag / "bag_0.mcap").read_bytes() == before


def test_recovery_into_another_folder_leaves_the_original_untouched(tmp_path):
    bag = tmp_path / "bag"
    _killed_writer(bag, 1000)
    original = (bag / "bag_0.mcap").read_bytes()
    out = tmp_path / "recovered"
    proc = swarm("bag", "recover", str(bag), "--out", str(out), timeout=60)
    assert "recovered" in proc.stdout and "indexed MCAP" in proc.stdout
    assert (bag / "bag_0.mcap").read_bytes() == original
    assert sorted(p.name for p in bag.iterdir()) == ["bag_0.mcap"]
    assert sorted(p.name for p in out.iterdir()) == [METADATA_FILE, "recovered_0.mcap"]
    assert not BagReader(out).truncated


def test_what_cannot_be_recovered_is_refused_and_nothing_is_left(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(RecoveryError, match="not a bag"):
        recover_bag(empty)
    # A writer that died before its first flush: the header and nothing else.
    header_only = tmp_path / "header_only"
    writer = BagWriter(header_only, background_flush=False)
    writer.add_topic("/uav0/odom", "nav_msgs/msg/Odometry")
    with pytest.raises(RecoveryError, match="no complete message"):
        recover_bag(header_only)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty", "header_only"]
    assert sorted(p.name for p in header_only.iterdir()) == ["header_only_0.mcap"]
    proc = swarm("bag", "recover", str(header_only), check=False, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"error: {header_only / 'header_only_0.mcap'}: no complete message to recover"
    ]


def test_a_killed_recorder_leaves_a_recovered_bag_and_a_named_failure(tmp_path):
    """SIGKILL the recorder of a running lockstep mission: the run fails naming it and when,
    every other process is stopped, and the bag is recovered to within a second of the death."""
    out = tmp_path / "run"
    with machine():
        proc = start_run(out, "hover", "--duration", "30")
        # Some seconds flown and flushed (a hover bag holds ~30 kB per simulated second).
        info = signal_when_recorded(out, "recorder", 120_000, proc)
        _, err = proc.communicate(timeout=300)
    assert proc.returncode == 1, err
    failure = [line for line in err.splitlines() if line.startswith("error: ")]
    assert len(failure) == 1 and "process recorder exited with code -9 at t = " in failure[0]
    died_at_s = float(failure[0].split("at t = ")[1].split(" s")[0])
    assert "complete messages recovered into an indexed bag" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["exit_codes"]["recorder"] == -signal.SIGKILL
    assert any("recovered into an indexed bag" in note for note in summary["notes"])
    for pid in info["processes"].values():
        wait_for(lambda pid=pid: not Path(f"/proc/{pid}").exists() or _zombie(pid), 30, "stop")

    reader = BagReader(out / "bag")
    assert not reader.truncated and (out / "bag" / METADATA_FILE).is_file()
    stamps = [
        deserialize_message(m.data, _clock_class()).clock for m in reader.messages(["/clock"])
    ]
    last_s = stamps[-1].sec + stamps[-1].nanosec * 1e-9
    # ``t`` is the recorder's last acknowledged step: it had recorded that far (and up to an
    # acknowledgement period more), and it flushes at every whole simulated second.
    assert died_at_s - 1.0 <= last_s <= died_at_s + 0.1 + 1e-9
    assert last_s >= 3.0


def _clock_class():
    from rosgraph_msgs.msg import Clock

    return Clock


def _zombie(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1].startswith("Z")
    except (FileNotFoundError, IndexError):
        return True
