"""Formation metrics from a bag: each follower's formation error and the team's separation.

The formation error of a follower is computed from the plan in force on ``/swarm/formation``
(the latest plan stamped before the sample) and the odometry of the UAVs it follows:

* l-ψ (one parent p): ``e = d^d - d`` of eq (15), with ``d`` the follower's offset in the parent's
  yaw frame (eq 14) and ``d^d`` the slot offset; the z component is the height difference.
* l-l (parents a, b): the larger of the two distance errors ``| |p_F - p_a| - d_a |``,
  ``| |p_F - p_b| - d_b |`` (horizontal), with ``d_a, d_b`` from the slots.

:func:`formation_error_components` gives the l-ψ error per component (x ahead / y left in the
parent's yaw frame, z up) and :func:`ll_distance_errors` the two signed distance errors of an
l-l follower; :func:`formation_errors` is the norm of the former, the larger magnitude of the
latter.
"""

from __future__ import annotations

import numpy as np

from swarm_analysis.bagdata import Plan, RunData
from swarm_interfaces import topics


def _yaw(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def lost_with_processes(data: RunData) -> set[str]:
    """UAVs whose processes died or froze (event ``topics.UAV_LOST``): they left the
    simulation, where a UAV lost to a rotor fault lands or falls and is still recorded."""
    return {e["values"].get("uav") for e in data.events if e["kind"] == topics.UAV_LOST}


def aligned_positions(data: RunData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(stamps (K,), positions (K, N, 3), yaws (K, N))`` at common stamps (computed once per
    run; see :func:`_aligned_positions`)."""
    if "aligned" not in data.cache:
        data.cache["aligned"] = _aligned_positions(data)
    stamps, pos, yaw = data.cache["aligned"]
    return stamps.copy(), pos.copy(), yaw.copy()


def _aligned_positions(data: RunData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(stamps (K,), positions (K, N, 3), yaws (K, N))`` at common stamps.

    Lockstep bags: the stamps every UAV has (samples exact). Realtime bags, where each
    dynamics node stamps its own wall-clock samples: the first UAV's stamps within the time
    every UAV covers, the others interpolated linearly (yaw unwrapped) onto them.

    A UAV lost with its processes (event ``uav.lost``) does not cut the others' time short: it
    stays where it was last seen (as the stack keeps it for the safety layer)."""
    names = data.uav_names
    tracks = [data.uavs[n] for n in names]
    if not tracks or any(len(t.odom_ns) == 0 for t in tracks):
        return np.array([], dtype=np.int64), np.empty((0, len(names), 3)), np.empty((0, len(names)))
    gone = lost_with_processes(data)
    flying = [t for n, t in zip(names, tracks, strict=True) if n not in gone] or tracks
    stamps = flying[0].odom_ns
    for t in flying[1:]:
        stamps = np.intersect1d(stamps, t.odom_ns)
    if len(stamps) >= 0.5 * min(len(t.odom_ns) for t in flying):
        pos = np.empty((len(stamps), len(names), 3))
        yaw = np.empty((len(stamps), len(names)))
        for i, track in enumerate(tracks):
            idx = np.minimum(np.searchsorted(track.odom_ns, stamps), len(track.odom_ns) - 1)
            pos[:, i] = track.position[idx]
            yaw[:, i] = _yaw(track.orientation[idx])
        return stamps, pos, yaw
    lo = max(int(t.odom_ns[0]) for t in tracks)
    hi = min(int(t.odom_ns[-1]) for t in flying)
    stamps = flying[0].odom_ns[(flying[0].odom_ns >= lo) & (flying[0].odom_ns <= hi)]
    pos = np.empty((len(stamps), len(names), 3))
    yaw = np.empty((len(stamps), len(names)))
    for i, track in enumerate(tracks):
        x = (track.odom_ns - lo).astype(float)
        at = (stamps - lo).astype(float)
        for axis in range(3):
            pos[:, i, axis] = np.interp(at, x, track.position[:, axis])
        yaw[:, i] = np.interp(at, x, np.unwrap(_yaw(track.orientation)))
    return stamps, pos, (yaw + np.pi) % (2 * np.pi) - np.pi


def plan_index(plans: list[Plan], stamps: np.ndarray) -> np.ndarray:
    """Index of the plan in force at each stamp (first plan before the first tick)."""
    ticks = np.array([p.stamp_ns for p in plans])
    return np.maximum(np.searchsorted(ticks, stamps, side="left") - 1, 0)


def _followers_in_force(data: RunData, stamps: np.ndarray, parent_count: int):
    """``(plan, rows, m, parents)`` for every plan, the rows of ``stamps`` it is in force at
    and every UAV ``m`` it gives ``parent_count`` parents (1: l-ψ, 2: l-l)."""
    which = plan_index(data.plans, stamps)
    for k_plan, plan in enumerate(data.plans):
        rows = np.flatnonzero(which == k_plan)
        if not len(rows):
            continue
        for m in range(len(plan.graph)):
            parents = np.flatnonzero(plan.graph[:, m])
            if len(parents) == parent_count:
                yield plan, rows, m, parents


def _parent_frame(pos: np.ndarray, yaw: np.ndarray, rows: np.ndarray, m: int, p: int):
    """Eq (14): UAV ``m``'s offset from ``p`` in ``p``'s yaw frame at ``rows``: (ahead, left,
    up) [m], each (len(rows),)."""
    c, s = np.cos(yaw[rows, p]), np.sin(yaw[rows, p])
    dx = pos[rows, m, 0] - pos[rows, p, 0]
    dy = pos[rows, m, 1] - pos[rows, p, 1]
    return c * dx + s * dy, -s * dx + c * dy, pos[rows, m, 2] - pos[rows, p, 2]


def formation_errors(data: RunData) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """``(stamps, {follower: error [m] per stamp})`` (NaN where the UAV leads or has left the
    team); computed once per run."""
    if "formation_errors" not in data.cache:
        data.cache["formation_errors"] = _formation_errors(data)
    stamps, errors = data.cache["formation_errors"]
    return stamps.copy(), {n: e.copy() for n, e in errors.items()}


def _formation_errors(data: RunData) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    stamps, components = formation_error_components(data)
    _, ll = ll_distance_errors(data)
    errors = {}
    for name in data.uav_names:
        err = np.full(len(stamps), np.nan)
        if name in components:
            c = components[name]
            lpsi = ~np.isnan(c[:, 0])
            err[lpsi] = np.sqrt((c[lpsi, 0] ** 2 + c[lpsi, 1] ** 2) + c[lpsi, 2] ** 2)
        if name in ll:
            both = np.stack(list(ll[name].values()))
            rows = np.any(~np.isnan(both), axis=0)
            err[rows] = np.nanmax(np.abs(both[:, rows]), axis=0)
        if not np.all(np.isnan(err)):
            errors[name] = err
    return stamps, errors


def formation_error_components(data: RunData) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """``(stamps, {follower: e = d^d - d (K, 3) [m]})`` of eq (15) for l-ψ followers: x ahead
    and y left in the parent's yaw frame, z the height difference. Rows where the UAV leads,
    follows two parents (l-l, see :func:`ll_distance_errors`) or has left the team are NaN;
    UAVs never l-ψ followers are left out. Computed once per run."""
    if "formation_error_components" not in data.cache:
        data.cache["formation_error_components"] = _formation_error_components(data)
    stamps, comps = data.cache["formation_error_components"]
    return stamps.copy(), {n: c.copy() for n, c in comps.items()}


def _formation_error_components(data: RunData) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    if not data.plans:
        return np.array([], dtype=np.int64), {}
    stamps, pos, yaw = aligned_positions(data)
    names = data.uav_names
    comps = {n: np.full((len(stamps), 3), np.nan) for n in names}
    for plan, rows, m, (p,) in _followers_in_force(data, stamps, 1):
        want = plan.slots[m] - plan.slots[p]
        for axis, have in enumerate(_parent_frame(pos, yaw, rows, m, p)):
            comps[names[m]][rows, axis] = want[axis] - have  # eq (15)
    return stamps, {n: c for n, c in comps.items() if not np.all(np.isnan(c))}


def ll_distance_errors(data: RunData) -> tuple[np.ndarray, dict[str, dict[str, np.ndarray]]]:
    """``(stamps, {l-l follower: {parent: d^d - |p_F - p_parent| [m]}})``: the signed horizontal
    distance error to each of the two parents (desired distance from the slots), NaN where the
    UAV does not follow that parent in an l-l pair. Computed once per run."""
    if "ll_distance_errors" not in data.cache:
        data.cache["ll_distance_errors"] = _ll_distance_errors(data)
    stamps, errs = data.cache["ll_distance_errors"]
    return stamps.copy(), {n: {p: e.copy() for p, e in d.items()} for n, d in errs.items()}


def _ll_distance_errors(data: RunData) -> tuple[np.ndarray, dict[str, dict[str, np.ndarray]]]:
    if not data.plans:
        return np.array([], dtype=np.int64), {}
    stamps, pos, _ = aligned_positions(data)
    names = data.uav_names
    out: dict[str, dict[str, np.ndarray]] = {}
    for plan, rows, m, parents in _followers_in_force(data, stamps, 2):
        for p in parents:
            want = np.hypot(*(plan.slots[m, :2] - plan.slots[p, :2]))
            have = np.hypot(pos[rows, m, 0] - pos[rows, p, 0], pos[rows, m, 1] - pos[rows, p, 1])
            series = out.setdefault(names[m], {}).setdefault(names[p], np.full(len(stamps), np.nan))
            series[rows] = want - have
    return stamps, out


def present(data: RunData, stamps: np.ndarray) -> np.ndarray:
    """``(K, N)`` bool: False at the stamps after a UAV lost with its processes (event
    ``uav.lost``) sent its last odometry. It left the simulation; :func:`aligned_positions`
    holds its last position, which is not a vehicle to keep clear of."""
    gone = lost_with_processes(data)
    out = np.ones((len(stamps), len(data.uav_names)), dtype=bool)
    for i, name in enumerate(data.uav_names):
        if name in gone and len(data.uavs[name].odom_ns):
            out[:, i] = stamps <= data.uavs[name].odom_ns[-1]
    return out


def min_separation(data: RunData) -> dict:
    """Smallest distance between any two UAVs over the run, with when and who."""
    stamps, pos, _ = aligned_positions(data)
    names = data.uav_names
    best = {"distance_m": float("inf"), "t_s": None, "pair": None}
    if len(stamps) == 0:
        return best
    here = present(data, stamps)
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            d = np.linalg.norm(pos[:, i] - pos[:, j], axis=1)
            d[~(here[:, i] & here[:, j])] = np.inf
            k = int(np.argmin(d))
            if d[k] < best["distance_m"]:
                best = {
                    "distance_m": float(d[k]),
                    "t_s": float((stamps[k] - stamps[0]) / 1e9),
                    "pair": [names[i], names[j]],
                }
    return best


def distance_angle(data: RunData) -> dict[str, dict[str, np.ndarray]]:
    """Eq (14) per l-ψ follower against its desired values, for Figure 9 of the source.

    ``{follower: {stamps_ns, distance_m, desired_distance_m, angle_deg, desired_angle_deg}}``:
    ``d`` is the horizontal distance to the parent, ``α`` the bearing of the follower in the
    parent's yaw frame (0° ahead, 90° left, 180° behind, in [0, 360)); the desired values come
    from the slots of the plan in force. Samples where the UAV leads (or follows two parents)
    are NaN.
    """
    if not data.plans:
        return {}
    stamps, pos, yaw = aligned_positions(data)
    names = data.uav_names
    out = {
        n: {
            "stamps_ns": stamps,
            **{
                k: np.full(len(stamps), np.nan)
                for k in ("distance_m", "desired_distance_m", "angle_deg", "desired_angle_deg")
            },
        }
        for n in names
    }
    for plan, rows, m, (p,) in _followers_in_force(data, stamps, 1):
        fx, fy, _ = _parent_frame(pos, yaw, rows, m, p)
        want = plan.slots[m] - plan.slots[p]
        rec = out[names[m]]
        rec["distance_m"][rows] = np.hypot(fx, fy)
        rec["angle_deg"][rows] = np.degrees(np.arctan2(fy, fx)) % 360.0
        rec["desired_distance_m"][rows] = np.hypot(want[0], want[1])
        rec["desired_angle_deg"][rows] = np.degrees(np.arctan2(want[1], want[0])) % 360.0
    return {n: r for n, r in out.items() if not np.all(np.isnan(r["distance_m"]))}
