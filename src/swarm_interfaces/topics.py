"""Every topic name, message type and QoS profile of the stack: the one place to look them up.

Names follow DESIGN.md section 4 and REP-103 (world frame ``world``, ENU, metres, radians).
See ``docs/topics.md`` for rates and the encoding of each message.

QoS profiles are plain dicts here (rclpy-free); :func:`swarm_interfaces.ros.qos` turns them into
``rclpy.qos.QoSProfile``. All step topics are RELIABLE and TRANSIENT_LOCAL with a history deep
enough that a reader who matches late (discovery is asynchronous) or lags by less than
``STEP_HISTORY_DEPTH`` steps still receives every sample: lockstep relies on it.
"""

from __future__ import annotations

from dataclasses import dataclass

WORLD_FRAME = "world"

CLOCK = "/clock"
READY = "/swarm/ready"
EVENTS = "/swarm/events"
LOCKSTEP_ACK = "/swarm/lockstep_ack"
DIAGNOSTICS = "/diagnostics"
FORMATION = "/swarm/formation"
SWARM_STATE = "/swarm/state"
LEADER_PATH = "/swarm/leader_path"
MARKERS = "/swarm/markers"
FIRE_FRONT = "/fire/front"
FIRE_DETECTIONS = "/fire/detections"
FIRE_PHASE = "/fire/phase"

MISSION_RECORD = "firefly_swarm.mission"
"""MCAP metadata record of every bag: the mission it ran (``name``, ``yaml``), so that a bag
alone says what was flown and against which tolerances."""

FRONT_PERIOD_TICKS = 10
"""The ground station publishes the fire front every this many planner ticks (1 s at 10 Hz)."""

STEP_HISTORY_DEPTH = 200
"""Samples a writer keeps for late or lagging readers on per-step topics."""

RECORDER_WINDOW_STEPS = 50
"""Lockstep clock never runs more than this many steps ahead of the recorder's acknowledgement."""

RECORDER_ACK_PERIOD_STEPS = 10
"""The recorder acknowledges every this many complete steps (and the last step): an ack per step
cost the clock and the orchestrator a message delivery each per step."""

CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
ODOM_TYPE = "nav_msgs/msg/Odometry"
SETPOINT_TYPE = "trajectory_msgs/msg/MultiDOFJointTrajectory"
CMD_TYPE = "geometry_msgs/msg/WrenchStamped"
FAULT_TYPE = "std_msgs/msg/Float64MultiArray"
HEALTH_TYPE = "diagnostic_msgs/msg/DiagnosticArray"
FAULT_INJECTION_TYPE = "std_msgs/msg/Float64MultiArray"
STRING_TYPE = "std_msgs/msg/String"
EVENT_TYPE = "diagnostic_msgs/msg/DiagnosticArray"
ACK_TYPE = "std_msgs/msg/Header"
DIAGNOSTICS_TYPE = "diagnostic_msgs/msg/DiagnosticArray"
FORMATION_TYPE = "std_msgs/msg/Float64MultiArray"
SWARM_STATE_TYPE = "std_msgs/msg/Float64MultiArray"
PATH_TYPE = "nav_msgs/msg/Path"
POLYGON_TYPE = "geometry_msgs/msg/PolygonStamped"
MARKERS_TYPE = "visualization_msgs/msg/MarkerArray"

STAMPED_TYPES = frozenset(
    {
        CLOCK_TYPE,
        ODOM_TYPE,
        SETPOINT_TYPE,
        CMD_TYPE,
        ACK_TYPE,
        EVENT_TYPE,
        DIAGNOSTICS_TYPE,
        PATH_TYPE,
        POLYGON_TYPE,
    }
)
"""Types whose serialized form starts with a ``builtin_interfaces/Time`` (Header or Clock)."""


def _profile(reliability: str, durability: str, depth: int) -> dict:
    return {
        "history": "keep_last",
        "depth": depth,
        "reliability": reliability,
        "durability": durability,
    }


STEP_QOS = _profile("reliable", "transient_local", STEP_HISTORY_DEPTH)
"""Per-step data: clock, odometry, setpoints, commands, faults."""
LATEST_QOS = _profile("reliable", "volatile", 1)
"""What the control loop's nodes read in realtime (odometry, setpoints, commands): the newest
sample only. A node that falls behind answers the latest state instead of working through a
queue of old ones (with ``STEP_QOS`` a 5-UAV realtime run on 2 cores fell seconds behind).
Lockstep reads ``STEP_QOS``: there every sample is a step. Writers keep ``STEP_QOS``, so the
recorder still gets every sample it can keep up with."""
EVENT_QOS = _profile("reliable", "transient_local", 1000)
"""Sparse, must-not-lose records: readiness, events, diagnostics."""
ACK_QOS = _profile("reliable", "volatile", 100)
"""Lockstep acknowledgements (the clock and the orchestrator listen)."""
PLAN_QOS = _profile("reliable", "transient_local", STEP_HISTORY_DEPTH)
"""Formation plans and leader paths, published every planner tick (paths when they change)."""
FIRE_QOS = _profile("reliable", "transient_local", 50)
"""The fire front, detections, phase and markers (a late viewer gets the recent state)."""
DRONE_QOS = _profile("best_effort", "volatile", 10)
"""What the stack reads of a bridged drone's own topics: its odometry (adapter, pre-flight
listener, stand-in's writer) and, in the recorder, both directions (drivers publish sensor data
best effort; a best-effort reader matches reliable writers too)."""
DRONE_SETPOINT_QOS = _profile("reliable", "volatile", 10)
"""The adapter's setpoints to a drone's driver (MAVROS subscribes reliable, depth 10)."""


def uav_name(index: int) -> str:
    return f"uav{index}"


