"""The stack's own MCAP writer and the reading of chunks through their message indexes
(``swarm_interfaces.bag_chunks``), checked against the ``mcap`` library's reader (with its CRC
checks), ``rosbags`` and the footer's summary CRC; and the per-step messages built a whole run
at once (``cdr.stamped_rows``, ``FramedLayout.read_rows``) against those built one by one."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader as Rosbag2Reader

from swarm_interfaces import cdr
from swarm_interfaces.bag import BagReader, BagWriter

TOPICS = {
    "/uav0/odom": "nav_msgs/msg/Odometry",
    "/uav0/cmd": "geometry_msgs/msg/WrenchStamped",
    "/swarm/events": "diagnostic_msgs/msg/DiagnosticArray",
    "/never": "std_msgs/msg/Empty",
}
STEPS = 3000


def _odometry(rng, t: int, child: str = "uav0/base_link") -> bytes:
    pos, quat, vel, rates = (rng.normal(size=n) for n in (3, 4, 3, 3))
    return cdr.odometry_bytes(t, "world", child, pos, quat, vel, rates)


def _messages(rng) -> list[tuple[str, int, int, bytes]]:
    """``(topic, log_time, publish_time, data)`` in the order written: odometry and commands
    of one size each, events of varying sizes; equal log times across topics, and one event
    in four logged before the step it is written in."""
    out = []
    for k in range(STEPS):
        t = 10_000_000 + 1_000_000 * k
        out.append(("/uav0/odom", t, t + 5, _odometry(rng, t)))
        out.append(
            ("/uav0/cmd", t, t + 7, cdr.wrench_bytes(t, "uav0/base_link", rng.normal(size=4)))
        )
        if k % 7 == 0:
            late = t - 5_000_000 if k % 4 == 0 else t
            data = bytes(rng.integers(0, 255, 8 + k % 13, dtype=np.uint8))
            out.append(("/swarm/events", late, late, data))
    return out


def _write(bag_dir: Path, messages, **options) -> Path:
    with BagWriter(bag_dir, background_flush=False, **options) as bag:
        for topic, msg_type in TOPICS.items():
            bag.add_topic(topic, msg_type)
        for topic, log, publish, data in messages:
            bag.write(topic, data, log, publish)
    return bag_dir


def _mcap_file(bag_dir: Path) -> Path:
    (path,) = bag_dir.glob("*.mcap")
    return path


@pytest.mark.parametrize(
    "compression, chunk_size",
    [("zstd", 1 << 20), ("zstd", 20_000), ("lz4", 50_000), ("none", 30_000)],
)
def test_the_writers_files_read_the_same_everywhere(tmp_path, compression, chunk_size):
    """Every message, in both orders, is what the ``mcap`` library reads (chunk CRCs checked),
    what ``rosbags`` counts and what was written; the summary's statistics and CRC hold."""
    written = _messages(np.random.default_rng(3))
    bag_dir = _write(tmp_path / "bag", written, compression=compression, chunk_size=chunk_size)
    path = _mcap_file(bag_dir)
    reader = BagReader(bag_dir)
    assert reader._mcaps[0].by_index  # read through the message indexes
    with open(path, "rb") as f:
        library = make_reader(f, validate_crcs=True)
        summary = library.get_summary()
        in_time_order = [
            (c.topic, m.log_time, m.publish_time, bytes(m.data))
            for _, c, m in library.iter_messages()
        ]
        in_file_order = [
            (c.topic, m.log_time, m.publish_time, bytes(m.data))
            for _, c, m in library.iter_messages(log_time_order=False)
        ]
    assert in_file_order == written
    assert in_time_order == sorted(written, key=lambda m: m[1])  # stable: equal times as written
    for order, expected in ((True, in_time_order), (False, in_file_order)):
        ours = [
            (m.topic, m.log_time_ns, m.publish_time_ns, m.data)
            for m in reader.messages(log_time_order=order)
        ]
        assert ours == expected
    counts = {t: sum(1 for m in written if m[0] == t) for t in TOPICS}
    stats = summary.statistics
    assert stats.message_count == len(written) and stats.channel_count == len(TOPICS)
    assert {summary.channels[c].topic: n for c, n in stats.channel_message_counts.items()} == counts
    assert stats.message_start_time == min(m[1] for m in written)
    assert stats.message_end_time == max(m[1] for m in written)
    assert len(summary.chunk_indexes) == stats.chunk_count
    assert (stats.chunk_count > 5) == (chunk_size < 1 << 20)
    assert {c.compression for c in summary.chunk_indexes} == {
        "" if compression == "none" else compression
    }
    with Rosbag2Reader(bag_dir) as other:
        assert other.message_count == len(written)
        assert sum(1 for _ in other.messages()) == len(written)
    # The footer's CRC covers the summary section up to its own field.
    raw = path.read_bytes()
    footer = len(raw) - 8 - 29
    assert raw[footer] == 0x02
    summary_start, offsets_start, crc = struct.unpack_from("<QQI", raw, footer + 9)
    assert summary_start < offsets_start < footer
    assert crc == zlib.crc32(raw[summary_start : footer + 25]) != 0


