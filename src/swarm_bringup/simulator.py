"""In-process simulator: the pure core objects of every node wired together with no ROS at all.

It evaluates, step by step, exactly the data flow of the ROS lockstep graph (clock -> dynamics ->
odometry -> reference/formation -> setpoint -> controller -> command -> dynamics), calling the same
core objects with the same values the messages would carry (:meth:`Setpoint.through_wire`), so a
lockstep ROS run reproduces it to float precision. Deterministic and fast: tests, benchmarks and
sweeps run on it. :func:`write_run_bag` turns its histories into a bag with the same topics and
types as a ROS run records.
"""

from __future__ import annotations

import copy
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from formation_controller.formation import FormationController
from formation_controller.graph import Formation
from quad_controller.leader import LeaderReference
from quad_dynamics.model import QuadrotorDynamics, initial_state
from swarm_bringup.mission import Mission
from swarm_interfaces.conversions import ns_to_s, path_through_wire
from swarm_interfaces.state import Odometry, Setpoint


@dataclass
class SimulationResult:
    """Time histories of one run; arrays are indexed ``[step, vehicle, ...]``."""

    mission: Mission
    time_ns: np.ndarray
    state: np.ndarray
    odom_position: np.ndarray
    odom_orientation: np.ndarray
    odom_linear_velocity: np.ndarray
    odom_angular_velocity: np.ndarray
    setpoint_position: np.ndarray
    setpoint_velocity: np.ndarray
    setpoint_acceleration: np.ndarray
    setpoint_yaw: np.ndarray
    setpoint_yaw_rate: np.ndarray
    cmd: np.ndarray
    fault_factor: np.ndarray | None = None
    """γ_j each UAV reports (eq 21) ``[step, vehicle]``."""
    gamma_estimate: np.ndarray | None = None
    """Each rotor's γ̂ ``[step, vehicle, rotor]`` and whether it is flagged (``flagged``)."""
    flagged: np.ndarray | None = None
    injected_gamma: np.ndarray | None = None
    """γ of each rotor the dynamics applies ``[step, vehicle, rotor]``."""
    modes: list = field(default_factory=list)
    """``(step, on-board mode per vehicle)`` whenever a mode changed."""
    wall_time_s: float = 0.0
    step_wall_s: dict[str, float] = field(default_factory=dict)
    """Wall time [s] the run spent in each part of a step: ``physics`` (dynamics, disturbances,
    faults), ``control`` (the on-board controllers with fault detection), ``formation`` (the
    leaders' references and the formation layer), ``planner`` (ground station or schedule, and
    the FTCC supervisor), ``recording`` (copying the step into the result)."""
    events: list[dict] = field(default_factory=list)
    formations: list = field(default_factory=list)
    plans: list = field(default_factory=list)
    """``(planner step, Plan)`` of every planner tick."""
    """``(planner step, Formation)`` of every plan the planner published."""

    @property
    def time_s(self) -> np.ndarray:
        return self.time_ns / 1e9

    @property
    def real_time_factor(self) -> float:
        return float(self.time_s[-1] / self.wall_time_s) if self.wall_time_s > 0 else float("inf")

    def mode_at(self, step: int) -> list[str]:
        """On-board mode of every vehicle at ``step``."""
        current = self.modes[0][1]
        for k, modes in self.modes:
            if k > step:
                break
            current = modes
        return current

    def odometry(self, step: int) -> Odometry:
        return Odometry(
            ns_to_s(int(self.time_ns[step])),
            self.odom_position[step],
            self.odom_orientation[step],
            self.odom_linear_velocity[step],
            self.odom_angular_velocity[step],
        )

    def setpoint(self, step: int) -> Setpoint:
        return Setpoint(
            ns_to_s(int(self.time_ns[step])),
            self.setpoint_position[step],
            self.setpoint_velocity[step],
            self.setpoint_acceleration[step],
            self.setpoint_yaw[step],
            self.setpoint_yaw_rate[step],
        )


@dataclass
class Plan:
    """What a planner tick publishes: the formation in force and, when it changed, the leader's
    new path ``(version, times, points)`` (times as they cross the wire); the tick's events,
    fire front, detections and phase (fire missions)."""

    formation: Formation | None
    path: tuple | None = None
    events: list = field(default_factory=list)
    front: np.ndarray | None = None
    detections: list = field(default_factory=list)
    phase: str | None = None


