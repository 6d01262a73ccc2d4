"""Paths the ground station plans for the leader: the search sweep and the perimeter orbit.

* :func:`lawnmower` — Assumption 2's planned coverage path: back-and-forth lanes over a
  rectangle, spaced by the team's swath (the width its sensor footprints cover in formation).
* :func:`rounded_polyline` — that sweep with its corners turned into arcs (semicircles between
  lanes), so the leader can fly it at constant speed without overshooting;
* :func:`orbit_ring` — a smooth convex curve around a (predicted) fire front that clears it by
  a safety offset everywhere;
* :func:`perimeter_path` — the leader's path onto that ring and around it (either way round),
  sampled evenly and timed at a cruise speed, joining from where the leader is (tangentially
  when outside the ring, a little ahead when already on it), so a re-plan never jumps or turns
  back.

Pure numpy; imports neither rclpy nor messages.
"""

from __future__ import annotations

import numpy as np

from fire_gcs.fire_model import outward_normals, polygon_area, support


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


def ramp_times(arc_m: np.ndarray, speed_m_s: float, accel_m_s2: float, from_rest: bool = True):
    """Times [s] at the cumulative arc lengths ``arc_m`` (from 0) of a trapezoidal speed
    profile: from rest (or from ``speed_m_s`` when not ``from_rest``) up to ``speed_m_s`` at
    ``accel_m_s2``, cruising, and down to rest at the end; a triangle when the path is short."""
    arc = np.asarray(arc_m, dtype=float)
    total = float(arc[-1])
    v, a = float(speed_m_s), float(accel_m_s2)
    ramp = v * v / (2 * a)
    if from_rest and total < 2 * ramp:
        v = np.sqrt(a * total)  # triangle: peak speed where both ramps meet
        ramp = total / 2
    elif not from_rest and total < ramp:
        ramp = total

    def time_to(s: np.ndarray, ramp_in: bool) -> np.ndarray:
        # Time to cover s from the start: accelerating over the first `ramp` metres or not.
        if not ramp_in:
            return s / v
        return np.where(s <= ramp, np.sqrt(2 * s / a), v / a + (s - ramp) / v)

    t_forward = time_to(arc, from_rest)
    t_end = float(time_to(np.array([total]), from_rest)[0])
    # Slowing down: mirror of a ramp from rest, over the last `ramp` metres.
    left = total - arc
    stop = v / a
    braking = left < ramp
    t_forward = np.where(
        braking, t_end - (ramp / v) + stop - np.sqrt(2 * np.maximum(left, 0) / a), t_forward
    )
    return t_forward


def rounded_polyline(
    points: np.ndarray, radius_m: float, spacing_m: float = 0.5, smoothing_m: float = 1.5
) -> np.ndarray:
    """The polyline ``(K, 3)`` with every corner replaced by a horizontal circular arc of
    ``radius_m`` [m] (smaller where the segments are too short: an arc uses at most half of a
    segment it shares with another corner, all of an end segment), sampled every
    ``spacing_m`` [m], then smoothed along the path with a Gaussian of ``smoothing_m`` [m]. A
    lawn-mower sweep with lanes ``2 r`` apart turns into semicircles between lanes: a path a
    quadrotor flying at constant speed can follow, with no overshoot at the lane ends."""
    pts = np.asarray(points, dtype=float)
    pts = pts[np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9])]
    out = [pts[0]]

    def line_to(q):
        p = out[-1]
        if np.linalg.norm(q - p) < 1e-6:
            return
        n = int(np.ceil(np.linalg.norm(q - p) / spacing_m))
        out.extend(p + (q - p) * (i / n) for i in range(1, n + 1))

    for k in range(1, len(pts) - 1):
        before, corner, after = pts[k - 1], pts[k], pts[k + 1]
        d1, d2 = corner - before, after - corner
        l1, l2 = np.linalg.norm(d1[:2]), np.linalg.norm(d2[:2])
        if l1 < 1e-9 or l2 < 1e-9:
            line_to(corner)
            continue
        u1, u2 = d1[:2] / l1, d2[:2] / l2
        turn = float(np.arctan2(u1[0] * u2[1] - u1[1] * u2[0], u1 @ u2))
        if abs(turn) < 1e-6:
            line_to(corner)
            continue
        half = np.tan(abs(turn) / 2)
        # Segments shared with another corner give it half their length; end segments all.
        reach = min(
            radius_m * half, l1 if k == 1 else 0.5 * l1, l2 if k == len(pts) - 2 else 0.5 * l2
        )
        r = reach / half
        a = corner - np.append(u1, d1[2] / l1) * reach
        line_to(a)
        left = np.array([-u1[1], u1[0]]) * np.sign(turn)
        centre = a[:2] + r * left
        start = np.arctan2(a[1] - centre[1], a[0] - centre[0])
        n = max(2, int(np.ceil(r * abs(turn) / spacing_m)))
        for i in range(1, n + 1):
            ang = start + np.sign(turn) * abs(turn) * i / n
            z = corner[2]
            out.append(np.array([centre[0] + r * np.cos(ang), centre[1] + r * np.sin(ang), z]))
    line_to(pts[-1])
    path = np.array(out)
    if smoothing_m > 0 and len(path) > 2:
        # Arcs meet lines with a step in curvature (a step in the heading rate); a Gaussian
        # along the path ramps it over a few metres.
        path[:, :2] = gaussian_smoothed(path[:, :2], smoothing_m / spacing_m)
    return path


