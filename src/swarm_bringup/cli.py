"""``swarm``: the command line of the stack.

    swarm run MISSION [--out DIR] [--realtime] [--duration S]
              [--single-process | --process-per-uav]
    swarm sim MISSION [--out DIR] [--duration S] [--physics-threads N]
    swarm sweep MISSION [--set PATH=V1,V2,...]... [--seeds N] [--jobs N] [--cluster ADDRESS]
    swarm inspect BAG [--json]
    swarm plot BAG [--out DIR]
    swarm view BAG [--out FILE] [--spawn]
    swarm fault RUN_DIR UAV --rotor K --gamma G
    swarm missions
    swarm validate MISSION

``MISSION`` is a built-in mission name (``swarm missions`` lists them) or a YAML file. Exit codes:
0 success, 1 the run failed, 2 bad input (nothing started, nothing written), 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import NoReturn

from swarm_bringup.mission import Mission, builtin_missions, load_mission, parse_mission
from swarm_bringup.schema import MissionError

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_CHECKS_FAILED, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
_OK_HELP = "exit codes: 0 the run finished and passed every check; "
_CHECKS_HELP = (
    "2 bad input (nothing started, nothing written); 3 it finished but failed a check (the checks"
    " are in summary.json and the report)"
)
EXIT_CODES_SIM = _OK_HELP + _CHECKS_HELP
EXIT_CODES_RUN = (
    _OK_HELP
    + "1 it failed (a process died or was killed, a node did not come up); "
    + _CHECKS_HELP
    + "; 130 interrupted (every process stopped, the bag finalised)"
)


def failed_checks(summary: dict | None) -> list[str]:
    """Names of the checks a run's summary failed (none without a summary)."""
    if summary is None:
        return []
    return [c["name"] for c in summary["metrics"]["checks"] if not c["passed"]]


def _checks_verdict(summary: dict | None) -> int:
    """``EXIT_CHECKS_FAILED`` and one line on stderr naming them when a check failed, else
    ``EXIT_OK``."""
    failed = failed_checks(summary)
    if not failed:
        return EXIT_OK
    total = len(summary["metrics"]["checks"])
    print(f"error: {len(failed)} of {total} checks failed: {'; '.join(failed)}", file=sys.stderr)
    return EXIT_CHECKS_FAILED


def _default_out(mission: Mission) -> Path:
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S-%f")
    return Path("runs") / f"{mission.name}-{stamp}"


def _check_out(out: Path) -> None:
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise MissionError(f"--out {out}: already exists and is not an empty folder")
    if out.exists():
        out.rmdir()


def _analysis_options(mission: Mission | None) -> dict:
    """What the metrics need to know of the mission: tolerances, hover, gusts."""
    if mission is None:
        return {"tolerances": {}, "mission": None}
    return {"mission": mission.name, **mission.analysis_options()}


def _write_summary(out: Path, mission: Mission, info: dict, figures: bool = True) -> dict:
    """``summary.json``, the figures and ``report.md``/``report.html`` of a finished run."""
    from swarm_analysis.bagdata import load_run
    from swarm_analysis.inspection import inspect_run
    from swarm_analysis.report import write_report

    data = load_run(out / "bag")
    inspection = inspect_run(data, **_analysis_options(mission))
    summary = {
        "mission": mission.name,
        **info,
        "metrics": inspection["metrics"],
        "phases": inspection["phases"],
        "fire": inspection["fire"],
        "reformations": inspection["reformations"],
        "timeline": inspection["timeline"],
    }
    if data.warning:
        summary["warning"] = data.warning
    written = []
    if figures:
        from swarm_analysis.figures import write_figures

        written = write_figures(data, out / "figures")
        summary["figures"] = [str(p) for p in written]
    md, page = write_report(out, summary, mission.to_yaml(), written)
    summary["report"] = [str(md), str(page)]
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _print_result(out: Path, summary: dict) -> None:
    metrics = summary["metrics"]
    print(f"output:   {out}")
    print(f"bag:      {out / 'bag'}")
    print(f"summary:  {out / 'summary.json'}")
    if summary.get("report"):
        print(f"report:   {summary['report'][0]} (and {Path(summary['report'][1]).name})")
    if summary.get("figures"):
        print(f"figures:  {out / 'figures'} ({len(summary['figures'])} PNG)")
    rtf = summary.get("real_time_factor")
    stepping = summary.get("stepping_wall_time_s")
    # The factor is the stepping's (ROS runs: start-up and teardown are not simulated time).
    pace = "" if not rtf else f" ({rtf:.2f}x real time)"
    if rtf and stepping and stepping < summary["wall_time_s"]:
        pace = f", {stepping:.2f} s of it stepping ({rtf:.2f}x real time)"
    print(
        f"run:      {summary['runner']} {summary['mode']}, {summary['sim_time_s']:.2f} s simulated"
        f" in {summary['wall_time_s']:.2f} s{pace}"
    )
    for check in metrics["checks"]:
        verdict = "pass" if check["passed"] else "FAIL"
        op = check.get("kind", "<")
        value, limit = check["value"], check["limit"]
        # counts (integral value and limit) print whole: 20001, not 2e+04
        whole = float(value).is_integer() and float(limit).is_integer()
        shown = f"{int(value)}" if whole else f"{value:.4g}"
        print(f"check:    {check['name']}: {shown} ({op} {limit:g}) {verdict}")