SUPERVISOR = "ftcc_supervisor"


def _sourced(events: list[dict], source: str) -> list[dict]:
    return [dict(e, source=source) for e in events]


class SchedulePlanner:
    """Formation missions: the mission's formation schedule, adapted to faults by the FTCC
    supervisor; the leader's reference is the mission's."""

    def __init__(self, mission: Mission):
        self.schedule = mission.formation_schedule()
        self.supervisor = mission.supervisor()
        self.initial_formation = self.schedule.initial
        self.initial_reference = mission.reference()

    def tick(self, t: float, odom: Odometry, fault_factor: np.ndarray) -> Plan:
        intended = self.schedule.at(t)
        events = self.supervisor.update_team(t, fault_factor, intended)
        formation, reform = self.supervisor.adapt(t, intended, odom.position, odom.euler()[:, 2])
        return Plan(formation, events=_sourced(events + reform, SUPERVISOR))


class FirePlanner:
    """The fire mission: the ground station decides formations and the leader's path; the FTCC
    supervisor adapts them to faults."""

    def __init__(self, mission: Mission):
        from fire_gcs.ground_station import FireGroundStation

        self.station = FireGroundStation(mission.fire_config(), mission.initial_positions())
        self.supervisor = mission.supervisor()
        self.initial_formation = self.station.formation
        self.initial_reference = mission.reference()
        self._path_version: int | None = None  # tick 0 publishes the initial path too

    def tick(self, t: float, odom: Odometry, fault_factor: np.ndarray) -> Plan:
        sup = self.supervisor
        events = _sourced(sup.update_team(t, fault_factor, self.station.formation), SUPERVISOR)
        out = self.station.tick(t, odom.position, sup.leader, sup.active, sup.speed_factor)
        formation, reform = sup.adapt(t, out.formation, odom.position, odom.euler()[:, 2])
        path = None
        if out.path_version != self._path_version:
            self._path_version = out.path_version
            path = (out.path_version, path_through_wire(out.path_times), out.path_points)
        events += _sourced(out.events, "ground_station") + _sourced(reform, SUPERVISOR)
        return Plan(formation, path, events, out.front, out.detections, self.station.phase)


def _rows_index(rows: list[int]) -> slice | np.ndarray:
    """``rows`` as an index of the vehicle axis: a slice when they are consecutive (the
    followers of every generated team), else an index array. Writing the 99 followers' rows of
    a 100-UAV team's setpoints took 32 µs of the 105 µs assembly through a list, 13 µs through
    an index array, 2 µs through a slice."""
    if rows and rows == list(range(rows[0], rows[-1] + 1)):
        return slice(rows[0], rows[-1] + 1)
    return np.asarray(rows, dtype=np.intp)


