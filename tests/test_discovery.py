"""Discovery on this host: two participants whose ids are both 32 or more find each other with
the stack's Fast DDS profile, and not with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (whose
announcements reach participants 0..31 only: why 20 UAVs, 62 processes, did not start). And a
message far beyond one datagram still arrives with the stack's synchronous publication."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from swarm_bringup.domains import (
    LOCALHOST_PARTICIPANTS,
    SPARE_PARTICIPANTS,
    allocate_domain,
    duration_xml,
    localhost_profile,
    network_discovery_env,
    run_peer_range,
)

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


def test_a_tool_past_a_runs_peer_range_still_discovers_the_run(tmp_path):
    """A run on its own domain announces itself to the ids of its processes, the orchestrator's
    and a few spare (``run_peer_range``: 12 processes, ids below 21). A participant that joins
    with an id past them (57 in a range of 41) still finds the run's (40): it announces itself
    to the ids below 41, and the run's participant answers it."""
    assert run_peer_range(12) == 12 + 1 + SPARE_PARTICIPANTS == 21
    assert run_peer_range(500) == LOCALHOST_PARTICIPANTS  # the ports of a domain end there
    assert "<maxInitialPeersRange>21</maxInitialPeersRange>" in localhost_profile(None, 21)

    def profile(participant_id):
        return localhost_profile(participant_id, peer_range=41)

    assert _talk(tmp_path, "SYSTEM_DEFAULT", listen_s=60.0, profile=profile) == (
        "heard 5 characters"
    )


def test_profile_durations_keep_their_nanoseconds_below_one_second():
    """A heartbeat of ``<sec>0</sec><nanosec>1000000000</nanosec>`` hung the orchestrator inside
    Fast DDS as it created its first writer: a duration's whole seconds go to ``<sec>``, and no
    ``<nanosec>`` of the stack's profile reaches one second."""
    assert duration_xml(100_000_000) == "<sec>0</sec><nanosec>100000000</nanosec>"
    assert duration_xml(1_000_000_000) == "<sec>1</sec><nanosec>0</nanosec>"
    assert duration_xml(2_500_000_001) == "<sec>2</sec><nanosec>500000001</nanosec>"
    with pytest.raises(ValueError, match="-1 ns"):
        duration_xml(-1)
    profile = localhost_profile()
    nanosecs = [int(v) for v in re.findall(r"<nanosec>(\d+)</nanosec>", profile)]
    assert "<heartbeatPeriod>" in profile and nanosecs
    assert all(0 <= v < 1_000_000_000 for v in nanosecs)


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


STEP_TALKER = """
import json, time
import rclpy
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String


def udp_in():  # datagrams delivered in this network namespace (the talker's and listener's)
    with open("/proc/net/snmp") as snmp:
        rows = [line.split() for line in snmp if line.startswith("Udp:")]
    return int(rows[1][rows[0].index("InDatagrams")])


rclpy.init()
node = rclpy.create_node("talker")
qos = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.TRANSIENT_LOCAL)  # full from the 6th sample on
pub = node.create_publisher(String, "/steps", qos)
deadline = time.monotonic() + 60.0
while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.05)
sent = []
before = udp_in()


def tick():
    if len(sent) < COUNT:
        pub.publish(String(data=str(len(sent))))
        sent.append(1)


node.create_timer(0.01, tick)  # 100 Hz, a control rate: the reader acknowledges each apart
while len(sent) < COUNT:
    rclpy.spin_once(node, timeout_sec=0.1)
acked = pub.wait_for_all_acked(Duration(seconds=30))
print(json.dumps({"acked": acked, "datagrams": udp_in() - before}), flush=True)
"""

STEP_LISTENER = """
import time
import rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node("listener")
qos = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
got = []
node.create_subscription(String, "/steps", lambda m: got.append(int(m.data)), qos)
deadline = time.monotonic() + 90.0
while (not got or got[-1] < COUNT - 1) and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.1)
# A suffix in order: samples the talker sent before this reader matched may be gone.
in_order = got == list(range(COUNT - len(got), COUNT))
print(f"received {len(got)}" if in_order else f"out of order: {got}", flush=True)
"""


