"""DroneAdapterNode: one bridged UAV, between the stack and the drone's driver (rclpy glue around
:class:`~drone_bridge.adapter.DroneAdapter`).

Reads the drone's odometry (``bridge.odometry.topic``, its type and frames) and republishes it as
the stack's ``/uavN/odom`` (world ENU, ``uavN/base_link`` FLU, the drone's stamp), so formation
nodes, planner and recorder cannot tell a bridged UAV from a simulated one. Reads
``/uavN/setpoint`` and drives the drone's setpoint topic at ``bridge.setpoint.rate_hz`` from the
run's start. Mode changes are events (``bridge.following``, ``bridge.holding``,
``bridge.landing``, ``bridge.landed``) and ``/uavN/health``; a drone that falls silent is
declared lost (``uav.lost``), so the supervisor re-forms the team without it. Realtime only.
Rejected input (malformed, non-finite, out of range, another frame id) is counted.
"""

from __future__ import annotations

import numpy as np
from nav_msgs.msg import Odometry as OdometryMsg
from trajectory_msgs.msg import MultiDOFJointTrajectory

from drone_bridge.adapter import (
    FOLLOWING,
    HOLDING,
    LANDED,
    LANDING,
    DroneAdapter,
    SenderClock,
    StackSetpoint,
)
from drone_bridge.config import BridgeConfig
from drone_bridge.messages import command_to_msg, odometry_from_msg
from drone_bridge.velocity import VelocityEstimator
from swarm_interfaces import topics
from swarm_interfaces.bag import message_class
from swarm_interfaces.conversions import (
    MalformedMessageError,
    cdr_to_setpoint,
    health_to_cdr,
    odometry_to_cdr,
)
from swarm_interfaces.ros import SwarmNode, qos

HEALTH_PERIOD_S = 0.5
STARVED_FRACTION = 0.5
"""A drive timer later than this share of the odometry timeout: the node was starved of CPU."""
HEALTH_MODES = {FOLLOWING: "nominal", HOLDING: "holding", LANDING: "landing", LANDED: "landed"}


class DroneAdapterNode(SwarmNode):
    def __init__(self, config: BridgeConfig, gravity_m_s2: float = 9.81):
        super().__init__(f"{config.uav}_adapter", lockstep=False)
        self.config = config
        self.uav = config.uav
        self.adapter = DroneAdapter(config, gravity_m_s2)
        self.stack_clock = SenderClock()
        self.velocity = VelocityEstimator() if config.odometry.message == "pose" else None
        self.odom_pub = self.create_publisher(
            OdometryMsg, topics.odom(self.uav), qos(topics.STEP_QOS)
        )
        self.health_pub = self.create_publisher(
            message_class(topics.HEALTH_TYPE), topics.health(self.uav), qos(topics.EVENT_QOS)
        )
        self.drone_pub = self.create_publisher(
            message_class(config.setpoint_type),
            config.setpoint.topic,
            qos(topics.DRONE_SETPOINT_QOS),
        )
        self.create_subscription(
            message_class(config.odometry_type),
            config.odometry.topic,
            self.on_drone_odometry,
            qos(topics.DRONE_QOS),
        )
        self.create_subscription(
            MultiDOFJointTrajectory,
            topics.setpoint(self.uav),
            self.on_setpoint,
            qos(topics.LATEST_QOS),
            raw=True,
        )
        self.sent = 0
        self._last_drive_ns: int | None = None
        self.announce_ready()

    def _now_s(self) -> float:
        return self.now_ns() / 1e9

    def on_drone_odometry(self, msg) -> None:
        now = self._now_s()
        try:
            state = odometry_from_msg(msg, self.config.odometry, now)
        except MalformedMessageError as exc:
            self.reject(self.config.odometry.topic, str(exc))
            return
        if self.velocity is not None:
            state.velocity, state.body_rates = self.velocity.update(
                state.stamp_s, state.position, state.orientation
            )
        self.adapter.on_odometry(state)
        if not self.started or self.ended:
            return  # the stack's odometry is the run's (as a simulated UAV's)
        image = state.stack_odometry()
        self.odom_pub.publish(odometry_to_cdr(image, 0, self.uav, int(state.stamp_s * 1e9)))

    def on_setpoint(self, data: bytes) -> None:
        got = self.read_sample(
            topics.setpoint(self.uav), cdr_to_setpoint, data, check_frame=True, joint=self.uav
        )
        if got is None:
            return
        stamp_ns, sp = got
        now = self._now_s()
        self.adapter.on_setpoint(
            StackSetpoint(
                received_s=now,
                position=sp.position[0],
                velocity=sp.velocity[0],
                acceleration=sp.acceleration[0],
                yaw=float(sp.yaw[0]),
                yaw_rate=float(sp.yaw_rate[0]),
                made_s=self.stack_clock.made_s(stamp_ns / 1e9, now),
            )
        )

    def on_start(self) -> None:
        self.create_step_timer(1.0 / self.config.setpoint.rate_hz, self._drive)
        self.create_step_timer(HEALTH_PERIOD_S, self._health)

    def on_uav_lost(self, uav: str, stamp_ns: int) -> None:
        if uav == self.uav:
            self._publish_events(self.adapter.lose(self._now_s(), "lost"))

    def _drive(self) -> None:
        now_ns = self.now_ns()
        was_lost = self.adapter.lost
        # A timer that fires late means this process was not scheduled: the odometry it has not
        # read yet may be waiting behind it. Judge silence only on time it was awake for.
        late = self._last_drive_ns is not None and (
            now_ns - self._last_drive_ns > STARVED_FRACTION * self.config.odometry.timeout_s * 1e9
        )
        self._last_drive_ns = now_ns
        command, events = self.adapter.step(now_ns / 1e9, judge_silence=not late)
        self._publish_events(events)
        if self.adapter.lost and not was_lost and self.uav not in self.lost_uavs:
            self.lost_uavs.add(self.uav)
            self.publish_event(
                now_ns,
                topics.UAV_LOST,
                f"{self.uav} lost: no odometry from the drone on {self.config.odometry.topic}"
                f" for {self.config.odometry.timeout_s:g} s",
                level="error",
                uav=self.uav,
                process=self.get_name(),
            )
        if command is None:
            return
        drone = self.adapter.drone
        yaw = drone.yaw if drone is not None else 0.0
        self.drone_pub.publish(command_to_msg(command, self.config.setpoint, now_ns, yaw))
        self.sent += 1

    def _publish_events(self, events: list[dict]) -> None:
        level = {"bridge.holding": "warn", "bridge.landing": "warn", "bridge.landed": "warn"}
        for ev in events:
            self.publish_event(
                self.now_ns(),
                ev["kind"],
                ev["message"],
                level=level.get(ev["kind"]),
                **ev["values"],
            )

    def _health(self) -> None:
        mode = HEALTH_MODES.get(self.adapter.mode)
        if mode is None:
            return
        gamma = 1.0 if self.adapter.lost else 0.0
        self.health_pub.publish(
            health_to_cdr(self.now_ns(), self.uav, mode, gamma, np.zeros(4), [False] * 4)
        )

    def on_done(self, stamp_ns: int) -> None:
        self.counters["drone setpoints sent"] = self.sent
        super().on_done(stamp_ns)
