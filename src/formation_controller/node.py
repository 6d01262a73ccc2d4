"""FormationNode: one follower's formation controller (eq 14-16 + 8) as a ROS 2 node.

Subscribes every UAV's ``/uavN/odom`` (its parents' for the formation, all of them for the
separation safety layer) and ``/swarm/formation`` (the plan in force, stamped with its planner
tick and versioned); publishes the follower's ``/uavN/setpoint``.

Lockstep: the setpoint of step k is computed once the odometry of every UAV stamped k is in and,
at the first step after a planner tick j (k = j + 1), the plan stamped j (and, in fire missions,
the leader path it names); step 0 uses the mission's initial formation. Realtime: computed on
every own odometry sample with the latest odometry of the others and the latest plan.

Every follower keeps the leader's reference too (:class:`~quad_controller.leader.PlannedLeader`,
following the same plans and paths as the ReferenceNode): when a plan names this follower the
team's leader (its predecessor was lost, section 4.4) it takes the reference over from where it
is and publishes the leader's setpoint from then on.
"""

from __future__ import annotations

import numpy as np
from nav_msgs.msg import Odometry as OdometryMsg
from nav_msgs.msg import Path
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import MultiDOFJointTrajectory

from formation_controller.formation import FormationController, FormationGains
from formation_controller.graph import Formation, GraphError
from quad_controller.leader import PlannedLeader
from quad_controller.references import Reference
from swarm_interfaces import topics
from swarm_interfaces.conversions import (
    MalformedMessageError,
    cdr_to_odometry,
    msg_to_formation,
    ns_to_s,
    setpoint_to_cdr,
)
from swarm_interfaces.ros import SwarmNode, qos
from swarm_interfaces.state import Odometry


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
    ):
        super().__init__(f"{uavs[follower]}_formation", lockstep=lockstep)
        self.planned = PlannedLeader(reference, retime=not planned_paths) if reference else None
        self.leading = False
        self.uavs = list(uavs)
        self.follower = follower
        self.uav = uavs[follower]
        self.period_ns = int(control_period_ns)
        self.plan_period = int(plan_period_steps)
        self.initial_formation = initial_formation
        self.core = FormationController([follower], initial_positions, gains, self.period_ns / 1e9)
        self.odom: dict[int, dict[int, Odometry]] = {}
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
        for i, name in enumerate(self.uavs):
            self.create_subscription(  # raw: read as CDR bytes (swarm_interfaces.cdr)
                OdometryMsg,
                topics.odom(name),
                lambda data, i=i: self.on_odom(i, data),
                inputs,
                raw=True,
            )
        self.create_subscription(
            Float64MultiArray, topics.FORMATION, self.on_plan, qos(topics.PLAN_QOS)
        )
        if planned_paths and self.planned is not None:
            self.create_subscription(Path, topics.LEADER_PATH, self.on_path, qos(topics.PLAN_QOS))
        self.announce_ready()

    def warm_up(self) -> None:
        self.core.warm_up(self.initial_formation)

    def on_odom(self, index: int, data: bytes) -> None:
        topic = topics.odom(self.uavs[index])
        got = self.read_sample(topic, cdr_to_odometry, data, self.uavs[index])
        if got is None:
            return
        stamp, odom = got
        self.last_known[index] = odom
        if self.lockstep:
            if stamp % self.period_ns or stamp < self.next_step * self.period_ns:
                self.reject(topic, "stale or off-grid stamp")
                return
            self.odom.setdefault(stamp, {})[index] = odom
            self._advance()
        else:
            self.latest[index] = odom
            if index == self.follower and len(self.latest) == len(self.uavs):
                plan = self.latest_plan
                if plan is not None and self.planned and not self.planned.has_path(plan[1]):
                    plan = None  # its path has not arrived yet
                if plan is not None:
                    self.latest_plan = None
                elif self.core.formation is None:
                    plan = (self.initial_formation, -1)
                self._publish(stamp, [self.latest[i] for i in range(len(self.uavs))], plan)

    def on_plan(self, msg: Float64MultiArray) -> None:
        try:
            got = msg_to_formation(msg)
            if got.uavs != self.uavs:
                raise MalformedMessageError(f"formation for UAVs {got.uavs}, not {self.uavs}")
            formation = Formation(
                graph=got.graph.astype(int),
                slots=got.slots,
                version=got.version,
                active=got.active,
                speed_factor=got.speed_factor,
            )
            formation.validate(self.uavs, min_separation=0.0)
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
        if self.lockstep:
            self._advance()
        else:
            self.latest.setdefault(index, self.last_known[index])

    def _advance(self) -> None:
        n = len(self.uavs)
        while True:
            k = self.next_step
            stamp = k * self.period_ns
            samples = self.odom.get(stamp, {})
            if any(i not in samples for i in range(n) if i not in self.lost):
                return
            for i in self.lost:
                samples.setdefault(i, self.last_known[i])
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
            self.odom.pop(stamp, None)
            self._publish(stamp, [samples[i] for i in range(n)], plan)
            self.next_step += 1

    def _publish(self, stamp_ns: int, samples: list[Odometry], plan: tuple | None) -> None:
        t = ns_to_s(stamp_ns)
        # The leader's reference runs on mission time (realtime: since the run's start).
        t_ref = t if self.lockstep else (stamp_ns - (self.start_wall_ns or stamp_ns)) / 1e9
        odom = stack_odometry(samples, t)
        if plan is not None:
            formation, path_stamp = plan
            if self.planned is not None and (stamp_ns > 0 or not self.lockstep):
                take_over = None
                if formation.leader == self.follower and not self.leading:
                    self.leading = True
                    m = self.follower
                    take_over = (odom.position[m], odom.world_velocity()[m])
                self.planned.apply(path_stamp, formation.speed_factor, t_ref, take_over)
            self.core.set_formation(formation, t, odom)
        sp = self.core.compute(t, odom)
        if self.leading:
            sp = self.planned.setpoint(t_ref)
        self.pub.publish(setpoint_to_cdr(sp, 0, self.uav, stamp_ns))