def process_per_uav(args) -> bool:
    """Whether ``swarm run`` composes each UAV's nodes into one process: asked for with
    ``--process-per-uav``, and the default in realtime, where one process per node costs the
    deadlines (3-UAV ``fire`` on 2 cores: 12 % of samples unanswered against 0.1-0.4 %); one
    process per node with ``--process-per-node`` or ``--hosts`` (which places each role), and
    in lockstep. MissionError for flags that exclude each other."""
    if args.process_per_node and (args.process_per_uav or args.single_process):
        other = "--process-per-uav" if args.process_per_uav else "--single-process"
        raise MissionError(f"--process-per-node and {other} exclude each other")
    if args.process_per_uav:
        return True
    return bool(args.realtime and not (args.single_process or args.hosts or args.process_per_node))


def cmd_run(args) -> int:
    from swarm_bringup import scheduling
    from swarm_bringup.node_process import executor_kind
    from swarm_bringup.orchestrator import Orchestrator

    try:
        executor_kind()
        scheduling.policy(not args.realtime)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    mission = load_mission(args.mission).with_duration(args.duration)
    placement = None
    if args.hosts:
        from swarm_bringup.hosts import load_placement

        placement = load_placement(Path(args.hosts))
    if args.domain is not None and not 0 <= args.domain <= 232:
        raise MissionError(f"--domain: a ROS domain id is 0..232 (got {args.domain})")
    out = Path(args.out) if args.out else _default_out(mission)
    per_uav = process_per_uav(args)
    orch = Orchestrator(
        mission,
        out,
        realtime=args.realtime,
        single_process=args.single_process,
        process_per_uav=per_uav,
        progress=not args.no_progress,
        placement=placement,
        domain_id=args.domain,
    )
    _check_out(out)
    outcome = orch.run()
    info = {
        "runner": "ros2",
        "mode": "realtime" if args.realtime else "lockstep",
        "single_process": bool(args.single_process),
        "process_per_uav": per_uav,
        "processes": outcome.processes,
        "domain_id": outcome.domain_id,
        "sim_time_s": outcome.sim_time_s,
        "wall_time_s": outcome.wall_time_s,
        "stepping_wall_time_s": outcome.stepping_wall_s,
        "real_time_factor": (
            outcome.sim_time_s / outcome.stepping_wall_s if outcome.stepping_wall_s else 0.0
        ),
        "interrupted": outcome.interrupted,
        "failure": outcome.failure,
        "exit_codes": outcome.exit_codes,
        "peak_rss_mb": outcome.peak_rss_mb,
        "stepping_cpu_s": outcome.stepping_cpu_s,
        "notes": outcome.notes,
        "lost_uavs": outcome.lost_uavs,
        "respawns": outcome.respawns,
    }
    summary = (
        _write_summary(out, mission, info, not args.no_figures) if (out / "bag").exists() else None
    )
    if summary is not None:
        _print_result(out, summary)
    for note in outcome.notes:
        print(f"note: {note}", file=sys.stderr)
    code = EXIT_OK
    if outcome.interrupted:
        print("interrupted: every process stopped, bag finalised", file=sys.stderr)
        code = EXIT_INTERRUPTED
    elif outcome.failure:
        print(f"error: {outcome.failure}", file=sys.stderr)
        code = EXIT_FAILED
    else:
        code = _checks_verdict(summary)
    if orch.teardown_hung:
        # Everything is written; a thread is stuck in Fast DDS's teardown and the interpreter's
        # own teardown would wait on it.
        print("note: the monitor's ROS teardown hung; exiting without it", file=sys.stderr)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


