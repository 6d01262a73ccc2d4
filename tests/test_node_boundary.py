"""Nodes reject and count malformed input at their boundary; nothing reaches the core.

The first tests call the subscription callbacks of real nodes directly (no discovery involved);
the last one injects garbage from a second publisher into a running lockstep mission and checks
that the outcome is unchanged and the rejections are in the bag.
"""

import json
import math
import os
import re
import subprocess

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry as OdometryMsg
from nav_msgs.msg import Path
from rclpy.duration import Duration
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from trajectory_msgs.msg import MultiDOFJointTrajectory

from helpers import SWARM, matched_readers, max_position_difference, swarm, wait_for
from quad_controller.controller import LqrSmcController
from quad_controller.node import ControllerNode
from quad_dynamics.model import initial_state
from quad_dynamics.node import DynamicsNode
from swarm_analysis.bagdata import load_run
from swarm_analysis.metrics import rejected_inputs
from swarm_bringup.domains import allocate_domain, localhost_discovery_env
from swarm_interfaces import topics
from swarm_interfaces.airframe import DEFAULT_AIRFRAME
from swarm_interfaces.conversions import odometry_to_msg, setpoint_to_msg, time_msg, time_ns
from swarm_interfaces.ros import RUN_DONE, cdr_header_stamp_ns, qos
from swarm_interfaces.state import Setpoint

PERIOD = 10_000_000


@pytest.fixture
def ros_context(monkeypatch):
    with allocate_domain() as lease:
        for key, value in lease.env().items():
            monkeypatch.setenv(key, value)  # this host only, as every run
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=lease.domain_id)
        yield context
        rclpy.try_shutdown(context=context)


def _odom_msg(stamp_ns, position=(0.0, 0.0, 1.0)):
    from quad_dynamics.model import odometry_from_state

    state = initial_state(np.array([position]))
    return odometry_to_msg(odometry_from_state(state, stamp_ns / 1e9), 0, "uav0", stamp_ns)


