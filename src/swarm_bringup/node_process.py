"""Entry point of one stack process: builds the nodes of the given roles and spins them.

``python -m swarm_bringup.node_process --mission FILE --run-dir DIR --mode lockstep ROLE...``

Roles: ``clock``, ``recorder``, ``planner`` (the formation schedule, or the ground station of a
fire mission), ``<uav>/dynamics``, ``<uav>/controller``, ``<uav>/reference`` (the leader),
``<uav>/formation`` (each follower), ``<uav>/adapter`` (a bridged UAV's drone adapter, in
place of its dynamics and controller).
One role per process is the default; several roles compose into one process (``--single-process``).
SIGINT/SIGTERM stop the process cleanly (the recorder finalises the bag).
"""

from __future__ import annotations

import argparse
import faulthandler
import math
import os
import signal
import sys
import traceback
from pathlib import Path
from typing import NoReturn

from swarm_bringup import scheduling
from swarm_bringup.mission import Mission, load_mission
from swarm_interfaces import aot, topics

CLOCK, RECORDER, PLANNER = "clock", "recorder", "planner"
ORCHESTRATOR_NODE = "swarm_orchestrator"
"""The orchestrator's own node (its monitor): the clock waits for its readiness too."""
LOCKSTEP_MIN_LEASE_S = 2.0
"""Shortest liveliness lease of a UAV's processes in lockstep [s] (the mission's
``reliability.lease_s`` when longer). It was set while the writers had automatic liveliness,
which Fast DDS asserts to every other participant, a cost that grows as the square of the
processes (at 20 UAVs a 5 s lease took the run's CPU per step from 462 to 293 ms); they now
assert it on the topic, to the clock alone (``topics.alive_qos``). In lockstep a frozen UAV
only holds the barrier (nothing flies meanwhile), so finding it in seconds rather than a lease
of 0.5 s costs nothing but the wait; and a process starved for a second on a loaded host is
not taken for a frozen one (that lost a hover's only UAV in a CI run). Realtime keeps the
mission's lease."""


def liveliness_lease_s(mission: Mission, lockstep: bool) -> float:
    """The lease of the UAV processes' ``/uavN/alive`` writers, which the clock watches [s]."""
    return max(mission.lease_s, LOCKSTEP_MIN_LEASE_S) if lockstep else mission.lease_s


UAV_ROLES = ("dynamics", "controller", "reference")
STOP_POLL_S = 0.1
"""Longest an idle process waits before it looks at a stop request [s]."""
GROUND_STATION_CHECKPOINT = "ground_station.state"
"""The fire mission's ground-station state in the run's folder (``<name>.<tick>``, the newest
few), saved every ``fire_gcs.node.CHECKPOINT_TICKS`` ticks for a restart; removed at the end
of the run."""
TEARDOWN_S = 4.0
"""Longest a stopping process spends destroying its nodes once its files are closed [s]. Past it
the kernel ends the process with SIGALRM (``TEARDOWN_SIGNAL``), which needs no Python thread and
no GIL: a DDS teardown stuck in C++ holding the GIL is cut short all the same, and its stack is
in the log (``faulthandler``)."""
TEARDOWN_SIGNAL = signal.SIGALRM
STACK_DUMP_SIGNAL = signal.SIGUSR1
"""Makes a node process write every thread's Python stack to its log (the orchestrator sends it
before it kills a process that did not stop)."""
LOCAL_DELIVERY_ENV = "SWARM_LOCAL_DELIVERY"
"""``0``: a process of several nodes reads its own per-step messages through DDS too (for
comparison; the default hands them over in the process, ``swarm_interfaces.ros``)."""
EXECUTOR_ENV = "SWARM_EXECUTOR"
"""Which rclpy executor spins a node process's nodes:

- ``auto`` (default): ``events``. (The realtime recorder, which keeps each message's DDS send
  time, takes its messages itself: ``RecorderNode.drain``.)
- ``events``: rclpy's C++ ``EventsExecutor``. A raw message costs its subscriber 148 µs of CPU
  with it, 618 µs with ``single`` (most of a lockstep step is such deliveries).
- ``single``: ``SingleThreadedExecutor``, which rebuilds its wait set in Python around each
  callback.
"""
EXECUTORS = ("auto", "single", "events")


