"""Control graphs of section 4.3: the pair (r, H) of a formation, roles, validation, transitions.

A team of N UAVs is described by the shape ``r`` (here: each UAV's *slot*, its position in the
formation frame, i.e. the root leader's frame: x along its heading, y left, z up, leader at the
origin) and the control graph: an N x N adjacency matrix ``G`` whose entry ``(n, m) = 1`` means
UAV m is controlled relative to UAV n (an edge n -> m). The column sums give the roles::

    sum_n G[n, m] = 0  leader
                    1  follower with l-ψ control (distance and angle to one UAV)
                    2  follower with l-l control (distances to two UAVs)

A transition from graph G to graph H is ``T = H - G``: ``-1`` an edge to break, ``+1`` an edge
to establish, 0 unchanged.

A UAV that has left the team (lost to a fault, section 4.4) stays in the matrices (so their size
is always the mission's N) but is *inactive*: no edge touches it and it has no role.

Pure numpy; no rclpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from formation_controller.geometry import circle_intersection, side_of

LEADER, L_PSI, L_L, INACTIVE = "leader", "l-psi", "l-l", "inactive"
ROLE_OF_SUM = {0: LEADER, 1: L_PSI, 2: L_L}


class GraphError(ValueError):
    """A control graph or formation that cannot be flown; ``str()`` names the defect."""


def _name(names, i) -> str:
    return names[i] if names is not None else f"UAV {i}"


def validate_graph(
    graph: np.ndarray, names: list[str] | None = None, active: np.ndarray | None = None
) -> None:
    """Raise :class:`GraphError` naming the first defect of an adjacency matrix.

    Checks: square with one row per UAV, entries 0/1, no self-edges, column sums <= 2, no edge
    touching an inactive UAV, exactly one active leader (column sum 0), no cycles, every
    follower reaches the leader through its parents.
    """
    g = np.asarray(graph)
    n = len(names) if names is not None else (g.shape[0] if g.ndim == 2 else 0)
    if g.ndim != 2 or g.shape[0] != g.shape[1]:
        raise GraphError(f"size mismatch: graph must be square (got shape {g.shape})")
    if g.shape[0] != n:
        raise GraphError(f"size mismatch: graph is {g.shape[0]}x{g.shape[1]} for {n} UAVs")
    if not np.all((g == 0) | (g == 1)):
        raise GraphError("entries must be 0 or 1")
    active = np.ones(n, dtype=bool) if active is None else np.asarray(active, dtype=bool)
    if active.shape != (n,):
        raise GraphError(f"size mismatch: {active.shape[0]} active flags for {n} UAVs")
    for i in np.flatnonzero(~active):
        if g[i].any() or g[:, i].any():
            raise GraphError(f"{_name(names, i)} has left the team but an edge touches it")
    for i in range(n):
        if g[i, i]:
            raise GraphError(f"{_name(names, i)} is controlled relative to itself")
    sums = g.sum(axis=0)
    for m in range(n):
        if sums[m] > 2:
            raise GraphError(
                f"column sum {int(sums[m])} for {_name(names, m)}: a UAV follows at most 2 others"
            )
    leaders = [m for m in range(n) if sums[m] == 0 and active[m]]
    if len(leaders) != 1:
        who = ", ".join(_name(names, m) for m in leaders) or "none"
        raise GraphError(f"exactly one leader needed (column sum 0), got {len(leaders)}: {who}")
    # Cycles: depth-first search along parent edges.
    state = [0] * n  # 0 new, 1 on the stack, 2 done

    def visit(m, path):
        state[m] = 1
        for parent in np.flatnonzero(g[:, m]):
            if state[parent] == 1:
                loop = path[path.index(parent) :] + [parent]
                members = ", ".join(_name(names, i) for i in sorted(set(loop)))
                leader = _name(names, leaders[0])
                raise GraphError(
                    "cycle: "
                    + " -> ".join(_name(names, i) for i in loop)
                    + f" ({members} cannot reach the leader {leader})"
                )
            if state[parent] == 0:
                visit(parent, path + [parent])
        state[m] = 2

    for m in range(n):
        if state[m] == 0 and active[m]:
            visit(m, [m])
    # Reachability: with no cycles and one root, every ancestor chain ends at the leader, unless
    # it ends at another node without parents, which the leader count already excluded.
    (leader,) = leaders
    for m in np.flatnonzero(active):
        seen, frontier = set(), [m]
        while frontier:
            i = frontier.pop()
            seen.add(i)
            frontier += [p for p in np.flatnonzero(g[:, i]) if p not in seen]
        if leader not in seen:
            raise GraphError(f"{_name(names, m)} cannot reach the leader {_name(names, leader)}")


def roles(graph: np.ndarray, active: np.ndarray | None = None) -> list[str]:
    """Role of every UAV from its column sum (0 leader, 1 l-ψ, 2 l-l); inactive UAVs have
    none."""
    sums = np.asarray(graph).sum(axis=0).tolist()  # Python ints: no numpy scalar per UAV
    active = [True] * len(sums) if active is None else np.asarray(active, dtype=bool).tolist()
    return [ROLE_OF_SUM[int(s)] if a else INACTIVE for s, a in zip(sums, active, strict=True)]


def parents(graph: np.ndarray, m: int) -> list[int]:
    """UAVs that UAV m is controlled relative to, in index order."""
    return [int(p) for p in np.flatnonzero(np.asarray(graph)[:, m])]


def transition(current: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``T = H - G``: -1 edge to break, +1 edge to establish, 0 unchanged."""
    return np.asarray(target, dtype=int) - np.asarray(current, dtype=int)