def test_columns_are_each_topics_messages_and_a_cut_file_streams_the_same(tmp_path):
    written = _messages(np.random.default_rng(4))
    bag_dir = _write(tmp_path / "bag", written, chunk_size=20_000)
    reader = BagReader(bag_dir)
    columns = reader.columns(TOPICS)
    assert "/never" not in columns  # no messages
    for topic, cols in columns.items():
        expected = [m for m in reader.messages(topic)]
        assert len(cols) == len(expected) > 0
        assert cols.log_time_ns.tolist() == [m.log_time_ns for m in expected]
        assert cols.publish_time_ns.tolist() == [m.publish_time_ns for m in expected]
        assert [cols.data(i) for i in range(len(cols))] == [m.data for m in expected]
        # One size: an (n, size) array; sizes that vary: the messages one by one.
        assert (cols.rows is not None) == (topic != "/swarm/events")
    assert columns["/uav0/odom"].rows.shape == (STEPS, len(written[0][3]))
    # A file cut inside a chunk (a writer killed): the complete chunks stream, the same way.
    path = _mcap_file(bag_dir)
    cut = tmp_path / "cut" / path.name
    cut.parent.mkdir()
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    truncated = BagReader(cut)
    assert truncated.truncated and not truncated._mcaps[0].by_index
    streamed = truncated.columns(["/uav0/odom", "/uav0/cmd"])
    assert 0 < len(streamed["/uav0/odom"]) < STEPS
    odom = columns["/uav0/odom"]
    for i in range(len(streamed["/uav0/odom"])):
        assert streamed["/uav0/odom"].data(i) == odom.data(i)


def test_a_whole_runs_messages_built_at_once_equal_those_built_one_by_one():
    """``stamped_rows`` gives each message's bytes as the one-message builders do, and
    ``read_rows`` reads back what ``FramedLayout.read`` reads; a row in other frames is flagged."""
    rng = np.random.default_rng(8)
    n = 50
    stamps = rng.integers(0, 10**13, size=n)
    pos, quat, vel, rates = (rng.normal(size=(n, k)) for k in (3, 4, 3, 3))
    inputs = rng.normal(size=(n, 4))
    layout = cdr.odometry_layout("world", "uav3/base_link")
    zeros = (np.zeros(3), np.zeros(4), np.zeros(3), np.zeros(3))
    template = cdr.odometry_bytes(0, "world", "uav3/base_link", *zeros)
    twist_at = layout.offset + 8 * (7 + 36)
    rows = cdr.stamped_rows(
        template,
        stamps,
        [(layout.offset, np.hstack([pos, quat])), (twist_at, np.hstack([vel, rates]))],
    )
    wrench = cdr.wrench_layout("uav3/base_link")
    forces = np.hstack([np.zeros((n, 2)), inputs])
    cmd_rows = cdr.stamped_rows(
        cdr.wrench_bytes(0, "uav3/base_link", (0.0,) * 4), stamps, [(wrench.offset, forces)]
    )
    clock_rows = cdr.stamped_rows(cdr.clock_bytes(0), stamps)
    for i, t in enumerate(stamps.tolist()):
        assert rows[i].tobytes() == cdr.odometry_bytes(
            t, "world", "uav3/base_link", pos[i], quat[i], vel[i], rates[i]
        )
        assert cmd_rows[i].tobytes() == cdr.wrench_bytes(t, "uav3/base_link", inputs[i])
        assert clock_rows[i].tobytes() == cdr.clock_bytes(t)
    rows[7] = np.frombuffer(_odometry(rng, 5, "uav4/base_link"), dtype=np.uint8)
    fits, read_stamps, doubles = layout.read_rows(rows)
    assert fits.tolist() == [i != 7 for i in range(n)]
    for i in np.flatnonzero(fits):
        stamp, numbers = layout.read(rows[i].tobytes())
        assert read_stamps[i] == stamp and doubles[i].tolist() == list(numbers)
    assert layout.read(rows[7].tobytes()) is None
    fits, read_stamps, doubles = wrench.read_rows(cmd_rows)
    assert fits.all() and read_stamps.tolist() == stamps.tolist()
    np.testing.assert_array_equal(doubles, forces)


