"""The pre-flight listener (rclpy glue around :func:`drone_bridge.preflight.preflight_failure`):
the orchestrator hears each bridged UAV's odometry on its own node before the stack starts."""

from __future__ import annotations

import time
from collections import Counter

from drone_bridge.config import BridgeConfig
from drone_bridge.messages import odometry_from_msg
from drone_bridge.preflight import DISCOVERY_S, preflight_failure
from swarm_interfaces import topics
from swarm_interfaces.bag import message_class
from swarm_interfaces.conversions import MalformedMessageError
from swarm_interfaces.ros import qos


def preflight(node, executor, bridges: dict[str, BridgeConfig], expected, interrupted) -> list[str]:
    """Spin ``executor`` (which spins ``node``) until every bridged UAV has been heard for its
    window, or its timeout has passed since its driver's writer matched (or ``DISCOVERY_S``
    without a match); the failures, one line each (empty: all may fly).
    ``expected``: each UAV's initial position (ENU); ``interrupted()``: stop early."""
    samples: dict[str, list] = {u: [] for u in bridges}
    rejected: dict[str, Counter] = {u: Counter() for u in bridges}

    def heard(uav: str, msg) -> None:
        try:
            samples[uav].append(odometry_from_msg(msg, bridges[uav].odometry, time.time()))
        except MalformedMessageError as exc:
            rejected[uav][str(exc)] += 1

    subs = {
        uav: node.create_subscription(
            message_class(cfg.odometry_type),
            cfg.odometry.topic,
            lambda msg, uav=uav: heard(uav, msg),
            qos(topics.DRONE_QOS),
        )
        for uav, cfg in bridges.items()
    }
    started = time.monotonic()
    first: dict[str, float] = {}
    matched: dict[str, float] = {}

    def finished(uav: str, now: float) -> bool:
        pre = bridges[uav].preflight
        if samples[uav]:
            first.setdefault(uav, now)
            return now - first[uav] >= pre.window_s
        if uav not in matched and subs[uav].get_publisher_count() > 0:
            matched[uav] = now
        if uav in matched:
            return now - matched[uav] >= pre.timeout_s
        return now - started >= DISCOVERY_S

    try:
        while not interrupted():
            executor.spin_once(timeout_sec=0.05)
            now = time.monotonic()
            if all(finished(u, now) for u in bridges):
                break
    finally:
        for sub in subs.values():
            node.destroy_subscription(sub)
    wall = time.time()
    failures = []
    for uav, cfg in bridges.items():
        reason = preflight_failure(
            cfg, samples[uav], wall, expected[uav], dict(rejected[uav]), uav in matched
        )
        if reason is not None:
            failures.append(reason)
    return failures