def _in_a_network_namespace(script: str, env: dict) -> subprocess.CompletedProcess:
    """Run the bash ``script`` in a network namespace of its own (``unshare --net``, which
    needs root): its datagrams are the only ones ``/proc/net/snmp`` counts there."""
    import os
    import shutil

    if os.geteuid() != 0 or shutil.which("unshare") is None:
        raise AssertionError("needs root and unshare(1) for a network namespace of its own")
    return subprocess.run(
        ["unshare", "--net", "bash", "-c", script],
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )


def test_a_full_writer_history_does_not_ask_for_an_acknowledgement_of_every_sample():
    """A reliable writer whose history is full (keep_last, as every per-step topic is after
    its depth) sends each sample with a heartbeat unless piggybacked heartbeats are disabled,
    and each reader answers each with an ACKNACK: a datagram back per delivery. The stack's
    profile disables them (its periodic heartbeat remains): 200 samples at 100 Hz, every one
    received in order and acknowledged, cost 1.4 datagrams each here (2.2 before). Counted in
    a network namespace of the test's own (``unshare --net``), so no other traffic is."""
    import json
    import os

    count = 200
    with allocate_domain() as lease:
        script = (
            "ip link set lo up\n"
            f'{sys.executable} -c "$LISTENER" &\n'
            f'{sys.executable} -c "$TALKER"\n'
            "wait\n"
        )
        env = lease.env(
            dict(
                os.environ,
                LISTENER=f"COUNT = {count}\n{STEP_LISTENER}",
                TALKER=f"COUNT = {count}\n{STEP_TALKER}",
            )
        )
        done = _in_a_network_namespace(script, env)
    lines = done.stdout.strip().splitlines()
    received = [int(line.split()[1]) for line in lines if line.startswith("received ")]
    assert received and received[0] >= count // 2, done.stdout + done.stderr
    talker = json.loads(next(line for line in lines if line.startswith("{")))
    assert talker["acked"]
    assert received[0] <= talker["datagrams"] < 1.75 * received[0]


STOP_THE_JOBS = """
kill $(jobs -p) 2>/dev/null
for _ in $(seq 100); do [ -z "$(jobs -pr)" ] && break; sleep 0.1; done
kill -9 $(jobs -pr) 2>/dev/null
wait
"""
"""The end of a bash script that started processes in the background: SIGTERM to each, and
SIGKILL to any still running 10 s later. (A UAV process of the liveliness test once spun for
ever at exit, after SIGTERM, inside Fast DDS's participant factory destructor while its
discovery thread waited on a lock: ``DomainParticipant::set_listener`` polling against
``onParticipantDiscovery``; a plain ``wait`` then held the test until its timeout and left the
process running.)"""

ALIVE_PROCESS = """
import sys, time
import rclpy
from swarm_interfaces.ros import SwarmNode
rclpy.init()
node = SwarmNode(f"uav{INDEX}_dynamics", lockstep=True)
node.keep_alive(f"uav{INDEX}", LEASE_S)
# Until the watcher is done with it (the script's kill): the deadline is only a backstop, past
# the watcher's longest (150 s to see every writer, up to 6 windows) on a loaded machine (a
# fresh-clone CI run's 17 processes took so long to start that writers which lived 60 s ended
# in the watcher's second window).
deadline = time.monotonic() + 200.0
readers, started = 0, time.monotonic()
while time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.1)
    if node._alive_pubs[0].get_subscription_count() != readers:  # for a failure's message
        readers = node._alive_pubs[0].get_subscription_count()
        print(f"uav{INDEX} readers {readers} at {time.monotonic() - started:.2f} s", flush=True)
"""