class Simulation:
    """One mission, all vehicles in one vectorised core (leading vehicle axis).

    Step k mirrors the lockstep graph: odometry k; the plan of planner tick
    ``M·floor((k-1)/M)`` applied (the planner publishes every M steps, effective one step
    later); leader setpoint from the reference, follower setpoints from the formation layer;
    commands; planner tick at k; disturbance sampled at t_k; dynamics k -> k+1.
    """

    def __init__(
        self, mission: Mission, vehicle_by_vehicle: bool = False, physics_threads: int | None = None
    ):
        """``vehicle_by_vehicle``: one single-vehicle core per UAV instead of one vectorised core
        per layer (:mod:`swarm_bringup.vehicle_by_vehicle`, the scalar reference path).
        ``physics_threads``: threads the vectorised physics may split a large team over (None:
        every core this process may run on; the numbers are the same for any count)."""
        self.mission = mission
        self.followers = mission.followers
        self._follower_rows = _rows_index(self.followers)
        self.planner_period_steps = mission.planner_period_steps
        airframes = mission.airframes()
        if vehicle_by_vehicle:
            from swarm_bringup import vehicle_by_vehicle as scalar

            self.dynamics = scalar.DynamicsByVehicle(mission)
            self.controller = scalar.ControllerByVehicle(mission)
        else:
            self.dynamics = QuadrotorDynamics(
                airframes,
                initial_state(mission.initial_positions(), mission.initial_yaws()),
                physics_rate_hz=mission.physics_rate_hz,
                physics_threads=(
                    len(os.sched_getaffinity(0)) if physics_threads is None else physics_threads
                ),
            )
            self.controller = mission.make_fault_tolerant_controller(list(range(len(airframes))))
        self.disturbances = mission.disturbances()
        self.faults = mission.faults()
        self.vehicles = list(range(len(airframes)))
        self.turbulence, self.odometry_noise = mission.noise_models(self.vehicles)
        self.planner = None
        if mission.has_fire:
            self.planner = FirePlanner(mission)
        elif mission.has_formation:
            self.planner = SchedulePlanner(mission)
        reference = (
            self.planner.initial_reference if self.planner is not None else mission.reference()
        )
        self.references = {0: LeaderReference(reference, retime=not mission.has_fire)}
        """Each UAV that has led: its reference as its own node keeps it (the first leader's
        ReferenceNode, a promoted follower's FormationNode)."""
        self.leader = 0
        self.formation = None
        if mission.has_formation and vehicle_by_vehicle:
            self.formation = scalar.FormationByVehicle(mission)
        elif mission.has_formation:
            self.formation = FormationController(
                mission.followers,
                mission.initial_positions(),
                mission.formation_gains(),
                mission.control_period_ns / 1e9,
            )
        self.path_version = 0
        """Version of the leader path flown (0: the reference the leader starts with)."""
        self.pending_plan: Plan | None = None
        self.formation_log: list[tuple[int, Formation]] = []
        self.plan_log: list[tuple[int, Plan]] = []
        self.planner_events = 0
        self.phase = ""
        """The mission phase of the latest ``phase.*`` event (progress display)."""

    def _lead(self, stamp: float, odometry: Odometry, plan: Plan | None) -> None:
        """Apply the plan in force to the leaders' references: a new path, the team's speed, a
        promoted leader taking over."""
        if plan is None:
            return
        if plan.path is not None:
            self._new_path(plan, stamp)
        if plan.formation is None:
            return
        leader = plan.formation.leader
        if leader != self.leader:
            ref = copy.deepcopy(self.references[self.leader])
            ref.take_over(stamp, odometry.position[leader], odometry.world_velocity()[leader])
            self.references[leader] = ref
            self.leader = leader
        for ref in self.references.values():
            ref.set_speed(plan.formation.speed_factor, stamp)

    def _new_path(self, plan: Plan, stamp: float) -> None:
        if plan.path[0] != self.path_version:
            self.path_version, times, points = plan.path
            for ref in self.references.values():
                ref.follow_path(times, points, stamp)

    def setpoints(self, step: int, stamp: float, odometry: Odometry) -> Setpoint:
        """Setpoints of every vehicle at ``stamp``: the leader samples its reference (the
        mission's, or the ground station's latest path), followers come from the formation
        layer; a UAV that led before keeps sampling its own reference (its node does)."""
        n = odometry.count
        plan = self.plan_in_force(step)
        self._lead(stamp, odometry, plan)
        zeros = np.zeros((n, 3))
        sp = Setpoint(stamp, zeros, zeros.copy(), zeros.copy(), np.zeros(n), np.zeros(n))
        if self.formation is not None:
            if step == 0:
                self.formation.set_formation(self.planner.initial_formation, stamp, odometry)
            elif plan is not None and plan.formation is not None:
                self.formation.set_formation(plan.formation, stamp, odometry)
            followers = self.formation.compute(stamp, odometry)
            rows = self._follower_rows
            sp.position[rows], sp.velocity[rows] = followers.position, followers.velocity
            sp.acceleration[rows] = followers.acceleration
            sp.yaw[rows], sp.yaw_rate[rows] = followers.yaw, followers.yaw_rate
        for i, ref in self.references.items():
            p, v, a, sp.yaw[i], sp.yaw_rate[i] = ref.sample_floats(stamp)
            sp.position[i], sp.velocity[i], sp.acceleration[i] = p, v, a
        return sp.through_wire()

    def plan_in_force(self, step: int) -> Plan | None:
        """The plan published at the last tick, applied at the step after it (else None)."""
        if step > 0 and (step - 1) % self.planner_period_steps == 0:
            return self.pending_plan
        return None

    def planner_tick(self, step: int, stamp: float, odom: Odometry) -> None:
        if self.planner is not None and step % self.planner_period_steps == 0:
            self.pending_plan = self.planner.tick(stamp, odom, self.controller.fault_factor)
            self.plan_log.append((step, self.pending_plan))
            self.planner_events += len(self.pending_plan.events)
            for e in self.pending_plan.events:
                if e["kind"].startswith("phase."):
                    self.phase = e["kind"][len("phase.") :]
            if self.pending_plan.formation is not None:
                self.formation_log.append((step, self.pending_plan.formation))

    def run(self, progress: Callable[[float, int, str], None] | None = None) -> SimulationResult:
        """Run the mission; ``progress(t [s], events so far, phase)`` is called 100 times."""
        mission = self.mission
        steps = mission.step_count
        period_ns = mission.control_period_ns
        dt = period_ns / 1e9
        n = self.dynamics.count
        shape = (steps + 1, n)
        res = SimulationResult(
            mission=mission,
            time_ns=np.arange(steps + 1, dtype=np.int64) * period_ns,
            state=np.empty(shape + (12,)),
            odom_position=np.empty(shape + (3,)),
            odom_orientation=np.empty(shape + (4,)),
            odom_linear_velocity=np.empty(shape + (3,)),
            odom_angular_velocity=np.empty(shape + (3,)),
            setpoint_position=np.empty(shape + (3,)),
            setpoint_velocity=np.empty(shape + (3,)),
            setpoint_acceleration=np.empty(shape + (3,)),
            setpoint_yaw=np.empty(shape),
            setpoint_yaw_rate=np.empty(shape),
            cmd=np.empty(shape + (4,)),
            fault_factor=np.zeros(shape),
            gamma_estimate=np.zeros(shape + (4,)),
            flagged=np.zeros(shape + (4,), dtype=bool),
            injected_gamma=np.zeros(shape + (4,)),
        )
        uavs = mission.uav_names
        onboard_events: list[dict] = []
        injected = np.zeros((n, 4))
        modes = list(self.controller.mode)
        res.modes.append((0, modes))
        started = time.perf_counter()
        report_every = max(1, steps // 100)
        clock = time.perf_counter
        spent = dict.fromkeys(("physics", "control", "formation", "planner", "recording"), 0.0)
        for k in range(steps + 1):
            t0 = clock()
            stamp = ns_to_s(int(res.time_ns[k]))
            res.state[k] = self.dynamics.state
            odom = self.dynamics.odometry(stamp)
            if self.odometry_noise is not None:
                odom = self.odometry_noise.apply(odom)
            t1 = clock()
            sp = self.setpoints(k, stamp, odom)
            t2 = clock()
            inputs = self.controller.compute(odom, sp)
            for t_ev, i, kind, message, values in self.controller.take_events():
                onboard_events.append(
                    _record(t_ev, f"{uavs[i]}_controller", kind, message, uav=uavs[i], **values)
                )
            if self.controller.mode != modes:
                modes = list(self.controller.mode)
                res.modes.append((k, modes))
            if np.count_nonzero(self.controller.fdd.faulty):  # else γ_j = 0 (starts zero)
                res.fault_factor[k] = self.controller.fault_factor
            res.gamma_estimate[k] = self.controller.fdd.gamma
            res.flagged[k] = self.controller.fdd.faulty
            t3 = clock()
            self.planner_tick(k, stamp, odom)
            t4 = clock()
            res.odom_position[k] = odom.position
            res.odom_orientation[k] = odom.orientation
            res.odom_linear_velocity[k] = odom.linear_velocity
            res.odom_angular_velocity[k] = odom.angular_velocity
            res.setpoint_position[k] = sp.position
            res.setpoint_velocity[k] = sp.velocity
            res.setpoint_acceleration[k] = sp.acceleration
            res.setpoint_yaw[k] = sp.yaw
            res.setpoint_yaw_rate[k] = sp.yaw_rate
            res.cmd[k] = inputs
            t5 = clock()
            if k < steps:
                force, torque = self.disturbances.at(stamp, self.vehicles)
                if self.turbulence is not None:
                    force = force + self.turbulence.step()
                self.dynamics.disturbance_force[:] = force
                self.dynamics.disturbance_torque[:] = torque
                gamma = self.faults.at(stamp, self.vehicles)
                # Most steps change no rotor: counting first costs 0.8 µs, a loop over an
                # empty np.nonzero 2.5 µs.
                changed = gamma != injected
                onsets = np.nonzero(changed) if np.count_nonzero(changed) else ((), ())
                for i, rotor in zip(*onsets, strict=True):
                    onboard_events.append(
                        _record(
                            stamp,
                            f"{uavs[i]}_dynamics",
                            "fault.injected",
                            f"rotor {rotor + 1} at gamma {gamma[i, rotor]:.2f}",
                            uav=uavs[i],
                            rotor=int(rotor + 1),
                            gamma=float(gamma[i, rotor]),
                        )
                    )
                injected = gamma
                self.dynamics.rotor_effectiveness_loss[:] = gamma
                res.injected_gamma[k] = gamma
                self.dynamics.step(inputs, dt)
            t6 = clock()
            spent["physics"] += (t1 - t0) + (t6 - t5)
            spent["formation"] += t2 - t1
            spent["control"] += t3 - t2
            spent["planner"] += t4 - t3
            spent["recording"] += t5 - t4
            if progress is not None and k % report_every == 0:
                progress(stamp, len(onboard_events) + self.planner_events, self.phase)
        res.wall_time_s = time.perf_counter() - started
        res.step_wall_s = spent
        res.formations = list(self.formation_log)
        res.plans = list(self.plan_log)
        gcs_events = [
            _record(
                e["t_s"],
                e["source"],
                e["kind"],
                e.get("message", ""),
                **{k: v for k, v in e.items() if k not in ("kind", "t_s", "message", "source")},
            )
            for _step, plan in self.plan_log
            for e in plan.events
        ]
        gcs_events = sorted(onboard_events + gcs_events, key=lambda e: e["stamp_ns"])
        res.events = [
            {"stamp_ns": 0, "kind": "run.start", "source": "simulator", "message": "started"},
            {
                "stamp_ns": int(res.time_ns[-1]),
                "kind": "run.done",
                "source": "simulator",
                "message": f"{steps} steps",
            },
        ]
        res.events[1:1] = gcs_events
        return res


def _record(t_s: float, source: str, kind: str, message: str, **values) -> dict:
    return {
        "stamp_ns": int(round(t_s * 1e9)),
        "kind": kind,
        "source": source,
        "message": message,
        "values": values,
    }


def simulate(
    mission: Mission,
    progress=None,
    vehicle_by_vehicle: bool = False,
    physics_threads: int | None = None,
) -> SimulationResult:
    """Run ``mission`` in process (see :class:`Simulation`)."""
    return Simulation(mission, vehicle_by_vehicle, physics_threads).run(progress)


def write_run_bag(result: SimulationResult, bag_dir: Path) -> Path:
    """Write the histories as a bag with the topics and types a ROS run records."""
    from swarm_interfaces import conversions as cv
    from swarm_interfaces import topics
    from swarm_interfaces.bag import BagWriter

    mission = result.mission
    uavs = mission.uav_names
    specs = topics.mission_topics(uavs, mission.has_formation, mission.has_fire)
    plans = {step: f for step, f in result.formations}
    fire_ticks = dict(result.plans) if mission.has_fire else {}
    tick_messages = None
    if fire_ticks:
        from fire_gcs.node import tick_messages
    path_stamp, phase = cv.NO_LEADER_PATH, None
    with BagWriter(
        bag_dir,
        custom_data={"mission": result.mission.name, "mode": "in-process"},
        metadata_records=result.mission.bag_records(),
    ) as bag:
        for spec in specs:
            bag.add_topic(spec.name, spec.msg_type, [spec.qos])
        for event in result.events[:1]:
            bag.write_message(topics.EVENTS, _event(event), event["stamp_ns"])
        # The per-step messages are built a block of steps at once, straight as CDR (cdr.py:
        # the bytes odometry_to_msg, setpoint_to_msg and wrench_to_msg serialize to).
        block = max(1, PER_STEP_BLOCK_BYTES // (1200 * len(uavs)))
        for k, t_ns in enumerate(result.time_ns.tolist()):
            if k % block == 0:
                step_topics, step_rows = _per_step_rows(result, slice(k, k + block))
            for topic, rows in zip(step_topics, step_rows, strict=True):
                bag.write(topic, rows[k % block].tobytes(), t_ns)
            if mission.has_formation and k % mission.planner_period_steps == 0:
                modes = result.mode_at(k)
                for i, uav in enumerate(uavs):
                    gamma, est = result.fault_factor[k, i], result.gamma_estimate[k, i]
                    bag.write(topics.fault(uav), cv.fault_to_cdr(t_ns, gamma, est), t_ns)
                    health = cv.health_to_cdr(t_ns, uav, modes[i], gamma, est, result.flagged[k, i])
                    bag.write(topics.health(uav), health, t_ns)
            if k in fire_ticks:
                plan = fire_ticks[k]
                if plan.path is not None:
                    path_stamp = t_ns
                messages = tick_messages(
                    k // mission.planner_period_steps,
                    t_ns,
                    uavs,
                    result.odom_position[k],
                    plan.formation,
                    None if plan.path is None else plan.path[1:],
                    path_stamp,
                    plan.front,
                    plan.detections,
                    plan.phase if plan.phase != phase else None,
                )
                phase = plan.phase
                for topic, msg in messages:
                    bag.write_message(topic, msg, t_ns)
            elif k in plans:
                f = plans[k]
                bag.write(topics.FORMATION, cv.plan_to_cdr(f, t_ns, uavs), t_ns)
        for event in result.events[1:]:
            bag.write_message(topics.EVENTS, _event(event), event["stamp_ns"])
    return bag_dir


PER_STEP_BLOCK_BYTES = 16 << 20
"""About how many bytes of per-step messages ``write_run_bag`` builds at once (a UAV's step
is about 1.2 kB: odometry, setpoint, command), so that a long run of a large team is not
held in memory twice."""


def _per_step_rows(result: SimulationResult, steps: slice) -> tuple[list[str], list[np.ndarray]]:
    """Every per-step topic of a run in the order a step writes them (``/clock``, then each
    UAV's odometry, setpoint and command), and the CDR bytes of its messages of ``steps``,
    ``(steps, size)``."""
    from swarm_interfaces import cdr, topics
    from swarm_interfaces.state import yaw_to_quaternion

    stamps = result.time_ns[steps]
    n = len(stamps)
    zeros3, zeros = np.zeros(3), np.zeros((n, 3))
    names = [topics.CLOCK]
    rows = [cdr.stamped_rows(cdr.clock_bytes(0), stamps)]
    yaw = result.setpoint_yaw[steps]
    yaw_q = yaw_to_quaternion(yaw.reshape(-1)).reshape(*yaw.shape, 4)
    for i, uav in enumerate(result.mission.uav_names):
        body = topics.base_link(uav)
        layout = cdr.odometry_layout(topics.WORLD_FRAME, body)
        at = [layout.offset + d for d in layout.doubles]  # pose (7), twist (6)
        template = cdr.odometry_bytes(
            0, topics.WORLD_FRAME, body, zeros3, (0.0,) * 4, zeros3, zeros3
        )
        pose = np.hstack([result.odom_position[steps, i], result.odom_orientation[steps, i]])
        twist = np.hstack(
            [result.odom_linear_velocity[steps, i], result.odom_angular_velocity[steps, i]]
        )
        names.append(topics.odom(uav))
        rows.append(cdr.stamped_rows(template, stamps, [(at[0], pose), (at[7], twist)]))
        layout = cdr.setpoint_layout(topics.WORLD_FRAME, uav)
        at = [layout.offset + d for d in layout.doubles]  # transform (7), velocity, acceleration
        template = cdr.setpoint_bytes(
            0, topics.WORLD_FRAME, uav, zeros3, (0.0,) * 4, zeros3, 0.0, zeros3
        )
        velocity = [
            result.setpoint_velocity[steps, i],
            zeros[:, :2],
            result.setpoint_yaw_rate[steps, i, None],
        ]
        slabs = [
            (at[0], np.hstack([result.setpoint_position[steps, i], yaw_q[:, i]])),
            (at[7], np.hstack(velocity)),  # linear, then angular (0, 0, yaw rate)
            (at[13], np.hstack([result.setpoint_acceleration[steps, i], zeros])),
        ]
        names.append(topics.setpoint(uav))
        rows.append(cdr.stamped_rows(template, stamps, slabs))
        layout = cdr.wrench_layout(body)
        forces = np.hstack([zeros[:, :2], result.cmd[steps, i]])  # force x, y; U1..U4
        names.append(topics.cmd(uav))
        template = cdr.wrench_bytes(0, body, (0.0,) * 4)
        rows.append(cdr.stamped_rows(template, stamps, [(layout.offset, forces)]))
    return names, rows


def _event(event: dict):
    from swarm_interfaces.conversions import event_msg

    return event_msg(
        event["stamp_ns"],
        event["source"],
        event["kind"],
        event.get("message", ""),
        **event.get("values", {}),
    )
