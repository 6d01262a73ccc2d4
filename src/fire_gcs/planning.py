"""Paths the ground station plans for the leader: the search sweep and the perimeter orbit.

* :func:`lawnmower` — Assumption 2's planned coverage path: back-and-forth lanes over a
  rectangle, spaced by the team's swath (the width its sensor footprints cover in formation).
* :func:`perimeter_path` — a closed path around a (predicted) fire front at a safety offset,
  sampled evenly and timed at a cruise speed, counter-clockwise, starting from the point of the
  offset front closest to where the leader is, so a re-plan continues without a jump.

Pure numpy; imports neither rclpy nor messages.
"""

from __future__ import annotations

import numpy as np

from fire_gcs.fire_model import outward_normals, polygon_area


def lawnmower(
    corner_min, corner_max, swath_m: float, altitude_m: float, along: str = "y"
) -> np.ndarray:
    """Waypoints ``(K, 3)`` of a boustrophedon sweep over the rectangle [min, max] [m].

    Lanes run along ``along`` ("x" or "y"), spaced ``swath_m`` apart, the first and last half
    a swath inside the edges, so every point of the area is within half a swath of a lane.
    """
    lo, hi = np.asarray(corner_min, dtype=float), np.asarray(corner_max, dtype=float)
    if not np.all(hi > lo):
        raise ValueError(f"empty coverage area: min {lo.tolist()} max {hi.tolist()}")
    if swath_m <= 0:
        raise ValueError(f"swath must be > 0 (got {swath_m})")
    across = 0 if along == "y" else 1
    run = 1 - across
    width = hi[across] - lo[across]
    lanes = max(1, int(np.ceil(width / swath_m)))
    offsets = lo[across] + (np.arange(lanes) + 0.5) * (width / lanes)
    points = []
    for i, off in enumerate(offsets):
        ends = (lo[run], hi[run]) if i % 2 == 0 else (hi[run], lo[run])
        for end in ends:
            p = np.zeros(3)
            p[across], p[run], p[2] = off, end, altitude_m
            points.append(p)
    return np.array(points)


def offset_polygon(points: np.ndarray, offset_m: float) -> np.ndarray:
    """Each vertex of a counter-clockwise polygon moved ``offset_m`` along its outward normal."""
    return points + offset_m * outward_normals(points)


def resample_closed(points: np.ndarray, count: int) -> np.ndarray:
    closed = np.vstack([points, points[:1]])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    s = np.linspace(0.0, arc[-1], count, endpoint=False)
    return np.stack([np.interp(s, arc, closed[:, 0]), np.interp(s, arc, closed[:, 1])], axis=1)


def perimeter_path(
    front: np.ndarray,
    offset_m: float,
    altitude_m: float,
    speed_m_s: float,
    start_from: np.ndarray,
    t_start: float,
    laps: float = 2.0,
    spacing_m: float = 2.0,
    ahead_m: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """``(times (K,), points (K, 3))`` of ``laps`` counter-clockwise orbits of the front at
    ``offset_m`` outside it, at ``altitude_m``, flown at ``speed_m_s`` from ``t_start`` [s],
    beginning at the orbit point nearest ``start_from`` (x, y), moved ``ahead_m`` further along
    the orbit (so a leader already circling counter-clockwise never turns back)."""
    if polygon_area(front) <= 0:
        front = front[::-1]
    ring = offset_polygon(front, offset_m)
    length = float(np.sum(np.linalg.norm(np.roll(ring, -1, axis=0) - ring, axis=1)))
    count = max(16, int(np.ceil(length / spacing_m)))
    ring = resample_closed(ring, count)
    first = int(np.argmin(np.sum((ring - np.asarray(start_from, dtype=float)[:2]) ** 2, axis=1)))
    first = (first + int(round(ahead_m / (length / count)))) % count
    ring = np.roll(ring, -first, axis=0)
    total = int(np.ceil(laps * count)) + 1
    idx = np.arange(total) % count
    xy = ring[idx]
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    times = t_start + np.concatenate([[0.0], np.cumsum(seg)]) / speed_m_s
    points = np.column_stack([xy, np.full(total, altitude_m)])
    return times, points