def gaussian_smoothed(rows: np.ndarray, sigma: float) -> np.ndarray:
    """Each column of ``rows`` (M, ·) convolved with a Gaussian of standard deviation ``sigma``
    [rows], cut at 4 σ, the ends extended by their first and last rows: what
    ``scipy.ndimage.gaussian_filter1d(rows, sigma, axis=0, mode="nearest")`` computes
    (``tests/test_fire_detection_planning.py`` compares the two to 1e-12). Written here: the
    import of ``scipy.ndimage`` costs every process that builds the search path (the formation
    nodes, the leader's reference) 26 MB resident."""
    radius = int(4.0 * float(sigma) + 0.5)
    offsets = np.arange(-radius, radius + 1)
    weights = np.exp(-0.5 / (sigma * sigma) * offsets**2)
    weights /= weights.sum()
    count = len(rows)
    padded = np.concatenate([np.repeat(rows[:1], radius, 0), rows, np.repeat(rows[-1:], radius, 0)])
    out = np.zeros_like(rows, dtype=float)
    for k, weight in enumerate(weights):
        out += weight * padded[k : k + count]
    return out


def clip_half_plane(points: np.ndarray, normal, limit: float) -> np.ndarray:
    """The part of a polygon ``(M, 2)`` where ``normal · p <= limit`` (Sutherland-Hodgman
    against one half-plane; vertex order kept)."""
    pts = np.asarray(points, dtype=float)
    n = np.asarray(normal, dtype=float)
    side = pts @ n - limit
    out = []
    for k in range(len(pts)):
        p, q, sp, sq = pts[k], pts[(k + 1) % len(pts)], side[k], side[(k + 1) % len(pts)]
        if sp <= 0:
            out.append(p)
        if (sp <= 0) != (sq <= 0):
            out.append(p + (q - p) * (sp / (sp - sq)))
    return np.array(out).reshape(-1, 2)


def offset_polygon(points: np.ndarray, offset_m: float) -> np.ndarray:
    """Each vertex of a counter-clockwise polygon moved ``offset_m`` along its outward normal."""
    return points + offset_m * outward_normals(points)


def resample_closed(points: np.ndarray, count: int) -> np.ndarray:
    closed = np.vstack([points, points[:1]])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    s = np.linspace(0.0, arc[-1], count, endpoint=False)
    return np.stack([np.interp(s, arc, closed[:, 0]), np.interp(s, arc, closed[:, 1])], axis=1)


