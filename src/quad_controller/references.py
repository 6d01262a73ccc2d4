"""Reference trajectories: each gives position, velocity, acceleration and yaw at time t.

* :class:`Hover` — hold a point; :class:`Step` — jump from one point to another at ``t_step``.
* :class:`Waypoints` — a list of points joined by rest-to-rest minimum-jerk segments flown at a
  cruise speed, with an optional dwell at each point.
* :class:`FigureEight` — eq (26) with the time the source omits put back:
  ``x = cx + A_x sin(2πt/T)``, ``y = cy + A_y sin(4πt/T)``. A 1:2 Lissajous curve: a figure of
  eight ("∞"), although the source labels it the ellipse (DESIGN.md section 5).
* :class:`Ellipse` — eq (27): ``x = cx + a cos(2πt/T + φ0)``, ``y = cy + b sin(2πt/T + φ0)``,
  the source's 16 m x 32 m curve that it labels "∞".
* :class:`TimedPath` — time-stamped points sampled with a C² cubic spline (the fire mission's
  leader path); held at both ends.

Yaw is either a constant ``yaw`` [rad] or, with ``yaw="velocity"``, the heading of the horizontal
velocity: held when slower than ``HEADING_MIN_SPEED_M_S``, its rate limited to
``MAX_YAW_RATE_RAD_S`` (a slow, tight turn must not ask for a yaw spin).

Pure numpy; imports neither rclpy nor messages.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from swarm_interfaces.state import Setpoint

TWO_PI = 2.0 * np.pi
HEADING_MIN_SPEED_M_S = 0.2
MAX_YAW_RATE_RAD_S = 1.0


@dataclass(frozen=True)
class ReferenceSample:
    """One sample of a reference: world position [m], velocity [m/s], acceleration [m/s²],
    yaw ψ_r [rad] and yaw rate [rad/s]."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    yaw: float
    yaw_rate: float

    def as_setpoint(self, stamp: float) -> Setpoint:
        return Setpoint(
            stamp=float(stamp),
            position=self.position.reshape(1, 3).copy(),
            velocity=self.velocity.reshape(1, 3).copy(),
            acceleration=self.acceleration.reshape(1, 3).copy(),
            yaw=np.array([self.yaw]),
            yaw_rate=np.array([self.yaw_rate]),
        )


