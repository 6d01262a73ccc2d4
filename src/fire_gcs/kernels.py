"""Compiled loops (numba) of the fire-front model: the numbers of :mod:`fire_gcs.fire_model`,
without numpy's per-call cost.

The readable reference is the numpy code in :mod:`fire_gcs.fire_model`. A front has a few hundred
vertices; one propagation step there is a dozen array expressions over them, and the loop cut
(:func:`~fire_gcs.fire_model.remove_loops`) builds four ``(M, M)`` matrices to find one crossing.
At 10 Hz planning that was about 2 ms per fire step, a third of an in-process ``fire`` run. The
functions below do the same arithmetic in the same order as loops:

* :func:`advance_rows` — outward normals by central differences, Richards' vertex velocity
  (eq 18) and the Euler step ``p + dt·v`` (``FireFront.step`` before the loop cut);
* :func:`first_crossing` — the first pair ``(i, j)``, in row-major order, of non-adjacent edges
  that cross (what ``np.argwhere(...)[0]`` finds in ``remove_loops``), stopping there;
* :func:`suppression_rows` — the factor of every vertex under the active releases (the slowest
  wins), ``FireFront.rates_at``, looking only at the releases near each vertex;
* :func:`contains_rows` — the even-odd point-in-polygon test (``FireFront.contains``);
* :func:`min_distance_sq` — squared distance from a point to the nearest vertex
  (``detection.sees_fire``).

Agreement with the numpy path: products, sums and ``sqrt`` are bit-identical (no fused
multiply-adds: numba compiles without fast-math). ``sin``, ``cos`` and ``exp`` are the C
library's here; numpy's vectorised ones may differ in the last place, so the two backends agree to
rounding (``tests/test_fire_model.py`` checks both); a ROS run and an in-process run use the same
backend and agree exactly.

The backend is the process-wide :data:`quad_dynamics.kernels.BACKEND` (``SWARM_BACKEND``).
"""

from __future__ import annotations

import math

import numpy as np

from quad_dynamics.kernels import BACKEND
from swarm_interfaces import aot


def advance_rows(points, a, b, c, theta, dt, out):
    """``out[i] = points[i] + dt·v_i``: Richards' velocity (eq 18) of vertex ``i`` of a
    counter-clockwise polygon ``(M, 2)`` [m] with its own rates ``a, b, c`` [m/s] and wind
    direction θ [rad, clockwise from +y]."""
    n = points.shape[0]
    for i in range(n):
        nxt = i + 1 if i + 1 < n else 0
        prv = i - 1 if i > 0 else n - 1
        tx = points[nxt, 0] - points[prv, 0]
        ty = points[nxt, 1] - points[prv, 1]
        norm = math.sqrt(ty * ty + tx * tx)
        n0 = ty / norm
        n1 = -tx / norm
        cth, sth = math.cos(theta[i]), math.sin(theta[i])
        nx = n0 * cth + n1 * -sth
        ny = n0 * sth + n1 * cth
        ai, bi = a[i], b[i]
        root = math.sqrt(ai * ai * nx * nx + bi * bi * ny * ny)
        vx = ai * ai * nx / root
        vy = bi * bi * ny / root + c[i]
        out[i, 0] = points[i, 0] + dt * (vx * cth + vy * sth)
        out[i, 1] = points[i, 1] + dt * (vx * -sth + vy * cth)