def test_controller_rejects_garbage_and_still_answers_good_input(ros_context, monkeypatch):
    monkeypatch.setattr(rclpy.node.Node, "__init__", _with_context(ros_context))
    node = ControllerNode("uav0", LqrSmcController([DEFAULT_AIRFRAME]), PERIOD)
    sent = []
    node.cmd_pub.publish = sent.append
    # The subscriptions are raw: callbacks get the CDR bytes rclpy would deliver.
    bad = _odom_msg(0)
    bad.pose.pose.position.x = math.nan
    node.on_odom(serialize_message(bad))
    inf = _odom_msg(0)
    inf.twist.twist.linear.z = math.inf
    node.on_odom(serialize_message(inf))
    empty = MultiDOFJointTrajectory()
    node.on_setpoint(serialize_message(empty))
    two = setpoint_to_msg(Setpoint.hold(0.0, [[0, 0, 1.0]]), 0, "uav0", 0)
    two.points = [two.points[0], two.points[0]]
    node.on_setpoint(serialize_message(two))
    off_grid = _odom_msg(PERIOD // 2)
    node.on_odom(serialize_message(off_grid))
    node.on_odom(serialize_message(_odom_msg(0))[:40])  # cut short
    node.on_setpoint(b"\x00\x01\x00\x00" + b"\xff" * 30)  # garbled lengths
    # Right numbers in the wrong frames: a map frame, another UAV's body, a NED setpoint.
    in_map = _odom_msg(0)
    in_map.header.frame_id = "map"
    node.on_odom(serialize_message(in_map))
    other_body = _odom_msg(0)
    other_body.child_frame_id = "uav1/base_link"
    node.on_odom(serialize_message(other_body))
    ned = setpoint_to_msg(Setpoint.hold(0.0, [[0, 0, 1.0]]), 0, "uav0", 0)
    ned.header.frame_id = "world_ned"
    node.on_setpoint(serialize_message(ned))
    assert sent == []
    node.on_odom(serialize_message(_odom_msg(0)))
    good = setpoint_to_msg(Setpoint.hold(0.0, [[0, 0, 1.0]]), 0, "uav0", 0)
    node.on_setpoint(serialize_message(good))
    assert len(sent) == 1
    cmd = deserialize_message(sent[0], WrenchStamped)
    assert time_ns(cmd.header.stamp) == 0 and cmd.header.frame_id == "uav0/base_link"
    assert all(math.isfinite(v) for v in (cmd.wrench.force.z, cmd.wrench.torque.x))
    stale = _odom_msg(0)
    node.on_odom(serialize_message(stale))
    assert node.counters["rejected"] == 11
    odom, sp = topics.odom("uav0"), topics.setpoint("uav0")
    assert node.counters[f"rejected {odom} frame_id 'map', expected 'world'"] == 1
    assert (
        node.counters[f"rejected {odom} child_frame_id 'uav1/base_link', expected 'uav0/base_link'"]
        == 1
    )
    assert node.counters[f"rejected {sp} frame_id 'world_ned', expected 'world'"] == 1
    assert node.counters[f"rejected {topics.odom('uav0')} non-finite"] == 2
    unreadable = [k for k in node.counters if "unreadable CDR" in k]
    assert sum(node.counters[k] for k in unreadable) == 2, unreadable
    assert (
        node.counters[
            f"rejected {topics.setpoint('uav0')} setpoint must carry exactly 1 point (got 0)"
        ]
        == 1
    )
    assert node.counters[f"rejected {topics.odom('uav0')} stale stamp"] == 1
    node.destroy_node()


def test_dynamics_rejects_non_finite_and_off_step_commands(ros_context, monkeypatch):
    monkeypatch.setattr(rclpy.node.Node, "__init__", _with_context(ros_context))
    node = DynamicsNode(
        "uav0", DEFAULT_AIRFRAME, initial_state(np.array([[0, 0, 0.0]]))[0], 1000.0, PERIOD
    )
    published = []
    node.odom_pub.publish = published.append
    node.publish_odometry(0)
    state_before = node.model.state.copy()
    for value, stamp in ((math.nan, 0), (1.0, PERIOD), (1.0, -PERIOD)):
        msg = WrenchStamped()
        msg.header.frame_id = "uav0/base_link"
        msg.header.stamp = time_msg(stamp) if stamp >= 0 else time_msg(0)
        msg.wrench.force.z = value
        if stamp < 0:
            node.published_ns = PERIOD
        node.on_cmd(serialize_message(msg))
        node.published_ns = 0
    node.on_cmd(serialize_message(WrenchStamped())[:20])  # cut short
    other = WrenchStamped()
    other.header.frame_id = "uav1/base_link"  # another UAV's command
    other.wrench.force.z = DEFAULT_AIRFRAME.hover_thrust_n
    node.on_cmd(serialize_message(other))
    np.testing.assert_array_equal(node.model.state, state_before)
    assert node.counters["rejected"] == 5
    expected = "frame_id 'uav1/base_link', expected 'uav0/base_link'"
    assert node.counters[f"rejected {topics.cmd('uav0')} {expected}"] == 1
    node.destroy_node()


def _cmd_bytes(uav: str, stamp_ns: int, thrust_n: float) -> bytes:
    msg = WrenchStamped()
    msg.header.frame_id = f"{uav}/base_link"
    msg.header.stamp = time_msg(stamp_ns)
    msg.wrench.force.z = thrust_n
    return serialize_message(msg)


def test_dynamics_fly_each_command_that_answers_their_odometry_until_the_last_step(
    ros_context, monkeypatch
):
    """Lockstep: the odometry stamped 0 goes out at the run's start; the command stamped k,
    the answer to the odometry stamped k, is flown at once (no ``/clock`` waited for) and the
    odometry stamped k + 1 goes out, the vehicle where the model puts it. A command off the
    step grid, for a step already flown or for one further ahead is rejected and counted and
    moves nothing; the last step's command is not flown (the run simulates steps 0..K)."""
    from quad_dynamics.model import QuadrotorDynamics

    monkeypatch.setattr(rclpy.node.Node, "__init__", _with_context(ros_context))
    start = initial_state(np.array([[0, 0, 1.0]]))[0]
    node = DynamicsNode("uav0", DEFAULT_AIRFRAME, start, 1000.0, PERIOD, last_step=3)
    published = []
    node.odom_pub.publish = lambda data: published.append(cdr_header_stamp_ns(data))
    node.on_start()
    assert published == [0]
    climb = DEFAULT_AIRFRAME.hover_thrust_n * 1.2
    for bad in (PERIOD // 2, 2 * PERIOD, -PERIOD):  # off-grid, ahead, stale (after one step)
        if bad < 0:
            node.on_cmd(_cmd_bytes("uav0", 0, climb))
            bad = 0
        node.on_cmd(_cmd_bytes("uav0", bad, climb))
    assert published == [0, PERIOD] and node.counters["rejected"] == 3
    assert node.counters[f"rejected {topics.cmd('uav0')} stale stamp"] == 1
    for k in (1, 2, 3):  # step 3 is the last: its command is not flown
        node.on_cmd(_cmd_bytes("uav0", k * PERIOD, climb))
    assert published == [0, PERIOD, 2 * PERIOD, 3 * PERIOD] and node.counters["rejected"] == 3
    model = QuadrotorDynamics([DEFAULT_AIRFRAME], start.reshape(1, -1), 1000.0)
    for _ in range(3):
        model.step(np.array([[climb, 0.0, 0.0, 0.0]]), PERIOD / 1e9)
    np.testing.assert_array_equal(node.model.state, model.state)
    assert node.model.state[0, 2] > 1.0  # it climbed
    node.destroy_node()


def test_nodes_of_one_process_share_a_reader_and_the_samples_it_hands_them(
    ros_context, monkeypatch
):
    """After ``share_readers`` two nodes that read one topic with one QoS have one DDS reader:
    each message is taken once and handed to both as the same bytes, parsed and checked once,
    and each node counts its own rejections. A node reading it with another QoS keeps its own
    reader; a node that would join the shared reader after it delivered is refused."""
    from rclpy.executors import SingleThreadedExecutor

    from swarm_interfaces import ros
    from swarm_interfaces.conversions import cdr_to_odometry

    monkeypatch.setattr(rclpy.node.Node, "__init__", _with_context(ros_context))
    monkeypatch.setattr(ros, "_SHARED_READERS", {})
    topic = topics.odom("uav0")
    nodes = [ros.SwarmNode(f"reader{i}", lockstep=True) for i in range(3)]
    got: dict[int, list] = {i: [] for i in range(3)}

    def reader(i):
        def on_odom(data):
            got[i].append((data, nodes[i].read_sample(topic, cdr_to_odometry, data, "uav0")))

        return on_odom

    step, other = qos(topics.STEP_QOS), qos(topics.ACK_QOS)
    subs = [
        nodes[0].subscribe_raw(OdometryMsg, topic, reader(0), step),
        nodes[1].subscribe_raw(OdometryMsg, topic, reader(1), step),
        nodes[2].subscribe_raw(OdometryMsg, topic, reader(2), other),
    ]
    assert subs[0] is subs[1] and subs[2] is not subs[0]
    writer = rclpy.create_node("writer", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    try:
        pub = writer.create_publisher(OdometryMsg, topic, step)
        for node in nodes:
            executor.add_node(node)
        wait_for(
            lambda: writer.count_subscribers(topic) == 2 and pub.get_subscription_count() == 2,
            10.0,
            "the two readers of the three nodes",
        )
        bad = _odom_msg(PERIOD)
        bad.pose.pose.position.x = math.nan
        for msg in (_odom_msg(0, (1.0, 2.0, 3.0)), bad, _odom_msg(2 * PERIOD)):
            pub.publish(msg)

        def all_delivered():
            executor.spin_once(timeout_sec=0.05)
            return all(len(got[i]) == 3 for i in range(3))

        wait_for(all_delivered, 10.0, "three messages for each node")
        for (data0, read0), (data1, read1), (data2, read2) in zip(*got.values(), strict=True):
            assert data0 is data1 and data2 is not data0 and data2 == data0
            assert (read0 is None) == (read1 is None) == (read2 is None)
            if read0 is not None:
                assert read0[1] is read1[1] and read2[1] is not read0[1]
                np.testing.assert_array_equal(read2[1].position, read0[1].position)
        assert got[0][0][1][0] == 0 and got[0][0][1][1].position.tolist() == [[1.0, 2.0, 3.0]]
        assert [read is None for _, read in got[0]] == [False, True, False]
        for node in nodes:
            assert node.counters["rejected"] == 1
            assert node.counters[f"rejected {topic} non-finite"] == 1
        with pytest.raises(RuntimeError, match="joined the shared reader of /uav0/odom too late"):
            nodes[2].subscribe_raw(OdometryMsg, topic, reader(2), step)
    finally:
        executor.shutdown()
        for node in (*nodes, writer):
            node.destroy_node()


def test_a_process_hands_its_own_per_step_messages_to_its_own_nodes(ros_context, monkeypatch):
    """After ``deliver_locally``: a per-step message a node of the process writes reaches the
    process's readers of it without DDS (they hold no DDS reader of it), once the callback
    that published it has returned, in publication order, messages published in a delivery
    after those before them; it still goes to DDS, where a reader outside hears every one; a
    node subscribing after the topic's first message is refused."""
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Header

    from swarm_interfaces import ros

    monkeypatch.setattr(rclpy.node.Node, "__init__", _with_context(ros_context))
    monkeypatch.setattr(ros, "_SHARED_READERS", {})
    odom, cmd = topics.odom("uav0"), topics.cmd("uav0")
    monkeypatch.setattr(ros, "_LOCAL_BUS", ros._LocalBus([odom, cmd]))
    dynamics, controller = (ros.SwarmNode(n, lockstep=True) for n in ("dynamics", "controller"))
    step = qos(topics.STEP_QOS)
    odom_pub = dynamics.create_publisher(OdometryMsg, odom, step)
    cmd_pub = controller.create_publisher(WrenchStamped, cmd, step)
    log: list = []

    def on_odom(data):  # answers each sample with a command of its stamp
        stamp = cdr_header_stamp_ns(data)
        log.append(("odom", stamp))
        cmd_pub.publish(serialize_message(WrenchStamped(header=Header(stamp=time_msg(stamp)))))
        log.append(("answered", stamp))

    local = controller.subscribe_raw(OdometryMsg, odom, on_odom, step)
    dynamics.subscribe_raw(
        WrenchStamped, cmd, lambda data: log.append(("cmd", cdr_header_stamp_ns(data))), step
    )
    outside = rclpy.create_node("outside", context=ros_context)
    heard: list[int] = []
    outside.create_subscription(
        OdometryMsg, odom, lambda data: heard.append(cdr_header_stamp_ns(data)), step, raw=True
    )

    def publish_two() -> None:
        timer.cancel()
        for k in (0, 1):
            odom_pub.publish(serialize_message(_odom_msg(k * PERIOD)))
            log.append(("published", k * PERIOD))

    timer = dynamics.create_timer(0.01, publish_two)
    executor = SingleThreadedExecutor(context=ros_context)
    try:
        for node in (dynamics, controller, outside):
            executor.add_node(node)

        def all_heard():
            executor.spin_once(timeout_sec=0.05)
            return len(heard) == 2 and len(log) == 8

        wait_for(all_heard, 10.0, "two samples heard outside and answered inside")
        assert log == [
            ("published", 0),
            ("published", PERIOD),
            ("odom", 0),
            ("answered", 0),
            ("odom", PERIOD),
            ("answered", PERIOD),
            ("cmd", 0),
            ("cmd", PERIOD),
        ]
        assert heard == [0, PERIOD]
        assert {i.node_name for i in outside.get_subscriptions_info_by_topic(odom)} == {"outside"}
        assert {i.node_name for i in outside.get_subscriptions_info_by_topic(cmd)} == set()
        assert local.get_publisher_count() == 1
        with pytest.raises(RuntimeError, match="subscribed to /uav0/odom after its first message"):
            dynamics.subscribe_raw(OdometryMsg, odom, on_odom, step)
    finally:
        executor.shutdown()
        for node in (dynamics, controller, outside):
            node.destroy_node()


def test_the_nodes_of_a_process_read_the_per_step_topics_it_writes_locally():
    """The topics a process's roles write each step: those its nodes read in the process."""
    from swarm_bringup.node_process import written_per_step_topics

    assert written_per_step_topics(["clock", "recorder", "planner"]) == {"/clock", "/swarm/state"}
    assert written_per_step_topics(["uav1/dynamics", "uav1/controller", "uav1/formation"]) == {
        "/uav1/odom",
        topics.tick_odom("uav1"),
        "/uav1/cmd",
        "/uav1/setpoint",
    }
    assert written_per_step_topics(["uav0/reference"]) == {"/uav0/setpoint"}


def _with_context(context):
    original = rclpy.node.Node.__init__

    def init(self, name, *args, **kwargs):
        kwargs.setdefault("context", context)
        original(self, name, *args, **kwargs)

    return init


def _start_hover(out, duration_s: int) -> subprocess.Popen:
    """``swarm run hover`` in the background (the test talks to it while it flies)."""
    return subprocess.Popen(
        [*SWARM, "run", "hover", "--duration", str(duration_s), "--out", str(out), "--no-progress"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.mark.usefixtures("shared_machine")
def _discover_as_the_stack(monkeypatch) -> None:
    """A fuzzer discovers as the stack does (UDP loopback peers). With Fast DDS's defaults
    (multicast) the stack's nodes found it only seconds later, in 3 runs of 4 after the end."""
    env = dict(os.environ)
    localhost_discovery_env(env)
    for key in os.environ.keys() - env.keys():
        monkeypatch.delenv(key)
    for key, value in env.items():
        monkeypatch.setenv(key, value)


def _run_info(out) -> dict:
    return wait_for(
        lambda: (
            (out / "processes.json").exists() and json.loads((out / "processes.json").read_text())
        ),
        60,
        "processes.json",
    )


def _deliver(node, readers: dict) -> None:
    """Wait until every named reader of each topic has matched the fuzzer's writer and
    acknowledged what it holds (its transient-local history)."""
    wait_for(
        lambda: all(
            matched_readers(node, pub, topic, names) for topic, (pub, names) in readers.items()
        ),
        60,
        "fuzzer matched with every reader",
    )
    for pub, _names in readers.values():
        assert pub.wait_for_all_acked(Duration(seconds=30))


def test_injected_garbage_during_a_run_is_counted_and_changes_nothing(tmp_path, monkeypatch):
    _discover_as_the_stack(monkeypatch)
    out = tmp_path / "ros"
    # 20 s of flight: under CI load a 10 s hover once ended before the controller had taken
    # the garbage its reader had acknowledged (none counted in its last report)
    proc = _start_hover(out, 20)
    info = _run_info(out)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=info["domain_id"])
    try:
        node = rclpy.create_node("fuzzer", context=context)
        step = qos(topics.STEP_QOS)
        odom_pub = node.create_publisher(OdometryMsg, topics.odom("uav0"), step)
        sp_pub = node.create_publisher(MultiDOFJointTrajectory, topics.setpoint("uav0"), step)
        cmd_pub = node.create_publisher(WrenchStamped, topics.cmd("uav0"), step)
        clock_pub = node.create_publisher(Clock, topics.CLOCK, step)
        # Published at once, into the writers' history (transient local): each reader of the
        # stack gets it when it discovers the fuzzer, during the run, as an intruder's would.
        bad = _odom_msg(0)
        bad.pose.pose.position.z = math.nan
        odom_pub.publish(bad)
        sp_pub.publish(MultiDOFJointTrajectory())
        nan_cmd = WrenchStamped()
        nan_cmd.header.frame_id = "uav0/base_link"
        nan_cmd.header.stamp = time_msg(0)
        nan_cmd.wrench.torque.x = math.nan
        cmd_pub.publish(nan_cmd)
        # Finite but impossible: 1e300 m, m/s² and N (stale stamps: only the limits speak).
        huge = _odom_msg(0)
        huge.pose.pose.position.x = 1e300
        odom_pub.publish(huge)
        in_map = _odom_msg(0)
        in_map.header.frame_id = "map"
        odom_pub.publish(in_map)
        sp = Setpoint.hold(0.0, np.array([[0.0, 0.0, 2.0]]), np.zeros(1))
        sp.acceleration[0, 2] = 1e300
        sp_pub.publish(setpoint_to_msg(sp, 0, "uav0", 0))
        huge_cmd = WrenchStamped()
        huge_cmd.header.frame_id = "uav0/base_link"
        huge_cmd.header.stamp = time_msg(0)
        huge_cmd.wrench.force.z = 1e300
        cmd_pub.publish(huge_cmd)
        # A second clock: a stamp off the step grid, and a step 1,000 s ahead.
        clock_pub.publish(Clock(clock=time_msg(10**9 + PERIOD // 2)))
        clock_pub.publish(Clock(clock=time_msg(1000 * 10**9)))
        readers = {
            topics.odom("uav0"): (odom_pub, {"uav0_controller", "recorder"}),
            topics.setpoint("uav0"): (sp_pub, {"uav0_controller", "recorder"}),
            topics.cmd("uav0"): (cmd_pub, {"uav0_dynamics", "recorder"}),
            topics.CLOCK: (clock_pub, {"uav0_reference", "recorder"}),  # (not the dynamics)
        }
        _deliver(node, readers)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    swarm("sim", "hover", "--duration", "20", "--out", str(tmp_path / "sim"), "--no-figures")
    assert max_position_difference(out / "bag", tmp_path / "sim" / "bag") < 1e-9
    ros = load_run(out / "bag")
    assert ros.foreign_frame_odometry == 1 and ros.non_finite_odometry == 2
    rejected = rejected_inputs(ros)
    assert rejected["uav0_controller"] >= 5  # NaN, map-frame and huge odometry, two setpoints
    assert rejected["uav0_dynamics"] >= 2  # NaN and huge commands
    assert rejected["uav0_reference"] >= 1  # the off-grid clock (a step ahead waits, unused)
    assert rejected["recorder"] >= 2  # both clocks are recorded, neither moves its time
    summary = json.loads((out / "summary.json").read_text())
    assert summary["metrics"]["rejected_inputs"] == rejected


@pytest.mark.usefixtures("shared_machine")
def test_garbage_plans_fault_reports_and_leader_paths_in_a_running_fire_mission(
    tmp_path, monkeypatch
):
    """The planner-side topics fuzzed in a running ``fire`` mission (3 UAVs): malformed plans
    on ``/swarm/formation`` (for the wrong UAVs, a speed factor of 1.5, a broken layout, a
    cycle in the graph), fault reports on ``/uav1/fault`` (wrong size, gamma 1.5, NaN), leader
    paths on ``/swarm/leader_path`` (in a map frame, a NaN point). Every reader rejects and
    counts them, and the run equals the in-process one."""
    from std_msgs.msg import Float64MultiArray

    from formation_controller.graph import Formation
    from swarm_interfaces.conversions import fault_msg, path_to_msg, plan_to_msg

    _discover_as_the_stack(monkeypatch)
    out = tmp_path / "ros"
    uavs = ["uav0", "uav1", "uav2"]
    proc = subprocess.Popen(
        [*SWARM, "run", "fire", "--duration", "4", "--out", str(out), "--no-progress",
         "--no-figures"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    info = _run_info(out)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=info["domain_id"])
    try:
        node = rclpy.create_node("fuzzer", context=context)
        plan_qos, step = qos(topics.PLAN_QOS), qos(topics.STEP_QOS)
        plan_pub = node.create_publisher(Float64MultiArray, topics.FORMATION, plan_qos)
        fault_pub = node.create_publisher(Float64MultiArray, topics.fault("uav1"), step)
        path_pub = node.create_publisher(Path, topics.LEADER_PATH, plan_qos)
        off_grid = PERIOD // 2  # no tick's stamp: a plan that got through would not be used
        line = Formation(
            np.array([[0, 1, 0], [0, 0, 1], [0, 0, 0]]),
            np.array([[0.0, 0.0, 0.0], [-4.0, 0.0, 0.0], [-8.0, 0.0, 0.0]]),
            1,
            np.array([True, True, True]),
            1.0,
        )
        two = Formation(np.array([[0, 1], [0, 0]]), line.slots[:2], 1, np.array([True, True]), 1.0)
        plan_pub.publish(plan_to_msg(two, off_grid, uavs[:2]))  # the wrong UAVs
        fast = plan_to_msg(line, off_grid, uavs)
        fast.data[4] = 1.5  # speed factor
        plan_pub.publish(fast)
        broken = plan_to_msg(line, off_grid, uavs)
        broken.layout.data_offset = 0
        plan_pub.publish(broken)
        cycle = plan_to_msg(line, off_grid, uavs)
        cycle.data[5 + 0 * 7 + 2] = 1.0  # row of uav0, graph[2, 0]: uav2 -> uav0, a cycle
        plan_pub.publish(cycle)
        for data in ([0.0, 0.0, 0.0], [0.0, 1.5, 0.0, 0.0, 0.0, 0.0], [0.0, math.nan] + [0.0] * 4):
            bad = fault_msg(off_grid, 0.0, [0.0] * 4)
            bad.data = data
            fault_pub.publish(bad)
        points = [[0.0, 0.0, 6.0], [1.0, 0.0, 6.0], [2.0, 0.0, 6.0]]
        in_map = path_to_msg([0.0, 1.0, 2.0], points, off_grid)
        in_map.header.frame_id = "map"
        path_pub.publish(in_map)
        nan_path = path_to_msg([0.0, 1.0, 2.0], points, off_grid)
        nan_path.poses[1].pose.position.y = math.nan
        path_pub.publish(nan_path)
        plan_readers = {"uav1_formation", "uav2_formation", "uav0_reference", "recorder"}
        readers = {
            topics.FORMATION: (plan_pub, plan_readers),
            topics.fault("uav1"): (fault_pub, {"ground_station", "recorder"}),
            topics.LEADER_PATH: (path_pub, plan_readers),
        }
        _deliver(node, readers)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    swarm("sim", "fire", "--duration", "4", "--out", str(tmp_path / "sim"), "--no-figures")
    assert max_position_difference(out / "bag", tmp_path / "sim" / "bag") < 1e-9
    ros = load_run(out / "bag")
    # Recorded as they came, and left out of the analysis as the nodes left them out: the
    # summary's timeline and metrics did not trip over a plan with no leader.
    assert ros.refused_plan_messages == 4 + 3 + 2
    assert len(ros.plans) == len(load_run(tmp_path / "sim" / "bag").plans)
    rejected = rejected_inputs(ros)
    for follower in ("uav1_formation", "uav2_formation"):
        assert rejected[follower] >= 4 + 2, rejected  # 4 plans, 2 paths
    # the 4 plans (the wrong UAVs and the cycle too: it refuses what the followers refuse); 2 paths
    assert rejected["uav0_reference"] >= 4 + 2, rejected
    assert rejected["ground_station"] >= 3, rejected  # 3 fault reports


def test_fault_injection_at_run_time_applies_from_the_next_step(ros_context, monkeypatch):
    """``/uavN/fault_injection`` replaces the mission's schedule from the next step; a bad
    injection (wrong size, gamma outside [0, 1], NaN) is rejected and counted."""
    from std_msgs.msg import Float64MultiArray

    monkeypatch.setattr(rclpy.node.Node, "__init__", _with_context(ros_context))
    node = DynamicsNode(
        "uav0", DEFAULT_AIRFRAME, initial_state(np.array([[0, 0, 5.0]]))[0], 1000.0, PERIOD
    )
    node.odom_pub.publish = lambda msg: None
    events = []
    node.publish_event = lambda stamp, kind, message, **values: events.append((stamp, kind))
    node.publish_odometry(0)
    for data in ([0.5, 0.0, 0.0], [0.0, 1.5, 0.0, 0.0], [math.nan, 0.0, 0.0, 0.0]):
        node.on_injection(Float64MultiArray(data=data))
    assert node.counters["rejected"] == 3 and node.injected is None
    node.on_injection(Float64MultiArray(data=[0.0, 0.0, 0.4, 0.0]))
    hover = DEFAULT_AIRFRAME.hover_thrust_n
    node.on_cmd(_cmd_bytes("uav0", 0, hover))
    np.testing.assert_array_equal(node.model.rotor_effectiveness_loss[0], [0.0, 0.0, 0.4, 0.0])
    # Rotor 3 lost 40 % of its quarter of the hover thrust: 0.1 of the weight is missing.
    produced = node.model.applied_inputs[0, 0]
    assert produced == pytest.approx(hover * (1 - 0.4 / 4), rel=1e-12)
    assert events == [(0, "fault.injected")]
    node.destroy_node()


@pytest.mark.usefixtures("shared_machine")
def test_swarm_fault_fails_a_rotor_of_a_running_mission(tmp_path):
    """``swarm fault RUN UAV --rotor K --gamma G`` reaches the running dynamics node; the UAV
    detects the fault itself and its estimate settles on the injected value."""
    out = tmp_path / "ros"
    # 60 s of flight: under CI load the injector's start-up and discovery once took longer than
    # a 16 s hover lasted, and the acknowledged injection reached a dynamics done stepping; a
    # lockstep hover that starts sooner (nodes without numba) got to 28.3 s of a 30 s one
    proc = _start_hover(out, 60)
    wait_for(lambda: (out / "processes.json").exists(), 60, "processes.json")
    bad = swarm("fault", str(out), "uav9", "--rotor", "2", "--gamma", "0.3", check=False)
    assert bad.returncode == 2 and "unknown UAV 'uav9'" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
    sent = swarm("fault", str(out), "uav0", "--rotor", "2", "--gamma", "0.3")
    assert "sent" in sent.stdout
    _, err = proc.communicate(timeout=300)
    # The lost thrust may cost the hover its 1 mm altitude tolerance (the run then says so by
    # exit code 3); no other check.
    summary = json.loads((out / "summary.json").read_text())
    failed = [c["name"] for c in summary["metrics"]["checks"] if not c["passed"]]
    assert set(failed) <= {"uav0 hover altitude error after 10 s [m]"}, failed
    assert proc.returncode == (3 if failed else 0), err
    data = load_run(out / "bag")
    injected = [e for e in data.events if e["kind"] == "fault.injected"]
    detected = [e for e in data.events if e["kind"] == "fault.detected"]
    got = [(e["values"]["rotor"], float(e["values"]["gamma"])) for e in injected]
    assert got == [("2", 0.3)], (sent.stdout, [e["kind"] for e in data.events])
    assert injected[0]["stamp_ns"] < 55e9  # well before the end: the UAV flies with it
    assert len(detected) == 1 and detected[0]["values"]["rotor"] == "2"
    latency = (detected[0]["stamp_ns"] - injected[0]["stamp_ns"]) / 1e9
    assert 0.0 < latency < 1.0
    assert any(e["kind"] == "fault.degraded" for e in data.events)


def _plan_msg():
    from formation_controller.graph import Formation
    from swarm_interfaces.conversions import plan_to_msg

    graph = np.array([[0, 1], [0, 0]])
    slots = np.array([[0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    return plan_to_msg(Formation(graph, slots, 1, np.array([True, True]), 1.0), 0, ["uav0", "uav1"])


def test_a_plan_like_the_last_valid_one_is_not_checked_again_and_any_other_is(monkeypatch):
    """``planned_formation`` checks a plan once: the same plan again (every planner tick, to
    every formation node) is taken as it passed; a plan that differs in its graph, its slots or
    its team is checked again, and refused if wrong."""
    from formation_controller import graph
    from swarm_interfaces.conversions import msg_to_formation, plan_to_msg

    checks = []
    validate = graph.Formation.validate
    monkeypatch.setattr(
        graph.Formation, "validate", lambda f, *a, **k: (checks.append(1), validate(f, *a, **k))
    )
    monkeypatch.setattr(graph, "_LAST_VALID_PLAN", [None])
    team = ["uav0", "uav1"]
    first = graph.planned_formation(msg_to_formation(_plan_msg()), team)
    again = graph.planned_formation(msg_to_formation(_plan_msg()), team)
    assert len(checks) == 1
    np.testing.assert_array_equal(again.slots, first.slots)
    np.testing.assert_array_equal(again.graph, first.graph)
    moved = plan_to_msg(
        graph.Formation(first.graph, first.slots + [[0, 0, 0], [0, 0, 0.5]], 1, None, 1.0), 0, team
    )  # uav1's slot 0.5 m up
    assert graph.planned_formation(msg_to_formation(moved), team).slots[1, 2] == 0.5
    assert len(checks) == 2
    cycle = msg_to_formation(_plan_msg())
    cycle.graph[1, 0] = 1  # uav0 now follows uav1 too: no leader
    with pytest.raises(graph.GraphError, match="exactly one leader"):
        graph.planned_formation(cycle, team)
    with pytest.raises(graph.GraphError, match="formation for UAVs"):
        graph.planned_formation(msg_to_formation(_plan_msg()), ["uav1", "uav0"])
    graph.planned_formation(msg_to_formation(_plan_msg()), team)
    assert len(checks) == 4  # the one before was refused: the first plan is checked again


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        (lambda m: m.data.pop(), "formation: 16 values do not fit 2 UAVs"),
        (lambda m: m.data.__setitem__(7, math.nan), "values do not fit 2 UAVs"),
        (lambda m: m.data.__setitem__(2, 1e9), "values do not fit 1000000000 UAVs"),
        (lambda m: m.data.__setitem__(4, 0.0), "speed factor 0.0 outside (0, 1]"),
        (lambda m: m.data.__setitem__(4, 1.5), "speed factor 1.5 outside (0, 1]"),
        (lambda m: m.data.__setitem__(5 + 5, 0.5), "active flags must be 0 or 1"),
        (lambda m: setattr(m.layout, "data_offset", 0), "formation: unexpected layout"),
    ],
)
def test_a_malformed_plan_is_refused_with_its_reason(change, reason):
    """What ``/swarm/formation`` readers (formation nodes, the leader's reference) reject and
    count: the good plan parses, each broken copy names what is wrong."""
    from swarm_interfaces.conversions import MalformedMessageError, msg_to_formation

    assert msg_to_formation(_plan_msg()).uavs == ["uav0", "uav1"]
    msg = _plan_msg()
    change(msg)
    with pytest.raises(MalformedMessageError) as err:
        msg_to_formation(msg)
    assert reason in str(err.value)


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        ([0.0, 0.0, 0.0, 0.0, 0.0], "fault: expected 6 finite values"),
        ([0.0, math.nan, 0.0, 0.0, 0.0, 0.0], "fault: expected 6 finite values"),
        ([0.0, 1.5, 0.0, 0.0, 0.0, 0.0], "fault: fault factors must lie in [0, 1]"),
        ([0.0, 0.0, 0.0, -0.1, 0.0, 0.0], "fault: fault factors must lie in [0, 1]"),
    ],
)
def test_a_malformed_fault_report_is_refused_with_its_reason(data, reason):
    """What the supervisor reads on ``/uavN/fault``."""
    from swarm_interfaces.conversions import MalformedMessageError, fault_msg, msg_to_fault

    stamp, gamma, estimates = msg_to_fault(fault_msg(10_000_000, 0.3, [0.0, 0.0, 0.3, 0.0]))
    assert (stamp, gamma, estimates.tolist()) == (10_000_000, 0.3, [0.0, 0.0, 0.3, 0.0])
    msg = fault_msg(0, 0.0, [0.0] * 4)
    msg.data = data
    with pytest.raises(MalformedMessageError, match=re.escape(reason)):
        msg_to_fault(msg)


def test_a_malformed_leader_path_is_refused_with_its_reason():
    """What the leader's reference and the formation nodes read on ``/swarm/leader_path``."""
    from swarm_interfaces.conversions import MalformedMessageError, msg_to_path, path_to_msg

    points = [[0.0, 0.0, 6.0], [1.0, 0.0, 6.0], [2.0, 0.0, 6.0]]
    stamp, times, back = msg_to_path(path_to_msg([0.0, 1.0, 2.0], points, 5))
    assert stamp == 5 and times.tolist() == [0.0, 1.0, 2.0] and back.tolist() == points

    def broken(change):
        msg = path_to_msg([0.0, 1.0, 2.0], points, 5)
        change(msg)
        with pytest.raises(MalformedMessageError) as err:
            msg_to_path(msg)
        return str(err.value)

    assert broken(lambda m: setattr(m, "poses", m.poses[:1])) == (
        "leader path: 1 poses (need >= 2)"
    )
    nan = broken(lambda m: setattr(m.poses[1].pose.position, "y", math.nan))
    assert nan == "leader path: non-finite points or times not increasing"
    back_in_time = broken(lambda m: setattr(m.poses[2].header, "stamp", time_msg(500_000_000)))
    assert back_in_time == nan
    in_map = broken(lambda m: setattr(m.header, "frame_id", "map"))
    assert in_map == "leader path: frame_id 'map', expected 'world'"


def _restarted_planner(ros_context, monkeypatch):
    """A restarted (``recover=True``) lockstep planner of ``diamond`` whose plans' stamps and
    events are collected, and the feeds of its writers' histories: ``odometry(step)`` (every
    UAV's odometry and fault report at a step) and ``clock(step)``."""
    from rclpy.serialization import serialize_message as serialize
    from std_msgs.msg import Float64MultiArray

    from swarm_bringup.mission import load_mission
    from swarm_bringup.planner_node import FormationPlannerNode
    from swarm_interfaces.conversions import fault_msg, msg_to_formation

    monkeypatch.setattr(rclpy.node.Node, "__init__", _with_context(ros_context))
    mission = load_mission("diamond")
    node = FormationPlannerNode(
        mission.uav_names,
        mission.formation_schedule(),
        mission.supervisor(),
        PERIOD,
        10,
        lockstep=True,
        recover=True,
    )
    plans, events = [], []
    node.pub.publish = lambda raw: plans.append(  # the planner publishes CDR bytes
        msg_to_formation(deserialize_message(raw, Float64MultiArray)).stamp_ns
    )
    node.publish_event = lambda stamp_ns, kind, *args, **kw: events.append((stamp_ns, kind))
    start = mission.initial_positions()

    def odometry(step):
        for i, uav in enumerate(mission.uav_names):
            node.on_odom(i, serialize(_odom_msg_of(uav, step * PERIOD, start[i] + [0, 0, 1.0])))
            node.on_fault(i, fault_msg(step * PERIOD, 0.0, np.zeros(4)))

    def clock(step):
        node._on_clock(serialize(Clock(clock=time_msg(step * PERIOD))))

    return node, plans, events, odometry, clock


def test_a_restarted_planner_publishes_from_the_clocks_step_even_if_its_history_comes_last(
    ros_context, monkeypatch
):
    """A restarted planner rebuilds its state from the writers' histories (odometry and fault
    reports of the last 2 s, the clock's latest step) and publishes from the step the clock
    is at, repeating the last second of plans for a reader that missed them. The histories
    arrive in any order: here every UAV's odometry and faults up to step 500 come before the
    clock's. Until the clock's history is in, no tick runs (a restart that did not wait once
    published 19 plans, and their events, a second time)."""
    node, plans, events, odometry, clock = _restarted_planner(ros_context, monkeypatch)
    for step in range(301, 501):  # the writers' 200-step histories, oldest first
        odometry(step)
    assert plans == [] and events == []
    for step in range(301, 501):
        clock(step)
    # The clock is at step 500: the followers flew to 499 and used plans up to tick 490. The
    # restart publishes from tick 500 on, repeats ticks 400..490 before it, and keeps quiet
    # about the ticks it replayed (their events were its predecessor's).
    assert plans == [k * 10 * PERIOD for k in range(40, 51)]
    assert events == [(500 * PERIOD, "plan.recovered")]
    odometry(510)  # the next tick runs once its samples are in
    assert plans[11:] == [510 * PERIOD] and len(events) == 1
    node.destroy_node()


def test_a_restarted_planner_waits_for_the_clocks_whole_history_under_newer_odometry(
    ros_context, monkeypatch
):
    """The planner reads 200 ticks of odometry (20 s) and 200 steps of the clock (2 s). Here
    the histories arrive interleaved: odometry up to step 1500, the clock's oldest steps
    (1801..1850), then the odometry up to step 2000, then the rest of the clock (to 2000).
    Read with the clock at step 1850, ticks 1850..1990 would be published as new although the
    dead planner had published them. It waits for the clock's history to span its depth: the
    plans are exactly ticks 1900..2000, as when the clock's history comes last."""
    node, plans, events, odometry, clock = _restarted_planner(ros_context, monkeypatch)

    def ticks(first, last):
        for step in range(first, last + 1, 10):  # the tick odometry: every 10th step
            odometry(step)

    def clock_steps(first, last):
        for step in range(first, last + 1):
            clock(step)

    ticks(10, 1500)
    clock_steps(1801, 1850)
    ticks(1510, 2000)
    assert plans == [] and events == []
    clock_steps(1851, 2000)
    assert plans == [k * 10 * PERIOD for k in range(190, 201)]
    assert events == [(2000 * PERIOD, "plan.recovered")]
    node.destroy_node()


def test_a_restarted_ground_station_loads_the_state_it_needs(ros_context, monkeypatch, tmp_path):
    """The fire ground station saves its state every 5 ticks, keeping the newest four. In
    lockstep a restart loads the newest saved a second before the clock's step (so it repeats
    that second) and no older than the odometry history; in realtime the newest. With nothing
    saved it refuses to start, saying so."""
    from fire_gcs.ground_station import FireGroundStation
    from fire_gcs.node import CHECKPOINTS_KEPT, GroundStationNode
    from swarm_bringup.mission import load_mission

    monkeypatch.setattr(rclpy.node.Node, "__init__", _with_context(ros_context))
    mission = load_mission("fire")
    path = tmp_path / "ground_station.state"

    def station(**kw):
        return GroundStationNode(
            mission.uav_names,
            FireGroundStation(mission.fire_config(), mission.initial_positions()),
            mission.supervisor(),
            PERIOD,
            10,
            checkpoint_path=path,
            **kw,
        )

    first = station()
    for tick in range(0, 55, 5):
        first.phase = f"before tick {tick}"  # a mark of which state a restart loads
        first._save_checkpoint(tick)
    assert sorted(first._checkpoints()) == [35, 40, 45, 50] and CHECKPOINTS_KEPT == 4
    restart = station(recover=True)
    restart._clock_ns = 500 * PERIOD  # step 500: plans up to tick 49 published
    # ticks 36..49 a second before step 499 (tick 39.9): the newest from then is tick 35
    assert restart.recovery_start_tick(31) == 35 and restart.phase == "before tick 35"
    # the odometry history reaching back to tick 38 only: the oldest it covers
    assert restart.recovery_start_tick(38) == 40 and restart.phase == "before tick 40"
    with pytest.raises(RuntimeError, match="no saved state from tick 51 on"):
        restart.recovery_start_tick(51)
    realtime = station(recover=True, lockstep=False)
    assert realtime.next_tick == 50 and realtime.phase == "before tick 50"
    for node in (first, restart, realtime):
        node.close()
        node.destroy_node()
    assert list(tmp_path.iterdir()) == []  # the end of the run removes them
    with pytest.raises(RuntimeError, match="cannot recover: no saved state"):
        station(recover=True)


def _odom_msg_of(uav: str, stamp_ns: int, position) -> OdometryMsg:
    from quad_dynamics.model import odometry_from_state

    state = initial_state(np.array([position]))
    return odometry_to_msg(odometry_from_state(state, stamp_ns / 1e9), 0, uav, stamp_ns)


def test_the_one_pass_boundary_check_gives_the_verdicts_of_numpy_and_the_bounds():
    """``read_sample`` checks a sample with ``row_problem`` (one pass over plain floats): on
    garbage of every kind (NaN, inf, a finite 1e300, a quaternion off unit norm, values just
    inside and just beyond each bound) its verdict is ``is_finite``'s (numpy), then each
    field's bound."""
    from swarm_interfaces import state as st

    rng = np.random.default_rng(3)
    specials = [math.nan, math.inf, -math.inf, 1e300, -1e300, 0.0]
    bounds = [st.POSITION_LIMIT_M, st.SPEED_LIMIT_M_S, st.RATE_LIMIT_RAD_S]
    bounds += [st.ACCEL_LIMIT_M_S2, st.WRENCH_LIMIT]
    specials += [b * f for b in bounds for f in (1.0, -1.0, 1.0000001, -1.0000001)]

    def garbled(shape):
        values = rng.normal(scale=rng.choice([1.0, 1e3, 1e6]), size=shape)
        for _ in range(int(rng.integers(0, 3))):
            values.flat[int(rng.integers(0, values.size))] = rng.choice(specials)
        return values

    def bounded(sample):
        if isinstance(sample, st.Odometry):
            return [
                (sample.position, st.POSITION_LIMIT_M),
                (sample.linear_velocity, st.SPEED_LIMIT_M_S),
                (sample.angular_velocity, st.RATE_LIMIT_RAD_S),
            ]
        if isinstance(sample, st.Setpoint):
            return [
                (sample.position, st.POSITION_LIMIT_M),
                (sample.velocity, st.SPEED_LIMIT_M_S),
                (sample.acceleration, st.ACCEL_LIMIT_M_S2),
                (sample.yaw_rate, st.RATE_LIMIT_RAD_S),
            ]
        return [(sample.inputs, st.WRENCH_LIMIT)]

    verdicts = {"non-finite": 0, "beyond physical limits": 0, None: 0}
    for _ in range(3000):
        quaternion = rng.normal(size=(1, 4))
        if rng.random() < 0.7:  # mostly unit quaternions, some off by a little or by much
            quaternion /= np.linalg.norm(quaternion) * rng.choice([1.0, 1.0, 1.0005, 1.002])
        if rng.random() < 0.2:
            quaternion.flat[int(rng.integers(0, 4))] = rng.choice(specials)
        samples = [
            st.Odometry(0.0, garbled((1, 3)), quaternion, garbled((1, 3)), garbled((1, 3))),
            st.Setpoint(0.0, *(garbled((1, 3)) for _ in range(3)), garbled(1), garbled(1)),
            st.Wrench(0.0, garbled((1, 4))),
        ]
        for sample in samples:
            with np.errstate(invalid="ignore", over="ignore"):
                if not sample.is_finite().all():
                    expected = "non-finite"
                elif any(np.abs(f).max() > limit for f, limit in bounded(sample)):
                    expected = "beyond physical limits"
                else:
                    expected = None
            assert sample.row_problem() == expected, sample
            verdicts[expected] += 1
    assert min(verdicts.values()) > 500, verdicts  # every verdict was tested, many times
    # A team's rows at once (``/swarm/state``): row by row up to ROW_PATH_MAX_ROWS, numpy above
    team_verdicts = {"non-finite": 0, "beyond physical limits": 0, None: 0}
    for _ in range(600):
        n = int(rng.choice([1, 3, 7, st.ROW_PATH_MAX_ROWS, st.ROW_PATH_MAX_ROWS + 9]))
        quaternion = rng.normal(size=(n, 4))
        quaternion /= np.linalg.norm(quaternion, axis=1, keepdims=True)
        if rng.random() < 0.3:
            quaternion.flat[int(rng.integers(0, 4 * n))] = rng.choice(specials)
        garble = 0.3 if n > 3 else 1.0  # a large team: most rows sound, so that None is seen
        team = st.Odometry(
            0.0,
            *(garbled((n, 3)) if rng.random() < garble else rng.normal(size=(n, 3)) for _ in "p"),
            quaternion,
            *(garbled((n, 3)) if rng.random() < garble else rng.normal(size=(n, 3)) for _ in "vw"),
        )
        present = rng.random(n) < 0.8
        with np.errstate(invalid="ignore", over="ignore"):
            if not team.is_finite()[present].all():
                expected = "non-finite"
            elif any(np.abs(f[present]).max(initial=0.0) > limit for f, limit in bounded(team)):
                expected = "beyond physical limits"
            else:
                expected = None
        assert team.rows_problem(present) == expected, (n, team, present)
        team_verdicts[expected] += 1
    assert min(team_verdicts.values()) > 60, team_verdicts


def test_a_suspects_timer_that_fires_twice_is_looked_at_once(ros_context, monkeypatch):
    """The clock confirms a lapsed liveliness with a timer; on a saturated machine the
    EventsExecutor can hold two expiries of it, and the second ran after the first had
    destroyed it (KeyError: the clock of a 20-UAV run exited before step 0). The second is
    ignored; a UAV whose liveliness lapsed and whose commands stopped is still declared lost,
    once."""
    from types import SimpleNamespace

    from swarm_bringup.clock_node import LockstepClockNode

    monkeypatch.setattr(rclpy.node.Node, "__init__", _with_context(ros_context))
    node = LockstepClockNode(["uav0", "uav1"], PERIOD, 100, [], lockstep=False, lease_s=0.5)
    events = []
    node.publish_event = lambda stamp_ns, kind, *args, **kw: events.append((kind, kw.get("uav")))
    node.started = True
    node.on_liveliness("uav1", SimpleNamespace(not_alive_count=0, not_alive_count_change=0))
    assert node._suspects == {}  # alive: no suspect
    node.on_liveliness("uav1", SimpleNamespace(not_alive_count=1, not_alive_count_change=1))
    assert list(node._suspects) == ["uav1"]
    node._confirm_lost("uav1")  # the timer's first event: lapsed, and never heard: lost
    node._confirm_lost("uav1")  # its second, queued before the first ran
    assert events == [(topics.UAV_LOST, "uav1")]
    assert node.lost_uavs == {"uav1"} and node._suspects == {}
    node.destroy_node()


def test_in_lockstep_a_lapsed_uav_is_lost_once_the_barrier_waited_a_lease(ros_context, monkeypatch):
    """In lockstep every UAV whose step is pending is behind the barrier; a hover's only UAV,
    its process starved for about a second on 2 cores, lost its liveliness for a moment and was
    lost mid-run (CI). A lapsed UAV is lost only once the barrier has waited for its command of
    the current step a lease of wall time; every step it answers starts that wait again."""
    from types import SimpleNamespace

    from swarm_bringup.clock_node import LockstepClockNode

    monkeypatch.setattr(rclpy.node.Node, "__init__", _with_context(ros_context))
    node = LockstepClockNode(["uav0"], PERIOD, 100, [], lockstep=True, recorder=False)
    events = []
    node.publish_event = lambda stamp_ns, kind, *args, **kw: events.append((kind, kw.get("uav")))
    node.started = True
    node._advance()
    assert node.barrier.step == 0
    wait_ns = node.lease_s * 1e9
    lapsed = SimpleNamespace(not_alive_count=1, not_alive_count_change=1)
    node.on_liveliness("uav0", lapsed)
    node._confirm_lost("uav0")  # a lease later: behind the barrier, but not waited for long
    assert events == [] and list(node._suspects) == ["uav0"]  # it looks again
    node._step_sent_ns -= int(0.9 * wait_ns)
    node.barrier.on_command("uav0", 0)  # it answers step 0 late: step 1 starts a new wait
    node._advance()
    assert node.barrier.step == 1
    node._confirm_lost("uav0")
    assert events == [] and list(node._suspects) == ["uav0"]
    node._step_sent_ns -= int(wait_ns) + 1  # then step 1 waited a lease: lost
    node._confirm_lost("uav0")
    # with no UAV left, the barrier runs to the end (the orchestrator fails such a run)
    assert events == [(topics.UAV_LOST, "uav0"), (RUN_DONE, None)]
    assert node.lost_uavs == {"uav0"} and node._suspects == {}
    node.destroy_node()


def test_the_clock_gathers_each_steps_odometry_into_one_swarm_state(ros_context, monkeypatch):
    """Lockstep team missions: the clock publishes ``/swarm/state`` of step k once every UAV
    not lost has sent its odometry of k, steps in order, each sample's numbers bit for bit; a
    lost UAV's row is absent; stale, off-grid or garbage samples are rejected and counted."""
    from swarm_bringup.clock_node import LockstepClockNode
    from swarm_interfaces import conversions as cv
    from swarm_interfaces.state import Odometry

    monkeypatch.setattr(rclpy.node.Node, "__init__", _with_context(ros_context))
    uavs = ["uav0", "uav1", "uav2"]
    node = LockstepClockNode(uavs, PERIOD, 100, [], swarm_state=True)
    sent = []
    node.state_pub.publish = sent.append

    def odom(i, step, x=0.0):
        sample = Odometry.at_rest(step * PERIOD / 1e9, [[x + i, 0.5 * step, 1.0]])
        return cv.odometry_to_cdr(sample, 0, uavs[i], step * PERIOD)

    node.on_odom(1, odom(1, 1))  # step 1 before step 0 is complete: kept for later
    node.on_odom(0, odom(0, 0))
    node.on_odom(1, odom(1, 0))
    assert sent == []
    node.on_odom(2, odom(2, 0, x=0.25))
    node.on_odom(0, odom(0, 1))
    assert len(sent) == 1  # step 1 waits for uav2
    node.lost_uavs.add("uav2")
    node.on_uav_lost("uav2", PERIOD)
    node.on_odom(0, odom(0, 2))
    node.on_odom(1, odom(1, 2))
    states = [cv.cdr_to_swarm_state(raw, uavs) for raw in sent]
    assert [stamp for stamp, _ in states] == [0, PERIOD, 2 * PERIOD]
    assert [s.present.tolist() for _, s in states] == [[True] * 3, [True, True, False]] + [
        [True, True, False]
    ]
    assert states[0][1].odometry.position.tolist() == [
        [0.0, 0.0, 1.0],
        [1.0, 0.0, 1.0],
        [2.25, 0.0, 1.0],
    ]
    assert states[2][1].odometry.position[:2].tolist() == [[0.0, 1.0, 1.0], [1.0, 1.0, 1.0]]
    node.on_odom(0, odom(0, 1))  # a repeat of a published step
    off_grid = Odometry.at_rest(0.0, [[0.0, 0.0, 1.0]])
    node.on_odom(0, cv.odometry_to_cdr(off_grid, 0, "uav0", 3 * PERIOD + PERIOD // 2))
    garbage = Odometry.at_rest(0.0, [[math.nan, 0.0, 1.0]])
    node.on_odom(1, cv.odometry_to_cdr(garbage, 0, "uav1", 3 * PERIOD))
    assert node.counters[f"rejected {topics.odom('uav0')} stale or off-grid stamp"] == 2
    assert node.counters[f"rejected {topics.odom('uav1')} non-finite"] == 1
    assert node.counters["rejected"] == 3 and len(sent) == 3
    node.destroy_node()


@pytest.mark.parametrize("lockstep", [True, False])
def test_a_formation_node_reads_the_swarm_state_in_lockstep_and_each_odometry_in_realtime(
    ros_context, monkeypatch, tmp_path, lockstep
):
    """In lockstep a follower's formation node has one reader of every UAV's odometry, the
    clock's ``/swarm/state``; in realtime it reads each ``/uavN/odom`` (no hop through the
    clock between a UAV's sample and its followers)."""
    from swarm_bringup.mission import load_mission
    from swarm_bringup.node_process import build_node

    monkeypatch.setattr(rclpy.node.Node, "__init__", _with_context(ros_context))
    mission = load_mission("diamond")
    node = build_node("uav1/formation", mission, tmp_path, lockstep)
    try:
        read = {sub.topic_name for sub in node.subscriptions}
        odometry = {topics.odom(uav) for uav in mission.uav_names}
        if lockstep:
            assert topics.SWARM_STATE in read and not read & odometry
        else:
            assert topics.SWARM_STATE not in read and odometry <= read
    finally:
        node.destroy_node()


def test_in_a_team_mission_the_clock_steps_on_the_odometry_that_answers_each_command(
    ros_context, monkeypatch
):
    """Lockstep team missions: the clock reads no command; the odometry stamped k + 1 of
    every UAV not lost lets step k + 1 out; the recorder's acknowledgement of the last step
    ends the run (no odometry follows the last commands). Without a recorder that barrier is
    refused."""
    from std_msgs.msg import Header

    from swarm_bringup.clock_node import LockstepClockNode
    from swarm_bringup.lockstep import LockstepBarrier
    from swarm_interfaces import conversions as cv
    from swarm_interfaces.state import Odometry

    monkeypatch.setattr(rclpy.node.Node, "__init__", _with_context(ros_context))
    uavs = ["uav0", "uav1"]
    node = LockstepClockNode(uavs, PERIOD, 2, [], swarm_state=True)
    try:
        assert not {topics.cmd(uav) for uav in uavs} & {s.topic_name for s in node.subscriptions}
        steps, done = [], []
        node.clock_pub.publish = lambda data: steps.append(cdr_header_stamp_ns(data) // PERIOD)
        node.state_pub.publish = lambda data: None
        node.publish_event = lambda stamp, kind, *args, **values: done.append((stamp, kind))
        node.started = True
        node._advance()

        def odom(i, step):
            sample = Odometry.at_rest(step * PERIOD / 1e9, [[float(i), 0.0, 1.0]])
            node.on_odom(i, cv.odometry_to_cdr(sample, 0, uavs[i], step * PERIOD))

        odom(0, 0)
        odom(1, 0)
        assert steps == [0]  # step 0 goes out at the start; odometry 0 answers no command
        for step in (1, 2):
            odom(0, step)
            assert steps == list(range(step))  # uav1's answer to step - 1 is missing
            odom(1, step)
            assert steps == list(range(step + 1))
        assert done == [] and not node.finished  # the last commands: the recorder's to say
        node.on_ack(Header(stamp=time_msg(2 * PERIOD), frame_id="recorder"))
        assert done == [(2 * PERIOD, "run.done")]
    finally:
        node.destroy_node()
    with pytest.raises(ValueError, match="recorder must end the run"):
        LockstepBarrier(uavs, PERIOD, 2, None, commands_heard=False)