def executor_kind() -> str:
    """``single`` or ``events``: the executor of the node processes (``SWARM_EXECUTOR``, see
    ``EXECUTOR_ENV``); ValueError if the environment names an unknown one."""
    kind = os.environ.get(EXECUTOR_ENV, "auto")
    if kind not in EXECUTORS:
        raise ValueError(f"{EXECUTOR_ENV}={kind!r}: must be one of {', '.join(EXECUTORS)}")
    return "events" if kind == "auto" else kind


def plan_roles(mission: Mission) -> list[str]:
    """Every role a mission runs (one process each by default)."""
    roles = [CLOCK, RECORDER]
    if mission.has_formation:
        roles.append(PLANNER)
    bridged = set(mission.bridged_uavs)
    for i, uav in enumerate(mission.uav_names):
        # a bridged UAV's drone flies its own attitude loop: the adapter stands in for both
        roles += [f"{uav}/adapter"] if uav in bridged else [f"{uav}/dynamics", f"{uav}/controller"]
        roles.append(f"{uav}/reference" if i == 0 else f"{uav}/formation")
    return roles


def node_name(role: str, mission: Mission | None = None) -> str:
    """ROS node name of a role (what it announces on ``/swarm/ready``)."""
    if role == CLOCK:
        return "lockstep_clock"
    if role == RECORDER:
        return "recorder"
    if role == PLANNER:
        return "ground_station" if mission is not None and mission.has_fire else "formation_planner"
    uav, kind = role.split("/")
    return f"{uav}_{kind}"


def written_per_step_topics(roles: list[str]) -> set[str]:
    """The per-step topics whose one writer is a node of ``roles`` (CDR bytes each step): a
    process of several nodes hands them to its own readers directly
    (``swarm_interfaces.ros.deliver_locally``)."""
    written = set()
    for role in roles:
        if role == CLOCK:
            written |= {topics.CLOCK, topics.SWARM_STATE}
        elif "/" in role:
            uav, kind = role.split("/")
            if kind == "dynamics":
                written |= {topics.odom(uav), topics.tick_odom(uav)}
            elif kind == "controller":
                written.add(topics.cmd(uav))
            elif kind in ("formation", "reference"):
                written.add(topics.setpoint(uav))
    return written


def import_node_code() -> None:
    """Import what :func:`main` and :func:`build_node` import, for every role, without
    initialising rclpy (the fork server, ``swarm_bringup.fork_server``, does it once a run)."""
    os.environ.setdefault(aot.KERNELS_ENV, "aot")  # as main() does, before any kernel module

    import rclpy.executors  # noqa: F401
    import rclpy.experimental  # noqa: F401
    import rclpy.signals  # noqa: F401
    import rclpy.task  # noqa: F401

    import drone_bridge.node  # noqa: F401
    import fire_gcs.ground_station  # noqa: F401
    import fire_gcs.node  # noqa: F401
    import formation_controller.node  # noqa: F401
    import quad_controller.node  # noqa: F401
    import quad_dynamics.model  # noqa: F401
    import quad_dynamics.node  # noqa: F401
    import swarm_bringup.clock_node  # noqa: F401
    import swarm_bringup.planner_node  # noqa: F401
    import swarm_bringup.recorder_node  # noqa: F401
    import swarm_bringup.reference_node  # noqa: F401
    import swarm_interfaces.ros  # noqa: F401


