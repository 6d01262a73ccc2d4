"""Tests for swarm_interfaces.bag: rosbag2-compatible MCAP writing, reading and crash recovery.

Every bag is checked with independent readers (``mcap``, ``mcap-ros2-support``, ``rosbags``)
against the field values that were written.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from builtin_interfaces.msg import Duration as DurationMsg
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, Transform, Twist, WrenchStamped
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability, QosHistory, QosReliability
from rosbags.rosbag2 import Reader as Rosbag2Reader
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

from swarm_interfaces import bag as bagmod
from swarm_interfaces.bag import (
    BagReader,
    BagWriter,
    message_definition,
    qos_profile_dict,
    qos_profiles_yaml,
    type_description_hash,
)

T0 = 1_700_000_000_000_000_000  # ns, a plausible epoch stamp
MS = 1_000_000
N = {
    "/uav0/odom": 500,
    "/uav0/wrench": 100,
    "/uav0/thrust": 200,
    "/uav0/trajectory": 20,
    "/clock": 300,
    "/diagnostics": 10,
    "/markers": 10,
    "/formation": 50,
}
TYPES = {
    "/uav0/odom": "nav_msgs/msg/Odometry",
    "/uav0/wrench": "geometry_msgs/msg/WrenchStamped",
    "/uav0/thrust": "std_msgs/msg/Float64",
    "/uav0/trajectory": "trajectory_msgs/msg/MultiDOFJointTrajectory",
    "/clock": "rosgraph_msgs/msg/Clock",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    "/markers": "visualization_msgs/msg/MarkerArray",
    "/formation": "std_msgs/msg/Float64MultiArray",
}
CLOCK_QOS = {
    "history": "keep_last",
    "depth": 1,
    "reliability": "best_effort",
    "durability": "transient_local",
}


def stamp(ns: int) -> Time:
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def log_time(topic: str, i: int) -> int:
    """Distinct, interleaved record times per topic (period depends on the topic)."""
    period = {"/uav0/odom": 2, "/clock": 3, "/uav0/thrust": 5}.get(topic, 10)
    offset = sorted(N).index(topic)  # ties broken deterministically
    return T0 + i * period * MS + offset


def make_msg(topic: str, i: int):
    t = log_time(topic, i)
    if topic == "/uav0/odom":
        m = Odometry()
        m.header.stamp = stamp(t)
        m.header.frame_id = "world"
        m.child_frame_id = "uav0/base_link"
        m.pose.pose.position.x = i * 0.1
        m.pose.pose.position.y = -i * 0.05
        m.pose.pose.position.z = 10.0
        m.pose.pose.orientation.w = 1.0
        m.pose.covariance[0] = float(i)
        m.twist.twist.linear.x = i * 0.01
        return m
    if topic == "/uav0/wrench":
        m = WrenchStamped()
        m.header.stamp = stamp(t)
        m.header.frame_id = "uav0/base_link"
        m.wrench.force.z = 9.81 + i
        m.wrench.torque.x = -0.5 * i
        return m
    if topic == "/uav0/thrust":
        return Float64(data=0.25 * i)
    if topic == "/uav0/trajectory":
        m = MultiDOFJointTrajectory()
        m.header.stamp = stamp(t)
        m.joint_names = ["uav0"]
        for k in range(3):
            p = MultiDOFJointTrajectoryPoint()
            tf = Transform()
            tf.translation.x = float(i + k)
            tf.rotation.w = 1.0
            p.transforms = [tf]
            p.velocities = [Twist()]
            p.velocities[0].linear.x = 0.5 * k
            p.time_from_start = DurationMsg(sec=k, nanosec=0)
            m.points.append(p)
        return m
    if topic == "/clock":
        return Clock(clock=Time(sec=i // 100, nanosec=(i % 100) * 10_000_000))
    if topic == "/diagnostics":
        status = DiagnosticStatus(
            level=DiagnosticStatus.WARN if i % 2 else DiagnosticStatus.OK,
            name=f"uav{i}/battery",
            message="ok" if i % 2 == 0 else "low",
            hardware_id=f"hw{i}",
            values=[KeyValue(key="voltage", value=f"{11.0 + i * 0.1:.1f}")],
        )
        return DiagnosticArray(status=[status])
    if topic == "/markers":
        mk = Marker()
        mk.header.frame_id = "world"
        mk.ns = "fire"
        mk.id = i
        mk.type = Marker.SPHERE
        mk.pose.position.x = float(i)
        mk.pose.orientation.w = 1.0
        mk.scale.x = mk.scale.y = mk.scale.z = 2.0
        mk.color.r = 0.5
        mk.color.a = 1.0
        mk.points = [Point(x=float(i), y=1.0, z=2.0)]
        return MarkerArray(markers=[mk])
    if topic == "/formation":
        m = Float64MultiArray()
        m.layout.dim = [MultiArrayDimension(label="uav", size=3, stride=3)]
        m.data = [float(i), i + 0.5, i + 1.0]
        return m
    raise AssertionError(topic)


def write_full_bag(bag_dir: Path) -> Path:
    events = sorted(
        (log_time(topic, i), topic, i) for topic, count in N.items() for i in range(count)
    )
    with BagWriter(bag_dir, flush_period_s=0.01, custom_data={"mission": "ellipse"}) as w:
        for topic, msg_type in TYPES.items():
            w.add_topic(topic, msg_type, [CLOCK_QOS] if topic == "/clock" else None)
        w.add_topic("/uav0/odom", "nav_msgs/msg/Odometry")  # idempotent
        for t, topic, i in events:
            if topic == "/uav0/odom":
                w.write_message(topic, make_msg(topic, i), t)
            else:
                w.write(topic, serialize_message(make_msg(topic, i)), t, publish_time_ns=t - 7)
        assert w.message_counts == N
    return bag_dir


@pytest.fixture(scope="module")
def full_bag(tmp_path_factory) -> Path:
    return write_full_bag(tmp_path_factory.mktemp("bags") / "flight")


def storage_file(bag_dir: Path) -> Path:
    return bag_dir / f"{bag_dir.name}_0.mcap"


# --------------------------------------------------------------------------------------
# Layout, metadata.yaml and raw MCAP
# --------------------------------------------------------------------------------------


def test_bag_layout_and_metadata_yaml(full_bag: Path):
    assert sorted(p.name for p in full_bag.iterdir()) == ["flight_0.mcap", "metadata.yaml"]
    info = yaml.safe_load((full_bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9
    assert info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["flight_0.mcap"]
    assert info["compression_format"] == "" and info["compression_mode"] == ""
    assert info["custom_data"] == {"mission": "ellipse"}
    assert info["ros_distro"] == os.environ.get("ROS_DISTRO", "jazzy")
    total = sum(N.values())
    assert total == 1190
    assert info["message_count"] == total
    first = min(log_time(t, 0) for t in N)
    last = max(log_time(t, n - 1) for t, n in N.items())
    assert info["starting_time"]["nanoseconds_since_epoch"] == first
    assert info["duration"]["nanoseconds"] == last - first
    assert info["files"] == [
        {
            "path": "flight_0.mcap",
            "starting_time": {"nanoseconds_since_epoch": first},
            "duration": {"nanoseconds": last - first},
            "message_count": total,
        }
    ]
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert set(topics) == set(N)
    for name, entry in topics.items():
        md = entry["topic_metadata"]
        assert entry["message_count"] == N[name]
        assert md["type"] == TYPES[name]
        assert md["serialization_format"] == "cdr"
        assert md["type_description_hash"] == type_description_hash(TYPES[name])
        assert md["type_description_hash"].startswith("RIHS01_")
        assert len(md["type_description_hash"]) == len("RIHS01_") + 64
        assert isinstance(md["offered_qos_profiles"], list)
    clock_qos = topics["/clock"]["topic_metadata"]["offered_qos_profiles"]
    assert clock_qos[0]["reliability"] == "best_effort"
    assert clock_qos[0]["durability"] == "transient_local"
    assert clock_qos[0]["depth"] == 1


def test_metadata_counts_equal_independent_mcap_counts(full_bag: Path):
    info = yaml.safe_load((full_bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    yaml_counts = {
        t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]
    }
    mcap_counts: dict[str, int] = {}
    with open(storage_file(full_bag), "rb") as f:
        reader = make_reader(f)
        for _schema, channel, _message in reader.iter_messages():
            mcap_counts[channel.topic] = mcap_counts.get(channel.topic, 0) + 1
        summary = reader.get_summary()
    assert mcap_counts == yaml_counts == N
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == 1190
    assert len(summary.chunk_indexes) >= 1


def test_mcap_header_schemas_and_channel_metadata(full_bag: Path):
    with open(storage_file(full_bag), "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        rosbag2_records = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
    assert header.profile == "ros2"
    assert summary is not None
    schemas = {s.name: s for s in summary.schemas.values()}
    assert set(schemas) == set(TYPES.values())
    for schema in schemas.values():
        assert schema.encoding == "ros2msg"
        assert schema.data.decode() == message_definition(schema.name)
    for channel in summary.channels.values():
        assert channel.message_encoding == "cdr"
        assert set(channel.metadata) == {"offered_qos_profiles", "topic_type_hash"}
        assert channel.metadata["topic_type_hash"] == type_description_hash(TYPES[channel.topic])
        profiles = yaml.safe_load(channel.metadata["offered_qos_profiles"])
        assert isinstance(profiles, list) and len(profiles) == 1
    clock = next(c for c in summary.channels.values() if c.topic == "/clock")
    assert yaml.safe_load(clock.metadata["offered_qos_profiles"])[0]["reliability"] == (
        "best_effort"
    )
    # One record at open (so rosbag2 knows a bare/truncated file is v9), one at close.
    assert len(rosbag2_records) == 2
    final = yaml.safe_load(rosbag2_records[-1].metadata["serialized_metadata"])
    assert final["version"] == 9 and final["message_count"] == 1190


# --------------------------------------------------------------------------------------
# Independent decoders
# --------------------------------------------------------------------------------------


def test_mcap_ros2_support_decodes_written_values(full_bag: Path):
    got: dict[str, list] = {t: [] for t in N}
    with open(storage_file(full_bag), "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, decoded in reader.iter_decoded_messages():
            got[channel.topic].append((message.log_time, message.publish_time, decoded))
    assert {t: len(v) for t, v in got.items()} == N

    odom = got["/uav0/odom"]
    assert [round(d.pose.pose.position.x, 9) for _, _, d in odom] == [
        round(i * 0.1, 9) for i in range(500)
    ]
    assert odom[123][2].pose.pose.position.y == pytest.approx(-6.15)
    assert odom[123][2].pose.covariance[0] == 123.0
    assert odom[123][2].twist.twist.linear.x == pytest.approx(1.23)
    assert odom[123][2].child_frame_id == "uav0/base_link"
    assert odom[123][2].header.frame_id == "world"
    t123 = log_time("/uav0/odom", 123)
    assert odom[123][0] == t123 and odom[123][1] == t123  # write_message: publish == log
    assert (odom[123][2].header.stamp.sec, odom[123][2].header.stamp.nanosec) == divmod(
        t123, 1_000_000_000
    )

    wrench = got["/uav0/wrench"][40]
    assert wrench[2].wrench.force.z == pytest.approx(49.81)
    assert wrench[2].wrench.torque.x == pytest.approx(-20.0)
    assert wrench[1] == wrench[0] - 7
    assert [d.data for _, _, d in got["/uav0/thrust"]] == [0.25 * i for i in range(200)]
    traj = got["/uav0/trajectory"][7][2]
    assert traj.joint_names == ["uav0"]
    assert [p.transforms[0].translation.x for p in traj.points] == [7.0, 8.0, 9.0]
    assert [p.velocities[0].linear.x for p in traj.points] == [0.0, 0.5, 1.0]
    assert [p.time_from_start.sec for p in traj.points] == [0, 1, 2]
    clock = got["/clock"][250][2]
    assert (clock.clock.sec, clock.clock.nanosec) == (2, 500_000_000)
    diag = got["/diagnostics"][3][2].status[0]
    assert (diag.name, diag.message, diag.hardware_id) == ("uav3/battery", "low", "hw3")
    assert diag.level == 1
    assert (diag.values[0].key, diag.values[0].value) == ("voltage", "11.3")
    marker = got["/markers"][4][2].markers[0]
    assert (marker.id, marker.type, marker.ns) == (4, Marker.SPHERE, "fire")
    assert marker.pose.position.x == 4.0 and marker.scale.z == 2.0
    assert marker.color.r == pytest.approx(0.5)
    assert (marker.points[0].x, marker.points[0].y, marker.points[0].z) == (4.0, 1.0, 2.0)
    arr = got["/formation"][9][2]
    assert list(arr.data) == [9.0, 9.5, 10.0]
    assert (arr.layout.dim[0].label, arr.layout.dim[0].size, arr.layout.dim[0].stride) == (
        "uav",
        3,
        3,
    )


def test_rosbags_reads_bag_with_its_own_definitions(full_bag: Path):
    with Rosbag2Reader(full_bag) as reader:
        assert reader.message_count == 1190
        assert {c.topic: c.msgcount for c in reader.connections} == N
        assert {c.topic: c.msgtype for c in reader.connections} == TYPES
        clock = next(c for c in reader.connections if c.topic == "/clock")
        qos = clock.ext.offered_qos_profiles[0]
        assert qos.reliability == QosReliability.BEST_EFFORT
        assert qos.durability == QosDurability.TRANSIENT_LOCAL
        assert qos.history == QosHistory.KEEP_LAST and qos.depth == 1
        odom = next(c for c in reader.connections if c.topic == "/uav0/odom")
        assert odom.ext.offered_qos_profiles[0].reliability == QosReliability.RELIABLE
        assert odom.ext.offered_qos_profiles[0].depth == 10

    # AnyReader builds its typestore only from the definitions stored in the bag and
    # verifies each RIHS01 hash in metadata.yaml against those definitions.
    with AnyReader([full_bag]) as reader:
        by_topic: dict[str, list] = {t: [] for t in N}
        for conn, timestamp, raw in reader.messages():
            by_topic[conn.topic].append((timestamp, reader.deserialize(raw, conn.msgtype)))
    assert {t: len(v) for t, v in by_topic.items()} == N
    odom_x = [m.pose.pose.position.x for _, m in by_topic["/uav0/odom"]]
    assert odom_x == pytest.approx([i * 0.1 for i in range(500)], abs=1e-12)
    assert [ts for ts, _ in by_topic["/uav0/odom"]] == [
        log_time("/uav0/odom", i) for i in range(500)
    ]
    assert by_topic["/uav0/wrench"][99][1].wrench.force.z == pytest.approx(108.81)
    assert [m.data for _, m in by_topic["/uav0/thrust"]][:4] == [0.0, 0.25, 0.5, 0.75]
    traj = by_topic["/uav0/trajectory"][19][1]
    assert [p.transforms[0].translation.x for p in traj.points] == [19.0, 20.0, 21.0]
    assert by_topic["/clock"][299][1].clock.sec == 2
    assert by_topic["/clock"][299][1].clock.nanosec == 990_000_000
    diag = by_topic["/diagnostics"][8][1].status[0]
    assert (diag.name, diag.level, diag.values[0].value) == ("uav8/battery", 0, "11.8")
    marker = by_topic["/markers"][9][1].markers[0]
    assert (marker.id, marker.pose.position.x, marker.points[0].z) == (9, 9.0, 2.0)
    assert list(by_topic["/formation"][49][1].data) == [49.0, 49.5, 50.0]
    assert by_topic["/formation"][49][1].layout.dim[0].label == "uav"


def test_bag_reader_round_trip(full_bag: Path):
    reader = BagReader(full_bag)
    assert reader.truncated is False and reader.warning is None
    assert reader.topics == TYPES
    assert reader.message_counts() == N
    assert reader.metadata is not None
    assert reader.metadata["rosbag2_bagfile_information"]["message_count"] == 1190
    msgs = list(reader.messages())
    assert len(msgs) == 1190
    times = [m.log_time_ns for m in msgs]
    assert times == sorted(times)
    assert times[0] == min(log_time(t, 0) for t in N)
    thrust = list(reader.messages(["/uav0/thrust"]))
    assert len(thrust) == 200
    assert {m.msg_type for m in thrust} == {"std_msgs/msg/Float64"}
    assert thrust[10].publish_time_ns == thrust[10].log_time_ns - 7
    assert thrust[10].data == serialize_message(Float64(data=2.5))
    decoded = list(reader.decoded(["/uav0/odom", "/markers"]))
    assert len(decoded) == 510
    odom = [obj for m, obj in decoded if m.topic == "/uav0/odom"]
    assert isinstance(odom[0], Odometry)
    assert [o.pose.pose.position.x for o in odom[:3]] == pytest.approx([0.0, 0.1, 0.2])
    markers = [obj for m, obj in decoded if m.topic == "/markers"]
    assert [a.markers[0].id for a in markers] == list(range(10))
    # A path to the .mcap file itself works too, and picks up the sibling metadata.yaml.
    direct = BagReader(storage_file(full_bag))
    assert direct.message_counts() == N and direct.metadata == reader.metadata


# --------------------------------------------------------------------------------------
# Message definitions, hashes, QoS text
# --------------------------------------------------------------------------------------


def test_odometry_schema_text():
    odom_msg = (Path(sys.prefix) / "share/nav_msgs/msg/Odometry.msg").read_text()
    text = message_definition("nav_msgs/msg/Odometry")
    assert text.startswith(odom_msg)
    lines = text.split("\n")
    for dep in ("std_msgs/Header", "geometry_msgs/PoseWithCovariance", "builtin_interfaces/Time"):
        assert lines.count(f"MSG: {dep}") == 1
    msg_lines = [ln for ln in lines if ln.startswith("MSG: ")]
    assert msg_lines == [
        "MSG: geometry_msgs/PoseWithCovariance",
        "MSG: geometry_msgs/Pose",
        "MSG: geometry_msgs/Point",
        "MSG: geometry_msgs/Quaternion",
        "MSG: geometry_msgs/TwistWithCovariance",
        "MSG: geometry_msgs/Twist",
        "MSG: geometry_msgs/Vector3",
        "MSG: std_msgs/Header",
        "MSG: builtin_interfaces/Time",
    ]
    assert lines.count("=" * 80) == 9
    # Each delimiter is preceded by "\n" appended to the previous (newline-terminated) text.
    assert text.count("\n\n" + "=" * 80 + "\nMSG: ") == 9
    assert message_definition("nav_msgs/Odometry") == text  # short form accepted


def test_same_package_and_bounded_dependencies():
    marker = message_definition("visualization_msgs/msg/Marker")
    msg_lines = [ln for ln in marker.split("\n") if ln.startswith("MSG: ")]
    assert "MSG: visualization_msgs/UVCoordinate" in msg_lines  # bare same-package type
    assert "MSG: visualization_msgs/MeshFile" in msg_lines
    assert "MSG: sensor_msgs/CompressedImage" in msg_lines
    assert len(msg_lines) == len(set(msg_lines))
    assert not any("int32" in ln or "string" in ln for ln in msg_lines)
    # Builtins only -> no dependencies at all.
    assert "MSG: " not in message_definition("std_msgs/msg/Float64")
    with pytest.raises(FileNotFoundError):
        message_definition("no_such_pkg/msg/Nothing")
    with pytest.raises(ValueError):
        message_definition("not a type")


def test_type_hash_from_installed_json():
    h = type_description_hash("nav_msgs/msg/Odometry")
    assert h == "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
    assert type_description_hash("std_msgs/Float64").startswith("RIHS01_")


def test_qos_yaml_format_matches_rosbag2():
    text = qos_profiles_yaml([{"history": "keep_last", "depth": 10}])
    assert text == textwrap.dedent(
        """\
        - history: keep_last
          depth: 10
          reliability: reliable
          durability: volatile
          deadline:
            sec: 0
            nsec: 0
          lifespan:
            sec: 0
            nsec: 0
          liveliness: system_default
          liveliness_lease_duration:
            sec: 0
            nsec: 0
          avoid_ros_namespace_conventions: false"""
    )
    assert qos_profiles_yaml([]) == "[]"
    two = yaml.safe_load(qos_profiles_yaml([{"depth": 1}, {"reliability": 2, "depth": 5}]))
    assert [p["reliability"] for p in two] == ["reliable", "best_effort"]
    with pytest.raises(ValueError):
        qos_profiles_yaml([{"reliability": "sometimes"}])
    with pytest.raises(ValueError):
        qos_profiles_yaml([{"colour": "blue"}])


def test_qos_profile_dict_from_rclpy():
    from rclpy.duration import Duration, Infinite
    from rclpy.qos import (
        DurabilityPolicy,
        HistoryPolicy,
        LivelinessPolicy,
        QoSProfile,
        ReliabilityPolicy,
        qos_profile_sensor_data,
    )

    sensor = qos_profile_dict(qos_profile_sensor_data)
    assert sensor["history"] == "keep_last" and sensor["depth"] == 5
    assert sensor["reliability"] == "best_effort" and sensor["durability"] == "volatile"
    assert sensor["liveliness"] == "system_default"
    profile = QoSProfile(
        history=HistoryPolicy.KEEP_ALL,
        depth=0,
        reliability=ReliabilityPolicy.BEST_AVAILABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
        liveliness=LivelinessPolicy.MANUAL_BY_TOPIC,
        deadline=Duration(seconds=1, nanoseconds=500_000_000),
        lifespan=Infinite,
    )
    d = qos_profile_dict(profile)
    assert d["history"] == "keep_all"
    assert d["reliability"] == "best_available"
    assert d["durability"] == "transient_local"
    assert d["liveliness"] == "manual_by_topic"
    assert d["deadline"] == {"sec": 1, "nsec": 500_000_000}
    assert d["lifespan"] == {"sec": 9_223_372_036, "nsec": 854_775_807}  # RMW_DURATION_INFINITE
    # Profiles are accepted directly by add_topic / qos_profiles_yaml as well.
    assert yaml.safe_load(qos_profiles_yaml([profile]))[0] == d


# --------------------------------------------------------------------------------------
# Writer contract
# --------------------------------------------------------------------------------------


def test_writer_refuses_non_empty_dir(tmp_path: Path):
    occupied = tmp_path / "occupied"
    occupied.mkdir()
    (occupied / "notes.txt").write_text("keep me")
    with pytest.raises(FileExistsError):
        BagWriter(occupied)
    assert sorted(p.name for p in occupied.iterdir()) == ["notes.txt"]
    a_file = tmp_path / "plain_file"
    a_file.write_text("x")
    with pytest.raises(FileExistsError):
        BagWriter(a_file)
    empty = tmp_path / "empty"
    empty.mkdir()
    BagWriter(empty).close()  # an existing empty directory is fine
    assert (empty / "metadata.yaml").is_file()


def test_close_is_idempotent_and_final(tmp_path: Path):
    bag_dir = tmp_path / "idem"
    w = BagWriter(bag_dir)
    w.add_topic("/x", "std_msgs/msg/Float64")
    for i in range(3):
        w.write("/x", serialize_message(Float64(data=float(i))), T0 + i)
    assert w.close() == bag_dir
    first = (bag_dir / "metadata.yaml").read_bytes()
    mcap_bytes = storage_file(bag_dir).read_bytes()
    assert w.close() == bag_dir
    assert (bag_dir / "metadata.yaml").read_bytes() == first
    assert storage_file(bag_dir).read_bytes() == mcap_bytes
    assert sorted(p.name for p in bag_dir.iterdir()) == ["idem_0.mcap", "metadata.yaml"]
    with pytest.raises(RuntimeError):
        w.write("/x", b"", T0)
    with pytest.raises(RuntimeError):
        w.add_topic("/y", "std_msgs/msg/Float64")
    assert BagReader(bag_dir).message_counts() == {"/x": 3}


def test_topic_errors(tmp_path: Path):
    with BagWriter(tmp_path / "errs") as w:
        w.add_topic("/a", "std_msgs/msg/Float64")
        w.add_topic("/a", "std_msgs/Float64")  # same type, short form: no-op
        with pytest.raises(ValueError):
            w.add_topic("/a", "nav_msgs/msg/Odometry")
        with pytest.raises(KeyError):
            w.write("/never_added", b"\x00\x01\x00\x00", T0)
        with pytest.raises(FileNotFoundError):
            w.add_topic("/b", "no_such_pkg/msg/Nothing")
        w.add_topic("/empty", "std_msgs/msg/Float64")
        assert w.message_counts == {"/a": 0, "/empty": 0}
    reader = BagReader(tmp_path / "errs")
    assert reader.message_counts() == {"/a": 0, "/empty": 0}
    assert list(reader.messages()) == []
    info = reader.metadata["rosbag2_bagfile_information"]
    assert info["message_count"] == 0 and info["duration"] == {"nanoseconds": 0}


def test_flush_makes_messages_durable_before_close(tmp_path: Path):
    """After a flush the unfinished file already yields every flushed message."""
    bag_dir = tmp_path / "open"
    w = BagWriter(bag_dir, flush_period_s=3600.0, background_flush=False)
    w.add_topic("/x", "std_msgs/msg/Float64")
    for i in range(50):
        w.write("/x", serialize_message(Float64(data=float(i))), T0 + i * MS)
    assert w.flushed_message_count == 0
    assert storage_file(bag_dir).stat().st_size < 2048  # header + metadata only
    w.flush()
    assert w.flushed_message_count == 50 and w.flush_count == 1
    for i in range(50, 60):  # buffered, not flushed
        w.write("/x", serialize_message(Float64(data=float(i))), T0 + i * MS)
    reader = BagReader(bag_dir)
    assert reader.truncated is True
    values = [obj.data for _, obj in reader.decoded()]
    assert values == [float(i) for i in range(50)]
    assert reader.topics == {"/x": "std_msgs/msg/Float64"}
    assert reader.message_counts() == {"/x": 50}
    w.close()
    final = BagReader(bag_dir)
    assert final.truncated is False and final.message_counts() == {"/x": 60}


def test_background_flush_covers_idle_writer(tmp_path: Path):
    """Messages written just before the writer goes idle still reach the file."""
    bag_dir = tmp_path / "idle"
    w = BagWriter(bag_dir, flush_period_s=0.05)
    w.add_topic("/x", "std_msgs/msg/Float64")
    for i in range(5):
        w.write("/x", serialize_message(Float64(data=float(i))), T0 + i)
    deadline = time.monotonic() + 10.0
    while w.flushed_message_count < 5 and time.monotonic() < deadline:
        time.sleep(0.01)  # polling the condition, bounded by the deadline
    assert w.flushed_message_count == 5
    assert [obj.data for _, obj in BagReader(bag_dir).decoded()] == [0.0, 1.0, 2.0, 3.0, 4.0]
    w.close()


# --------------------------------------------------------------------------------------
# Crash recovery
# --------------------------------------------------------------------------------------

CHILD = """
import sys, time
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64
from swarm_interfaces.bag import BagWriter

