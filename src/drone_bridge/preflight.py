"""Pre-flight checks of a bridged UAV (pure): is its odometry there, fresh, at its rate, in the
frames the bridge says, inside the geofence and where the mission expects the UAV?

The orchestrator listens to each bridged UAV's odometry before it starts the stack
(:mod:`drone_bridge.probe`) and refuses the run with the first failed check's reason, one line.
A frame mistake shows as an impossible pose: a body frame read as the other is upside down; a
world frame read as the other puts the drone below the ground once it flies, and swaps x and y
(the check says so when the other frame would put it where the mission expects it).
"""

from __future__ import annotations

import math

import numpy as np

from drone_bridge.adapter import DroneState
from drone_bridge.config import BridgeConfig
from drone_bridge.frames import up_tilt_rad, world_vector

BELOW_GROUND_M = 0.3
"""An altitude below ``-BELOW_GROUND_M`` [m] is below the ground, not sensor noise."""
DISCOVERY_S = 10.0
"""Longest the listener waits for the driver's odometry writer to match [s]; each UAV's
``preflight.timeout_s`` counts from that match. DDS discovery of a driver already publishing took
over 3 s on a loaded machine, and a refusal for that would be the listener's fault."""


def _other(name: str, pair: tuple[str, str]) -> str:
    return pair[1] if name == pair[0] else pair[0]


def preflight_failure(
    config: BridgeConfig,
    samples: list[DroneState],
    now_s: float,
    expected_position,
    rejected: dict[str, int] | None = None,
    publisher_found: bool = True,
) -> str | None:
    """The reason the UAV of ``config`` may not fly (one line, starting with its name), or None.

    ``samples``: the odometry heard during the pre-flight window, oldest first, converted with
    the bridge's frames; ``now_s``: when the window ended [s, the stamps' clock];
    ``expected_position``: the mission's initial position (ENU) [m]; ``rejected``: messages on
    the topic the adapter would reject, by reason; ``publisher_found``: a writer of the topic
    matched within ``DISCOVERY_S``."""
    odo, pre, lim = config.odometry, config.preflight, config.limits
    who = f"{config.uav}: odometry {odo.topic}"
    if not samples:
        detail = ""
        if rejected:
            reasons = ", ".join(f"{n} {why}" for why, n in sorted(rejected.items()))
            detail = f"; rejected: {reasons}"
        hint = f"(is the driver running, on this ROS domain, publishing {config.odometry_type}?)"
        if not publisher_found:
            return f"{who}: no publisher found within {DISCOVERY_S:g} s {hint}"
        return f"{who}: no odometry within {pre.timeout_s:g} s of its publisher {hint}{detail}"
    newest = samples[-1]
    age = now_s - newest.stamp_s
    if age > pre.max_age_s:
        return f"{who}: stale, the newest stamp is {age:.2f} s old (max_age_s {pre.max_age_s:g})"
    if age < -pre.max_age_s:
        return f"{who}: stamped {-age:.2f} s in the future (clocks out of sync?)"
    if len(samples) >= 2:
        span = samples[-1].received_s - samples[0].received_s
        rate = (len(samples) - 1) / span if span > 0 else math.inf
    else:
        rate = 1.0 / pre.window_s
    if rate < 0.5 * odo.rate_hz:
        return (
            f"{who}: {rate:.1f} Hz, expected {odo.rate_hz:g} Hz (odometry.rate_hz; at least half)"
        )
    tilt = math.degrees(up_tilt_rad(newest.orientation, "enu", "flu"))
    if tilt > math.degrees(pre.max_tilt_rad):
        hint = ""
        if tilt > 90.0:
            hint = f": is the body frame {_other(odo.body, ('flu', 'frd'))}, not {odo.body}?"
        return (
            f"{who}: the body's up axis is {tilt:.0f} deg from the world's up"
            f" (max {math.degrees(pre.max_tilt_rad):g} deg){hint}"
        )
    p = newest.position
    shown = f"({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f})"
    other = _other(odo.frame, ("enu", "ned"))
    if p[2] < -BELOW_GROUND_M:
        return (
            f"{who}: z = {p[2]:.2f} m, below the ground: is the odometry {other}, not {odo.frame}?"
        )
    lo, hi = lim.fence_min, lim.fence_max
    if not (lo[0] <= p[0] <= hi[0] and lo[1] <= p[1] <= hi[1]) or p[2] > lim.altitude_ceiling_m:
        return (
            f"{who}: position {shown} outside the geofence (x {lo[0]:g}..{hi[0]:g},"
            f" y {lo[1]:g}..{hi[1]:g}, z <= {lim.altitude_ceiling_m:g})"
        )
    expected = np.asarray(expected_position, dtype=float)
    gap = float(np.linalg.norm(p - expected))
    if gap > pre.position_tolerance_m:
        # What the drone sent, in its own frame, read in the other world frame.
        as_other = world_vector(world_vector(p, "enu", odo.frame), other, "enu")
        hint = ""
        if float(np.linalg.norm(as_other - expected)) <= pre.position_tolerance_m:
            hint = (
                f": read as {other} it is where expected; is the odometry {other}, not {odo.frame}?"
            )
        return (
            f"{who}: position {shown} is {gap:.2f} m from {config.uav}'s initial position"
            f" ({expected[0]:g}, {expected[1]:g}, {expected[2]:g})"
            f" (tolerance {pre.position_tolerance_m:g} m){hint}"
        )
    return None
