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

A restart (``--recover``): the fire model, the phases and the detections live only in this
node, so every ``CHECKPOINT_TICKS`` ticks it saves its state (station, supervisor, the path and
phase in force) to a file of the run's folder. In lockstep a restart loads the newest from a
second before the clock's step, re-runs the ticks since on the UAVs' odometry and fault history
(the base class's recovery: nothing published but that last second again, no events) and
publishes from the first tick the followers still need; the run is the one it would have been.
In realtime it goes on from the newest state at the wall clock's next tick (the ticks while it
was down are not run: the fire's front is a function of time, detections and alarms come at
the next tick).
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import numpy as np

from fire_gcs.ground_station import FireGroundStation
from ftcc_supervisor.node import REPEAT_NS, SUPERVISOR, SupervisedPlannerNode
from ftcc_supervisor.supervisor import FtccSupervisor
from swarm_interfaces import conversions as cv
from swarm_interfaces import topics
from swarm_interfaces.bag import message_class
from swarm_interfaces.ros import qos

SOURCE = "ground_station"
CHECKPOINT_TICKS = 5
"""Every this many planner ticks the ground station saves its state (``checkpoint_path``). A
restart loads the newest saved at least ``REPEAT_NS`` before the clock's latest step, re-runs
the ticks since from the odometry history the UAVs' writers keep (``topics.STEP_QOS``: 200
steps, 2 s at 100 Hz) and so publishes the last second again; with 5 ticks (0.5 s at 10 Hz)
that state is 1-1.5 s old."""
CHECKPOINTS_KEPT = 4
"""Saved states kept (2 s at 0.5 s each): the one a restart needs is among them."""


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
    """``(topic, message)`` pairs of one ground-station tick, in publishing order: the
    messages of every tick (formation, markers, front, detections) as their CDR bytes, the
    leader's path and the phase as message objects.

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
            cv.plan_to_cdr(formation, stamp_ns, uavs, leader_path_stamp_ns),
        )
    )
    publish_front = front is not None and tick % topics.FRONT_PERIOD_TICKS == 0
    if publish_front:
        out.append((topics.FIRE_FRONT, cv.polygon_to_cdr(front, stamp_ns)))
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
        out.append((topics.FIRE_DETECTIONS, cv.detections_to_cdr(stamp_ns, rows)))
    if phase is not None:
        from std_msgs.msg import String

        out.append((topics.FIRE_PHASE, String(data=phase)))
    out.append(
        (
            topics.MARKERS,
            cv.markers_to_cdr(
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
        recover: bool = False,
        checkpoint_path: Path | None = None,
    ):
        super().__init__(
            SOURCE,
            uavs,
            supervisor,
            control_period_ns,
            plan_period_steps,
            lockstep=lockstep,
            recover=recover,
        )
        self.station = station
        self.path_version: int | None = None
        self.path_stamp_ns = cv.NO_LEADER_PATH
        self.phase: str | None = None
        self.checkpoint_path = checkpoint_path
        """Where the state goes every ``CHECKPOINT_TICKS`` ticks (None: nowhere), as
        ``<checkpoint_path>.<tick>``: files of the run's folder on the ground station's host,
        not a topic, so a pickle is loaded only from there, never from the network."""
        saved = self._checkpoints()
        if recover and not saved:
            raise RuntimeError(f"{SOURCE}: cannot recover: no saved state {checkpoint_path}.*")
        if recover and not lockstep:  # realtime: on from the newest state, at the wall's tick
            self.next_tick = max(saved)
            self._load(saved[self.next_tick])
        elif not recover and checkpoint_path is not None:
            self._save_checkpoint(0)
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

    # -- state across a restart -----------------------------------------------------------------
    _STATE = ("station", "supervisor", "path_version", "path_stamp_ns", "phase")

    def _checkpoints(self) -> dict[int, Path]:
        """The saved states, by the tick they come before."""
        if self.checkpoint_path is None:
            return {}
        found = self.checkpoint_path.parent.glob(self.checkpoint_path.name + ".*")
        return {int(p.suffix[1:]): p for p in found if p.suffix[1:].isdigit()}

    def _save_checkpoint(self, next_tick: int) -> None:
        """The state before tick ``next_tick``, written whole or not at all (a rename); the
        oldest beyond ``CHECKPOINTS_KEPT`` removed."""
        state = {k: getattr(self, k) for k in self._STATE}
        path = self.checkpoint_path.with_name(f"{self.checkpoint_path.name}.{next_tick}")
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_bytes(pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL))
        os.replace(tmp, path)
        saved = self._checkpoints()
        for tick in sorted(saved)[:-CHECKPOINTS_KEPT]:
            saved[tick].unlink(missing_ok=True)

    def recovery_start_tick(self, first_heard: int) -> int:
        """The newest saved state from at least ``REPEAT_NS`` before the clock's step (the
        oldest the odometry history covers, if none is that old), loaded."""
        saved = {t: p for t, p in self._checkpoints().items() if t >= first_heard}
        if not saved:
            raise RuntimeError(
                f"{SOURCE}: cannot recover: no saved state from tick {first_heard} on, the"
                " oldest the odometry history reaches back to"
            )
        bound = (self._clock_ns - self.period_ns - REPEAT_NS) // self.tick_ns
        early = [t for t in saved if t <= bound]
        tick = max(early) if early else min(saved)
        self._load(saved[tick])
        return tick

    def _load(self, path: Path) -> None:
        state = pickle.loads(path.read_bytes())
        for key in self._STATE:
            setattr(self, key, state[key])

    def close(self) -> None:
        """At the end of the run the saved states are of no more use."""
        for path in self._checkpoints().values():
            path.unlink(missing_ok=True)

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
        # A restart catching up on ticks its predecessor published runs them for its state
        # alone, and publishes again what the last second of them did (a reader such as the
        # recorder may have missed it), events aside.
        if self.replaying and not self.repeating:
            return
        if not self.replaying:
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
        if (
            self.checkpoint_path is not None
            and not self.replaying
            and (self.next_tick + 1) % CHECKPOINT_TICKS == 0
        ):
            self._save_checkpoint(self.next_tick + 1)
