"""GroundStationNode: the fire mission's ground station (:class:`FireGroundStation`) as a node.

Subscribes every ``/uavN/odom``; once per planner tick j (every ``plan_period_steps`` control
steps) it runs the ground station on the odometry stamped j and publishes, stamped j:

* ``/swarm/formation`` — the formation in force and the stamp of the leader path that goes with
  it (every tick, changed or not, so formation nodes and the leader know they hold the plan);
* ``/swarm/leader_path`` — the leader's timed path (nav_msgs/Path) when it changed;
* ``/fire/front`` (every ``FRONT_PERIOD_TICKS`` ticks), ``/fire/detections`` (ticks with
  detections), ``/fire/phase`` (on change), ``/swarm/markers`` (every tick) and the phase,
  alarm and plan events on ``/swarm/events``.

Lockstep: tick j runs once the odometry of every UAV stamped j is in. Realtime: a timer at the
planner rate ticks with the latest odometry of each UAV, at the time since the run's start.
:func:`tick_messages` is the one definition of what a tick publishes; the in-process simulator's
bag writer uses it too, so both bags hold the same messages.
"""

from __future__ import annotations

import numpy as np
from nav_msgs.msg import Odometry as OdometryMsg
from rclpy.serialization import deserialize_message

from fire_gcs.ground_station import FireGroundStation
from swarm_interfaces import conversions as cv
from swarm_interfaces import topics
from swarm_interfaces.bag import message_class
from swarm_interfaces.ros import SwarmNode, cdr_header_stamp_ns, qos

SOURCE = "ground_station"


def tick_messages(
    tick: int,
    stamp_ns: int,
    uavs: list[str],
    positions: np.ndarray,
    formation,
    path: tuple | None,
    leader_path_stamp_ns: int,
    front: np.ndarray | None,
    detections: list,
    phase: str | None,
    time_offset_ns: int = 0,
) -> list[tuple[str, object]]:
    """``(topic, message)`` pairs of one ground-station tick, in publishing order.

    ``path`` is ``(times, points)`` when the leader's path changed at this tick (its message is
    stamped ``stamp_ns`` and ``leader_path_stamp_ns`` must then equal it); ``phase`` is the
    phase name when it changed; detections are :class:`~fire_gcs.detection.Detection`.
    """
    out = []
    if path is not None:
        out.append((topics.LEADER_PATH, cv.path_to_msg(*path, stamp_ns, time_offset_ns)))
    out.append(
        (
            topics.FORMATION,
            cv.formation_to_msg(
                formation.graph,
                formation.slots,
                formation.version,
                stamp_ns,
                uavs,
                leader_path_stamp_ns,
            ),
        )
    )
    publish_front = front is not None and tick % topics.FRONT_PERIOD_TICKS == 0
    if publish_front:
        out.append((topics.FIRE_FRONT, cv.polygon_msg(front, stamp_ns)))
    if detections:
        rows = [
            {
                "uav": uavs[d.uav],
                "x": d.position[0],
                "y": d.position[1],
                "genuine": d.genuine,
                "message": f"{uavs[d.uav]} sees fire",
            }
            for d in detections
        ]
        out.append((topics.FIRE_DETECTIONS, cv.detections_msg(stamp_ns, rows)))
    if phase is not None:
        from std_msgs.msg import String

        out.append((topics.FIRE_PHASE, String(data=phase)))
    out.append(
        (
            topics.MARKERS,
            cv.markers_msg(
                stamp_ns,
                uavs,
                positions,
                formation.graph,
                front if publish_front else None,
                None if path is None else path[1],
            ),
        )
    )
    return out