w = BagWriter(sys.argv[1], flush_period_s=0.05, chunk_size=1 << 30)
w.add_topic("/x", "std_msgs/msg/Float64")
reported = 0
i = 0
while True:
    w.write("/x", serialize_message(Float64(data=float(i))), 10**18 + i * 1000)
    i += 1
    if w.flushed_message_count != reported:
        reported = w.flushed_message_count
        print(f"FLUSHED {reported}", flush=True)
    time.sleep(0.0005)  # pacing of the simulated recording, not synchronisation
"""


def test_sigkilled_writer_recovers_flushed_messages(tmp_path: Path):
    bag_dir = tmp_path / "killed"
    env = dict(os.environ)
    src = str(Path(bagmod.__file__).resolve().parents[1])
    env["PYTHONPATH"] = os.pathsep.join(p for p in (src, env.get("PYTHONPATH")) if p)
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(bag_dir)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    flushed: list[int] = []
    try:
        assert proc.stdout is not None
        for line in proc.stdout:  # blocks until the child reports a completed flush
            if line.startswith("FLUSHED "):
                flushed.append(int(line.split()[1]))
                if len(flushed) == 3:
                    break
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        _, err = proc.communicate(timeout=30)
    assert len(flushed) == 3, err
    assert proc.returncode == -signal.SIGKILL
    assert flushed == sorted(flushed) and flushed[0] > 0
    assert not (bag_dir / "metadata.yaml").exists()

    cut = storage_file(bag_dir)
    with open(cut, "rb") as f, pytest.raises(Exception):  # noqa: B017 - any mcap error
        list(make_reader(f).iter_messages())

    reader = BagReader(bag_dir)
    assert reader.truncated is True
    assert reader.metadata is None
    msgs = list(reader.messages())  # must not raise on the torn tail
    assert len(msgs) >= flushed[-1]
    assert isinstance(reader.warning, str) and reader.warning
    assert "\n" not in reader.warning
    assert f"{len(msgs)} complete messages" in reader.warning
    values = [obj.data for _, obj in reader.decoded()]
    assert values == [float(i) for i in range(len(msgs))]  # a gap-free prefix
    assert [m.log_time_ns for m in msgs] == [10**18 + i * 1000 for i in range(len(msgs))]
    assert reader.message_counts() == {"/x": len(msgs)}
    assert reader.topics == {"/x": "std_msgs/msg/Float64"}


def test_fast_cdr_codec_equals_rclpy_on_the_per_step_messages():
    """The in-process bag writer and ``load_run`` handle odometry, setpoints, commands and the
    clock as raw CDR (``swarm_interfaces.cdr``): the bytes deserialize with rclpy into exactly
    the messages the conversions build, have the same length as rclpy's (padding bytes aside,
    which rclpy leaves uninitialised), and read back to the same numbers."""
    from geometry_msgs.msg import WrenchStamped
    from nav_msgs.msg import Odometry as OdometryMsg
    from rclpy.serialization import deserialize_message, serialize_message
    from rosgraph_msgs.msg import Clock
    from trajectory_msgs.msg import MultiDOFJointTrajectory

    from swarm_interfaces import cdr
    from swarm_interfaces import conversions as cv
    from swarm_interfaces.state import Odometry, Setpoint, yaw_to_quaternion

    rng = np.random.default_rng(3)
    for uav in ("uav0", "uav12", "a_long_vehicle_name"):
        for _ in range(40):
            stamp = int(rng.integers(0, 10**12))
            odom = Odometry(stamp / 1e9, *(rng.normal(size=(1, n)) for n in (3, 4, 3, 3)))
            msg = cv.odometry_to_msg(odom, 0, uav, stamp)
            raw = cdr.odometry_bytes(
                stamp,
                "world",
                f"{uav}/base_link",
                odom.position[0],
                odom.orientation[0],
                odom.linear_velocity[0],
                odom.angular_velocity[0],
            )
            assert deserialize_message(raw, OdometryMsg) == msg
            assert len(raw) == len(serialize_message(msg))
            assert cv.odometry_to_cdr(odom, 0, uav, stamp) == raw  # the layout's writer
            got = cdr.odometry_pose(serialize_message(msg))
            assert got == (stamp, tuple(odom.position[0]), tuple(odom.orientation[0]))
            sp = Setpoint(
                stamp / 1e9,
                *(rng.normal(size=(1, 3)) for _ in range(3)),
                rng.normal(size=1),
                rng.normal(size=1),
            )
            msg = cv.setpoint_to_msg(sp, 0, uav, stamp)
            raw = cdr.setpoint_bytes(
                stamp,
                "world",
                uav,
                sp.position[0],
                yaw_to_quaternion(sp.yaw[0]),
                sp.velocity[0],
                float(sp.yaw_rate[0]),
                sp.acceleration[0],
            )
            assert deserialize_message(raw, MultiDOFJointTrajectory) == msg
            assert cv.setpoint_to_cdr(sp, 0, uav, stamp) == raw
            assert cdr.setpoint_position(serialize_message(msg)) == (stamp, tuple(sp.position[0]))
            inputs = rng.normal(size=(1, 4))
            msg = cv.wrench_to_msg(inputs, 0, uav, stamp)
            raw = cdr.wrench_bytes(stamp, f"{uav}/base_link", inputs[0])
            assert deserialize_message(raw, WrenchStamped) == msg
            assert cv.wrench_to_cdr(inputs, 0, uav, stamp) == raw
            assert cdr.wrench(serialize_message(msg)) == (stamp, tuple(inputs[0]))
            assert deserialize_message(cdr.clock_bytes(stamp), Clock) == cv.clock_msg(stamp)
    empty = serialize_message(MultiDOFJointTrajectory())
    assert cdr.setpoint_position(empty) == (0, None)


def test_swarm_state_codec_equals_rclpy_and_carries_the_odometry_bit_for_bit():
    """``/swarm/state`` (every UAV's odometry of a lockstep step in one Float64MultiArray): the
    bytes the clock publishes deserialize with rclpy into the documented layout (the same length
    as rclpy's serialization), the rows hold
    each UAV's sample bit for bit, a lost UAV's row is absent, rclpy's own serialization reads
    back the same, and a state of another layout, team or garbled bytes is refused with its
    reason; a present row out of bounds is the boundary's to reject."""
    from rclpy.serialization import deserialize_message, serialize_message
    from std_msgs.msg import Float64MultiArray

    from swarm_interfaces import conversions as cv
    from swarm_interfaces.state import Odometry

    rng = np.random.default_rng(5)
    for n in (1, 3, 20):
        uavs = [f"uav{i}" for i in range(n)]
        for _ in range(10):
            stamp = int(rng.integers(0, 10**13))
            rows = {}
            for i in range(n):
                if n == 1 or rng.uniform() < 0.8:
                    p, q, v, w = (rng.normal(size=(1, k)) for k in (3, 4, 3, 3))
                    rows[i] = Odometry(stamp / 1e9, p, q / np.linalg.norm(q), v, w)
            raw = cv.swarm_state_to_cdr(stamp, uavs, rows)
            msg = deserialize_message(raw, Float64MultiArray)
            assert msg.layout.data_offset == 1 and msg.data[0] == stamp
            assert [(d.label, d.size, d.stride) for d in msg.layout.dim] == [
                ("uav:" + ",".join(uavs), n, 14 * n),
                (cv.SWARM_STATE_FIELDS, 14, 14),
            ]
            assert len(serialize_message(msg)) == len(raw)  # (rclpy's padding is garbage)
            got_stamp, state = cv.cdr_to_swarm_state(raw, uavs)
            assert got_stamp == stamp and state.stamp == stamp / 1e9
            assert state.present.tolist() == [i in rows for i in range(n)]
            for i, sample in rows.items():
                for name in ("position", "orientation", "linear_velocity", "angular_velocity"):
                    assert getattr(state.odometry, name).flags.c_contiguous  # kernels' input
                    got = getattr(state.odometry, name)[i]
                    np.testing.assert_array_equal(got, getattr(sample, name)[0])
            absent = [i for i in range(n) if i not in rows]
            assert not state.odometry.position[absent].any()
            assert state.row_problem() is None
            again = cv.cdr_to_swarm_state(serialize_message(msg), uavs)[1]
            np.testing.assert_array_equal(again.odometry.orientation, state.odometry.orientation)
    uavs = ["uav0", "uav1"]
    good = {i: Odometry.at_rest(1.0, [[i, 0.0, 1.0]]) for i in range(2)}
    raw = cv.swarm_state_to_cdr(10**9, uavs, good)
    refused = {
        "not the layout of this team's state": [
            cv.swarm_state_to_cdr(10**9, ["uav0", "uav2"], good),
            cv.swarm_state_to_cdr(10**9, uavs + ["uav2"], good),
            serialize_message(Float64MultiArray(data=[1.0, 2.0])),
        ],
        "unreadable CDR": [raw[:-3], raw[:30], b"\x00\x01\x00\x00"],
    }
    flagged = deserialize_message(raw, Float64MultiArray)
    flagged.data[14] = 0.5
    refused["present flags must be 0 or 1"] = [serialize_message(flagged)]
    early = deserialize_message(raw, Float64MultiArray)
    early.data[0] = -1.0
    refused["is not a time"] = [serialize_message(early)]
    for reason, messages in refused.items():
        for data in messages:
            with pytest.raises(cv.MalformedMessageError, match=reason):
                cv.cdr_to_swarm_state(data, uavs)
    far = deserialize_message(raw, Float64MultiArray)
    far.data[1 + 14 + 7] = 5e3  # uav1's forward velocity [m/s]
    assert cv.cdr_to_swarm_state(serialize_message(far), uavs)[1].row_problem() == (
        "beyond physical limits"
    )
    nan = deserialize_message(raw, Float64MultiArray)
    nan.data[1 + 2] = float("nan")
    assert cv.cdr_to_swarm_state(serialize_message(nan), uavs)[1].row_problem() == "non-finite"
    absent_nan = deserialize_message(raw, Float64MultiArray)
    absent_nan.data[1 + 2], absent_nan.data[1 + 13] = float("nan"), 0.0  # absent: not looked at
    assert cv.cdr_to_swarm_state(serialize_message(absent_nan), uavs)[1].row_problem() is None


def _assert_images_equal(a, b) -> None:
    assert type(a) is type(b)
    for name, value in vars(a).items():
        np.testing.assert_array_equal(getattr(b, name), value, err_msg=name)


def test_nodes_wire_codec_equals_rclpy_messages():
    """What the nodes publish (``*_to_cdr``) deserializes with rclpy into the message the
    ``*_to_msg`` conversions build; what they read (``cdr_to_*``) from rclpy's serialization of
    any such message equals ``msg_to_*`` of it, bit for bit, random and hand-built messages."""
    from geometry_msgs.msg import Transform, Twist, WrenchStamped
    from nav_msgs.msg import Odometry as OdometryMsg
    from rclpy.serialization import deserialize_message, serialize_message
    from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

    from swarm_interfaces import conversions as cv
    from swarm_interfaces.state import Odometry, Setpoint

    rng = np.random.default_rng(11)
    for uav in ("uav0", "uav7", "a_vehicle_with_a_long_name"):
        for _ in range(30):
            stamp = int(rng.integers(0, 10**13))
            odom = Odometry(stamp / 1e9, *(rng.normal(size=(1, n)) for n in (3, 4, 3, 3)))
            msg = cv.odometry_to_msg(odom, 0, uav, stamp)
            assert deserialize_message(cv.odometry_to_cdr(odom, 0, uav, stamp), OdometryMsg) == msg
            msg.pose.covariance[5] = 3.0  # covariances are skipped, whatever they hold
            got_stamp, got = cv.cdr_to_odometry(serialize_message(msg))
            assert got_stamp == stamp
            _assert_images_equal(cv.msg_to_odometry(msg), got)

            sp = Setpoint(
                stamp / 1e9,
                *(rng.normal(size=(1, 3)) for _ in range(3)),
                rng.uniform(-3, 3, size=1),
                rng.normal(size=1),
            )
            msg = cv.setpoint_to_msg(sp, 0, uav, stamp)
            raw = cv.setpoint_to_cdr(sp, 0, uav, stamp)
            assert deserialize_message(raw, MultiDOFJointTrajectory) == msg
            got_stamp, got = cv.cdr_to_setpoint(serialize_message(msg))
            assert got_stamp == stamp
            _assert_images_equal(cv.msg_to_setpoint(msg), got)

            inputs = rng.normal(size=(1, 4))
            msg = cv.wrench_to_msg(inputs, 0, uav, stamp)
            assert (
                deserialize_message(cv.wrench_to_cdr(inputs, 0, uav, stamp), WrenchStamped) == msg
            )
            got_stamp, got = cv.cdr_to_wrench(serialize_message(msg))
            assert got_stamp == stamp
            _assert_images_equal(cv.msg_to_wrench(msg), got)

    # A setpoint with no velocity/acceleration, and ones of the wrong shape: same as msg_to_*.
    msg = MultiDOFJointTrajectory(joint_names=["a", "b", "c"])
    tf = Transform()
    tf.translation.x, tf.rotation.z, tf.rotation.w = 2.5, np.sin(0.3), np.cos(0.3)
    msg.points = [MultiDOFJointTrajectoryPoint(transforms=[tf])]
    _assert_images_equal(cv.msg_to_setpoint(msg), cv.cdr_to_setpoint(serialize_message(msg))[1])
    assert cv.cdr_to_setpoint(serialize_message(msg))[1].yaw[0] == pytest.approx(0.6)
    shapes = [
        [],
        [MultiDOFJointTrajectoryPoint(transforms=[tf])] * 2,
        [MultiDOFJointTrajectoryPoint(transforms=[])],
        [MultiDOFJointTrajectoryPoint(transforms=[tf], velocities=[Twist(), Twist()])],
    ]
    for points in shapes:
        msg.points = points
        with pytest.raises(cv.MalformedMessageError) as by_msg:
            cv.msg_to_setpoint(msg)
        with pytest.raises(cv.MalformedMessageError) as by_cdr:
            cv.cdr_to_setpoint(serialize_message(msg))
        assert str(by_cdr.value) == str(by_msg.value)

    # Bytes that are not the message: cut short, garbled lengths, another encoding.
    good = {
        cv.cdr_to_odometry: cv.odometry_to_cdr(odom, 0, "uav0", 10),
        cv.cdr_to_setpoint: cv.setpoint_to_cdr(sp, 0, "uav0", 10),
        cv.cdr_to_wrench: cv.wrench_to_cdr(inputs, 0, "uav0", 10),
    }
    for read, raw in good.items():
        for bad in (
            raw[: len(raw) // 2],
            raw[:11],
            b"",
            raw[:12] + b"\xff\xff\xff\x7f" + raw[16:],
            b"\x00\x00" + raw[2:],
        ):
            with pytest.raises(cv.MalformedMessageError, match="unreadable CDR"):
                read(bad)


def test_fixed_layout_reads_equal_the_general_readers():
    """The nodes read their per-step inputs at fixed offsets when the strings are the ones their
    topic's writers use (``cdr.FramedLayout``): the same images, bit for bit, as the general
    readers, on what the nodes write and on rclpy's serialization; anything else (other
    frames, other joint names, a message cut short, a setpoint without velocity) takes the
    general path, with its result or its error."""
    from rclpy.serialization import serialize_message
    from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

    from swarm_interfaces import cdr
    from swarm_interfaces import conversions as cv
    from swarm_interfaces.state import Odometry, Setpoint

    rng = np.random.default_rng(5)
    for uav in ("uav0", "uav12", "a_vehicle_with_a_long_name"):
        odom_layout = cdr.odometry_layout("world", f"{uav}/base_link")
        sp_layout = cdr.setpoint_layout("world", uav)
        cmd_layout = cdr.wrench_layout(f"{uav}/base_link")
        for _ in range(20):
            stamp = int(rng.integers(0, 10**13))
            odom = Odometry(stamp / 1e9, *(rng.normal(size=(1, n)) for n in (3, 4, 3, 3)))
            sp = Setpoint(
                stamp / 1e9,
                *(rng.normal(size=(1, 3)) for _ in range(3)),
                rng.uniform(-3, 3, size=1),
                rng.normal(size=1),
            )
            inputs = rng.normal(size=(1, 4))
            cases = (  # image, to CDR, to rclpy message, layout, fast reader, general reader
                (odom, cv.odometry_to_cdr, cv.odometry_to_msg, odom_layout,
                 lambda raw, uav=uav: cv.cdr_to_odometry(raw, uav), cv.cdr_to_odometry),
                (sp, cv.setpoint_to_cdr, cv.setpoint_to_msg, sp_layout,
                 lambda raw, uav=uav: cv.cdr_to_setpoint(raw, check_frame=True, joint=uav),
                 lambda raw: cv.cdr_to_setpoint(raw, check_frame=True)),
                (inputs, cv.wrench_to_cdr, cv.wrench_to_msg, cmd_layout,
                 lambda raw, uav=uav: cv.cdr_to_wrench(raw, uav), cv.cdr_to_wrench),
            )  # fmt: skip
            for image, to_cdr, to_msg, layout, fast_read, general_read in cases:
                for raw in (
                    to_cdr(image, 0, uav, stamp),
                    serialize_message(to_msg(image, 0, uav, stamp)),
                ):
                    assert layout.read(raw) is not None
                    fast, general = fast_read(raw), general_read(raw)
                    assert fast[0] == general[0] == stamp
                    _assert_images_equal(general[1], fast[1])

    # Another UAV's frames: the general path names them.
    raw = cv.odometry_to_cdr(odom, 0, "uav1", 10)
    with pytest.raises(cv.MalformedMessageError, match="child_frame_id 'uav1/base_link'"):
        cv.cdr_to_odometry(raw, "uav2")
    with pytest.raises(cv.MalformedMessageError, match="frame_id 'uav1/base_link'"):
        cv.cdr_to_wrench(cv.wrench_to_cdr(inputs, 0, "uav1", 10), "uav2")
    # Padding bytes are not compared (rclpy leaves them uninitialised); a string's are.
    padded = bytearray(raw)
    assert padded[22:24] == b"\x00\x00"  # after "world\0", before the child frame's length
    padded[22:24] = b"\xaa\xaa"
    assert cdr.odometry_layout("world", "uav1/base_link").read(bytes(padded)) is not None
    _assert_images_equal(cv.cdr_to_odometry(raw)[1], cv.cdr_to_odometry(bytes(padded), "uav1")[1])
    padded[20] = ord("e")  # "worle"
    assert cdr.odometry_layout("world", "uav1/base_link").read(bytes(padded)) is None
    with pytest.raises(cv.MalformedMessageError, match="frame_id 'worle', expected 'world'"):
        cv.cdr_to_odometry(bytes(padded), "uav1")
    # A setpoint of another joint name, one cut short, one without velocity or acceleration.
    raw = cv.setpoint_to_cdr(sp, 0, "uav1", 10)
    _assert_images_equal(
        cv.cdr_to_setpoint(raw)[1], cv.cdr_to_setpoint(raw, check_frame=True, joint="uav2")[1]
    )
    assert cdr.setpoint_layout("world", "uav1").read(raw[:-1]) is None
    with pytest.raises(cv.MalformedMessageError, match="shorter than its sequences"):
        cv.cdr_to_setpoint(raw[:-1], joint="uav1")
    msg = cv.setpoint_to_msg(sp, 0, "uav1", 10)
    msg.points = [MultiDOFJointTrajectoryPoint(transforms=msg.points[0].transforms)]
    raw = serialize_message(msg) + bytes(64)  # long enough for the fixed layout's struct
    assert isinstance(msg, MultiDOFJointTrajectory)
    fast = cv.cdr_to_setpoint(raw, joint="uav1")[1]
    _assert_images_equal(cv.msg_to_setpoint(msg), fast)
    assert fast.velocity.tolist() == [[0.0, 0.0, 0.0]]


def test_tick_messages_written_as_cdr_deserialize_to_the_message_objects():
    """What the ground station and the controllers publish every tick is written straight as
    CDR (markers, the formation plan, the fire front, detections, events, health, the fault
    estimate): each deserializes with rclpy into exactly what rclpy makes of its message object
    (float32 fields rounded alike), has the length of rclpy's serialization, and with the
    padding left zero is the same every time."""
    from geometry_msgs.msg import PolygonStamped
    from rclpy.serialization import deserialize_message

    from formation_controller.graph import Formation
    from swarm_interfaces import conversions as cv

    def same(raw: bytes, msg, kind) -> None:
        reference = serialize_message(msg)
        assert len(raw) == len(reference), kind
        assert deserialize_message(raw, kind) == deserialize_message(reference, kind), kind

    rng = np.random.default_rng(11)
    for n in (1, 3, 7):
        uavs = [f"uav{i}" for i in range(n)]
        positions = rng.normal(scale=30.0, size=(n, 3))
        graph = np.zeros((n, n))
        for child in range(1, n):
            graph[int(rng.integers(0, child)), child] = 1.0
        front = rng.normal(scale=100.0, size=(int(rng.integers(3, 40)), 2))
        path = rng.normal(scale=100.0, size=(5, 3))
        stamp = int(rng.integers(0, 10**12))
        for args in (
            (graph, None, None),
            (graph, front, None),
            (None, front, path),
            (graph, front, path[:, :2]),
        ):
            same(
                cv.markers_to_cdr(stamp, uavs, positions, *args),
                cv.markers_msg(stamp, uavs, positions, *args),
                MarkerArray,
            )
        slots = rng.normal(size=(n, 3))
        for active in (None, rng.random(n) > 0.3):
            plan = Formation(graph, slots, version=4, active=active, speed_factor=0.6)
            same(
                cv.plan_to_cdr(plan, stamp, uavs, stamp - 7),
                cv.plan_to_msg(plan, stamp, uavs, stamp - 7),
                Float64MultiArray,
            )
        same(cv.polygon_to_cdr(front, stamp), cv.polygon_msg(front, stamp), PolygonStamped)
        rows = [
            {"uav": uavs[i % n], "x": x, "y": y, "genuine": bool(i % 2), "message": "sees fire"}
            for i, (x, y) in enumerate(rng.normal(size=(n, 2)).tolist())
        ]
        same(cv.detections_to_cdr(stamp, rows), cv.detections_msg(stamp, rows), DiagnosticArray)
        same(cv.detections_to_cdr(stamp, []), cv.detections_msg(stamp, []), DiagnosticArray)
        est, flags = rng.random(4), rng.random(4) > 0.5
        for mode in ("nominal", "degraded", "landed"):
            health = (stamp, uavs[-1], mode, 0.3, est, flags)
            same(cv.health_to_cdr(*health), cv.health_msg(*health), DiagnosticArray)
        same(cv.fault_to_cdr(stamp, 0.25, est), cv.fault_msg(stamp, 0.25, est), Float64MultiArray)
        event = (stamp, "ground_station", "fire.phase", "fighting now")
        same(cv.event_to_cdr(*event), cv.event_msg(*event), DiagnosticArray)
        same(
            cv.event_to_cdr(*event, level="error", gamma=0.5, uav="uav1", count=3),
            cv.event_msg(*event, level="error", gamma=0.5, uav="uav1", count=3),
            DiagnosticArray,
        )
    raw = cv.markers_to_cdr(5, ["uav0", "uav1"], np.ones((2, 3)), np.eye(2)[::-1], front)
    assert raw == cv.markers_to_cdr(5, ["uav0", "uav1"], np.ones((2, 3)), np.eye(2)[::-1], front)