def test_an_in_process_bags_per_step_messages_are_the_one_message_builders(tmp_path, monkeypatch):
    """``write_run_bag`` builds the odometry, setpoints and commands of a block of steps at
    once (here 7 steps a block): each message is the bytes ``cdr.odometry_bytes``,
    ``setpoint_bytes`` and ``wrench_bytes`` give for its step's numbers, on both sides of a
    block's end."""
    from swarm_bringup import simulator
    from swarm_bringup.mission import load_mission
    from swarm_bringup.simulator import simulate, write_run_bag
    from swarm_interfaces.state import yaw_to_quaternion

    result = simulate(load_mission("diamond").with_duration(0.3))
    monkeypatch.setattr(simulator, "PER_STEP_BLOCK_BYTES", 1200 * len(result.mission.uav_names) * 7)
    bag = write_run_bag(result, tmp_path / "bag")
    uavs = result.mission.uav_names
    columns = BagReader(bag).columns(
        [f"/{u}/{k}" for u in uavs for k in ("odom", "setpoint", "cmd")]
    )
    assert len(columns) == 3 * len(uavs) and len(uavs) >= 3
    assert all(len(c) == len(result.time_ns) == 31 for c in columns.values())
    for k in (0, 1, 6, 7, 8, 13, 14, 17, len(result.time_ns) - 1):
        t = int(result.time_ns[k])
        for i, uav in enumerate(result.mission.uav_names):
            body = f"{uav}/base_link"
            odom = cdr.odometry_bytes(
                t, "world", body, result.odom_position[k, i], result.odom_orientation[k, i],
                result.odom_linear_velocity[k, i], result.odom_angular_velocity[k, i],
            )  # fmt: skip
            setpoint = cdr.setpoint_bytes(
                t, "world", uav, result.setpoint_position[k, i],
                yaw_to_quaternion(result.setpoint_yaw[k])[i], result.setpoint_velocity[k, i],
                float(result.setpoint_yaw_rate[k, i]), result.setpoint_acceleration[k, i],
            )  # fmt: skip
            assert columns[f"/{uav}/odom"].data(k) == odom
            assert columns[f"/{uav}/setpoint"].data(k) == setpoint
            assert columns[f"/{uav}/cmd"].data(k) == cdr.wrench_bytes(t, body, result.cmd[k, i])


def test_load_run_reads_the_rows_in_another_layout_one_by_one_and_counts_them(tmp_path):
    """The per-step topics are decoded a whole column at once where the stack's layout fits;
    a sample in another UAV's frame, a non-finite one and bytes that are no odometry are read
    one by one, and counted (foreign, non-finite, unreadable), as before the bulk path; a command
    in another frame is still a command."""
    from swarm_analysis.bagdata import load_run

    zero = np.zeros(3)
    with BagWriter(tmp_path / "bag") as bag:
        bag.add_topic("/uav0/odom", TOPICS["/uav0/odom"])
        bag.add_topic("/uav0/cmd", TOPICS["/uav0/cmd"])
        for k in range(10):
            t = 10_000_000 * k
            pose = ([float(k), 0.0, 1.0], [0.0, 0.0, 0.0, 1.0])
            bag.write(
                "/uav0/odom", cdr.odometry_bytes(t, "world", "uav0/base_link", *pose, zero, zero), t
            )
            bag.write("/uav0/cmd", cdr.wrench_bytes(t, "uav0/base_link", [k, 0.0, 0.0, 0.0]), t)
        level = [0.0, 0.0, 0.0, 1.0]
        bag.write(
            "/uav0/odom",
            cdr.odometry_bytes(5, "world", "uav1/base_link", [9.0] * 3, level, zero, zero),
            5,
        )
        bag.write(
            "/uav0/odom",
            cdr.odometry_bytes(7, "world", "uav0/base_link", [np.nan, 0, 1], level, zero, zero),
            7,
        )
        bag.write("/uav0/odom", b"\x00\x01\x00\x00not odometry", 8)
        bag.write("/uav0/cmd", cdr.wrench_bytes(3, "uav5/base_link", [7.0, 0.0, 0.0, 0.0]), 3)
    data = load_run(tmp_path / "bag")
    track = data.uavs["uav0"]
    assert (data.foreign_frame_odometry, data.non_finite_odometry, data.unreadable_messages) == (
        1,
        1,
        1,
    )
    assert track.odom_ns.tolist() == [10_000_000 * k for k in range(10)]
    np.testing.assert_array_equal(track.position[:, 0], np.arange(10.0))
    assert track.cmd_ns.tolist() == [0, 3] + [10_000_000 * k for k in range(1, 10)]
    assert track.cmd[:3, 0].tolist() == [0.0, 7.0, 1.0]
    assert track.odom_ns.dtype == track.cmd_sent_ns.dtype == np.int64