def cmd_sim(args) -> int:
    from swarm_bringup.progress import ProgressBar
    from swarm_bringup.simulator import simulate, write_run_bag

    if args.physics_threads is not None and args.physics_threads < 1:
        raise MissionError(f"--physics-threads: must be at least 1 (got {args.physics_threads})")
    mission = load_mission(args.mission).with_duration(args.duration)
    out = Path(args.out) if args.out else _default_out(mission)
    _check_out(out)
    bar = ProgressBar(mission.duration_s, enabled=not args.no_progress)
    started = time.perf_counter()
    result = simulate(
        mission,
        progress=lambda t, events, phase: bar.update(
            t, time.perf_counter() - started, events, phase
        ),
        vehicle_by_vehicle=args.vehicle_by_vehicle,
        physics_threads=args.physics_threads,
    )
    bar.finish()
    out.mkdir(parents=True)
    (out / "mission.yaml").write_text(mission.to_yaml())
    write_run_bag(result, out / "bag")
    info = {
        "runner": "in-process, vehicle by vehicle" if args.vehicle_by_vehicle else "in-process",
        "mode": "lockstep",
        "sim_time_s": float(result.time_s[-1]),
        "wall_time_s": result.wall_time_s,
        "real_time_factor": result.real_time_factor,
    }
    summary = _write_summary(out, mission, info, not args.no_figures)
    _print_result(out, summary)
    return _checks_verdict(summary)


def cmd_sweep(args) -> int:
    from swarm_bringup.sweep import (
        parse_assignment,
        run_sweep,
        summary_figure,
        sweep_cases,
        write_tables,
    )

    mission = load_mission(args.mission).with_duration(args.duration)
    assignments = [parse_assignment(a) for a in args.set]
    cases = sweep_cases(mission, assignments, args.seeds)
    if args.jobs is not None and args.jobs < 1:
        raise MissionError(f"--jobs: must be at least 1 (got {args.jobs})")
    out = Path(args.out) if args.out else Path("runs") / f"sweep-{_default_out(mission).name}"
    _check_out(out)
    where = f"cluster {args.cluster}" if args.cluster else f"{args.jobs or 'all'} local processes"
    print(f"{len(cases)} runs of {mission.name} on {where}", file=sys.stderr)
    started = time.perf_counter()

    def progress(done, total):
        if not args.no_progress:
            print(f"  {done}/{total} runs, {time.perf_counter() - started:.0f} s", file=sys.stderr)

    rows = run_sweep(mission, cases, args.jobs, args.cluster, progress)
    out.mkdir(parents=True)
    (out / "mission.yaml").write_text(mission.to_yaml())
    written = write_tables(rows, out)
    written.append(summary_figure(rows, [p for p, _ in assignments], out))
    wall = time.perf_counter() - started
    sim_s = len(rows) * mission.duration_s
    passed = sum(1 for r in rows if r["passed"])
    print(f"output:   {out}")
    for path in written:
        print(f"          {path}")
    print(
        f"runs:     {len(rows)} ({passed} pass every check), {sim_s:.0f} s simulated in"
        f" {wall:.1f} s ({sim_s / wall:.1f}x real time overall)"
    )
    return EXIT_OK


def _bag_arg(arg: str) -> Path:
    """A bag folder, a run folder holding ``bag/``, or one ``.mcap`` file."""
    path = Path(arg)
    if path.is_dir() and (path / "bag").is_dir():
        path = path / "bag"
    if path.is_file() and path.suffix == ".mcap":
        return path
    if not path.is_dir() or (
        not (path / "metadata.yaml").exists() and not list(path.glob("*.mcap"))
    ):
        raise MissionError(f"{arg}: not a bag (no metadata.yaml or .mcap file)")
    return path


def _load_bag(arg: str):
    """The run of a bag, and the mission it recorded (None when the bag has none)."""
    import yaml

    from swarm_analysis.bagdata import load_run

    bag = _bag_arg(arg)
    try:
        data = load_run(bag)
    except (ValueError, OSError) as exc:
        raise MissionError(f"{bag}: unreadable bag ({exc})") from None
    if data.warning:
        print(f"warning: {bag}: {data.warning}", file=sys.stderr)
    mission = None
    if data.mission_yaml is not None:
        try:
            mission = parse_mission(yaml.safe_load(data.mission_yaml), f"{bag}: recorded mission")
        except (MissionError, yaml.YAMLError) as exc:
            print(f"warning: {exc}; default tolerances used", file=sys.stderr)
    return bag, data, mission