def odom(uav: str) -> str:
    """``nav_msgs/Odometry`` of one UAV (pose in ``world``, twist in ``<uav>/base_link``)."""
    return f"/{uav}/odom"


def tick_odom(uav: str) -> str:
    """Lockstep: the samples of :func:`odom` stamped at a planner tick, the same bytes, which
    are all the planner reads (every step's odometry woke its process nine times in ten for
    nothing). Not recorded: the bag has them on :func:`odom`."""
    return f"/{uav}/tick_odom"


def setpoint(uav: str) -> str:
    """``trajectory_msgs/MultiDOFJointTrajectory`` with one point: the UAV's reference."""
    return f"/{uav}/setpoint"


def cmd(uav: str) -> str:
    """``geometry_msgs/WrenchStamped``: force.z = U1 [N], torque = (U2, U3, U4) [N m]."""
    return f"/{uav}/cmd"


def fault(uav: str) -> str:
    """``std_msgs/Float64MultiArray``: the UAV's fault factor γ_j of eq (21) as its own fault
    detection estimates it, with the per-rotor estimates (planner rate)."""
    return f"/{uav}/fault"


def health(uav: str) -> str:
    """``diagnostic_msgs/DiagnosticArray``: the UAV's on-board fault mode and estimates."""
    return f"/{uav}/health"


def fault_injection(uav: str) -> str:
    """``std_msgs/Float64MultiArray``: γ of the four rotors to apply from now on (testing: the
    dynamics node of a simulated UAV injects it)."""
    return f"/{uav}/fault_injection"


def alive(uav: str) -> str:
    """No message is ever sent here: every process of a UAV holds a writer with
    ``alive_qos(lease)`` whose DDS liveliness the lockstep clock watches (a process that dies or
    freezes stops asserting it within the lease)."""
    return f"/{uav}/alive"


def alive_qos(lease_s: float) -> dict:
    """QoS of :func:`alive`: liveliness asserted by the writer itself (``manual_by_topic``)
    with a ``lease_s`` lease.

    Not ``automatic``: Fast DDS asserts automatic liveliness through its liveliness protocol to
    every other participant of the domain, whether it reads the topic or not, a DATA, a
    heartbeat and an acknowledgement for each pair of processes every two thirds of a lease. At
    20 UAVs in lockstep (63 processes) that was 62 % of what a dynamics process sent (docs/
    performance.md). Asserted on the topic, it goes to the topic's readers only: the clock."""
    return {
        **_profile("reliable", "volatile", 1),
        "liveliness_lease_s": float(lease_s),
        "liveliness": "manual_by_topic",
    }


ALIVE_TYPE = "std_msgs/msg/Empty"
UAV_LOST = "uav.lost"
"""Event (``/swarm/events``, source ``lockstep_clock``) naming a UAV whose processes stopped
asserting liveliness; every node stops waiting for its samples, the supervisor counts it as
gamma = 1."""


def base_link(uav: str) -> str:
    return f"{uav}/base_link"


@dataclass(frozen=True)
class TopicSpec:
    name: str
    msg_type: str
    qos: dict
    per_step: bool
    """True when exactly one sample is published per lockstep step."""


def mission_topics(
    uavs: list[str], formation: bool = False, fire: bool = False, bridged: dict | None = None
) -> list[TopicSpec]:
    """Every topic a mission with these UAVs publishes (what the recorder records).

    ``bridged``: the bridge (:class:`drone_bridge.config.BridgeConfig`) of each UAV flown by a
    real drone: it has no ``/uavN/cmd`` or ``/uavN/fault``, and the drone's own odometry and
    setpoint topics are recorded too (``DRONE_QOS``)."""
    bridged = bridged or {}
    specs = [
        TopicSpec(CLOCK, CLOCK_TYPE, STEP_QOS, True),
        TopicSpec(EVENTS, EVENT_TYPE, EVENT_QOS, False),
        TopicSpec(DIAGNOSTICS, DIAGNOSTICS_TYPE, EVENT_QOS, False),
    ]
    if formation:
        specs.append(TopicSpec(FORMATION, FORMATION_TYPE, PLAN_QOS, False))
    if fire:
        specs += [
            TopicSpec(LEADER_PATH, PATH_TYPE, PLAN_QOS, False),
            TopicSpec(FIRE_FRONT, POLYGON_TYPE, FIRE_QOS, False),
            TopicSpec(FIRE_DETECTIONS, EVENT_TYPE, FIRE_QOS, False),
            TopicSpec(FIRE_PHASE, STRING_TYPE, FIRE_QOS, False),
            TopicSpec(MARKERS, MARKERS_TYPE, FIRE_QOS, False),
        ]
    for uav in uavs:
        if uav in bridged:
            b = bridged[uav]
            specs += [
                TopicSpec(odom(uav), ODOM_TYPE, STEP_QOS, True),
                TopicSpec(setpoint(uav), SETPOINT_TYPE, STEP_QOS, True),
                TopicSpec(b.odometry.topic, b.odometry_type, DRONE_QOS, False),
                TopicSpec(b.setpoint.topic, b.setpoint_type, DRONE_QOS, False),
            ]
            if formation:
                specs.append(TopicSpec(health(uav), HEALTH_TYPE, EVENT_QOS, False))
            continue
        specs += [
            TopicSpec(odom(uav), ODOM_TYPE, STEP_QOS, True),
            TopicSpec(setpoint(uav), SETPOINT_TYPE, STEP_QOS, True),
            TopicSpec(cmd(uav), CMD_TYPE, STEP_QOS, True),
        ]
        if formation:
            specs += [
                TopicSpec(fault(uav), FAULT_TYPE, STEP_QOS, False),
                TopicSpec(health(uav), HEALTH_TYPE, EVENT_QOS, False),
            ]
    return specs
