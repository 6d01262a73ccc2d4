"""Missions of any size, for benchmarks and scaling tests: one leader and ``n - 1`` followers.

:func:`grid_mission` builds the team of ``n`` UAVs in one formation: the followers in rows
behind the leader (``spacing_m`` apart, rows of ``row_size``), each an l-ψ follower of the
leader, taking off from their slots and flying a straight 40 m leg at 2 m height. The mission is
validated like any mission file (:func:`~swarm_bringup.mission.parse_mission`).
"""

from __future__ import annotations

import math

from swarm_bringup.mission import Mission, parse_mission


def grid_offsets(followers: int, spacing_m: float, row_size: int) -> list[list[float]]:
    """Slots of the followers in the leader's frame [m]: rows behind it (x < 0), centred on
    its track (y = 0)."""
    out = []
    for k in range(followers):
        row, col = divmod(k, row_size)
        in_row = min(row_size, followers - row * row_size)
        out.append([-spacing_m * (row + 1), spacing_m * (col - (in_row - 1) / 2.0), 0.0])
    return out


def grid_mission(
    n: int, duration_s: float = 30.0, spacing_m: float = 2.0, row_size: int | None = None
) -> Mission:
    """``n`` UAVs (``uav0`` leads) in one grid formation; see the module docstring."""
    if n < 1:
        raise ValueError(f"a team needs at least one UAV (got {n})")
    row_size = row_size or max(1, math.ceil(math.sqrt(n - 1)))
    offsets = grid_offsets(n - 1, spacing_m, row_size)
    uavs = [{"name": "uav0", "initial_position": [0.0, 0.0, 0.0]}]
    uavs += [
        {"name": f"uav{k + 1}", "initial_position": [o[0], o[1], 0.0]}
        for k, o in enumerate(offsets)
    ]
    data = {
        "name": f"grid-{n}",
        "description": f"{n} UAVs in one grid formation behind the leader (benchmark)",
        "duration_s": float(duration_s),
        "rates": {"physics_hz": 1000.0, "control_hz": 100.0},
        "uavs": uavs,
        "reference": {
            "type": "waypoints",
            "points": [[0.0, 0.0, 2.0], [40.0, 0.0, 2.0]],
            "cruise_speed": 1.0,
            "dwell": 5.0,
            "yaw": 0.0,
        },
        "tolerances": {"min_separation_m": 0.5},
    }
    if n > 1:
        data["formation"] = {
            "rate_hz": 10.0,
            "schedule": [
                {
                    "at_s": 0.0,
                    "followers": {
                        f"uav{k + 1}": {"parent": "uav0", "offset": o}
                        for k, o in enumerate(offsets)
                    },
                }
            ],
        }
    return parse_mission(data, f"grid-{n}")
