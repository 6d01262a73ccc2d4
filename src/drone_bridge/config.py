"""A bridged UAV's configuration (a mission's ``uavs[i].bridge``), with the interface presets.

A preset names the topics and messages a drone driver speaks; anything the mission gives
overrides it. Topic names are relative to the bridge's ``namespace`` (default ``/<uav>``), as a
driver launched in that namespace publishes them (``/uav3/mavros/local_position/odom``).

Setpoint kinds and the messages that carry them:

- ``velocity``: ``geometry_msgs/TwistStamped`` in the world frame (MAVROS
  ``setpoint_velocity/cmd_vel``, Aerostack2 ``motion_reference/twist``), or
  ``geometry_msgs/Twist`` in the body frame (Tello drivers' ``cmd_vel``);
- ``pose``: ``geometry_msgs/PoseStamped`` (MAVROS ``setpoint_position/local``, Aerostack2
  ``motion_reference/pose``);
- ``attitude``: ``geometry_msgs/Twist`` read as Crazyswarm2's ``cmd_vel_legacy``: ``linear.y``
  roll [deg], ``linear.x`` pitch [deg], ``angular.z`` yaw rate [deg/s], ``linear.z`` thrust
  (the driver's units, ``hover_thrust`` holds a hover).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from drone_bridge.frames import BODY_FRAMES, WORLD_FRAMES

INTERFACES = ("mavros", "aerostack2", "crazyswarm2", "custom")
SETPOINT_KINDS = ("velocity", "pose", "attitude")
ODOMETRY_MESSAGES = ("odometry", "pose")
SETPOINT_MESSAGES = {
    "velocity": ("twist_stamped", "twist"),
    "pose": ("pose_stamped",),
    "attitude": ("legacy_attitude",),
}
SETPOINT_MESSAGE_NAMES = tuple(m for names in SETPOINT_MESSAGES.values() for m in names)
MESSAGE_TYPES = {
    "odometry": "nav_msgs/msg/Odometry",
    "pose": "geometry_msgs/msg/PoseStamped",
    "twist_stamped": "geometry_msgs/msg/TwistStamped",
    "twist": "geometry_msgs/msg/Twist",
    "pose_stamped": "geometry_msgs/msg/PoseStamped",
    "legacy_attitude": "geometry_msgs/msg/Twist",
}
"""ROS type of each message kind."""

PRESETS: dict[str, dict] = {
    "mavros": {
        "odometry": {"topic": "mavros/local_position/odom", "message": "odometry", "twist": "body"},
        "kind": "velocity",
        "setpoints": {
            "velocity": ("mavros/setpoint_velocity/cmd_vel", "twist_stamped"),
            "pose": ("mavros/setpoint_position/local", "pose_stamped"),
        },
    },
    "aerostack2": {
        "odometry": {"topic": "self_localization/odom", "message": "odometry", "twist": "world"},
        "kind": "velocity",
        "setpoints": {
            "velocity": ("motion_reference/twist", "twist_stamped"),
            "pose": ("motion_reference/pose", "pose_stamped"),
        },
    },
    "crazyswarm2": {
        "odometry": {"topic": "pose", "message": "pose", "twist": "world"},
        "kind": "attitude",
        "setpoints": {"attitude": ("cmd_vel_legacy", "legacy_attitude")},
    },
    "custom": {"odometry": {"twist": "body"}, "kind": "velocity", "setpoints": {}},
}


class BridgeConfigError(ValueError):
    """``field: reason`` of a bridge configuration that cannot work (the mission adds the path)."""


@dataclass(frozen=True)
class OdometryIn:
    """What the adapter reads: ``topic`` (absolute), ``message`` (``odometry`` or ``pose``),
    world ``frame`` and ``body`` frame, where the twist is (``body`` or ``world``), the
    ``frame_id`` its header must carry (None: any), the driver's rate [Hz] and how long the
    adapter waits for it before it calls the drone silent [s]."""

    topic: str
    message: str
    frame: str
    body: str
    twist: str
    frame_id: str | None
    rate_hz: float
    timeout_s: float


@dataclass(frozen=True)
class SetpointOut:
    """What the adapter drives: ``kind``, ``topic`` (absolute), ``message``, world ``frame``,
    ``body`` frame (body-frame messages), header ``frame_id``, rate [Hz]; the adapter's gains:
    position [1/s], velocity [1/s] (attitude), yaw [1/s]; the drone's velocity response time
    [s] (feed-forward of the setpoint's acceleration); the attitude interface's thrust units."""

    kind: str
    topic: str
    message: str
    frame: str
    body: str
    frame_id: str
    rate_hz: float
    position_gain: float
    velocity_gain: float
    yaw_gain: float
    response_time_s: float
    hover_thrust: float
    max_thrust: float


@dataclass(frozen=True)
class Limits:
    """Speed [m/s] (horizontal), climb rate [m/s], tilt [rad] (attitude), the geofence's
    horizontal box [m] (world ENU) and the altitude floor and ceiling [m]."""

    max_speed_m_s: float
    max_climb_m_s: float
    max_tilt_rad: float
    fence_min: tuple[float, float]
    fence_max: tuple[float, float]
    altitude_floor_m: float
    altitude_ceiling_m: float


@dataclass(frozen=True)
class Silence:
    """No setpoint from the stack for ``stack_timeout_s`` (or no odometry from the drone for
    the odometry timeout): hold ``hold_s``, then land at ``land_speed_m_s``."""

    stack_timeout_s: float
    hold_s: float
    land_speed_m_s: float


@dataclass(frozen=True)
class Preflight:
    """Wait up to ``timeout_s`` for odometry, then listen ``window_s``; the newest sample must
    be younger than ``max_age_s``, within ``position_tolerance_m`` of the mission's initial
    position, tilted less than ``max_tilt_rad``; the rate at least half the expected one."""

    timeout_s: float
    window_s: float
    max_age_s: float
    position_tolerance_m: float
    max_tilt_rad: float


@dataclass(frozen=True)
class Standin:
    """A stand-in drone the run starts (``drone_bridge.standin``): its response time [s],
    odometry latency [s] and noise [m], rate [Hz], seed, when it goes silent (seconds after
    the first setpoint it gets; None: never), the frames it publishes, how old its stamps are
    [s], where it really starts (ENU) [m]."""

    time_constant_s: float
    latency_s: float
    noise_m: float
    rate_hz: float
    seed: int
    silent_after_s: float | None
    frame: str
    body: str
    stamp_lag_s: float
    position: tuple[float, float, float]


@dataclass(frozen=True)
class BridgeConfig:
    uav: str
    interface: str
    namespace: str
    odometry: OdometryIn
    setpoint: SetpointOut
    limits: Limits
    silence: Silence
    preflight: Preflight
    standin: Standin | None

    @property
    def odometry_type(self) -> str:
        return MESSAGE_TYPES[self.odometry.message]

    @property
    def setpoint_type(self) -> str:
        return MESSAGE_TYPES[self.setpoint.message]


def _topic(namespace: str, name: str) -> str:
    return name if name.startswith("/") else f"{namespace.rstrip('/')}/{name}"


def bridge_config(uav: str, data: dict, lease_s: float, initial_position) -> BridgeConfig:
    """The :class:`BridgeConfig` of a validated ``bridge`` mapping (defaults filled in by the
    mission schema); :class:`BridgeConfigError` when the combination cannot work."""
    preset = PRESETS[data["interface"]]
    namespace = data.get("namespace", f"/{uav}")
    odo = data["odometry"]
    odo_topic = odo.get("topic", preset["odometry"].get("topic"))
    if odo_topic is None:
        raise BridgeConfigError("odometry.topic: required with interface custom")
    odo_message = odo.get("message", preset["odometry"].get("message", "odometry"))
    sp = data["setpoint"]
    kind = sp.get("kind", preset["kind"])
    default_topic, default_message = preset["setpoints"].get(kind, (None, None))
    if default_topic is None and data["interface"] != "custom":
        raise BridgeConfigError(
            f"setpoint.kind: {data['interface']} takes {', '.join(preset['setpoints'])}"
            f" setpoints (got {kind!r})"
        )
    sp_topic = sp.get("topic", default_topic)
    if sp_topic is None:
        raise BridgeConfigError("setpoint.topic: required with interface custom")
    sp_message = sp.get("message", default_message or SETPOINT_MESSAGES[kind][0])
    if sp_message not in SETPOINT_MESSAGES[kind]:
        raise BridgeConfigError(
            f"setpoint.message: a {kind} setpoint is sent as {' or '.join(SETPOINT_MESSAGES[kind])}"
            f" (got {sp_message!r})"
        )
    lim = data["limits"]
    fence = lim["geofence"]
    for axis, name in enumerate("xy"):
        if fence["max"][axis] <= fence["min"][axis]:
            raise BridgeConfigError(
                f"limits.geofence: max {name} must be > min {name}"
                f" (got {fence['min'][axis]!r} .. {fence['max'][axis]!r})"
            )
    if lim["altitude_ceiling_m"] <= lim["altitude_floor_m"]:
        raise BridgeConfigError(
            f"limits.altitude_ceiling_m: must be > altitude_floor_m"
            f" (got {lim['altitude_ceiling_m']!r} <= {lim['altitude_floor_m']!r})"
        )
    sil, pre = data["silence"], data["preflight"]
    standin = None
    if "standin" in data:
        s = data["standin"]
        if data["interface"] not in ("mavros", "crazyswarm2"):
            raise BridgeConfigError(
                "standin: there are stand-ins for mavros and crazyswarm2"
                f" (got {data['interface']!r})"
            )
        standin = Standin(
            time_constant_s=s["time_constant_s"],
            latency_s=s["latency_s"],
            noise_m=s["noise_m"],
            rate_hz=s["rate_hz"],
            seed=int(s["seed"]),
            silent_after_s=s.get("silent_after_s"),
            frame=s.get("frame", odo["frame"]),
            body=s.get("body", odo["body"]),
            stamp_lag_s=s["stamp_lag_s"],
            position=tuple(s.get("position", initial_position)),
        )
    return BridgeConfig(
        uav=uav,
        interface=data["interface"],
        namespace=namespace,
        odometry=OdometryIn(
            topic=_topic(namespace, odo_topic),
            message=odo_message,
            frame=odo["frame"],
            body=odo["body"],
            twist=odo.get("twist", preset["odometry"]["twist"]),
            frame_id=odo.get("frame_id"),
            rate_hz=odo["rate_hz"],
            timeout_s=odo.get("timeout_s", lease_s),
        ),
        setpoint=SetpointOut(
            kind=kind,
            topic=_topic(namespace, sp_topic),
            message=sp_message,
            frame=sp.get("frame", odo["frame"]),
            body=sp["body"],
            frame_id=sp["frame_id"],
            rate_hz=sp["rate_hz"],
            position_gain=sp["position_gain"],
            velocity_gain=sp["velocity_gain"],
            yaw_gain=sp["yaw_gain"],
            response_time_s=sp["response_time_s"],
            hover_thrust=sp["hover_thrust"],
            max_thrust=sp["max_thrust"],
        ),
        limits=Limits(
            max_speed_m_s=lim["max_speed_m_s"],
            max_climb_m_s=lim["max_climb_m_s"],
            max_tilt_rad=math.radians(lim["max_tilt_deg"]),
            fence_min=tuple(fence["min"]),
            fence_max=tuple(fence["max"]),
            altitude_floor_m=lim["altitude_floor_m"],
            altitude_ceiling_m=lim["altitude_ceiling_m"],
        ),
        silence=Silence(
            stack_timeout_s=sil.get("stack_timeout_s", lease_s),
            hold_s=sil["hold_s"],
            land_speed_m_s=sil["land_speed_m_s"],
        ),
        preflight=Preflight(
            timeout_s=pre["timeout_s"],
            window_s=pre["window_s"],
            max_age_s=pre["max_age_s"],
            position_tolerance_m=pre["position_tolerance_m"],
            max_tilt_rad=math.radians(pre["max_tilt_deg"]),
        ),
        standin=standin,
    )


__all__ = [
    "BODY_FRAMES",
    "WORLD_FRAMES",
    "BridgeConfig",
    "BridgeConfigError",
    "bridge_config",
]
