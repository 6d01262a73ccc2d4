"""FormationNode: one follower's formation controller (eq 14-16 + 8) as a ROS 2 node.

Reads every UAV's odometry (its parents' for the formation, all of them for the separation
safety layer) and ``/swarm/formation`` (the plan in force, stamped with its planner tick and
versioned); publishes the follower's ``/uavN/setpoint``.

Lockstep: the odometry of every UAV comes in one ``/swarm/state`` message a step (gathered by
the clock; a lost UAV's row is absent and its last known sample stands in). The setpoint of
step k is computed once the state stamped k is in and, at the first step after a planner tick j
(k = j + 1), the plan stamped j (and, in fire missions, the leader path it names); step 0 uses
the mission's initial formation. Realtime: each UAV's ``/uavN/odom``; computed on every own
odometry sample with the latest odometry of the others (each moved on to the own
sample's time by its velocity, :meth:`FormationController.compute` ``sample_stamps``) and the
latest plan.

Realtime, a follower that hears nothing from one of the UAVs it follows (its parents in the
formation in force) for ``leader_timeout_s`` (the mission's ``reliability.lease_s``) holds where it
is (a hover setpoint at that point, its heading kept) and reports it (``formation.leader_silent``);
when the parent is heard again it flies its formation slot again (``formation.leader_heard``).
Lockstep has no such wait: a step waits for every sample. A realtime run can lose or delay
what it hears from one UAV on purpose (:mod:`swarm_interfaces.impairment`, ``SWARM_IMPAIR``).

Every follower keeps the leader's reference too (:class:`~quad_controller.leader.PlannedLeader`,
following the same plans and paths as the ReferenceNode): when a plan names this follower the
team's leader (its predecessor was lost, section 4.4) it takes the reference over from where it
is and publishes the leader's setpoint from then on.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from nav_msgs.msg import Odometry as OdometryMsg
from nav_msgs.msg import Path
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import MultiDOFJointTrajectory

from formation_controller.formation import FormationController, FormationGains
from formation_controller.graph import Formation, GraphError, planned_formation
from quad_controller.leader import PlannedLeader
from quad_controller.references import Reference
from swarm_interfaces import topics
from swarm_interfaces.conversions import (
    MalformedMessageError,
    cdr_to_odometry,
    cdr_to_swarm_state,
    msg_to_formation,
    ns_to_s,
    setpoint_to_cdr,
)
from swarm_interfaces.impairment import ImpairedLink, impairment_from_env
from swarm_interfaces.ros import SwarmNode, qos
from swarm_interfaces.state import Odometry, Setpoint, SwarmState

LATE_DELIVERY_PERIOD_S = 0.002
"""How often delayed messages of an impaired link are looked at [s] (their delay's resolution)."""


def stack_odometry(samples: list[Odometry], stamp: float) -> Odometry:
    return Odometry(
        stamp,
        np.concatenate([s.position for s in samples]),
        np.concatenate([s.orientation for s in samples]),
        np.concatenate([s.linear_velocity for s in samples]),
        np.concatenate([s.angular_velocity for s in samples]),
    )


class FormationNode(SwarmNode):
    def __init__(
        self,
        uavs: list[str],
        follower: int,
        initial_positions: np.ndarray,
        initial_formation: Formation,
        gains: FormationGains,
        control_period_ns: int,
        plan_period_steps: int,
        *,
        lockstep: bool = True,
        reference: Reference | None = None,
        planned_paths: bool = False,
        leader_timeout_s: float = 0.5,
    ):
        super().__init__(f"{uavs[follower]}_formation", lockstep=lockstep)
        self.leader_timeout_ns = int(round(leader_timeout_s * 1e9))
        self.heard_ns: dict[int, int] = {}
        """Stamp of the latest odometry of each UAV [ns] (realtime silence watch)."""
        self.holding: tuple[np.ndarray, float, list[str]] | None = None
        """While a parent is silent: the hold point [m], heading [rad] and the silent UAVs."""
        self.planned = PlannedLeader(reference, retime=not planned_paths) if reference else None
        self.leading = False
        self.uavs = list(uavs)
        self.follower = follower
        self.uav = uavs[follower]
        self.period_ns = int(control_period_ns)
        self.plan_period = int(plan_period_steps)
        self.initial_formation = initial_formation
        self.core = FormationController([follower], initial_positions, gains, self.period_ns / 1e9)
        self.states: dict[int, SwarmState] = {}
        """Lockstep: step stamp [ns] -> the ``/swarm/state`` of the step."""
        self.known = Odometry.at_rest(0.0, initial_positions)
        """Lockstep: every UAV's latest sample (a lost UAV's row: where it was last known)."""
        self.latest: dict[int, Odometry] = {}
        self.plans: dict[int, tuple[Formation, int]] = {}
        """Planner tick stamp -> (formation, stamp of the leader path it names)."""
        self.latest_plan: tuple[Formation, int] | None = None
        self.next_step = 0
        self.lost: set[int] = set()
        """UAVs declared lost: steps go on with their last known odometry (where they were
        when they were lost) until the supervisor's next plan leaves them out."""
        self.last_known: dict[int, Odometry] = {
            i: Odometry.at_rest(0.0, p) for i, p in enumerate(np.asarray(initial_positions))
        }
        step = qos(topics.STEP_QOS)
        self.pub = self.create_publisher(MultiDOFJointTrajectory, topics.setpoint(self.uav), step)
        inputs = step if lockstep else qos(topics.LATEST_QOS)
        impairment = None if lockstep else impairment_from_env()
        self.impaired: tuple[int, ImpairedLink] | None = None
        """The UAV whose odometry this node hears impaired, and the link that decides how."""
        if impairment is not None and impairment.uav in self.uavs and impairment.uav != self.uav:
            self.impaired = (self.uavs.index(impairment.uav), ImpairedLink(impairment, self.uav))
            self._late: deque[tuple[int, bytes]] = deque()
            self.create_timer(LATE_DELIVERY_PERIOD_S, self._deliver_late)
        if lockstep:
            self.subscribe_raw(Float64MultiArray, topics.SWARM_STATE, self.on_state, step)
        for i, name in enumerate([] if lockstep else self.uavs):
            impaired = self.impaired is not None and self.impaired[0] == i
            self.subscribe_raw(
                OdometryMsg,
                topics.odom(name),
                (lambda data, i=i: self._receive_impaired(i, data))
                if impaired
                else (lambda data, i=i: self.on_odom(i, data)),
                inputs,
            )
        self.create_subscription(
            Float64MultiArray, topics.FORMATION, self.on_plan, qos(topics.PLAN_QOS)
        )
        if planned_paths and self.planned is not None:
            self.create_subscription(Path, topics.LEADER_PATH, self.on_path, qos(topics.PLAN_QOS))
        self.announce_ready()

    def warm_up(self) -> None:
        self.core.warm_up(self.initial_formation)

    def on_state(self, data: bytes) -> None:
        """Lockstep: every UAV's odometry of one step."""
        got = self.read_step_sample(
            topics.SWARM_STATE, cdr_to_swarm_state, data, self.period_ns, self.next_step, self.uavs
        )
        if got is None:
            return
        stamp, state = got
        self.states[stamp] = state
        self._advance()

    def on_odom(self, index: int, data: bytes) -> None:
        """Realtime: one UAV's odometry."""
        topic = topics.odom(self.uavs[index])
        got = self.read_sample(topic, cdr_to_odometry, data, self.uavs[index])
        if got is None:
            return
        stamp, odom = got
        self.last_known[index] = odom
        self.latest[index] = odom
        self.heard_ns[index] = stamp
        if index == self.follower and len(self.latest) == len(self.uavs):
            if self._hold_while_parents_silent(stamp, odom):
                return
            plan = self.latest_plan
            if plan is not None and self.planned and not self.planned.has_path(plan[1]):
                plan = None  # its path has not arrived yet
            if plan is not None:
                self.latest_plan = None
            elif self.core.formation is None:
                plan = (self.initial_formation, -1)
            samples = [self.latest[i] for i in range(len(self.uavs))]
            # each UAV's latest sample is its own (finite differences between samples)
            stamps = np.array([sample.stamp for sample in samples])
            self._publish(stamp, stack_odometry(samples, ns_to_s(stamp)), plan, stamps)

    def _receive_impaired(self, index: int, data: bytes) -> None:
        now = self.now_ns()
        delay_s = self.impaired[1].admit((now - (self.start_wall_ns or now)) / 1e9)
        if delay_s is None:
            self.counters["impairment dropped"] += 1
        elif delay_s == 0.0:
            self.on_odom(index, data)
        else:
            self._late.append((now + int(delay_s * 1e9), data))

    def _deliver_late(self) -> None:
        now = self.now_ns()
        while self._late and self._late[0][0] <= now:
            _, data = self._late.popleft()
            self.counters["impairment delayed"] += 1
            self.on_odom(self.impaired[0], data)

    def on_plan(self, msg: Float64MultiArray) -> None:
        try:
            got = msg_to_formation(msg)
            formation = planned_formation(got, self.uavs)
        except (MalformedMessageError, GraphError) as exc:
            self.reject(topics.FORMATION, str(exc))
            return
        plan = (formation, got.leader_path_stamp_ns)
        if self.lockstep:
            if got.stamp_ns < (self.next_step - 1) * self.period_ns:
                return  # a restarted planner repeating a plan this node has used
            self.plans[got.stamp_ns] = plan
            self._advance()
        else:
            self.latest_plan = plan

    def on_path(self, msg: Path) -> None:
        path = self.read_leader_path(msg)
        if path is None:
            return
        self.planned.add_path(*path)
        if self.lockstep:
            self._advance()

    def on_uav_lost(self, uav: str, stamp_ns: int) -> None:
        if uav not in self.uavs or self.uavs.index(uav) == self.follower:
            return
        index = self.uavs.index(uav)
        self.lost.add(index)
        if not self.lockstep:  # (in lockstep the clock's /swarm/state leaves its row out)
            self.latest.setdefault(index, self.last_known[index])

    def _advance(self) -> None:
        while True:
            k = self.next_step
            stamp = k * self.period_ns
            state = self.states.get(stamp)
            if state is None:
                return
            plan = None
            if k == 0:
                plan = (self.initial_formation, -1)
            elif (k - 1) % self.plan_period == 0:
                tick = (k - 1) * self.period_ns
                if tick not in self.plans:
                    return
                if self.planned is not None and not self.planned.has_path(self.plans[tick][1]):
                    return
                plan = self.plans.pop(tick)
            del self.states[stamp]
            self.known = odom = self._with_last_known(state)
            self._publish(stamp, odom, plan)
            self.next_step += 1

    def _with_last_known(self, state: SwarmState) -> Odometry:
        """The state's odometry, each absent row (a lost UAV) where it was last known."""
        odom = state.odometry
        if state.present.all():
            return odom
        here = state.present[:, None]
        known = self.known
        return Odometry(
            odom.stamp,
            np.where(here, odom.position, known.position),
            np.where(here, odom.orientation, known.orientation),
            np.where(here, odom.linear_velocity, known.linear_velocity),
            np.where(here, odom.angular_velocity, known.angular_velocity),
        )

    def _hold_while_parents_silent(self, stamp_ns: int, own: Odometry) -> bool:
        """Realtime: hold and report while a parent is silent (see the module docstring);
        True when this sample was answered with the hold."""
        formation = self.core.formation
        if self.leading or formation is None:
            return False
        silent = [
            p
            for p in formation.parents(self.follower)
            if p not in self.lost
            and stamp_ns - self.heard_ns.get(p, stamp_ns) > self.leader_timeout_ns
        ]
        names = [self.uavs[p] for p in silent]
        if not silent:
            if self.holding is not None:
                # A parent declared lost meanwhile is not "heard": the formation goes on from
                # where it was last known until the next plan (``on_uav_lost``).
                heard = [n for n in self.holding[2] if self.uavs.index(n) not in self.lost]
                if heard:
                    self.publish_event(
                        stamp_ns,
                        "formation.leader_heard",
                        f"{self.uav}: odometry from {', '.join(heard)} again: back in formation",
                        uav=self.uav,
                    )
                self.holding = None
            return False
        if self.holding is None:
            age_s = max(stamp_ns - self.heard_ns[p] for p in silent) / 1e9
            point = own.position[0].copy()
            self.holding = (point, float(own.euler()[0, 2]), names)
            self.counters["leader silent"] += 1
            self.publish_event(
                stamp_ns,
                "formation.leader_silent",
                f"{self.uav}: no odometry from {', '.join(names)} for {age_s:.2f} s: holding at "
                f"({point[0]:.2f}, {point[1]:.2f}, {point[2]:.2f})",
                level="warn",
                uav=self.uav,
                silent=",".join(names),
                x=float(point[0]),
                y=float(point[1]),
                z=float(point[2]),
            )
        point, yaw, _ = self.holding
        sp = Setpoint.hold(ns_to_s(stamp_ns), point[None], yaw)
        self.pub.publish(setpoint_to_cdr(sp, 0, self.uav, stamp_ns))
        return True

    def _publish(
        self, stamp_ns: int, odom: Odometry, plan: tuple | None, stamps: np.ndarray | None = None
    ) -> None:
        """The setpoint of ``stamp_ns`` from every UAV's odometry (``stamps``: each row's own
        sample time [s], realtime)."""
        t = ns_to_s(stamp_ns)
        # The leader's reference runs on mission time (realtime: since the run's start).
        t_ref = t if self.lockstep else (stamp_ns - (self.start_wall_ns or stamp_ns)) / 1e9
        if plan is not None:
            formation, path_stamp = plan
            if self.planned is not None and (stamp_ns > 0 or not self.lockstep):
                take_over = None
                if formation.leader == self.follower and not self.leading:
                    self.leading = True
                    m = self.follower
                    take_over = (odom.position[m], odom.world_velocity()[m])
                self.planned.apply(path_stamp, formation.speed_factor, t_ref, take_over)
            self.core.set_formation(formation, t, odom, stamps)
        sp = self.core.compute(t, odom, stamps)
        if self.leading:
            sp = self.planned.setpoint(t_ref)
        self.pub.publish(setpoint_to_cdr(sp, 0, self.uav, stamp_ns))