ALIVE_WATCHER = """
import json, time
import rclpy
from rclpy.event_handler import SubscriptionEventCallbacks
from std_msgs.msg import Empty
from swarm_interfaces import topics
from swarm_interfaces.ros import qos


def udp_in():
    with open("/proc/net/snmp") as snmp:
        rows = [line.split() for line in snmp if line.startswith("Udp:")]
    return int(rows[1][rows[0].index("InDatagrams")])


rclpy.init()
node = rclpy.create_node("watcher")
alive, lapses, history = {}, {}, {}  # history: each reader's events, for a failure's message
started = time.monotonic()


def changed(uav, info):
    alive[uav] = info.alive_count
    lapses[uav] = info.not_alive_count
    history.setdefault(uav, []).append(
        (round(time.monotonic() - started, 2), info.alive_count, info.not_alive_count))


subs = [
    node.create_subscription(
        Empty, topics.alive(f"uav{i}"), lambda _m: None, qos(topics.alive_qos(LEASE_S)),
        event_callbacks=SubscriptionEventCallbacks(
            liveliness=lambda info, uav=f"uav{i}": changed(uav, info)),
    )
    for i in range(COUNT)
]
# Every writer's process starts its interpreter and rclpy first: in a fresh-clone suite on a
# slow host (12:29 against 7:11), its other worker beside it, one writer was not alive at 60 s.
deadline = time.monotonic() + 150.0
while sum(alive.values()) < COUNT and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.1)
# Discovery among the 17 participants goes on after the watcher has seen every writer (longer
# on a loaded machine): windows until two in a row agree within a quarter (at most 6), and the
# quietest of them, the steady state, is the one that counts.
windows = []
while len(windows) < 6 and not (
    len(windows) >= 2 and abs(windows[-1] - windows[-2]) <= 0.25 * max(windows[-2:])
):
    before, start = udp_in(), time.monotonic()
    while time.monotonic() < start + WINDOW_S:
        rclpy.spin_once(node, timeout_sec=0.1)
    windows.append(udp_in() - before)
# Each reader's events and matched writers, for a failure's message
late = {f"uav{i}": {"events": history.get(f"uav{i}", []), "writers": sub.get_publisher_count()}
        for i, sub in enumerate(subs) if alive.get(f"uav{i}", 0) != 1}
print(json.dumps({"alive": sum(alive.values()), "lapses": sum(lapses.values()),
                  "datagrams": min(windows), "windows": windows, "late": late,
                  "seen_at": max(h[-1][0] for h in history.values()) if history else None}),
      flush=True)
"""


def test_liveliness_is_asserted_to_its_watcher_alone():
    """Sixteen UAV processes each hold a ``/uavN/alive`` writer (a 0.5 s lease), one process
    watches them all: every writer stays alive, and the namespace carries about 20 datagrams
    per writer and second (each asserts on its topic, to its one reader). Automatic liveliness
    went through Fast DDS's liveliness protocol to every other participant, a DATA, a heartbeat
    and an acknowledgement per pair of processes: 154 a writer and second here (7,396 datagrams
    in the window against 948), growing with the square of the processes."""
    import json
    import os

    count, lease_s, window_s = 16, 0.5, 3.0
    head = f"COUNT = {count}\nLEASE_S = {lease_s}\nWINDOW_S = {window_s}\n"
    with allocate_domain() as lease:
        script = "ip link set lo up\n"
        for i in range(count):
            script += f'{sys.executable} -c "INDEX = {i}; $UAV" &\n'
        script += f'{sys.executable} -c "$WATCHER"\n' + STOP_THE_JOBS
        env = lease.env(dict(os.environ, UAV=head + ALIVE_PROCESS, WATCHER=head + ALIVE_WATCHER))
        done = _in_a_network_namespace(script, env)
    lines = [line for line in done.stdout.splitlines() if line.startswith("{")]
    assert lines, done.stdout + done.stderr
    seen = json.loads(lines[-1])
    matched = [line for line in done.stdout.splitlines() if " readers " in line]
    # a string, which pytest prints whole (a tuple's repr it cuts short)
    why = json.dumps(seen) + "\n" + "\n".join(matched)
    assert seen["alive"] == count and seen["lapses"] == 0, why
    per_writer_per_s = seen["datagrams"] / count / window_s
    # 4 assertions a lease: 8 heartbeats a second, each acknowledged; SPDP besides (20 here)
    assert per_writer_per_s < 40.0, seen