def first_crossing(points):
    """``(i, j)`` of the first crossing non-adjacent edges ``i < j`` (edge k runs from vertex k
    to k + 1), or ``(-1, -1)``: each edge separates the other's end points."""
    n = points.shape[0]
    for i in range(n):
        i2 = i + 1 if i + 1 < n else 0
        pix, piy = points[i, 0], points[i, 1]
        dix, diy = points[i2, 0] - pix, points[i2, 1] - piy
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue  # adjacent through the closing edge
            j2 = j + 1 if j + 1 < n else 0
            pjx, pjy = points[j, 0], points[j, 1]
            qjx, qjy = points[j2, 0], points[j2, 1]
            # Edge i against edge j's end points ...
            cross = dix * (pjy - piy) - diy * (pjx - pix)
            cross_end = dix * (qjy - piy) - diy * (qjx - pix)
            if not cross * cross_end < 0:
                continue
            # ... and edge j against edge i's.
            djx, djy = qjx - pjx, qjy - pjy
            qix, qiy = points[i2, 0], points[i2, 1]
            back = djx * (piy - pjy) - djy * (pix - pjx)
            back_end = djx * (qiy - pjy) - djy * (qix - pjx)
            if back * back_end < 0:
                return i, j
    return -1, -1


NEGLIGIBLE_D2 = 38.0
"""Beyond ``|p - centre|² / radius² = 38`` a release cannot slow a vertex: for a factor in
[0, 1], ``(1 - factor)·exp(-38) < 3.2e-17`` is under half the spacing of doubles below 1, so
``1 - (1 - factor)·exp(-d²)`` rounds to exactly 1.0, which never lowers the minimum. Skipping
its ``exp`` changes no bit (in a ``fire`` run most releases lie that far from most vertices)."""


def suppression_rows(points, centres, radii, slows, reach, out):
    """``out[i] = min(1, min_k 1 - (1 - slow_k) exp(-|p_i - centre_k|² / radius_k²))``; a
    release with a factor in [0, 1] that lies beyond ``NEGLIGIBLE_D2`` contributes exactly 1.0
    and is skipped.

    ``centres`` are sorted by x (``radii`` and ``slows`` in the same order) and ``reach`` [m]
    bounds the distance in x beyond which every release is skipped (:func:`release_reach`):
    each vertex looks only at the releases within ``reach`` of its x, found by bisection. The
    minimum does not depend on the order it is taken in, so the factors are those of every
    release evaluated, bit for bit.

    When every release has the same factor in [0, 1) (a mission's ``suppression_factor``), the
    term grows with ``d²``, so the nearest release (smallest ``d²``) gives the minimum:
    :func:`nearest_release_rows` finds it without an ``exp`` per pair. A ``fire`` run keeps
    about 540 releases over a front of 120 vertices, two thirds of the pairs within
    ``NEGLIGIBLE_D2``: 400 µs a fire step evaluated, 20 µs by the nearest."""
    count = centres.shape[0]
    if count > 0 and slows[0] < 1.0 and _uniform(slows):
        nearest_release_rows(points, centres, radii, slows[0], out)
        return
    for i in range(points.shape[0]):
        px, py = points[i, 0], points[i, 1]
        lowest = np.inf
        for k in range(_first_at_or_after(centres, px - reach), count):
            if centres[k, 0] > px + reach:
                break
            dx = px - centres[k, 0]
            dy = py - centres[k, 1]
            d2 = (dx * dx + dy * dy) / (radii[k] * radii[k])
            if d2 > NEGLIGIBLE_D2 and 0.0 <= slows[k] <= 1.0:
                continue
            value = 1.0 - (1.0 - slows[k]) * math.exp(-d2)
            if value < lowest:
                lowest = value
        out[i] = min(1.0, lowest)


def nearest_release_rows(points, centres, radii, slow, out):
    """:func:`suppression_rows` when every release has the factor ``slow`` in [0, 1): the term
    ``1 - (1 - slow) exp(-d²)`` of the release with the smallest ``d² = |p - centre|² /
    radius²`` (the C library's ``exp`` is monotone). The search runs outwards in x from the
    vertex, both ways, and stops where ``dx² / max radius²`` passes the smallest ``d²`` found
    (no release further in x can be nearer)."""
    count = centres.shape[0]
    widest = 0.0
    for k in range(count):
        widest = max(widest, radii[k] * radii[k])
    for i in range(points.shape[0]):
        px, py = points[i, 0], points[i, 1]
        best = np.inf
        start = _first_at_or_after(centres, px)
        for k in range(start, count):
            dx = centres[k, 0] - px
            if dx * dx / widest > best:
                break
            dy = centres[k, 1] - py
            best = min(best, (dx * dx + dy * dy) / (radii[k] * radii[k]))
        for k in range(start - 1, -1, -1):
            dx = px - centres[k, 0]
            if dx * dx / widest > best:
                break
            dy = py - centres[k, 1]
            best = min(best, (dx * dx + dy * dy) / (radii[k] * radii[k]))
        out[i] = min(1.0, 1.0 - (1.0 - slow) * math.exp(-best))