class GroundStationNode(SwarmNode):
    def __init__(
        self,
        uavs: list[str],
        station: FireGroundStation,
        control_period_ns: int,
        plan_period_steps: int,
        *,
        lockstep: bool = True,
    ):
        super().__init__(SOURCE, lockstep=lockstep)
        self.uavs = list(uavs)
        self.station = station
        self.period_ns = int(control_period_ns)
        self.plan_period = int(plan_period_steps)
        self.tick_ns = self.period_ns * self.plan_period
        self.next_tick = 0
        self.odom: dict[int, dict[int, np.ndarray]] = {}
        self.latest: dict[int, np.ndarray] = {}
        self.path_version: int | None = None
        self.path_stamp_ns = cv.NO_LEADER_PATH
        self.phase: str | None = None
        self.pubs = {}
        for spec in topics.mission_topics(self.uavs, formation=True, fire=True):
            if spec.name in (
                topics.FORMATION,
                topics.LEADER_PATH,
                topics.FIRE_FRONT,
                topics.FIRE_DETECTIONS,
                topics.FIRE_PHASE,
                topics.MARKERS,
            ):
                self.pubs[spec.name] = self.create_publisher(
                    message_class(spec.msg_type), spec.name, qos(spec.qos)
                )
        step = qos(topics.STEP_QOS)
        for i, name in enumerate(self.uavs):
            # Raw: in lockstep only the odometry of planner ticks (1 in plan_period_steps) is
            # deserialized.
            self.create_subscription(
                OdometryMsg,
                topics.odom(name),
                lambda data, i=i: self.on_odom(i, data),
                step,
                raw=True,
            )
        self.announce_ready()

    def on_odom(self, index: int, data: bytes) -> None:
        topic = topics.odom(self.uavs[index])
        stamp = cdr_header_stamp_ns(data)
        if stamp is None:
            self.reject(topic, "unreadable")
            return
        if self.lockstep:
            if stamp % self.period_ns:
                self.reject(topic, "off-grid stamp")
                return
            if stamp % self.tick_ns:
                return  # not a planner tick
            if stamp < self.next_tick * self.tick_ns:
                self.reject(topic, "stale stamp")
                return
        odom = cv.msg_to_odometry(deserialize_message(data, OdometryMsg))
        if not odom.is_finite().all():
            self.reject(topic, "non-finite")
            return
        position = odom.position[0]
        if not self.lockstep:
            self.latest[index] = position
            return
        self.odom.setdefault(stamp, {})[index] = position
        while True:
            stamp = self.next_tick * self.tick_ns
            samples = self.odom.get(stamp, {})
            if len(samples) < len(self.uavs):
                return
            del self.odom[stamp]
            self.tick(stamp, cv.ns_to_s(stamp), np.array([samples[i] for i in range(len(samples))]))

    def tick(self, stamp_ns: int, t: float, positions: np.ndarray, offset_ns: int = 0) -> None:
        out = self.station.tick(t, positions)
        path = None
        if out.path_version != self.path_version:
            self.path_version = out.path_version
            self.path_stamp_ns = stamp_ns
            path = (out.path_times, out.path_points)
        phase = self.station.phase if self.station.phase != self.phase else None
        self.phase = self.station.phase
        for event in out.events:
            values = {k: v for k, v in event.items() if k not in ("kind", "t_s", "message")}
            self.publish_event(stamp_ns, event["kind"], event.get("message", ""), **values)
        for topic, msg in tick_messages(
            self.next_tick,
            stamp_ns,
            self.uavs,
            positions,
            out.formation,
            path,
            self.path_stamp_ns,
            out.front,
            out.detections,
            phase,
            offset_ns,
        ):
            self.pubs[topic].publish(msg)
        self.next_tick += 1

    def on_start(self) -> None:
        if not self.lockstep:
            self.create_timer(self.tick_ns / 1e9, self._realtime_tick)

    def _realtime_tick(self) -> None:
        if len(self.latest) < len(self.uavs):
            return
        now = self.now_ns()
        start = self.start_wall_ns or now
        positions = np.array([self.latest[i] for i in range(len(self.uavs))])
        self.tick(now, (now - start) / 1e9, positions, offset_ns=start)
