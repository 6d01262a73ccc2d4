"""Compiled loops (numba) of the formation layer: the numbers of
:mod:`formation_controller.formation`, fast at scale.

The readable reference is the per-follower numpy code of
:class:`~formation_controller.formation.FormationController` (its ``numpy`` backend). At a
hundred UAVs and more almost all of its time goes to numpy's per-call overhead on 3-vectors:
the safety layer compares every follower with every UAV, every step; reconfiguration planning
samples every pair of paths. The functions below do the same arithmetic, in the same order, as
loops compiled with ``numba.njit(cache=True)``:

* :func:`kinematics_rows` — world velocity, yaw rate and their finite differences of every UAV
  (``FormationController._kinematics``);
* :func:`formation_rows` — per follower row: the target of eq (14) (l-ψ) or a given target
  (l-l, computed by the controller, which keeps the finite-difference memory), the minimum-jerk
  blend from the old target with its vertical detour, and the sliding-mode law of eq (15)-(16)
  + (8) ``s = ė + λ e``, ``a = a* + λ ė + k sat(s/ρ)``;
* :func:`separate_rows` — the safety layer (``FormationController._separate``);
* :func:`detour_climbs` — which blends fly over a UAV (``FormationController._detours``);
* :func:`stagger_starts` — delayed starts of conflicting blends
  (``FormationController._stagger``, its repeat-until-nothing-moves passes in the same order).

Agreement with the numpy path. Arithmetic, ``sqrt``, ``sin`` and ``cos`` are bit-identical;
so is ``pow``: ``x**n`` of a Python or numpy float is the C library's ``pow``, and :func:`_pow`
calls it too (numba's ``math.pow`` would let LLVM turn ``pow(x, 2.0)`` into ``x·x``). The
numpy path's ``np.linalg.norm`` and ``@`` of 3-vectors are BLAS ``ddot``, which on FMA machines
(OpenBLAS's Haswell and later kernels) accumulates with fused multiply-adds; :func:`_dot3`
repeats that chain, so distances carry the same bits too (on a BLAS without FMA they differ in
the last place, which keeps setpoints within 1e-12). ``tests/test_formation_kernels.py`` checks
both.

Two shortcuts skip work without changing any result:

* a UAV pair is "far" when one coordinate differs by at least the separation: the computed
  distance is then at least that large as well (each fused step only adds a non-negative term,
  and ``sqrt(fl(x²)) = |x|``), so the reference would skip it too; the safety layer finds the
  UAVs that are not far from a row among the UAVs sorted by x;
* two straight paths whose bounding boxes are ``separation + PAD_M`` apart along an axis never
  come within the separation, at any time: every sampled point lies in its path's box up to
  rounding (``PAD_M`` covers it for coordinates below 1e6 m).

The backend is the process-wide :data:`quad_dynamics.kernels.BACKEND` (``SWARM_BACKEND``); this
module adds no switch of its own.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np

from quad_dynamics.kernels import BACKEND
from swarm_interfaces import aot

TARGET_WIDTH = 11
"""Columns of a packed target row: p* (0:3), v* (3:6), a* (6:9), ψ (9), ψ̇ (10)."""

# What a row of the formation in force flies (``kind``).
NOT_FLOWN = 0  # not a follower of this formation: the row keeps its hold setpoint
LPSI = 1  # l-ψ: eq (14) from ``parent`` and ``offset``
GIVEN = 2  # l-l: the target row passed in ``given``

# What a row blends from (``blend_kind``).
NO_BLEND = 0
FROM_LPSI = 1  # its l-ψ target in the old formation
FROM_GIVEN = 2  # its l-l target in the old formation, passed in
FROM_COAST = 3  # a point coasting at a constant velocity from the blend's start
FROM_HOLD = 4  # a fixed point (take-off)

PAD_M = 1e-6
"""Rounding allowance of the bounding-box test of two paths [m]."""


def _pow(x, y):
    """The C library's ``pow`` (what ``x**n`` of a Python or numpy float calls)."""
    return math.pow(x, y)