def cmd_bag_recover(args) -> int:
    from swarm_interfaces.bag_recovery import RecoveryError, recover_bag

    bag = _bag_arg(args.bag)
    out = None
    if args.out is not None:
        out = Path(args.out)
        _check_out(out)
    try:
        result = recover_bag(bag, out)
    except RecoveryError as exc:
        raise MissionError(str(exc)) from None
    if result.intact:
        print(f"{result.bag_dir}: intact (indexed, with metadata.yaml): nothing to recover")
        return EXIT_OK
    span = (result.last_ns - result.first_ns) / 1e9
    print(f"{result.bag_dir}: {result.problem}")
    print(
        f"recovered {result.message_count} messages over {span:.3f} s"
        f" ({len(result.counts)} topics) into an indexed MCAP and metadata.yaml"
    )
    if result.torn_file is not None:
        print(f"the torn original is kept as {result.torn_file}")
    return EXIT_OK


def cmd_inspect(args) -> int:
    from swarm_analysis.inspection import format_inspection, inspect_run

    _, data, mission = _load_bag(args.bag)
    report = inspect_run(data, **_analysis_options(mission))
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(format_inspection(report))
    return EXIT_OK


def cmd_plot(args) -> int:
    from swarm_analysis.figures import write_figures

    bag, data, _ = _load_bag(args.bag)
    run_dir = bag.parent if bag.is_dir() else bag.parent.parent
    out = Path(args.out) if args.out else run_dir / "figures"
    for path in write_figures(data, out):
        print(path)
    return EXIT_OK


def cmd_view(args) -> int:
    import os
    import shutil
    import subprocess

    from swarm_analysis.rerun_view import write_recording

    bag, data, _ = _load_bag(args.bag)
    run_dir = bag.parent if bag.is_dir() else bag.parent.parent
    out = Path(args.out) if args.out else run_dir / "run.rrd"
    if out.suffix != ".rrd":
        raise MissionError(f"--out {out}: a rerun recording ends in .rrd")
    write_recording(data, out)
    print(out)
    if args.spawn:
        viewer = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            print(f"no display here: open it elsewhere with 'rerun {out}'", file=sys.stderr)
        elif not Path(viewer).exists():
            print(f"no rerun viewer on PATH: open it with 'rerun {out}'", file=sys.stderr)
        else:
            subprocess.Popen([viewer, str(out)], start_new_session=True)
    return EXIT_OK


def cmd_fault(args) -> int:
    """Inject a rotor fault into a running mission (``/uavN/fault_injection``)."""
    run = Path(args.run_dir)
    info_file, mission_file = run / "processes.json", run / "mission.yaml"
    if not info_file.is_file() or not mission_file.is_file():
        raise MissionError(f"{run}: not a running mission's folder (no processes.json)")
    mission = load_mission(str(mission_file))
    if args.uav not in mission.uav_names:
        raise MissionError(f"uav: unknown UAV {args.uav!r} (the mission has {mission.uav_names})")
    if args.rotor not in (1, 2, 3, 4):
        raise MissionError(f"--rotor: must be 1, 2, 3 or 4 (got {args.rotor})")
    if not 0.0 <= args.gamma <= 1.0:
        raise MissionError(f"--gamma: must be in [0, 1] (got {args.gamma!r})")
    run_info = json.loads(info_file.read_text())
    domain = int(run_info["domain_id"])
    import os

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64MultiArray

    from swarm_bringup.domains import localhost_discovery_env, network_discovery_env
    from swarm_interfaces import topics
    from swarm_interfaces.ros import INIT_ARGS, qos

    team = run_info.get("discovery")
    if team:  # a run spread over hosts: join it on the orchestrator's address
        network_discovery_env(os.environ, team["address"], team["peers"])
    else:
        localhost_discovery_env(os.environ)
    context = rclpy.Context()
    rclpy.init(args=INIT_ARGS, context=context, domain_id=domain)
    try:
        node = rclpy.create_node("swarm_fault_injector", context=context)
        topic = topics.fault_injection(args.uav)
        pub = node.create_publisher(Float64MultiArray, topic, qos(topics.STEP_QOS))
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + args.timeout
        while pub.get_subscription_count() < 1:  # discovery, with a deadline
            if time.monotonic() > deadline:
                print(f"error: nobody listens on {topic} (domain {domain})", file=sys.stderr)
                return EXIT_FAILED
            executor.spin_once(timeout_sec=0.05)
        gamma = [0.0] * 4
        gamma[args.rotor - 1] = args.gamma
        pub.publish(Float64MultiArray(data=gamma))
        if not pub.wait_for_all_acked(rclpy.duration.Duration(seconds=args.timeout)):
            print(f"error: {topic}: the injection was not acknowledged", file=sys.stderr)
            return EXIT_FAILED
        print(f"{topic}: rotor gammas {gamma} sent")
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    return EXIT_OK