def orbit_ring(
    front: np.ndarray, offset_m: float, smoothing_rad: float = 0.25, samples: int = 720
) -> np.ndarray:
    """A smooth convex closed curve ``(samples, 2)``, counter-clockwise, around ``front`` that
    keeps at least ``offset_m`` from it everywhere [m].

    Built from support functions: ``h(φ) = max_i u(φ)·p_i`` is the convex hull's; a Gaussian of
    ``smoothing_rad`` [rad] over φ rounds its corners (its radius of curvature ``h + h''`` stays
    >= 0, so the curve stays convex); the result is pushed out until it clears the hull by
    ``offset_m`` in every direction (``h_path >= h_hull + offset_m``), so the leader's heading
    turns at most ``speed / offset_m`` [rad/s] and changes smoothly: what a 4 m in-line
    formation can follow without swinging. The curve is ``x = h cos φ - h' sin φ``,
    ``y = h sin φ + h' cos φ``.
    """
    front = np.asarray(front, dtype=float)
    phi = np.linspace(0.0, 2 * np.pi, samples, endpoint=False)
    unit = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    hull = support(front, unit)
    k = np.fft.rfftfreq(samples, 1.0 / samples)  # integer wave numbers
    spectrum = np.fft.rfft(hull) * np.exp(-0.5 * (k * smoothing_rad) ** 2)
    smooth = np.fft.irfft(spectrum, samples)
    lift = offset_m + max(0.0, float(np.max(hull - smooth)))
    h = smooth + lift
    dh = np.fft.irfft(1j * k * spectrum, samples)
    return np.stack(
        [h * np.cos(phi) - dh * np.sin(phi), h * np.sin(phi) + dh * np.cos(phi)], axis=1
    )


def _entry_index(
    ring: np.ndarray, start_from: np.ndarray, ahead_m: float, spacing: float
) -> tuple[int, int]:
    """Where a leader at ``start_from`` joins ``ring`` (flown in its vertex order):
    ``(index, True)`` for the tangent point (a straight join that meets the ring along its
    direction of travel) when the leader is well outside it; else ``(nearest, False)``."""
    tangent = np.roll(ring, -1, axis=0) - np.roll(ring, 1, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    to_ring = ring - start_from
    dist = np.linalg.norm(to_ring, axis=1)
    nearest = int(np.argmin(dist))
    if not _inside(ring, start_from) and dist[nearest] > max(ahead_m, spacing):
        cos = np.sum(to_ring * tangent, axis=1) / np.maximum(dist, 1e-12)
        best = int(np.argmax(cos))
        if cos[best] > np.cos(np.radians(20.0)):
            return best, True
    return nearest, False


def _inside(ring: np.ndarray, p: np.ndarray) -> bool:
    x, y = ring[:, 0] - p[0], ring[:, 1] - p[1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    crossing = ((y > 0) != (yn > 0)) & (x + (xn - x) * (0 - y) / np.where(yn == y, 1, yn - y) > 0)
    return bool(np.count_nonzero(crossing) % 2)


def perimeter_path(
    front: np.ndarray,
    offset_m: float,
    altitude_m: float,
    speed_m_s: float,
    start_from: np.ndarray,
    t_start: float,
    laps: float = 2.0,
    spacing_m: float = 2.0,
    smoothing_rad: float = 0.25,
    clockwise: bool = False,
    lead_in: int = 3,
) -> tuple[np.ndarray, np.ndarray]:
    """``(times (K,), points (K, 3))`` of ``laps`` orbits of :func:`orbit_ring`
    (counter-clockwise, or ``clockwise``) at ``altitude_m``, flown at ``speed_m_s``.

    A leader well outside the ring (at ``start_from`` (x, y) at ``t_start`` [s]) flies
    straight to its tangent point first. A leader on or near it is due at the ring's nearest
    point at ``t_start``; the path begins ``lead_in`` points earlier, so it is already at cruise
    speed there, and the leader's reference hands over to it smoothly
    (:func:`~quad_controller.references.continue_path`)."""
    if polygon_area(front) <= 0:
        front = front[::-1]
    ring = orbit_ring(front, offset_m, smoothing_rad)
    if clockwise:
        ring = ring[::-1]
    length = float(np.sum(np.linalg.norm(np.roll(ring, -1, axis=0) - ring, axis=1)))
    count = max(16, int(np.ceil(length / spacing_m)))
    ring = resample_closed(ring, count)
    start = np.asarray(start_from, dtype=float)[:2]
    first, tangent = _entry_index(ring, start, spacing_m, length / count)
    behind = 0 if tangent else lead_in
    ring = np.roll(ring, behind - first, axis=0)
    xy = ring[np.arange(int(np.ceil(laps * count)) + 1 + behind) % count]
    if tangent:
        xy = np.vstack([start[None], xy])
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    times = t_start + (arc - arc[behind]) / speed_m_s
    points = np.column_stack([xy, np.full(len(xy), altitude_m)])
    return times, points
