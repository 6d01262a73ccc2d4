"""Fire-front model: elliptical growth of eq (17) and Richards' (1990) front propagation (eq 18).

Coordinates: world ENU metres; time in seconds; spread rates in m/s inside the model (the
Canadian FBP System tabulates m/min: see :mod:`fire_gcs.fbp`).

**Elliptical growth (eq 17).** From a point ignition under constant conditions the front at time
t is an ellipse. In the wind frame (x lateral to the right, y along the wind)::

    x(s, t) = a t cos s,      y(s, t) = c t + b t sin s        0 <= s < 2π

with the centre offset ``c t`` the source's eq (17) omits (DESIGN.md section 5): the head moves at
``v = b + c``, the back at ``w = b - c``, the flanks at ``a``. The wind direction θ is measured
clockwise from +y (eq 18), so the wind frame's y axis is ``(sin θ, cos θ)`` in the world and its
x axis ``(cos θ, -sin θ)``.

**Front propagation (eq 18, Richards 1990).** Under changing or uneven conditions the front is a
closed polygon with counter-clockwise vertices. Each vertex is an ignition point of a small
ellipse with its own ``(a, b, c, θ)``; in time dt it moves to the point of that ellipse that
lies furthest along the front's outward normal n (the envelope of all small ellipses, Huygens'
principle). In the wind frame, with ``n = (n_x, n_y)``::

    dx/dt = a² n_x / √(a² n_x² + b² n_y²),      dy/dt = b² n_y / √(a² n_x² + b² n_y²) + c

which is Richards' equation written with the outward normal instead of the curve's tangent.
Integration is forward Euler with a fixed step: exact for a point ignition under constant
conditions (each vertex then moves at a constant velocity). Normals come from central
differences of neighbours, exact on an ellipse whose vertices are evenly spaced in its parameter;
the front is resampled (periodic cubic spline, even arc length) only when its spacing becomes
coarser than ``max_spacing_m``, which keeps the vertex count bounded by the front's length.

Pure numpy; imports neither rclpy nor messages. The hot loops (a propagation step, the loop
cut, the suppression factor, point-in-polygon) also run compiled (:mod:`fire_gcs.kernels`, on
the numba backend), to the same numbers.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from swarm_interfaces.lazy import lazy_module

_kernels = lazy_module("fire_gcs.kernels")


@dataclass(frozen=True)
class SpreadRates:
    """Elliptical spread parameters [m/s] and wind direction θ [rad, clockwise from +y].

    ``a``: lateral (flank) rate, ``b``: semi-axis rate along the wind, ``c``: centre drift along
    the wind; head rate ``b + c``, back rate ``b - c`` (requires ``b >= c >= 0``).
    """

    a: float
    b: float
    c: float
    theta: float = 0.0

    def __post_init__(self):
        for name in ("a", "b", "c", "theta"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f"spread rate {name} must be finite (got {getattr(self, name)})")
        if self.a <= 0 or self.b <= 0:
            raise ValueError(f"spread rates a and b must be > 0 (got a={self.a}, b={self.b})")
        if not 0 <= self.c <= self.b:
            raise ValueError(f"need 0 <= c <= b (back rate b - c >= 0); got b={self.b}, c={self.c}")

    @property
    def head_rate(self) -> float:
        return self.b + self.c

    @property
    def back_rate(self) -> float:
        return self.b - self.c

    def scaled(self, factor: float) -> SpreadRates:
        return SpreadRates(self.a * factor, self.b * factor, self.c * factor, self.theta)


def wind_axes(theta) -> tuple[np.ndarray, np.ndarray]:
    """World unit vectors of the wind frame's x (lateral, right) and y (downwind) axes."""
    theta = np.asarray(theta, dtype=float)
    x_axis = np.stack([np.cos(theta), -np.sin(theta)], axis=-1)
    y_axis = np.stack([np.sin(theta), np.cos(theta)], axis=-1)
    return x_axis, y_axis


def ellipse_front(ignition, rates: SpreadRates, t: float, vertices: int = 360) -> np.ndarray:
    """Exact front of eq (17) at time ``t`` [s]: ``(vertices, 2)`` counter-clockwise points."""
    s = np.linspace(0.0, 2 * np.pi, vertices, endpoint=False)
    x = rates.a * t * np.cos(s)
    y = rates.c * t + rates.b * t * np.sin(s)
    ex, ey = wind_axes(rates.theta)
    pts = np.asarray(ignition, dtype=float) + np.outer(x, ex) + np.outer(y, ey)
    return pts if polygon_area(pts) >= 0 else pts[::-1].copy()


