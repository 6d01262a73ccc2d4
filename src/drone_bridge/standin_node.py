"""A stand-in drone as a process: the driver topics of a MAVROS-fronted autopilot or of a
Crazyswarm2 Crazyflie, flown by the models of :mod:`drone_bridge.standin`.

``python -m drone_bridge.standin_node --mission MISSION --uav uav3 [--log FILE] [overrides]``

It takes the UAV's bridge from the mission (topics, messages, frames) and the stand-in's
parameters from its ``bridge.standin`` block (the options override them): a user can run it by
hand against ``swarm run --domain``. It publishes odometry at ``rate_hz`` with ``latency_s``
delay and ``noise_m`` of Gaussian noise on the position, stamps ``stamp_lag_s`` old, in the
frames it is given (``--frame ned`` plays a driver in NED), and goes silent ``silent_after_s``
after the first setpoint it receives (it still flies what it is sent). ``--log`` writes its true
trajectory (``.npz``: ``t`` [s, wall clock], ``position``, ``velocity`` ENU, ``publishing``).
SIGINT/SIGTERM end it.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import signal
import time
from collections import deque
from pathlib import Path

import numpy as np

PHYSICS_HZ = 500.0
"""Largest physics sub-step rate [Hz]."""
STANDIN_NICE = -10
TICK_HZ = 200.0
"""How often the stand-in wakes up [Hz] (its latency's resolution is 1 / TICK_HZ)."""


def _parse(argv):
    p = argparse.ArgumentParser(
        prog="drone_bridge.standin_node", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--mission", required=True, help="mission file or built-in name")
    p.add_argument("--uav", required=True, help="the bridged UAV it stands in for")
    p.add_argument("--log", type=Path, help="write the true trajectory here (.npz)")
    p.add_argument("--frame", choices=("enu", "ned"), help="world frame it publishes in")
    p.add_argument("--body", choices=("flu", "frd"), help="body frame it publishes in")
    p.add_argument("--stamp-lag", type=float, help="how old its stamps are [s]")
    p.add_argument("--rate", type=float, help="odometry rate [Hz]")
    p.add_argument("--position", help="where it starts, x,y,z in ENU [m]")
    p.add_argument(
        "--silent-after",
        type=float,
        help="stop publishing odometry this long after the first setpoint [s]",
    )
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = _parse(argv)
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from drone_bridge.messages import command_from_msg, odometry_to_msg
    from drone_bridge.standin import AttitudeDrone, VelocityDrone
    from swarm_bringup.mission import load_mission
    from swarm_interfaces import topics
    from swarm_interfaces.bag import message_class
    from swarm_interfaces.ros import INIT_ARGS, qos

    mission = load_mission(args.mission)
    if args.uav not in mission.bridged_uavs:
        raise SystemExit(f"error: --uav {args.uav}: not a bridged UAV of {mission.name}")
    config = mission.bridge(args.uav)
    spec = mission.standin(args.uav)
    overrides = {
        "frame": args.frame,
        "body": args.body,
        "stamp_lag_s": args.stamp_lag,
        "rate_hz": args.rate,
        "silent_after_s": args.silent_after,
        "position": tuple(float(v) for v in args.position.split(",")) if args.position else None,
    }
    spec = dataclasses.replace(spec, **{k: v for k, v in overrides.items() if v is not None})
    published = dataclasses.replace(config.odometry, frame=spec.frame, body=spec.body)
    if config.setpoint.kind == "attitude":
        drone = AttitudeDrone(spec.position, config.setpoint.hover_thrust)
    else:
        drone = VelocityDrone(spec.position, spec.time_constant_s)
    rng = np.random.default_rng(spec.seed)

    stop: list[int] = []
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda s, _f: stop.append(s))
    # It plays a drone's own hardware, which the stack's load on this machine would not starve
    # (4 UAVs in real time keep 2 cores busy): a higher priority where allowed (root).
    try:
        os.setpriority(os.PRIO_PROCESS, 0, STANDIN_NICE)
    except PermissionError:
        pass
    rclpy.init(args=INIT_ARGS, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f"{args.uav}_standin_drone")
    pub = node.create_publisher(
        message_class(config.odometry_type), config.odometry.topic, qos(topics.DRONE_QOS)
    )
    first_command: list[float] = []
    announced: list[bool] = []

    def on_command(msg) -> None:
        drone.on_command(command_from_msg(msg, config.setpoint, drone.yaw))
        if not first_command:
            first_command.append(time.time())

    node.create_subscription(
        message_class(config.setpoint_type),
        config.setpoint.topic,
        on_command,
        qos(topics.DRONE_SETPOINT_QOS),
    )
    pending: deque = deque()
    log: list[tuple] = []
    frame_id = "world" if config.interface == "crazyswarm2" else "map"

    def silent(now: float) -> bool:
        return (
            bool(first_command)
            and spec.silent_after_s is not None
            and (now - first_command[0] >= spec.silent_after_s)
        )

    clock = {"last": time.monotonic(), "next_measure": time.time()}

    def tick() -> None:
        """One timer for everything (each rclpy callback costs CPU): the physics over the time
        since the last tick, in sub-steps of at most 1/PHYSICS_HZ; a measurement when due; the
        odometry whose latency has passed."""
        mono = time.monotonic()
        elapsed = min(mono - clock["last"], 0.1)
        clock["last"] = mono
        steps = max(1, int(np.ceil(elapsed * PHYSICS_HZ)))
        for _ in range(steps):
            drone.step(elapsed / steps)
        now = time.time()
        if now >= clock["next_measure"]:
            clock["next_measure"] = max(clock["next_measure"] + 1.0 / spec.rate_hz, now)
            measure(now)
        while pending and pending[0][0] <= now:
            pub.publish(pending.popleft()[1])
            if not announced:  # whoever started it by hand may wait for this line
                announced.append(True)
                print(f"{args.uav} stand-in: publishing {config.odometry.topic}", flush=True)

    def measure(now: float) -> None:
        state = drone.state(now)
        log.append((now, *state.position, *state.velocity, not silent(now)))
        if silent(now):
            return
        if spec.noise_m:
            state.position = state.position + rng.normal(0.0, spec.noise_m, 3)
        stamp_ns = int((now - spec.stamp_lag_s) * 1e9)
        child = f"{args.uav}/base_link"
        pending.append(
            (now + spec.latency_s, odometry_to_msg(state, published, stamp_ns, frame_id, child))
        )

    node.create_timer(1.0 / TICK_HZ, tick)
    try:
        while not stop and rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        if args.log is not None and log:
            a = np.array(log, dtype=float)
            tmp = args.log.with_suffix(".tmp.npz")
            np.savez(
                tmp, t=a[:, 0], position=a[:, 1:4], velocity=a[:, 4:7], publishing=a[:, 7] > 0.5
            )
            tmp.rename(args.log)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