def transition_steps(T: np.ndarray, names: list[str] | None = None) -> list[tuple[str, str, str]]:
    """Readable list of ``("break" | "make", from, to)`` edges of a transition matrix."""
    T = np.asarray(T)
    out = []
    for n, m in zip(*np.nonzero(T), strict=True):
        out.append(("make" if T[n, m] > 0 else "break", _name(names, n), _name(names, m)))
    return out


def topological_order(graph: np.ndarray, active: np.ndarray | None = None) -> list[int]:
    """Active UAV indices with every parent before its children (the leader first)."""
    g = np.asarray(graph)
    n = g.shape[0]
    members = range(n) if active is None else np.flatnonzero(active)
    order, placed = [], set()
    while len(order) < len(members):
        progressed = False
        for m in members:
            if m not in placed and all(p in placed for p in parents(g, m)):
                order.append(m)
                placed.add(m)
                progressed = True
        if not progressed:
            raise GraphError("cycle in graph")
    return order


@dataclass(frozen=True)
class FollowerSpec:
    """How one follower is placed: l-ψ (one parent) or l-l (two parents).

    l-ψ: ``offset`` (x, y, z) of the follower in its parent's frame [m].
    l-l: ``distances`` (d_a, d_b) [m] to parents a, b (index order) and ``side`` (+1 left of the
    line a -> b, -1 right); ``offset[2]`` is the height above the parents' mean.
    """

    parents: tuple[int, ...]
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    distances: tuple[float, float] | None = None
    side: int = 1


@dataclass(frozen=True)
class Formation:
    """A formation (r, H): control graph ``graph`` (N x N) and ``slots`` (N, 3) in the
    formation frame; ``version`` increases with every reconfiguration.

    ``active`` (N,) marks the UAVs still in the team (None: all); ``speed_factor`` is the
    fraction of its planned speed the leader flies at (the team slows for a degraded UAV)."""

    graph: np.ndarray
    slots: np.ndarray
    version: int = 0
    active: np.ndarray | None = None
    speed_factor: float = 1.0

    @property
    def count(self) -> int:
        return self.slots.shape[0]

    @property
    def active_mask(self) -> np.ndarray:
        if self.active is None:
            return np.ones(self.count, dtype=bool)
        return np.asarray(self.active, dtype=bool)

    @property
    def leader(self) -> int:
        return self.roles().index(LEADER)

    def roles(self) -> list[str]:
        return roles(self.graph, self.active)

    def parents(self, m: int) -> list[int]:
        return parents(self.graph, m)

    def edge_offset(self, m: int) -> np.ndarray:
        """l-ψ follower m: its slot relative to its parent's, ``(3,)`` [m]."""
        (p,) = self.parents(m)
        return self.slots[m] - self.slots[p]

    def ll_geometry(self, m: int) -> tuple[float, float, int, float]:
        """l-l follower m: ``(d_a, d_b, side, dz)`` from the slots."""
        a, b = self.parents(m)
        sa, sb, sm = self.slots[a], self.slots[b], self.slots[m]
        d_a = float(np.hypot(*(sm[:2] - sa[:2])))
        d_b = float(np.hypot(*(sm[:2] - sb[:2])))
        side = int(side_of(sm[:2], sa[:2], sb[:2]))
        return d_a, d_b, side, float(sm[2] - 0.5 * (sa[2] + sb[2]))

    def validate(self, names: list[str] | None = None, min_separation: float = 0.5) -> None:
        validate_graph(self.graph, names, self.active_mask)
        slots = np.asarray(self.slots)
        if slots.shape != (self.graph.shape[0], 3) or not np.all(np.isfinite(slots)):
            raise GraphError(f"slots must be a finite ({self.graph.shape[0]}, 3) array")
        if not (np.isfinite(self.speed_factor) and 0.0 < self.speed_factor <= 1.0):
            raise GraphError(f"speed factor must be in (0, 1] (got {self.speed_factor!r})")
        members = np.flatnonzero(self.active_mask)
        for a, i in enumerate(members[:-1]):  # the first colliding pair, in index order
            others = members[a + 1 :]
            gaps = np.linalg.norm(slots[others] - slots[i], axis=1)
            close = np.flatnonzero(gaps < min_separation)
            if len(close):
                j, gap = others[close[0]], float(gaps[close[0]])
                raise GraphError(
                    f"offsets collide: {_name(names, i)} and {_name(names, j)} are "
                    f"{gap:.3f} m apart (minimum separation {min_separation} m)"
                )
        for m, role in enumerate(self.roles()):
            if role == L_L:
                a, b = self.parents(m)
                if side_of(slots[m, :2], slots[a, :2], slots[b, :2]) == 0:
                    raise GraphError(
                        f"{_name(names, m)}: an l-l follower must not lie on the line through"
                        f" its parents {_name(names, a)} and {_name(names, b)}"
                    )


