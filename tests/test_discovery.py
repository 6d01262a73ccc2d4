"""Discovery on this host: two participants whose ids are both 32 or more find each other with
the stack's Fast DDS profile, and not with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (whose
announcements reach participants 0..31 only: why 20 UAVs, 62 processes, did not start). And a
message far beyond one datagram still arrives with the stack's synchronous publication."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from swarm_bringup.domains import allocate_domain, localhost_profile, network_discovery_env

TALKER = """
import rclpy, sys
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node("talker")
qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
repeats = int(sys.argv[1]) if len(sys.argv) > 1 else 1
node.create_publisher(String, "/hello", qos).publish(String(data="hello" * repeats))
print("published", flush=True)
while rclpy.ok():
    rclpy.spin_once(node, timeout_sec=0.1)
"""

LISTENER = """
import rclpy, sys, time
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node("listener")
qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
got = []
node.create_subscription(String, "/hello", lambda m: got.append(m.data), qos)
deadline = time.monotonic() + float(sys.argv[1])
while not got and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.1)
print(f"heard {len(got[0])} characters" if got else "heard nothing", flush=True)
"""


def pinned_id_only(participant_id: int) -> str:
    """A Fast DDS profile that pins the participant id and changes nothing else."""
    return (
        '<?xml version="1.0" encoding="UTF-8" ?>\n'
        '<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">\n'
        '  <participant profile_name="pinned" is_default_profile="true">\n'
        f"    <rtps><participantID>{participant_id}</participantID></rtps>\n"
        "  </participant>\n"
        "</profiles>\n"
    )


def _talk(
    tmp_path: Path, range_setting: str, listen_s: float, profile=localhost_profile, repeats=1
) -> str:
    """What a listener with participant id 57 hears from a talker with id 40 in ``listen_s``,
    each with the Fast DDS ``profile(participant id)``; the talker says "hello" ``repeats``
    times in one message."""
    with allocate_domain() as lease:
        base = lease.env()
        procs = {}
        try:
            for name, participant_id, code, args in (
                ("talker", 40, TALKER, [str(repeats)]),
                ("listener", 57, LISTENER, [str(listen_s)]),
            ):
                profile_file = tmp_path / f"{name}.xml"
                profile_file.write_text(profile(participant_id))
                env = dict(base, ROS_AUTOMATIC_DISCOVERY_RANGE=range_setting)
                env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(profile_file)
                env["FASTDDS_DEFAULT_PROFILES_FILE"] = str(profile_file)
                procs[name] = subprocess.Popen(
                    [sys.executable, "-c", code, *args],
                    env=env,
                    stdout=subprocess.PIPE,
                    stderr=subprocess.STDOUT,
                    text=True,
                )
            out, _ = procs["listener"].communicate(timeout=listen_s + 60)
            return out.strip().splitlines()[-1]
        finally:
            for proc in procs.values():
                if proc.poll() is None:
                    proc.terminate()
                    proc.wait(timeout=30)


def test_participants_past_id_32_discover_each_other_with_the_stack_profile(tmp_path):
    assert _talk(tmp_path, "SYSTEM_DEFAULT", listen_s=60.0) == "heard 5 characters"


def test_localhost_range_leaves_participants_past_id_32_apart(tmp_path):
    # The control: the rmw's own LOCALHOST setting (its transports and peers, announcing to ids
    # 0..31 only), with nothing but the participant ids pinned.
    assert _talk(tmp_path, "LOCALHOST", listen_s=8.0, profile=pinned_id_only) == "heard nothing"


def test_a_message_beyond_one_datagram_arrives_when_published_synchronously(tmp_path, monkeypatch):
    """Every run's processes publish in the publishing thread (``domains.PUBLICATION_MODE``,
    unless the environment says otherwise); Fast DDS still fragments a 500 kB message (a large
    fire front or marker array) and the reader gets all of it."""
    monkeypatch.delenv("RMW_FASTRTPS_PUBLICATION_MODE", raising=False)
    with allocate_domain() as lease:
        assert lease.env()["RMW_FASTRTPS_PUBLICATION_MODE"] == "SYNCHRONOUS"
        ours = lease.env({"RMW_FASTRTPS_PUBLICATION_MODE": "ASYNCHRONOUS"})
        assert ours["RMW_FASTRTPS_PUBLICATION_MODE"] == "ASYNCHRONOUS"  # the user's is kept
    team: dict[str, str] = {}
    network_discovery_env(team, "10.0.0.3", ["10.0.0.3", "10.0.0.4"])  # a team across hosts
    assert team["RMW_FASTRTPS_PUBLICATION_MODE"] == "SYNCHRONOUS"
    heard = _talk(tmp_path, "SYSTEM_DEFAULT", listen_s=60.0, repeats=100_000)
    assert heard == "heard 500000 characters"