def build_node(role: str, mission: Mission, run_dir: Path, lockstep: bool, recover: bool = False):
    from formation_controller.node import FormationNode
    from quad_controller.node import ControllerNode
    from quad_dynamics.model import initial_state
    from quad_dynamics.node import DynamicsNode
    from swarm_bringup.clock_node import LockstepClockNode
    from swarm_bringup.planner_node import FormationPlannerNode
    from swarm_bringup.recorder_node import RecorderNode
    from swarm_bringup.reference_node import ReferenceNode

    roles = plan_roles(mission)
    period = mission.control_period_ns
    if role == CLOCK:
        expected = [node_name(r, mission) for r in roles if r != CLOCK] + [ORCHESTRATOR_NODE]
        return LockstepClockNode(
            mission.uav_names,
            period,
            mission.step_count,
            expected,
            lockstep=lockstep,
            lease_s=liveliness_lease_s(mission, lockstep),
            bridged=tuple(mission.bridged_uavs),
            # health comes every planner tick: a sign of life only at under half the lease
            health_topics=mission.has_formation
            and 2 * mission.planner_period_steps * period <= mission.lease_s * 1e9,
            swarm_state=mission.has_formation,
        )
    if role == RECORDER:
        reporters = [node_name(r, mission) for r in roles]
        return RecorderNode(
            run_dir / "bag",
            topics.mission_topics(
                mission.uav_names,
                mission.has_formation,
                mission.has_fire,
                bridged={u: mission.bridge(u) for u in mission.bridged_uavs},
            ),
            reporters,
            period,
            last_step=mission.step_count,
            lockstep=lockstep,
            send_times=not lockstep,
            custom_data={"mission": mission.name, "mode": "lockstep" if lockstep else "realtime"},
            metadata_records=mission.bag_records(),
        )
    if role == PLANNER and mission.has_fire:
        from fire_gcs.ground_station import FireGroundStation
        from fire_gcs.node import GroundStationNode

        return GroundStationNode(
            mission.uav_names,
            FireGroundStation(mission.fire_config(), mission.initial_positions()),
            mission.supervisor(),
            period,
            mission.planner_period_steps,
            lockstep=lockstep,
            recover=recover,
            checkpoint_path=run_dir / GROUND_STATION_CHECKPOINT,
        )
    if role == PLANNER:
        return FormationPlannerNode(
            mission.uav_names,
            mission.formation_schedule(),
            mission.supervisor(),
            period,
            mission.planner_period_steps,
            lockstep=lockstep,
            recover=recover,
        )
    uav, kind = role.split("/")
    index = mission.uav_names.index(uav)
    if kind == "dynamics":
        state = initial_state(
            mission.initial_positions()[index : index + 1], mission.initial_yaws()[index]
        )
        turbulence, odometry_noise = mission.noise_models([index])
        return DynamicsNode(
            uav,
            mission.airframe(index),
            state[0],
            mission.physics_rate_hz,
            period,
            disturbances=mission.disturbances(),
            faults=mission.faults(),
            turbulence=turbulence,
            odometry_noise=odometry_noise,
            index=index,
            lockstep=lockstep,
            plan_period_steps=mission.planner_period_steps if mission.has_formation else None,
            last_step=mission.step_count,
        )
    if kind == "adapter":
        from drone_bridge.node import DroneAdapterNode

        return DroneAdapterNode(mission.bridge(uav), mission.airframe(index).gravity_m_s2)
    if kind == "controller":
        return ControllerNode(
            uav,
            mission.make_fault_tolerant_controller([index]),
            period,
            lockstep=lockstep,
            plan_period_steps=mission.planner_period_steps if mission.has_formation else None,
        )
    if kind == "reference":
        return ReferenceNode(
            uav,
            mission.reference(),
            period,
            lockstep=lockstep,
            plan_period_steps=mission.planner_period_steps if mission.has_formation else None,
            planned_paths=mission.has_fire,
            team=mission.uav_names,
        )
    if kind == "formation":
        return FormationNode(
            mission.uav_names,
            index,
            mission.initial_positions(),
            mission.initial_formation(),
            mission.formation_gains(),
            period,
            mission.planner_period_steps,
            lockstep=lockstep,
            reference=mission.reference(),
            planned_paths=mission.has_fire,
            leader_timeout_s=mission.lease_s,
        )
    raise ValueError(f"unknown role {role!r}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="swarm_bringup.node_process")
    parser.add_argument("--mission", required=True)
    parser.add_argument("--run-dir", required=True, type=Path)
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    parser.add_argument(
        "--recover", action="store_true", help="a restart: recover the run's state from the topics"
    )
    parser.add_argument("roles", nargs="+")
    args = parser.parse_args(argv)
    # Before rclpy starts its threads and Fast DDS its own: they inherit the policy.
    scheduling.apply(scheduling.policy(args.mode == "lockstep"))
    # The kernels compiled ahead of time, without numba, unless the environment says otherwise
    # (swarm_interfaces.aot; the orchestrator built them before this process started).
    os.environ.setdefault(aot.KERNELS_ENV, "aot")

    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from rclpy.task import Future

    from swarm_interfaces.ros import INIT_ARGS, deliver_locally, share_readers

    mission = load_mission(args.mission)
    faulthandler.register(STACK_DUMP_SIGNAL, all_threads=True)
    # SIGINT/SIGTERM only set a flag, read between callbacks: a KeyboardInterrupt raised inside
    # rclpy's C++ (taking a message, compiling a kernel) would surface as an unrelated error.
    stop_signals: list[int] = []
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda signum, _frame: stop_signals.append(signum))
    rclpy.init(args=INIT_ARGS, signal_handler_options=SignalHandlerOptions.NO)
    nodes = []
    executor = None
    try:
        lockstep = args.mode == "lockstep"
        kind = executor_kind()
        if len(args.roles) > 1:
            share_readers()
            if os.environ.get(LOCAL_DELIVERY_ENV, "1") != "0":
                deliver_locally(written_per_step_topics(args.roles))
        nodes = [
            build_node(r, mission, args.run_dir, lockstep, recover=args.recover) for r in args.roles
        ]
        for role, node in zip(args.roles, nodes, strict=True):
            if "/" in role:  # a UAV's process: the clock watches its liveliness
                node.keep_alive(role.split("/")[0], liveliness_lease_s(mission, lockstep))
        if kind == "single":
            executor = SingleThreadedExecutor()
        else:
            from rclpy.experimental import EventsExecutor

            executor = EventsExecutor()
        for node in nodes:
            executor.add_node(node)
        profile_dir = os.environ.get("SWARM_PROFILE_DIR")
        profiler = None
        if profile_dir:
            import cProfile

            profiler = cProfile.Profile()
            profiler.enable()
        # One spin call runs every callback due for STOP_POLL_S, then the loop looks at stop
        # requests: a call per callback (spin_once) cost each callback two rclpy.ok() checks and
        # a return to Python (a --single-process ``fire`` used 12 % more CPU that way).
        never = Future()
        while not stop_signals and rclpy.ok():
            executor.spin_until_future_complete(never, timeout_sec=STOP_POLL_S)
        if profiler is not None:
            profiler.disable()
            name = "+".join(r.replace("/", "_") for r in args.roles)
            if len(name) > 200:  # a file name is at most 255 bytes
                name = f"{len(args.roles)}_roles"
            profiler.dump_stats(str(Path(profile_dir) / f"{name}.prof"))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in nodes:
            close = getattr(node, "close", None)
            if close is not None:
                close()
        # Every file is closed (the bag is final); DDS teardown has hung for more than the
        # orchestrator's grace on a loaded machine, so it gets TEARDOWN_S, then the kernel ends it.
        arm_teardown_watchdog()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
        # Freeing the executor's rclpy objects as main() returned hung a dynamics process of a
        # 20-UAV run and, in a fresh-clone CI run, a UAV's process of a realtime pair (in an
        # event handler's __exit__, as the executor's wait generator closed): they are kept
        # until the process ends (run() skips the interpreter's teardown). The watchdog stays
        # armed to the end all the same.
        _KEPT_UNTIL_EXIT.append((executor, nodes))
    return 0