def formation_from_specs(
    count: int,
    leader: int,
    followers: dict[int, FollowerSpec],
    version: int = 0,
    names: list[str] | None = None,
    min_separation: float = 0.5,
) -> Formation:
    """Build (r, H) from per-follower specs: the graph from the parents, the slots by placing
    each follower after its parents (l-ψ: parent slot + offset; l-l: circle intersection)."""
    graph = np.zeros((count, count), dtype=int)
    for m, spec in followers.items():
        for p in spec.parents:
            graph[p, m] = 1
    missing = [m for m in range(count) if m != leader and m not in followers]
    if missing:
        raise GraphError(f"{_name(names, missing[0])} has no place in the formation")
    validate_graph(graph, names)
    slots = np.zeros((count, 3))
    for m in topological_order(graph):
        if m == leader:
            continue
        spec = followers[m]
        if len(spec.parents) == 1:
            slots[m] = slots[spec.parents[0]] + np.asarray(spec.offset, dtype=float)
        else:
            a, b = spec.parents
            d_a, d_b = spec.distances
            gap = float(np.hypot(*(slots[b, :2] - slots[a, :2])))
            if not abs(d_a - d_b) <= gap <= d_a + d_b:
                raise GraphError(
                    f"{_name(names, m)}: distances {d_a:g} m and {d_b:g} m cannot reach parents"
                    f" {gap:.3f} m apart"
                )
            xy = circle_intersection(slots[a, :2], slots[b, :2], d_a, d_b, spec.side)
            slots[m, :2] = xy
            slots[m, 2] = 0.5 * (slots[a, 2] + slots[b, 2]) + spec.offset[2]
    formation = Formation(graph=graph, slots=slots, version=version)
    formation.validate(names, min_separation)
    return formation


def planned_formation(plan, uavs: list[str]) -> Formation:
    """The formation a decoded ``/swarm/formation`` message (``conversions.PlanMessage``)
    carries, checked as every reader of the plan checks it: for the team ``uavs`` in that
    order, and a valid graph (no cycle, every follower's parents there; slot spacing is the
    planner's business). GraphError naming what is wrong otherwise, so the reference node and
    the formation nodes accept or refuse the same messages."""
    if list(plan.uavs) != list(uavs):
        raise GraphError(f"formation for UAVs {plan.uavs}, not {list(uavs)}")
    formation = Formation(
        graph=plan.graph.astype(int),
        slots=plan.slots,
        version=plan.version,
        active=plan.active,
        speed_factor=plan.speed_factor,
    )
    # A plan comes every planner tick, mostly the one before again, to every formation node
    # (several of them in one process): what passed the checks once is not checked again.
    try:
        checked = (
            tuple(uavs),
            formation.graph.shape,
            formation.graph.tobytes(),
            np.shape(formation.slots),
            np.asarray(formation.slots, dtype=float).tobytes(),
            np.asarray(formation.active_mask, dtype=bool).tobytes(),
            float(formation.speed_factor),
        )
    except (TypeError, ValueError):  # not even numbers: the checks say what is wrong
        checked = None
    if checked is None or checked != _LAST_VALID_PLAN[0]:
        formation.validate(list(uavs), min_separation=0.0)
        _LAST_VALID_PLAN[0] = checked
    return formation


_LAST_VALID_PLAN: list[tuple | None] = [None]
"""What the last plan that passed :func:`planned_formation`'s checks was made of."""