def _fma(a, b, c):
    """``a·b + c`` rounded once (pure-Python image of the compiled intrinsic below)."""
    if math.isfinite(a) and math.isfinite(b) and math.isfinite(c):
        return float(Fraction(a) * Fraction(b) + Fraction(c))
    return a * b + c


def _dot3(x0, x1, x2, y0, y1, y2):
    """``x · y`` of 3-vectors as BLAS ``ddot`` forms it: ``dot += x[i]·y[i]`` fused."""
    return _fma(x2, y2, _fma(x1, y1, _fma(x0, y0, 0.0)))


def _beyond(r0, r1, r2, gap):
    """True when some component of ``r`` is at least ``gap`` in magnitude (and none is NaN):
    then the computed ``|r|`` is at least ``gap`` too."""
    if r0 != r0 or r1 != r1 or r2 != r2:
        return False
    return abs(r0) >= gap or abs(r1) >= gap or abs(r2) >= gap


def _clip_unit(x):
    """``np.clip(x, -1, 1)`` of a float (NaN propagates)."""
    if x < -1.0:
        return -1.0
    if x > 1.0:
        return 1.0
    return x


def _min_jerk(u):
    """``formation.min_jerk``: ``s(u)``, ``s'(u)``, ``s''(u)``."""
    if u <= 0.0:
        return 0.0, 0.0, 0.0
    if u >= 1.0:
        return 1.0, 0.0, 0.0
    return (
        10.0 * _pow(u, 3.0) - 15.0 * _pow(u, 4.0) + 6.0 * _pow(u, 5.0),
        30.0 * _pow(u, 2.0) - 60.0 * _pow(u, 3.0) + 30.0 * _pow(u, 4.0),
        60.0 * u - 180.0 * _pow(u, 2.0) + 120.0 * _pow(u, 3.0),
    )


def _min_jerk_shape(u):
    """``formation.min_jerk(u)[0]``."""
    if u <= 0.0:
        return 0.0
    if u >= 1.0:
        return 1.0
    return 10.0 * _pow(u, 3.0) - 15.0 * _pow(u, 4.0) + 6.0 * _pow(u, 5.0)


def _linspace_at(start, stop, num, k):
    """``np.linspace(start, stop, num)[k]`` (numpy's formula: ``k·step + start``, the last
    sample exactly ``stop``)."""
    if k == num - 1:
        return stop
    delta = stop - start
    step = delta / (num - 1)
    if step == 0.0:
        return float(k) / (num - 1) * delta + start
    return float(k) * step + start


# -- per step -----------------------------------------------------------------------------------
def _lpsi_target(parent, offset, p, v, a, yaw, yaw_rate, yaw_accel, out):
    """Eq (14) target ``(p*, v*, a*, ψ, ψ̇)`` of an l-ψ follower into ``out`` (the l-ψ branch of
    ``FormationController._target``)."""
    psi = yaw[parent]
    rate = yaw_rate[parent]
    c = math.cos(psi)
    s = math.sin(psi)
    rx = c * offset[0] - s * offset[1]
    ry = s * offset[0] + c * offset[1]
    out[0] = p[parent, 0] + rx
    out[1] = p[parent, 1] + ry
    out[2] = p[parent, 2] + offset[2]
    out[3] = v[parent, 0] + -rate * ry
    out[4] = v[parent, 1] + rate * rx
    out[5] = v[parent, 2] + 0.0
    spin_accel = yaw_accel[parent]
    rate2 = _pow(rate, 2.0)
    out[6] = (a[parent, 0] + spin_accel * -ry) - rate2 * rx
    out[7] = (a[parent, 1] + spin_accel * rx) - rate2 * ry
    out[8] = (a[parent, 2] + spin_accel * 0.0) - rate2 * 0.0
    out[9] = psi
    out[10] = rate


