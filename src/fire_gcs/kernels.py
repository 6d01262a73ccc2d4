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
  wins), ``FireFront.rates_at``;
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


def suppression_rows(points, centres, radii, slows, out):
    """``out[i] = min(1, min_k 1 - (1 - slow_k) exp(-|p_i - centre_k|² / radius_k²))``; a
    release with a factor in [0, 1] that lies beyond ``NEGLIGIBLE_D2`` contributes exactly 1.0
    and is skipped."""
    for i in range(points.shape[0]):
        lowest = np.inf
        for k in range(centres.shape[0]):
            dx = points[i, 0] - centres[k, 0]
            dy = points[i, 1] - centres[k, 1]
            d2 = (dx * dx + dy * dy) / (radii[k] * radii[k])
            if d2 > NEGLIGIBLE_D2 and 0.0 <= slows[k] <= 1.0:
                continue
            value = 1.0 - (1.0 - slows[k]) * math.exp(-d2)
            if value < lowest:
                lowest = value
        out[i] = min(1.0, lowest)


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
    suppression_rows(square, square[:1].copy(), np.ones(1), np.full(1, 0.5), np.empty(4))
    contains_rows(square, square[:1].copy(), np.empty(1, dtype=np.bool_))
    min_distance_sq(square, 0.5, 0.5)