def _uniform(values) -> bool:
    for k in range(1, values.shape[0]):
        if values[k] != values[0]:
            return False
    return True


def _first_at_or_after(centres, x) -> int:
    """The first row of ``centres`` (sorted by x) whose x is not below ``x``, by bisection."""
    lo, hi = 0, centres.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if centres[mid, 0] < x:
            lo = mid + 1
        else:
            hi = mid
    return lo


def release_reach(radii, slows) -> float:
    """The distance [m] beyond which no release of ``radii`` [m], ``slows`` can lower a factor
    (:func:`suppression_rows`): ``sqrt(NEGLIGIBLE_D2)`` of the largest radius with a margin of
    1e-6 of it and 1 µm for rounding, or infinity when a factor lies outside [0, 1] (such a
    release is never skipped)."""
    if len(radii) == 0:
        return 0.0
    if not np.all((slows >= 0.0) & (slows <= 1.0)):
        return math.inf
    return math.sqrt(NEGLIGIBLE_D2) * float(np.max(radii)) * (1.0 + 1e-6) + 1e-6


def contains_rows(points, xy, out):
    """``out[k]``: point ``xy[k]`` lies inside the polygon (even-odd rule)."""
    n = points.shape[0]
    for k in range(xy.shape[0]):
        x, y = xy[k, 0], xy[k, 1]
        inside = False
        for i in range(n):
            i2 = i + 1 if i + 1 < n else 0
            x1, y1 = points[i, 0], points[i, 1]
            x2, y2 = points[i2, 0], points[i2, 1]
            if (y1 > y) != (y2 > y):
                den = 1e-300 if y2 == y1 else y2 - y1
                if x < (x2 - x1) * (y - y1) / den + x1:
                    inside = not inside
        out[k] = inside


def min_distance_sq(points, x, y):
    """Smallest squared distance [m²] from ``(x, y)`` to a vertex of ``points``."""
    best = np.inf
    for i in range(points.shape[0]):
        dx = points[i, 0] - x
        dy = points[i, 1] - y
        d = dx * dx + dy * dy
        if d < best:
            best = d
    return best


_NAMES = ("advance_rows", "first_crossing", "suppression_rows", "contains_rows", "min_distance_sq")
if BACKEND == "numba" and not aot.bind("fire_gcs", globals(), _NAMES):
    import numba

    _jit = numba.njit(cache=True)
    _uniform = _jit(_uniform)
    _first_at_or_after = _jit(_first_at_or_after)
    nearest_release_rows = _jit(nearest_release_rows)
    advance_rows = _jit(advance_rows)
    first_crossing = _jit(first_crossing)
    suppression_rows = _jit(suppression_rows)
    contains_rows = _jit(contains_rows)
    min_distance_sq = _jit(min_distance_sq)
COMPILED = BACKEND == "numba"
"""True when the functions above are compiled (numba backend: ahead of time or by the JIT)."""


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel on a scratch square."""
    if not COMPILED:
        return
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    ones = np.ones(4)
    out = np.empty((4, 2))
    advance_rows(square, ones, ones, 0.5 * ones, np.zeros(4), 0.1, out)
    first_crossing(square)
    suppression_rows(square, square[:1].copy(), np.ones(1), np.full(1, 0.5), 7.0, np.empty(4))
    contains_rows(square, square[:1].copy(), np.empty(1, dtype=np.bool_))
    min_distance_sq(square, 0.5, 0.5)