def kinematics_rows(
    euler,
    body_velocity,
    body_rates,
    prev_velocity,
    prev_yaw_rate,
    dt,
    velocity,
    accel,
    yaw_rate,
    yaw_accel,
):
    """``FormationController._kinematics`` of every UAV: world velocity
    (``Odometry.world_velocity``: ``R(φ, θ, ψ) v_body``), yaw rate ψ̇ (``body_rates_to_euler_rates``)
    and their finite differences over ``dt`` (one per row [s]) from ``prev_velocity``,
    ``prev_yaw_rate`` (empty arrays: none yet, zero)."""
    has_prev = prev_velocity.shape[0] > 0
    for i in range(euler.shape[0]):
        cr, sr = math.cos(euler[i, 0]), math.sin(euler[i, 0])
        cp, sp = math.cos(euler[i, 1]), math.sin(euler[i, 1])
        cy, sy = math.cos(euler[i, 2]), math.sin(euler[i, 2])
        v0, v1, v2 = body_velocity[i, 0], body_velocity[i, 1], body_velocity[i, 2]
        velocity[i, 0] = (
            cy * cp * v0 + (cy * sp * sr - sy * cr) * v1 + (cy * sp * cr + sy * sr) * v2
        )
        velocity[i, 1] = (
            sy * cp * v0 + (sy * sp * sr + cy * cr) * v1 + (sy * sp * cr - cy * sr) * v2
        )
        velocity[i, 2] = -sp * v0 + cp * sr * v1 + cp * cr * v2
        yaw_rate[i] = (sr * body_rates[i, 1] + cr * body_rates[i, 2]) / cp
        for j in range(3):
            accel[i, j] = (velocity[i, j] - prev_velocity[i, j]) / dt[i] if has_prev else 0.0
        yaw_accel[i] = (yaw_rate[i] - prev_yaw_rate[i]) / dt[i] if has_prev else 0.0