_KEPT_UNTIL_EXIT: list = []
"""A node process's executor and nodes, once destroyed: never freed (:func:`main`)."""


def arm_teardown_watchdog(timeout_s: float = TEARDOWN_S) -> None:
    """From now on the process has ``timeout_s`` to end: then its stacks go to stderr and the
    kernel ends it with ``TEARDOWN_SIGNAL``. Call only once every file is closed."""
    sys.stderr.flush()
    faulthandler.dump_traceback_later(timeout_s, exit=False)
    signal.signal(TEARDOWN_SIGNAL, signal.SIG_DFL)
    signal.alarm(math.ceil(timeout_s) + 1)


def run(argv: list[str] | None = None) -> NoReturn:
    """:func:`main`, then the end of a node process, started afresh or forked: its exit code
    (argparse's, or 1 with the traceback for an exception), and no interpreter teardown."""
    code = 1
    try:
        code = main(argv)  # the teardown watchdog is armed from here on
    except SystemExit as e:  # argparse
        if e.code is None or isinstance(e.code, int):
            code = e.code or 0
        else:
            print(e.code, file=sys.stderr)
    except BaseException:
        traceback.print_exc()
    finally:
        # Everything is closed (the bag is finalised in the recorder's close()); skip the
        # interpreter's teardown of numba, scipy and rclpy, which takes seconds on a loaded
        # machine.
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


if __name__ == "__main__":
    run()
