"""GroundStationNode: the fire mission's ground station (:class:`FireGroundStation`) as a node.

Subscribes every ``/uavN/odom`` and ``/uavN/fault``; once per planner tick j (every
``plan_period_steps`` control steps) it runs the FTCC supervisor and the ground station on the
odometry and fault factors stamped j (:class:`~ftcc_supervisor.node.SupervisedPlannerNode`) and
publishes, stamped j:

* ``/swarm/formation`` — the formation in force (adapted to faults) and the stamp of the leader
  path that goes with it (every tick, changed or not, so formation nodes and the leader know
  they hold the plan);
* ``/swarm/leader_path`` — the leader's timed path (nav_msgs/Path) when it changed;
* ``/fire/front`` (every ``FRONT_PERIOD_TICKS`` ticks), ``/fire/detections`` (ticks with
  detections), ``/fire/phase`` (on change), ``/swarm/markers`` (every tick) and the phase,
  alarm and plan events on ``/swarm/events``.

:func:`tick_messages` is the one definition of what a tick publishes; the in-process simulator's
bag writer uses it too, so both bags hold the same messages.
"""

from __future__ import annotations

import numpy as np

from fire_gcs.ground_station import FireGroundStation
from ftcc_supervisor.node import SUPERVISOR, SupervisedPlannerNode
from ftcc_supervisor.supervisor import FtccSupervisor
from swarm_interfaces import conversions as cv
from swarm_interfaces import topics
from swarm_interfaces.bag import message_class
from swarm_interfaces.ros import qos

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
            cv.plan_to_msg(formation, stamp_ns, uavs, leader_path_stamp_ns),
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


class GroundStationNode(SupervisedPlannerNode):
    def __init__(
        self,
        uavs: list[str],
        station: FireGroundStation,
        supervisor: FtccSupervisor,
        control_period_ns: int,
        plan_period_steps: int,
        *,
        lockstep: bool = True,
    ):
        super().__init__(
            SOURCE, uavs, supervisor, control_period_ns, plan_period_steps, lockstep=lockstep
        )
        self.station = station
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
        self.announce_ready()

    def warm_up(self) -> None:
        from fire_gcs import kernels
        from swarm_interfaces import kernels as conversions

        kernels.warm_up()
        conversions.warm_up()  # a leader path of more than 32 points (path_to_msg)

    def plan_tick(self, stamp_ns, t, positions, yaws, fault_factors, offset_ns=0) -> None:
        sup = self.supervisor
        team = sup.update_team(t, fault_factors, self.station.formation)
        out = self.station.tick(t, positions, sup.leader, sup.active, sup.speed_factor)
        formation, reform = sup.adapt(t, out.formation, positions, yaws)
        path = None
        if out.path_version != self.path_version:
            self.path_version = out.path_version
            self.path_stamp_ns = stamp_ns
            path = (out.path_times, out.path_points)
        phase = self.station.phase if self.station.phase != self.phase else None
        self.phase = self.station.phase
        self.publish_events(stamp_ns, team, SUPERVISOR)
        self.publish_events(stamp_ns, out.events, None)
        self.publish_events(stamp_ns, reform, SUPERVISOR)
        for topic, msg in tick_messages(
            self.next_tick,
            stamp_ns,
            self.uavs,
            positions,
            formation,
            path,
            self.path_stamp_ns,
            out.front,
            out.detections,
            phase,
            offset_ns,
        ):
            self.pubs[topic].publish(msg)