def cmd_missions(args) -> int:
    for name, path in sorted(builtin_missions().items()):
        try:
            desc = load_mission(str(path)).data["description"]
        except MissionError as exc:
            desc = f"(invalid: {exc})"
        print(f"{name:24s} {desc}")
    return EXIT_OK


def cmd_validate(args) -> int:
    mission = load_mission(args.mission)
    print(
        f"{mission.source}: valid ({len(mission.uav_names)} UAVs, {mission.duration_s:g} s,"
        f" {mission.step_count} steps)"
    )
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="swarm",
        description="ROS 2 swarm stack for quadrotor formation flight over forest fires.",
        epilog=EXIT_CODES_RUN,
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def mission_args(p, with_out=True):
        p.add_argument(
            "mission",
            metavar="MISSION",
            help="built-in mission name (see 'swarm missions') or a YAML file",
        )
        if with_out:
            p.add_argument(
                "--out", metavar="DIR", help="output folder (default runs/<mission>-<timestamp>/)"
            )
            p.add_argument(
                "--duration",
                type=float,
                metavar="S",
                help="override the mission's duration [s of simulated time]",
            )
            p.add_argument("--no-progress", action="store_true", help="no progress bar")
            p.add_argument("--no-figures", action="store_true", help="do not write the PNG figures")

    p = sub.add_parser(
        "run",
        help="run a mission through the ROS 2 stack (lockstep: one process per node; realtime:"
        " one per UAV)",
        epilog=EXIT_CODES_RUN,
    )
    mission_args(p)
    p.add_argument(
        "--realtime",
        action="store_true",
        help="wall-clock timers at the control rate instead of lockstep",
    )
    p.add_argument(
        "--single-process", action="store_true", help="compose every node into one process"
    )
    p.add_argument(
        "--process-per-uav",
        action="store_true",
        help="compose each UAV's nodes into one process (one per drone, as on its onboard "
        "computer); the clock, recorder and planner keep one each (the realtime default)",
    )
    p.add_argument(
        "--process-per-node",
        action="store_true",
        help="one process per node (the lockstep default; in realtime it lets one node of a"
        " UAV be stopped or killed alone)",
    )
    p.add_argument(
        "--hosts",
        metavar="FILE",
        help="placement of the roles on hosts or network namespaces (YAML; see "
        "docs/reliability.md, 'Distribution'): discovery across their addresses, not localhost",
    )
    p.add_argument(
        "--domain",
        type=int,
        metavar="N",
        help="run on ROS domain N instead of a free one of its own: the domain the drivers of "
        "bridged real drones publish on (docs/bridging.md)",
    )
    p.set_defaults(func=cmd_run)

    p = sub.add_parser(
        "sim",
        help="run a mission in the in-process simulator (no ROS)",
        epilog=EXIT_CODES_SIM,
    )
    mission_args(p)
    p.add_argument(
        "--vehicle-by-vehicle",
        action="store_true",
        help="one single-vehicle core per UAV, as the ROS nodes hold them, instead of one"
        " vectorised core per layer (slower; the reference the vectorised path equals)",
    )
    p.add_argument(
        "--physics-threads",
        type=int,
        metavar="N",
        help="threads the physics of a large team may split over, 32 UAVs each at least"
        " (default: every core; the numbers are the same for any N)",
    )
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser(
        "sweep",
        help="parameter sweep / Monte Carlo on the in-process simulator (CSV, Parquet, figure)",
    )
    p.add_argument("mission", metavar="MISSION", help="built-in mission name or a YAML file")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="PATH=V1,V2",
        help="a mission field and its values (dotted path, list items by index; repeat for a"
        " grid), e.g. faults.0.gamma=0.2,0.5 or noise.turbulence.force_n=0,0.2,0.4",
    )
    p.add_argument(
        "--seeds", type=int, default=1, help="seeds 0..N-1 per case (noise and sensor seed)"
    )
    p.add_argument("--jobs", type=int, help="local processes (default: every core)")
    p.add_argument(
        "--cluster", metavar="ADDRESS", help="a Dask scheduler (tcp://host:8786) instead"
    )
    p.add_argument("--duration", type=float, metavar="S", help="override the duration [s]")
    p.add_argument("--out", metavar="DIR", help="output folder (default runs/sweep-...)")
    p.add_argument("--no-progress", action="store_true", help="no progress lines")
    p.set_defaults(func=cmd_sweep)

    bag_help = "a bag folder (runs/<run>/bag), its run folder, or one .mcap file"
    p = sub.add_parser(
        "inspect",
        help="what a bag holds: topics, timeline, per-phase metrics, checks (any bag)",
    )
    p.add_argument("bag", metavar="BAG", help=bag_help)
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.set_defaults(func=cmd_inspect)

    p = sub.add_parser("plot", help="write the PNG figures of a recorded run (any bag)")
    p.add_argument("bag", metavar="BAG", help=bag_help)
    p.add_argument("--out", metavar="DIR", help="output folder (default: <run>/figures)")
    p.set_defaults(func=cmd_plot)

    p = sub.add_parser("view", help="write a rerun recording (.rrd) of a recorded run")
    p.add_argument("bag", metavar="BAG", help=bag_help)
    p.add_argument("--out", metavar="FILE", help="the .rrd file (default: <run>/run.rrd)")
    p.add_argument(
        "--spawn", action="store_true", help="also open it in the rerun viewer (needs a display)"
    )
    p.set_defaults(func=cmd_view)

    p = sub.add_parser("bag", help="bag maintenance: recover the bag of a recorder that died")
    bag_sub = p.add_subparsers(dest="bag_command", metavar="ACTION", required=True)
    p = bag_sub.add_parser(
        "recover",
        help="rewrite a truncated MCAP (no index, no metadata.yaml) into a valid indexed bag",
        description="Rewrite every complete message of a bag whose writer died (SIGKILL, power"
        " loss of the recorder's machine) into a valid, indexed MCAP and regenerate"
        " metadata.yaml. In place by default; the torn original is kept as <file>.mcap.torn.",
    )
    p.add_argument("bag", metavar="BAG", help=bag_help)
    p.add_argument(
        "--out", metavar="DIR", help="write the recovered bag here, leave the original untouched"
    )
    p.set_defaults(func=cmd_bag_recover)

    p = sub.add_parser(
        "fault",
        help="fail a rotor of a UAV in a running mission (replaces its four rotor gammas)",
    )
    p.add_argument("run_dir", metavar="RUN_DIR", help="the running mission's output folder")
    p.add_argument("uav", metavar="UAV", help="the UAV's name, e.g. uav1")
    p.add_argument("--rotor", type=int, required=True, help="rotor 1..4")
    p.add_argument("--gamma", type=float, required=True, help="thrust lost, 0 (none) .. 1 (all)")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the UAV")
    p.set_defaults(func=cmd_fault)

    p = sub.add_parser("missions", help="list the built-in missions")
    p.set_defaults(func=cmd_missions)

    p = sub.add_parser("validate", help="check a mission file without running it")
    mission_args(p, with_out=False)
    p.set_defaults(func=cmd_validate)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except MissionError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:  # e.g. `swarm inspect BAG | head`
        sys.stderr.close()
        return EXIT_OK


def console() -> NoReturn:
    """The ``swarm`` command: :func:`main`, then the end of the process. After a command that
    ran ROS (rclpy imported: every file is written and closed by then) the interpreter's own
    teardown is skipped, as node processes skip theirs: the C++ destructors that run at
    ``exit()`` include Fast DDS's participant factory, which was seen spinning at full CPU in
    its destructor against a discovery thread (docs/architecture.md, "When a process does not
    stop"), and that would hang the command after its report."""
    code = main()
    if "rclpy" not in sys.modules:
        sys.exit(code)
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # closed (a reader of the output went away)
            pass
    os._exit(code)


if __name__ == "__main__":
    console()