def formation_rows(
    t,
    uav,
    kind,
    parent,
    offset,
    given,
    blend_kind,
    blend_parent,
    blend_offset,
    blend_given,
    blend_point,
    blend_velocity,
    blend_start,
    blend_duration,
    blend_climb,
    p,
    v,
    a,
    yaw,
    yaw_rate,
    yaw_accel,
    slope,
    switching_gain,
    boundary_layer,
    position,
    velocity,
    acceleration,
    setpoint_yaw,
    setpoint_yaw_rate,
    targets,
):
    """Setpoints of the follower rows at ``t`` [s] (``FormationController.compute`` before the
    safety layer), written into ``position`` … ``setpoint_yaw_rate`` and, for the rows flown,
    ``targets`` (p*); the other rows hold the UAV's position and heading.

    Row ``r`` controls UAV ``uav[r]``; ``kind[r]`` says how its target is formed (``parent[r]``,
    ``offset[r]`` or ``given[r]``, see the constants above); ``blend_*[r]`` describe the blend
    in progress. ``p, v, a, yaw, yaw_rate, yaw_accel`` are every UAV's kinematics. A blend that
    is over (``u >= 1``) is marked ``NO_BLEND`` in ``blend_kind``; returns how many ended.
    """
    new = np.empty(TARGET_WIDTH)
    old = np.empty(TARGET_WIDTH)
    blended = np.empty(TARGET_WIDTH)
    ended = 0
    for r in range(uav.shape[0]):
        m = uav[r]
        if kind[r] == NOT_FLOWN:  # Setpoint.hold of its current position and heading
            for j in range(3):
                position[r, j] = p[m, j]
                velocity[r, j] = 0.0
                acceleration[r, j] = 0.0
            setpoint_yaw[r] = yaw[m]
            setpoint_yaw_rate[r] = 0.0
            continue
        if kind[r] == LPSI:
            _lpsi_target(parent[r], offset[r], p, v, a, yaw, yaw_rate, yaw_accel, new)
        else:
            new[:] = given[r]
        target = new
        how = blend_kind[r]
        T = u = 0.0
        if how != NO_BLEND:
            T = blend_duration[r]
            u = (t - blend_start[r]) / T
            if u >= 1.0:  # over: the caller drops the blend
                blend_kind[r] = how = NO_BLEND
                ended += 1
        if how != NO_BLEND:
            if how == FROM_LPSI:
                _lpsi_target(
                    blend_parent[r], blend_offset[r], p, v, a, yaw, yaw_rate, yaw_accel, old
                )
            elif how == FROM_GIVEN:
                old[:] = blend_given[r]
            else:
                elapsed = t - blend_start[r]
                for j in range(3):
                    if how == FROM_COAST:
                        old[j] = blend_point[r, j] + blend_velocity[r, j] * elapsed
                        old[3 + j] = blend_velocity[r, j]
                    else:
                        old[j] = blend_point[r, j]
                        old[3 + j] = 0.0
                    old[6 + j] = 0.0
                old[9] = new[9]
                old[10] = 0.0
            s, ds, dds = _min_jerk(u)
            ds, dds = ds / T, dds / _pow(T, 2.0)
            for j in range(3):
                dp = new[j] - old[j]
                dv = new[3 + j] - old[3 + j]
                blended[j] = old[j] + s * dp
                blended[3 + j] = old[3 + j] + s * dv + ds * dp
                blended[6 + j] = (
                    old[6 + j] + s * (new[6 + j] - old[6 + j]) + 2.0 * ds * dv + dds * dp
                )
            climb = blend_climb[r]
            if climb != 0.0:
                # Vertical detour h·16u²(1-u)²; the numpy path adds the vector (0, 0, h·bump),
                # hence the + 0.0 on x and y (it turns a -0.0 into 0.0 there too).
                bump = 16.0 * u * u * _pow(1.0 - u, 2.0)
                dbump = 16.0 * (2.0 * u - 6.0 * _pow(u, 2.0) + 4.0 * _pow(u, 3.0)) / T
                ddbump = 16.0 * (2.0 - 12.0 * u + 12.0 * _pow(u, 2.0)) / _pow(T, 2.0)
                for j in (0, 1, 3, 4, 6, 7):
                    blended[j] = blended[j] + 0.0
                blended[2] = blended[2] + climb * bump
                blended[5] = blended[5] + climb * dbump
                blended[8] = blended[8] + climb * ddbump
            blended[9] = new[9]
            blended[10] = new[10]
            target = blended
        for j in range(3):
            targets[r, j] = target[j]
            err = target[j] - p[m, j]
            err_rate = target[3 + j] - v[m, j]
            surface = err_rate + slope * err
            position[r, j] = target[j]
            velocity[r, j] = target[3 + j]
            acceleration[r, j] = (
                target[6 + j]
                + slope * err_rate
                + switching_gain * _clip_unit(surface / boundary_layer)
            )
        setpoint_yaw[r] = target[9]
        setpoint_yaw_rate[r] = target[10]
    return ended


def _remove_toward(vec, row, u0, u1, u2):
    """No component of ``vec[row]`` along ``-unit`` (toward the other UAV)."""
    toward = _dot3(vec[row, 0], vec[row, 1], vec[row, 2], u0, u1, u2)
    if toward < 0.0:
        vec[row, 0] = vec[row, 0] - toward * u0
        vec[row, 1] = vec[row, 1] - toward * u1
        vec[row, 2] = vec[row, 2] - toward * u2