def next_vertices(points: np.ndarray) -> np.ndarray:
    """Each vertex's successor round the closed polygon: ``np.roll(points, -1, axis=0)``
    (vertex i + 1, the first after the last), at a fifth of its cost or less on a front's 120
    rows (2 µs against 11-20 µs)."""
    return np.concatenate((points[1:], points[:1]))


def edge_lengths(points: np.ndarray) -> np.ndarray:
    """Length [m] of edge i, from vertex i to vertex i + 1 (the last closes the polygon)."""
    return np.linalg.norm(next_vertices(points) - points, axis=1)


def polygon_area(points: np.ndarray) -> float:
    """Signed area (shoelace): positive for counter-clockwise vertices [m²]."""
    x, y = points[:, 0], points[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def polygon_perimeter(points: np.ndarray) -> float:
    return float(np.sum(edge_lengths(points)))


def support(points: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Support function ``h(n) = max_i n·p_i`` of a polygon for unit directions ``(K, 2)``."""
    return np.max(directions @ points.T, axis=1)


def outward_normals(points: np.ndarray) -> np.ndarray:
    """Unit outward normals of a counter-clockwise polygon (central differences)."""
    tangent = np.roll(points, -1, axis=0) - np.roll(points, 1, axis=0)
    normal = np.stack([tangent[:, 1], -tangent[:, 0]], axis=1)
    return normal / np.linalg.norm(normal, axis=1, keepdims=True)


def vertex_velocity(normals: np.ndarray, a, b, c, theta) -> np.ndarray:
    """Richards' vertex velocity ``(M, 2)`` [m/s] for outward normals and per-vertex rates."""
    ex, ey = wind_axes(theta)
    nx = np.sum(normals * ex, axis=-1)
    ny = np.sum(normals * ey, axis=-1)
    a, b, c = (np.asarray(v, dtype=float) for v in (a, b, c))
    root = np.sqrt(a * a * nx * nx + b * b * ny * ny)
    vx = a * a * nx / root
    vy = b * b * ny / root + c
    return vx[..., None] * ex + vy[..., None] * ey


def remove_loops(points: np.ndarray) -> np.ndarray:
    """Cut the swallowtail loops a propagating front forms where it folds onto itself (behind a
    slowed stretch, in concave corners): for each pair of crossing non-adjacent edges, the
    shorter side of the crossing is replaced by the crossing point."""
    pts = np.ascontiguousarray(points, dtype=float)
    for _ in range(50):
        n = len(pts)
        hit = _first_crossing(pts)
        if hit is None:
            return pts
        i, j = hit
        # Crossing point of edges i and j (edge k runs from p[k] along d[k] to its successor).
        p = pts
        d_i, d_j = p[(i + 1) % n] - p[i], p[(j + 1) % n] - p[j]
        den = d_i[0] * d_j[1] - d_i[1] * d_j[0]
        u = ((p[j, 0] - p[i, 0]) * d_j[1] - (p[j, 1] - p[i, 1]) * d_j[0]) / den
        x = p[i] + u * d_i
        inner = j - i  # vertices i+1 .. j form one side, the rest the other
        if inner <= n - inner:
            pts = np.vstack([pts[: i + 1], x[None], pts[j + 1 :]])
        else:
            pts = np.vstack([x[None], pts[i + 1 : j + 1]])
        if len(pts) < 3:
            return points
    return pts


def _first_crossing(p: np.ndarray) -> tuple[int, int] | None:
    """The first ``(i, j)`` (row-major) of non-adjacent edges of the polygon ``p`` that cross,
    or None."""
    if _kernels.COMPILED:
        i, j = _kernels.first_crossing(p)
        return None if i < 0 else (int(i), int(j))
    n = len(p)
    q = next_vertices(p)
    d = q - p
    # Edges i and j cross when each separates the other's end points.
    cross = d[:, None, 0] * (p[None, :, 1] - p[:, None, 1]) - d[:, None, 1] * (
        p[None, :, 0] - p[:, None, 0]
    )
    cross_end = d[:, None, 0] * (q[None, :, 1] - p[:, None, 1]) - d[:, None, 1] * (
        q[None, :, 0] - p[:, None, 0]
    )
    sides = (cross * cross_end) < 0
    hits = np.argwhere(np.triu(sides & sides.T, k=2))
    hits = hits[(hits[:, 1] - hits[:, 0]) % n != n - 1]
    return (int(hits[0, 0]), int(hits[0, 1])) if len(hits) else None


RateField = Callable[[np.ndarray, float], tuple]
"""``(vertices (M, 2), t) -> (a, b, c, theta)`` arrays (M,) or scalars, m/s and rad."""


class FireFront:
    """A fire front: a counter-clockwise polygon advanced by Richards' propagation.

    Parameters
    ----------
    points : (M, 3 > 2) initial front; a clockwise polygon is reoriented (``reoriented`` True).
    rates : a :class:`SpreadRates` (uniform, constant) or a :data:`RateField`.
    max_spacing_m : resample when two neighbours are further apart than this [m].
    """

    def __init__(
        self,
        points: np.ndarray,
        rates: SpreadRates | RateField,
        max_spacing_m: float = 2.0,
        t0: float = 0.0,
        max_spacing_ratio: float = 6.0,
    ):
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3:
            raise ValueError("a front needs at least 3 vertices as an (M, 2) array")
        if not np.all(np.isfinite(pts)):
            raise ValueError("front vertices must be finite")
        area = polygon_area(pts)
        if area == 0.0:
            raise ValueError("a front must enclose an area (its vertices are collinear)")
        self.reoriented = area < 0
        self.points = pts[::-1].copy() if self.reoriented else pts.copy()
        self.rates = rates
        self.max_spacing_m = float(max_spacing_m)
        self.max_spacing_ratio = float(max_spacing_ratio)
        self.t = float(t0)
        self.suppression = []

    @classmethod
    def from_ignition(
        cls,
        ignition,
        rates: SpreadRates | RateField,
        radius_m: float = 0.05,
        vertices: int = 360,
        **kwargs,
    ) -> FireFront:
        """A small front around a point ignition: the exact eq (17) ellipse of the rates at the
        time it takes to reach ``radius_m`` (a circle for a rate field)."""
        if isinstance(rates, SpreadRates):
            t = radius_m / rates.a
            return cls(ellipse_front(ignition, rates, t, vertices), rates, t0=t, **kwargs)
        s = np.linspace(0, 2 * np.pi, vertices, endpoint=False)
        pts = np.asarray(ignition, dtype=float) + radius_m * np.stack([np.cos(s), np.sin(s)], 1)
        return cls(pts, rates, **kwargs)

    def rates_at(self, t: float) -> tuple:
        """``(a, b, c, theta)`` of every vertex at ``t`` [s] (m/s, rad), suppression applied."""
        if isinstance(self.rates, SpreadRates):
            r = self.rates
            a, b, c, theta = np.empty((4, len(self.points)))  # one allocation, four rows
            a[:], b[:], c[:], theta[:] = r.a, r.b, r.c, r.theta
        else:
            a, b, c, theta = (
                np.broadcast_to(np.asarray(v, dtype=float), (len(self.points),)).copy()
                for v in self.rates(self.points, t)
            )
        # Releases that have run out never come back (time only moves forward); none has
        # before the earliest end among them.
        if t >= self._earliest_end:
            self.suppression = [entry for entry in self._suppression if t < entry[2]]
        active = self._suppression
        if not active:
            return a, b, c, theta
        # Smooth in space (Gaussian of width ``radius``) so the front stays smooth; every
        # active release at once, the slowest wins.
        if self._suppression_arrays is None:
            self._suppression_arrays = (
                np.array([entry[0] for entry in active]),
                np.array([entry[1] for entry in active]),
                np.array([entry[3] for entry in active]),
            )
        centres, radii, slows = self._suppression_arrays
        if _kernels.COMPILED:
            if self._sorted_releases is None:  # by x, with how far in x a release reaches
                by_x = np.argsort(centres[:, 0], kind="stable")
                sorted_slows = slows[by_x]
                self._sorted_releases = (
                    np.ascontiguousarray(centres[by_x]),
                    radii[by_x],
                    sorted_slows,
                    _kernels.release_reach(radii, sorted_slows),
                )
            factor = np.empty(len(self.points))
            _kernels.suppression_rows(
                np.ascontiguousarray(self.points), *self._sorted_releases, factor
            )
            return a * factor, b * factor, c * factor, theta
        dx = self.points[:, 0, None] - centres[None, :, 0]
        dy = self.points[:, 1, None] - centres[None, :, 1]
        d2 = (dx * dx + dy * dy) / radii**2
        factor = np.minimum(1.0, np.min(1.0 - (1.0 - slows) * np.exp(-d2), axis=1))
        return a * factor, b * factor, c * factor, theta

    @property
    def suppression(self) -> list[tuple[np.ndarray, float, float, float]]:
        """(centre [m], radius [m], until [s], factor) of the releases still active: suppressed
        zones (fighting phase). Assign a new list to replace them; :meth:`suppress` adds one."""
        return self._suppression

    @suppression.setter
    def suppression(self, entries) -> None:
        self._suppression = list(entries)
        self._earliest_end = min((entry[2] for entry in self._suppression), default=np.inf)
        self._suppression_arrays = None  # rebuilt on the next step
        self._sorted_releases = None

    def __getstate__(self) -> dict:
        # The releases' arrays are derived (rebuilt on the next step): a ground station's
        # checkpoint (every half second, fire_gcs.node) need not carry them. The releases
        # themselves go as columns: pickling 540 of them as tuples, each with its own 2-vector
        # array, took 2.8 ms of the station's 3.1 ms at 170 s of `fire`.
        state = self.__dict__.copy()
        state["_suppression_arrays"] = state["_sorted_releases"] = None
        entries = state.pop("_suppression")
        state["_suppression_columns"] = (
            [centre.tolist() for centre, _, _, _ in entries],
            *([entry[k] for entry in entries] for k in (1, 2, 3)),
        )
        return state

    def __setstate__(self, state: dict) -> None:
        centres, radii, untils, factors = state.pop("_suppression_columns")
        self.__dict__.update(state)
        self._suppression = [
            (np.array(centre, dtype=float), radius, until, factor)
            for centre, radius, until, factor in zip(centres, radii, untils, factors, strict=True)
        ]

    def suppress(self, centre, radius_m: float, until_s: float, factor: float) -> int:
        """Suppressant released around ``centre``: vertices spread at down to ``factor`` of
        their rate (smoothly: ``1 - (1 - factor) exp(-(d/radius)²)``) until ``until_s``;
        returns the number of vertices within ``radius_m`` now."""
        centre = np.asarray(centre, dtype=float)
        self.suppression = [
            *self._suppression,
            (centre, float(radius_m), float(until_s), float(factor)),
        ]
        return int(np.sum(np.linalg.norm(self.points - centre, axis=1) <= radius_m))

    def step(self, dt: float) -> None:
        """Advance the front by ``dt`` [s] (one Euler step), then resample if too coarse."""
        a, b, c, theta = self.rates_at(self.t)
        if _kernels.COMPILED:
            moved = np.empty_like(self.points)
            _kernels.advance_rows(
                np.ascontiguousarray(self.points), a, b, c, theta, float(dt), moved
            )
        else:
            moved = self.points + dt * vertex_velocity(outward_normals(self.points), a, b, c, theta)
        self.points = remove_loops(moved)
        self.t += dt
        spacing = edge_lengths(self.points)
        widest = spacing.max()
        if widest > self.max_spacing_m or widest > self.max_spacing_ratio * max(
            spacing.min(), 1e-12
        ):
            self.resample(min(self.max_spacing_m / 2.0, float(np.mean(spacing))))

    def advance(self, duration: float, dt: float) -> None:
        steps = int(round(duration / dt))
        for _ in range(steps):
            self.step(dt)

    def resample(self, spacing_m: float) -> None:
        """Even arc-length resampling (linear along the polygon: robust at kinks)."""
        closed = np.vstack([self.points, self.points[:1]])
        seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
        arc = np.concatenate([[0.0], np.cumsum(seg)])
        count = max(16, int(np.ceil(arc[-1] / spacing_m)))
        s = np.linspace(0.0, arc[-1], count, endpoint=False)
        self.points = np.stack(
            [np.interp(s, arc, closed[:, 0]), np.interp(s, arc, closed[:, 1])], axis=1
        )

    @property
    def area(self) -> float:
        return polygon_area(self.points)

    @property
    def perimeter(self) -> float:
        return polygon_perimeter(self.points)

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """Even-odd point-in-polygon test for points ``(K, 2)``."""
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        if _kernels.COMPILED:
            out = np.empty(len(xy), dtype=bool)
            _kernels.contains_rows(
                np.ascontiguousarray(self.points), np.ascontiguousarray(xy[:, :2]), out
            )
            return out
        x, y = xy[:, 0][:, None], xy[:, 1][:, None]
        p = self.points
        x1, y1 = p[:, 0][None], p[:, 1][None]
        x2, y2 = np.roll(p[:, 0], -1)[None], np.roll(p[:, 1], -1)[None]
        crosses = ((y1 > y) != (y2 > y)) & (
            x < (x2 - x1) * (y - y1) / np.where(y2 == y1, 1e-300, y2 - y1) + x1
        )
        return np.count_nonzero(crosses, axis=1) % 2 == 1