class Reference:
    """Base class: subclasses implement :meth:`kinematics` (position, velocity, acceleration)."""

    yaw: float | str = 0.0

    def kinematics(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError

    def kinematics_floats(self, t: float) -> tuple[list, list, list]:
        """:meth:`kinematics` as three lists of three floats: the form references that are
        sampled every step compute in (numpy's per-call cost on 3-vectors is most of the
        work there), and that :meth:`sample` and a :class:`BlendedReference` read."""
        p, v, a = self.kinematics(t)
        return p.tolist(), v.tolist(), a.tolist()

    def sample(self, t: float) -> ReferenceSample:
        p, v, a, yaw, yaw_rate = self.sample_floats(t)
        return ReferenceSample(np.array(p), np.array(v), np.array(a), yaw, yaw_rate)

    def sample_floats(self, t: float) -> tuple[list, list, list, float, float]:
        """:meth:`sample` as floats: position [m], velocity [m/s] and acceleration [m/s²] as
        lists of three, ψ_r [rad] and its rate [rad/s]; what a caller writing the sample into
        rows of its own arrays reads (no arrays built for it)."""
        p, v, a = self.kinematics_floats(float(t))
        if self.yaw == "velocity":
            speed2 = v[0] ** 2 + v[1] ** 2
            if speed2 > HEADING_MIN_SPEED_M_S**2:
                # Scalars: math, not numpy (np.clip on a float cost 24 µs, every step).
                yaw = math.atan2(v[1], v[0])
                yaw_rate = float((v[0] * a[1] - v[1] * a[0]) / speed2)
                yaw_rate = min(max(yaw_rate, -MAX_YAW_RATE_RAD_S), MAX_YAW_RATE_RAD_S)
            else:
                yaw, yaw_rate = self._held_yaw(t), 0.0
        else:
            yaw, yaw_rate = float(self.yaw), 0.0
        return p, v, a, yaw, yaw_rate

    def _held_yaw(self, t: float) -> float:
        # Heading of the first moving sample after t (or 0): keeps yaw continuous at a stop.
        for dt in (0.5, 1.0, 2.0, 5.0):
            _, v, _ = self.kinematics(t + dt)
            if v[0] ** 2 + v[1] ** 2 > HEADING_MIN_SPEED_M_S**2:
                return float(np.arctan2(v[1], v[0]))
        return 0.0

    def setpoint(self, t: float) -> Setpoint:
        return self.sample(t).as_setpoint(t)

    @property
    def start_position(self) -> np.ndarray:
        return self.kinematics(0.0)[0]


def _vec(value) -> np.ndarray:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (3,):
        raise ValueError(f"expected 3 coordinates, got {value!r}")
    return arr


class Hover(Reference):
    """Hold ``position`` [m] with constant ``yaw`` [rad]."""

    def __init__(self, position, yaw: float = 0.0):
        self.position = _vec(position)
        self.yaw = float(yaw)

    def kinematics(self, t):
        return self.position.copy(), np.zeros(3), np.zeros(3)


class Step(Reference):
    """``initial`` [m] until ``t_step`` [s], then ``final`` [m]: a true step (step responses)."""

    def __init__(self, initial, final, t_step: float, yaw: float = 0.0):
        self.initial, self.final, self.t_step = _vec(initial), _vec(final), float(t_step)
        self.yaw = float(yaw)

    def kinematics(self, t):
        p = self.final if t >= self.t_step else self.initial
        return p.copy(), np.zeros(3), np.zeros(3)


class Waypoints(Reference):
    """Points joined by rest-to-rest minimum-jerk segments.

    Parameters
    ----------
    points : (K, 3) waypoints [m]; the reference starts at the first one.
    cruise_speed : mean speed of each segment [m/s]; a segment of length d lasts
        ``max(d / cruise_speed, min_segment_s)``. Peak speed is 1.875 x the mean.
    dwell : time held at each waypoint before leaving it [s].
    yaw : constant heading [rad] or ``"velocity"``.
    """

    def __init__(
        self,
        points,
        cruise_speed: float = 1.0,
        dwell: float = 0.0,
        yaw=0.0,
        min_segment_s: float = 1.0,
    ):
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 1:
            raise ValueError("points must be a (K, 3) array with K >= 1")
        if cruise_speed <= 0:
            raise ValueError("cruise_speed must be > 0")
        self.points = pts
        self.yaw = yaw
        starts, durations = [], []
        t = 0.0
        for a, b in zip(pts[:-1], pts[1:], strict=True):
            t += dwell
            d = float(np.linalg.norm(b - a))
            T = max(d / cruise_speed, min_segment_s)
            starts.append(t)
            durations.append(T)
            t += T
        self.segment_start = np.array(starts)
        self.segment_duration = np.array(durations)
        self.duration = t

    def kinematics(self, t):
        if len(self.points) == 1 or t <= 0.0:
            return self.points[0].copy(), np.zeros(3), np.zeros(3)
        i = int(np.searchsorted(self.segment_start, t, side="right")) - 1
        if i < 0:
            return self.points[0].copy(), np.zeros(3), np.zeros(3)
        T = self.segment_duration[i]
        s = (t - self.segment_start[i]) / T
        a, b = self.points[i], self.points[i + 1]
        if s >= 1.0:
            return b.copy(), np.zeros(3), np.zeros(3)
        shape = 10 * s**3 - 15 * s**4 + 6 * s**5
        dshape = (30 * s**2 - 60 * s**3 + 30 * s**4) / T
        ddshape = (60 * s - 180 * s**2 + 120 * s**3) / T**2
        d = b - a
        return a + d * shape, d * dshape, d * ddshape


class FigureEight(Reference):
    """Eq (26): ``x = cx + A_x sin(2πt/T)``, ``y = cy + A_y sin(4πt/T)``, ``z = cz``.

    Defaults are the source's: centre (1, 0), amplitudes 0.7 m, period T = 30 s.
    """

    def __init__(self, centre=(1.0, 0.0, 1.0), amplitude=(0.7, 0.7), period: float = 30.0, yaw=0.0):
        self.centre = _vec(centre)
        self.amplitude = np.asarray(amplitude, dtype=float).reshape(2)
        if period <= 0:
            raise ValueError("period must be > 0")
        self.period = float(period)
        self.yaw = yaw

    def kinematics(self, t):
        w = TWO_PI / self.period
        ax, ay = self.amplitude
        p = self.centre + np.array([ax * np.sin(w * t), ay * np.sin(2 * w * t), 0.0])
        v = np.array([ax * w * np.cos(w * t), 2 * ay * w * np.cos(2 * w * t), 0.0])
        a = np.array([-ax * w * w * np.sin(w * t), -4 * ay * w * w * np.sin(2 * w * t), 0.0])
        return p, v, a


class Ellipse(Reference):
    """Eq (27): ``x = cx + a cos(2πt/T + φ0)``, ``y = cy + b sin(2πt/T + φ0)``, ``z = cz``.

    Defaults: the source's semi-axes a = 16 m, b = 32 m; period T = 60 s (our choice: peak speed
    ``2πb/T`` = 3.35 m/s, peak acceleration ``b (2π/T)²`` = 0.35 m/s²).
    """

    def __init__(
        self,
        centre=(0.0, 0.0, 2.0),
        semi_axes=(16.0, 32.0),
        period: float = 60.0,
        phase: float = 0.0,
        yaw=0.0,
    ):
        self.centre = _vec(centre)
        self.semi_axes = np.asarray(semi_axes, dtype=float).reshape(2)
        if period <= 0:
            raise ValueError("period must be > 0")
        self.period = float(period)
        self.phase = float(phase)
        self.yaw = yaw

    @property
    def peak_speed(self) -> float:
        return float(np.max(self.semi_axes) * TWO_PI / self.period)

    def kinematics(self, t):
        w = TWO_PI / self.period
        a, b = self.semi_axes
        ang = w * t + self.phase
        c, s = np.cos(ang), np.sin(ang)
        p = self.centre + np.array([a * c, b * s, 0.0])
        v = np.array([-a * w * s, b * w * c, 0.0])
        acc = np.array([-a * w * w * c, -b * w * w * s, 0.0])
        return p, v, acc


def cubic_spline_pieces(times: np.ndarray, points: np.ndarray, start: tuple, end: tuple):
    """The C² cubic spline through ``points`` (K, 3) [m] at ``times`` (K,) [s], as the
    coefficients ``(K - 1, 4, 3)`` of its pieces (``c0 s³ + c1 s² + c2 s + c3``, ``s`` from
    the piece's first knot), what ``scipy.interpolate.CubicSpline(..., bc_type=(start, end))``
    computes (``tests/test_controller.py`` compares the two to 1e-12). ``start`` and ``end``
    are ``(1, velocity)`` (a first derivative [m/s]) or ``(2, acceleration)`` (a second
    derivative [m/s²]).

    Written here rather than imported: ``scipy.interpolate`` costs every process that builds a
    path (the formation nodes and the leader's reference) 49 MB resident. The slopes ``m_k``
    solve the tridiagonal system of continuous second derivatives,
    ``h_k m_{k-1} + 2 (h_{k-1} + h_k) m_k + h_{k-1} m_{k+1} = 3 (h_k δ_{k-1} + h_{k-1} δ_k)``
    with ``h_k = t_{k+1} - t_k`` and ``δ_k = (p_{k+1} - p_k) / h_k``, and a boundary row at each
    end; the system is diagonally dominant, so elimination without pivoting (Thomas) is
    stable."""
    t = np.asarray(times, dtype=float)
    y = np.asarray(points, dtype=float)
    count = t.size
    h = np.diff(t)
    slope = np.diff(y, axis=0) / h[:, None]
    lower, diag, upper = np.zeros(count), np.zeros(count), np.zeros(count)
    rhs = np.zeros((count, y.shape[1]))
    lower[1:-1], diag[1:-1], upper[1:-1] = h[1:], 2.0 * (h[:-1] + h[1:]), h[:-1]
    rhs[1:-1] = 3.0 * (h[1:, None] * slope[:-1] + h[:-1, None] * slope[1:])
    # a boundary row at each end: m = v given, or (second derivative a given)
    # 2 m_0 + m_1 = 3 δ_0 - a h_0 / 2 at the start, m_{K-2} + 2 m_{K-1} = 3 δ_{K-2} + a h / 2
    for row, (order, value), neighbour, sign in ((0, start, upper, -1.0), (-1, end, lower, 1.0)):
        value = np.asarray(value, dtype=float)
        if order == 1:
            diag[row], rhs[row] = 1.0, value
        elif order == 2:
            diag[row], neighbour[row] = 2.0, 1.0
            rhs[row] = 3.0 * slope[row] + sign * 0.5 * h[row] * value
        else:
            raise ValueError(f"boundary order must be 1 or 2, got {order!r}")
    # Thomas elimination, then back substitution
    c_prime, d_prime = np.zeros(count), np.zeros_like(rhs)
    c_prime[0], d_prime[0] = upper[0] / diag[0], rhs[0] / diag[0]
    for k in range(1, count):
        denominator = diag[k] - lower[k] * c_prime[k - 1]
        c_prime[k] = upper[k] / denominator
        d_prime[k] = (rhs[k] - lower[k] * d_prime[k - 1]) / denominator
    m = np.zeros_like(rhs)
    m[-1] = d_prime[-1]
    for k in range(count - 2, -1, -1):
        m[k] = d_prime[k] - c_prime[k] * m[k + 1]
    # the pieces, in scipy's arithmetic
    dx = h[:, None]
    excess = (m[:-1] + m[1:] - 2.0 * slope) / dx
    pieces = np.empty((count - 1, 4, y.shape[1]))
    pieces[:, 0] = excess / dx
    pieces[:, 1] = (slope - m[:-1]) / dx - excess
    pieces[:, 2] = m[:-1]
    pieces[:, 3] = y[:-1]
    return pieces


class _FloatReference(Reference):
    """A reference computed in floats (:meth:`~Reference.kinematics_floats`), its arrays made
    from them."""

    def kinematics(self, t):
        p, v, a = self.kinematics_floats(t)
        return np.array(p), np.array(v), np.array(a)


class TimedPath(_FloatReference):
    """Time-stamped points ``(t_k, p_k)`` sampled with a C² cubic spline, held at both ends.

    Parameters
    ----------
    times : (K,) strictly increasing [s], K >= 2.
    points : (K, 3) [m].
    yaw : constant [rad] or ``"velocity"``.
    boundary : spline end condition: ``"clamped"`` (zero velocity at the ends, default) or
        ``"natural"``.
    start_velocity : (3,) velocity at the first point [m/s] (overrides the start condition), so
        a re-planned path continues the previous one without a kink.
    free_start : no condition on the velocity at the first point (zero second derivative
        there): a path that is already under way when it takes over.
    """

    def __init__(
        self,
        times,
        points,
        yaw=0.0,
        boundary: str = "clamped",
        start_velocity=None,
        free_start: bool = False,
    ):
        t = np.asarray(times, dtype=float).reshape(-1)
        pts = np.asarray(points, dtype=float)
        if t.size < 2 or pts.shape != (t.size, 3):
            raise ValueError("need K >= 2 times and a (K, 3) array of points")
        if not np.all(np.diff(t) > 0):
            raise ValueError("times must be strictly increasing")
        self.times, self.points, self.yaw = t, pts, yaw
        end = (1, np.zeros(3)) if boundary == "clamped" else (2, np.zeros(3))
        start = end
        if start_velocity is not None:
            start = (1, np.asarray(start_velocity, dtype=float))
        elif free_start:
            start = (2, np.zeros(3))
        # Piece k on [t_k, t_k+1): p = c0 s³ + c1 s² + c2 s + c3 with s = t - t_k, coefficients
        # (K - 1, 4, 3). Evaluated by hand: scipy's PPoly call costs ~45 µs, three per sample.
        self._coefficients = [
            tuple(row for axis in zip(*piece, strict=True) for row in axis)
            for piece in cubic_spline_pieces(t, pts, start, end).tolist()
        ]
        """Per piece the 12 floats (c0, c1, c2, c3) of x, then of y, then of z."""
        self._knots = t.tolist()
        self._ends = (pts[0].tolist(), pts[-1].tolist())
        self._legs: tuple[np.ndarray, np.ndarray] | None = None

    def _held_yaw(self, t: float) -> float:
        # Before the path starts (or while it starts from rest) face its first leg; after it
        # ends, its last leg. The legs are found once (a hovering leader asks every step).
        if self._legs is None:
            steps = np.diff(self.points[:, :2], axis=0)
            self._legs = steps, np.flatnonzero(np.hypot(steps[:, 0], steps[:, 1]) > 1e-9)
        steps, moving = self._legs
        if not len(moving):
            return 0.0
        if t <= self.times[min(moving[0] + 1, len(self.times) - 1)]:
            d = steps[moving[0]]
        elif t >= self.times[-1] or t >= self.times[moving[-1]]:
            d = steps[moving[-1]]
        else:
            return super()._held_yaw(t)
        return float(np.arctan2(d[1], d[0]))

    def kinematics_floats(self, t):
        if t <= self._knots[0]:
            return list(self._ends[0]), [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        if t >= self._knots[-1]:
            return list(self._ends[1]), [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        piece = min(bisect.bisect_right(self._knots, t) - 1, len(self._knots) - 2)
        s = t - self._knots[piece]
        x0, x1, x2, x3, y0, y1, y2, y3, z0, z1, z2, z3 = self._coefficients[piece]
        # Written out per axis: a loop over the axes took 1.6 µs a call, this 1.1 µs.
        return (
            [
                ((x0 * s + x1) * s + x2) * s + x3,
                ((y0 * s + y1) * s + y2) * s + y3,
                ((z0 * s + z1) * s + z2) * s + z3,
            ],
            [
                (3.0 * x0 * s + 2.0 * x1) * s + x2,
                (3.0 * y0 * s + 2.0 * y1) * s + y2,
                (3.0 * z0 * s + 2.0 * z1) * s + z2,
            ],
            [6.0 * x0 * s + 2.0 * x1, 6.0 * y0 * s + 2.0 * y1, 6.0 * z0 * s + 2.0 * z1],
        )


class BlendedReference(_FloatReference):
    """``previous`` handing over to ``new`` over ``[t0, t0 + duration_s]`` with the weight
    ``w = 35u⁴ - 84u⁵ + 70u⁶ - 20u⁷`` (first to third derivatives zero at both ends)::

        p = (1 - w) p_prev + w p_new,   v = ... + w' (p_new - p_prev),
        a = ... + 2 w' (v_new - v_prev) + w'' (p_new - p_prev)

    so position, velocity, acceleration and jerk stay continuous: no step in the leader's
    heading rate or yaw acceleration that a follower several metres behind would feel."""

    def __init__(self, previous: Reference, new: Reference, t0: float, duration_s: float):
        self.previous, self.new = previous, new
        self.t0, self.duration_s = float(t0), float(duration_s)
        self.yaw = new.yaw

    def kinematics_floats(self, t):
        u = (t - self.t0) / self.duration_s
        if u >= 1.0:
            return self.new.kinematics_floats(t)
        p0, v0, a0 = self.previous.kinematics_floats(t)
        if u <= 0.0:
            return p0, v0, a0
        p1, v1, a1 = self.new.kinematics_floats(t)
        w = u**4 * (35 - 84 * u + 70 * u**2 - 20 * u**3)
        dw = 140 * u**3 * (1 - u) ** 3 / self.duration_s
        ddw = 420 * u**2 * (1 - u) ** 2 * (1 - 2 * u) / self.duration_s**2
        p, v, a = [], [], []
        for i in range(3):  # per axis, the arithmetic of the docstring's vector form
            dp, dv = p1[i] - p0[i], v1[i] - v0[i]
            p.append(p0[i] + w * dp)
            v.append(v0[i] + w * dv + dw * dp)
            a.append(a0[i] + w * (a1[i] - a0[i]) + 2 * dw * dv + ddw * dp)
        return p, v, a


PATH_BLEND_S = 8.0
"""How long a re-planned path takes to hand over from the previous one [s]."""


def continue_path(
    previous: Reference, times, points, t_apply: float, yaw="velocity"
) -> BlendedReference:
    """A new timed path that takes over from ``previous`` at ``t_apply`` without a jump.

    The new points are splined as they are (free start, at rest at the end); a path that
    starts after ``t_apply`` begins at the previous reference's position and velocity then.
    The previous reference hands over to it over ``PATH_BLEND_S`` (:class:`BlendedReference`),
    so position, velocity and acceleration stay continuous."""
    while isinstance(previous, BlendedReference) and t_apply >= previous.t0 + previous.duration_s:
        previous = previous.new  # the old hand-over is over: do not keep a chain of them
    times = np.asarray(times, dtype=float).reshape(-1)
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(times) >= 2 and times[0] <= t_apply:
        path = TimedPath(times, points, yaw=yaw, free_start=True)
    else:
        here = previous.sample(t_apply)
        keep = times > t_apply + 1e-6
        t_new = np.concatenate([[t_apply], times[keep]])
        p_new = np.vstack([here.position[None], points[keep]])
        if len(t_new) < 2:
            t_new = np.array([t_apply, t_apply + 1.0])
            p_new = np.vstack([here.position, here.position])
        path = TimedPath(t_new, p_new, yaw=yaw, start_velocity=here.velocity)
    return BlendedReference(previous, path, t_apply, PATH_BLEND_S)