def _push_away(position, velocity, acceleration, row, m, j, positions, sep):
    """One step of the safety layer: row (flying UAV m) against UAV j; True when it pushed."""
    r0 = position[row, 0] - positions[j, 0]
    r1 = position[row, 1] - positions[j, 1]
    r2 = position[row, 2] - positions[j, 2]
    if _beyond(r0, r1, r2, sep):
        return False
    dist = math.sqrt(_dot3(r0, r1, r2, r0, r1, r2))
    if dist >= sep:
        return False
    if dist < 1e-9:
        r0 = positions[m, 0] - positions[j, 0]
        r1 = positions[m, 1] - positions[j, 1]
        r2 = positions[m, 2] - positions[j, 2]
        dist = math.sqrt(_dot3(r0, r1, r2, r0, r1, r2))
        if dist == 0.0:
            dist = 1.0
        if r0 == 0.0 and r1 == 0.0 and r2 == 0.0:
            r0, r1, r2 = 1.0, 0.0, 0.0
    u0, u1, u2 = r0 / dist, r1 / dist, r2 / dist
    position[row, 0] = positions[j, 0] + u0 * sep
    position[row, 1] = positions[j, 1] + u1 * sep
    position[row, 2] = positions[j, 2] + u2 * sep
    _remove_toward(velocity, row, u0, u1, u2)
    _remove_toward(acceleration, row, u0, u1, u2)
    return True


def _push_pass(position, velocity, acceleration, row, m, first, positions, sep):
    """Row against UAVs ``first``, ``first + 1`` … in index order; True when one pushed."""
    pushed = False
    for j in range(first, positions.shape[0]):
        if j != m and _push_away(position, velocity, acceleration, row, m, j, positions, sep):
            pushed = True
    return pushed


def _first_at_or_below(px, xs, bound):
    """Smallest k with ``px - xs[k] <= bound`` (``xs`` ascending; len(xs) if none)."""
    lo, hi = 0, xs.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if px - xs[mid] <= bound:
            hi = mid
        else:
            lo = mid + 1
    return lo


def _first_below(px, xs, bound):
    """Smallest k with ``px - xs[k] < bound`` (``xs`` ascending; len(xs) if none)."""
    lo, hi = 0, xs.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if px - xs[mid] < bound:
            hi = mid
        else:
            lo = mid + 1
    return lo


def separate_rows(position, velocity, acceleration, uav, flown, positions, sep):
    """``FormationController._separate`` in place: each flown row's commanded position is
    pushed to ``sep`` from every other UAV's current position closer than that, in index
    order, twice; velocity and acceleration toward that UAV are removed.

    Rows are independent (the current positions do not move). Until a row is first pushed its
    position is the commanded one, and only UAVs within ``sep`` of it on every axis can push it
    (the others are "far", see the module docstring): those are looked up among the UAVs sorted
    by x and visited in index order. After a push, the rest of that pass and the second pass
    visit every UAV, as the reference does; a row never pushed needs no second pass (it would
    see the same position). With a non-finite coordinate every pass visits every UAV.
    """
    n = positions.shape[0]
    finite = np.all(np.isfinite(positions))
    order = np.argsort(positions[:, 0], kind="mergesort")
    xs = positions[order, 0]
    near = np.empty(n, dtype=np.int64)
    for row in range(position.shape[0]):
        if not flown[row]:
            continue
        m = uav[row]
        px, py, pz = position[row, 0], position[row, 1], position[row, 2]
        if not (finite and math.isfinite(px) and math.isfinite(py) and math.isfinite(pz)):
            if _push_pass(position, velocity, acceleration, row, m, 0, positions, sep):
                _push_pass(position, velocity, acceleration, row, m, 0, positions, sep)
            continue
        # |px - x_j| < sep exactly for the sorted UAVs k in [lo, hi) (px - x falls as x grows);
        # of those, the ones within sep on y and z too, in index order (insertion sort).
        lo = _first_below(px, xs, sep)
        hi = _first_at_or_below(px, xs, -sep)
        count = 0
        for k in range(lo, hi):
            j = order[k]
            if j == m or abs(py - positions[j, 1]) >= sep or abs(pz - positions[j, 2]) >= sep:
                continue
            i = count
            while i > 0 and near[i - 1] > j:
                near[i] = near[i - 1]
                i -= 1
            near[i] = j
            count += 1
        for i in range(count):
            j = near[i]
            if _push_away(position, velocity, acceleration, row, m, j, positions, sep):
                _push_pass(position, velocity, acceleration, row, m, j + 1, positions, sep)
                _push_pass(position, velocity, acceleration, row, m, 0, positions, sep)
                break


# -- at formation changes -----------------------------------------------------------------------
def _box_gap(lo_a, hi_a, lo_b, hi_b):
    """Largest gap along an axis between the boxes ``[lo_a, hi_a]`` and ``[lo_b, hi_b]``
    (3-vectors; negative when they overlap on every axis). With a NaN coordinate the value is
    arbitrary, which is harmless: such a path never comes within the separation either."""
    gap = -math.inf
    for x in range(3):
        gap = max(gap, lo_b[x] - hi_a[x], lo_a[x] - hi_b[x])
    return gap


def _near_path(start, end, q0, q1, q2, fractions, sep):
    """Whether a sample ``start + (end - start)·u`` (``u`` in ``fractions``) is within ``sep``
    of ``q``."""
    for u in fractions:
        d0 = start[0] + (end[0] - start[0]) * u - q0
        d1 = start[1] + (end[1] - start[1]) * u - q1
        d2 = start[2] + (end[2] - start[2]) * u - q2
        if math.sqrt(_dot3(d0, d1, d2, d0, d1, d2)) < sep:
            return True
    return False


def detour_climbs(uav, starts, ends, positions, fractions, sep, climbs):
    """``FormationController._detours``: ``climbs[k] = 2·sep`` when plan k's straight path
    (sampled at ``fractions``) passes within ``sep`` of another UAV's position or of another
    plan's end point, else 0. Points outside the path's box by ``sep + PAD_M`` are skipped."""
    plans, count = uav.shape[0], positions.shape[0]
    lo, hi = np.minimum(starts, ends), np.maximum(starts, ends)
    gap = sep + PAD_M
    for k in range(plans):
        hit = False
        for q_index in range(count + plans):
            if q_index == uav[k] or q_index == count + k:
                continue
            q = positions[q_index] if q_index < count else ends[q_index - count]
            q0, q1, q2 = q[0], q[1], q[2]
            if (
                q0 - hi[k, 0] >= gap
                or lo[k, 0] - q0 >= gap
                or q1 - hi[k, 1] >= gap
                or lo[k, 1] - q1 >= gap
                or q2 - hi[k, 2] >= gap
                or lo[k, 2] - q2 >= gap
            ):
                continue
            if _near_path(starts[k], ends[k], q0, q1, q2, fractions, sep):
                hit = True
                break
        climbs[k] = 2.0 * sep if hit else 0.0


def _paths_conflict(starts, ends, t_start, durations, i, j, sep):
    """``FormationController._paths_conflict`` of plans i and j: 50 samples over the union of
    their blends."""
    t0 = t_start[j] if t_start[j] < t_start[i] else t_start[i]
    end_i = t_start[i] + durations[i]
    end_j = t_start[j] + durations[j]
    t1 = end_j if end_j > end_i else end_i
    for k in range(50):
        t = _linspace_at(t0, t1, 50, k)
        si = _min_jerk_shape((t - t_start[i]) / durations[i])
        sj = _min_jerk_shape((t - t_start[j]) / durations[j])
        d0 = (starts[i, 0] + (ends[i, 0] - starts[i, 0]) * si) - (
            starts[j, 0] + (ends[j, 0] - starts[j, 0]) * sj
        )
        d1 = (starts[i, 1] + (ends[i, 1] - starts[i, 1]) * si) - (
            starts[j, 1] + (ends[j, 1] - starts[j, 1]) * sj
        )
        d2 = (starts[i, 2] + (ends[i, 2] - starts[i, 2]) * si) - (
            starts[j, 2] + (ends[j, 2] - starts[j, 2]) * sj
        )
        if math.sqrt(_dot3(d0, d1, d2, d0, d1, d2)) < sep:
            return True
    return False


def stagger_starts(starts, ends, t_start, durations, sep):
    """``FormationController._stagger`` in place on ``t_start``: a plan j starts no earlier than
    the end of every earlier plan i whose path conflicts with it; passes repeat (at most once per
    plan) until none moves. Pairs whose path boxes are ``sep + PAD_M`` apart never conflict:
    they are sorted out once."""
    plans = t_start.shape[0]
    lo, hi = np.minimum(starts, ends), np.maximum(starts, ends)
    near = np.zeros((plans, plans), dtype=np.bool_)
    for j in range(plans):
        for i in range(j):
            near[i, j] = not _box_gap(lo[i], hi[i], lo[j], hi[j]) >= sep + PAD_M
    for _ in range(plans):
        moved = False
        for j in range(plans):
            for i in range(j):
                if near[i, j] and _paths_conflict(starts, ends, t_start, durations, i, j, sep):
                    start = t_start[i] + durations[i]
                    if t_start[j] < start:
                        t_start[j] = start
                        moved = True
        if not moved:
            return


_NAMES = ("kinematics_rows", "formation_rows", "separate_rows", "detour_climbs", "stagger_starts")
if BACKEND == "numba" and not aot.bind("formation_controller", globals(), _NAMES):
    import numba
    from llvmlite import ir as llvm_ir
    from numba import types
    from numba.extending import intrinsic

    @intrinsic
    def _pow_intrinsic(typingctx, x, y):
        # A call of the C library's pow that LLVM must not treat as the builtin: it would
        # replace pow(x, 2.0) by x·x, which differs from pow in the last place now and then.
        sig = types.float64(types.float64, types.float64)

        def codegen(context, builder, signature, args):
            double = llvm_ir.DoubleType()
            fn = builder.module.globals.get("pow")
            if fn is None:
                fn = llvm_ir.Function(
                    builder.module, llvm_ir.FunctionType(double, [double] * 2), "pow"
                )
            fn.attributes.add("nobuiltin")
            return builder.call(fn, args)

        return sig, codegen

    @intrinsic
    def _fma_intrinsic(typingctx, a, b, c):
        sig = types.float64(types.float64, types.float64, types.float64)

        def codegen(context, builder, signature, args):
            return builder.fma(*args)

        return sig, codegen

    _jit = numba.njit(cache=True)

    @_jit
    def _pow(x, y):
        return _pow_intrinsic(x, y)

    @_jit
    def _fma(a, b, c):
        return _fma_intrinsic(a, b, c)

    _dot3 = _jit(_dot3)
    _beyond = _jit(_beyond)
    _clip_unit = _jit(_clip_unit)
    _min_jerk = _jit(_min_jerk)
    _min_jerk_shape = _jit(_min_jerk_shape)
    _linspace_at = _jit(_linspace_at)
    _box_gap = _jit(_box_gap)
    _lpsi_target = _jit(_lpsi_target)
    _remove_toward = _jit(_remove_toward)
    _push_away = _jit(_push_away)
    _push_pass = _jit(_push_pass)
    _first_below = _jit(_first_below)
    _first_at_or_below = _jit(_first_at_or_below)
    kinematics_rows = _jit(kinematics_rows)
    _near_path = _jit(_near_path)
    _paths_conflict = _jit(_paths_conflict)
    formation_rows = _jit(formation_rows)
    separate_rows = _jit(separate_rows)
    detour_climbs = _jit(detour_climbs)
    stagger_starts = _jit(stagger_starts)
COMPILED = BACKEND == "numba"
"""True when the functions above are compiled (numba backend: ahead of time or by the JIT)."""
