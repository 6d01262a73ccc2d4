"""The team's fault-tolerant cooperative control (FTCC, section 4.4): the supervisor.

Once per planner tick it reads every UAV's fault factor γ_j (eq 21, as the UAV reports it on
``/uavN/fault``) and turns the formation the mission intends into the one the team can fly:

* **γ_j = 0** — nothing changes.
* **0 < γ_j < γ_land** (degraded) — the UAV stays in formation and compensates on board
  (:mod:`ftcc_supervisor.onboard`); the team slows down so it can keep up: the leader flies at
  ``max(min_speed_factor, 1 - γ_max)`` of its planned speed, with the worst active γ_j rounded
  up to the next 0.1 (so the estimate's last digits do not change the speed every tick): a
  rotor left with 70 % of its thrust gets a team at 70 % of the speed, never below
  ``min_speed_factor``.
* **γ_j >= γ_land** (the rotor cannot carry its share of the weight,
  :func:`~ftcc_supervisor.onboard.landing_fault_factor`; γ = 1 is the extreme) — the UAV is
  lost: it lands (or terminates) on its own, and leaves the team. The remaining N - 1 fly a
  new formation F^d computed from the intended one:

  - **graph H**: the lost UAV's edges are removed and its followers re-parented to its own
    parent (an l-l follower that loses a parent flies l-ψ on the other);
  - **leader lost**: the active follower whose intended slot is nearest the leader's (ties:
    the lowest index) is promoted and takes the mission's reference path over from where it
    is; the old leader's other followers are re-parented to it; the shape is centred on it
    (every other UAV keeps its place relative to it, the old leader's place stays empty, so
    nobody has to cross the formation);
  - **shape r**: the mission's own shape with the vacancies of lost followers closed, keeping
    its spacing and pattern: the slots are grouped by side of the leader (left, in line,
    right) and ordered by distance; each group keeps as many of its nearest slots as it has
    UAVs left (an in-line file closes up and stays in line at its spacing; a wedge keeps its
    angle and spacing and loses its outermost slot on the side that lost a UAV);
  - **assignment**: the kept slots go to the remaining followers by the Hungarian algorithm
    (:func:`min_cost_assignment`) with cost = distance from where each follower is
    now (in the new leader's frame) to the slot (the source's reference [18]).

  The transition ``T = H - G`` from the formation flown before is reported with the new plan.

Every change is an event ``(t, kind, message, values)``. Pure numpy; no ROS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from formation_controller.geometry import rotate
from formation_controller.graph import Formation, parents, transition, transition_steps
from ftcc_supervisor.onboard import landing_fault_factor
from swarm_interfaces.airframe import Airframe


def min_cost_assignment(cost) -> tuple[np.ndarray, np.ndarray]:
    """The assignment of rows to columns of ``cost`` (R, C) with the least total cost, each row
    and column used at most once (``min(R, C)`` pairs): ``(rows, columns)``, sorted by row, as
    ``scipy.optimize.linear_sum_assignment`` returns them (``tests/test_ftcc.py`` compares the
    two). Where two assignments cost exactly the same, either may be returned.

    Written here rather than imported: ``scipy.optimize`` costs 47 MB resident in every node
    process (all of them import this module, through the node classes). The method is the
    Hungarian algorithm as shortest augmenting paths: each row in turn is joined to the
    assignment by the cheapest path in reduced costs ``c_ij - u_i - v_j`` (Dijkstra over the
    columns, the dual potentials ``u``, ``v`` keeping every reduced cost non-negative), and
    the potentials are updated so that the paths used stay at reduced cost zero. O(R² C)."""
    matrix = np.asarray(cost, dtype=float)
    if matrix.ndim != 2:
        raise ValueError(f"the cost must be a matrix, got shape {matrix.shape}")
    if not np.all(np.isfinite(matrix)):
        raise ValueError("the cost matrix holds NaN or infinite entries")
    transposed = matrix.shape[0] > matrix.shape[1]
    if transposed:
        matrix = matrix.T
    rows, columns = matrix.shape
    u, v = np.zeros(rows), np.zeros(columns)
    row_of_column = np.full(columns, -1)
    column_of_row = np.full(rows, -1)
    for start in range(rows):
        distance = np.full(columns, np.inf)
        via = np.full(columns, -1)
        reached = np.zeros(columns, dtype=bool)
        tree = [start]
        row, base = start, 0.0
        while True:
            reduced = base + matrix[row] - u[row] - v
            closer = ~reached & (reduced < distance)
            distance[closer], via[closer] = reduced[closer], row
            open_distance = np.where(reached, np.inf, distance)
            lowest = open_distance.min()
            free = np.flatnonzero((open_distance == lowest) & (row_of_column < 0))
            column = int(free[0]) if free.size else int(np.argmin(open_distance))
            base = lowest
            reached[column] = True
            if row_of_column[column] < 0:
                break  # a free column: the path ends here
            row = int(row_of_column[column])
            tree.append(row)
        u[start] += base
        for other in tree[1:]:
            u[other] += base - distance[column_of_row[other]]
        v[reached] -= base - distance[reached]
        while True:  # flip the path's edges back to ``start``
            row = int(via[column])
            row_of_column[column] = row
            column_of_row[row], column = column, column_of_row[row]
            if row == start:
                break
    if transposed:
        order = np.argsort(column_of_row)
        return column_of_row[order], np.arange(rows)[order]
    return np.arange(rows), column_of_row


VERSIONS_PER_TEAM = 1000
"""Adapted plan versions: intended version + this x the number of team changes."""


@dataclass(frozen=True)
class SupervisorSettings:
    """``min_speed_factor``: the slowest the team is made to fly for a degraded UAV [-]."""

    min_speed_factor: float = 0.5


def slot_groups(slots: np.ndarray, leader: int, members: list[int]) -> dict[int, list[int]]:
    """``members`` by side of the leader's slot (+1 left, 0 in line, -1 right), each ordered by
    distance from it (then index)."""
    rel = slots - slots[leader]
    groups: dict[int, list[int]] = {}
    for m in members:
        side = 0 if abs(rel[m, 1]) < 1e-6 else int(np.sign(rel[m, 1]))
        groups.setdefault(side, []).append(m)
    for side in groups:
        groups[side].sort(key=lambda m: (float(np.linalg.norm(rel[m])), m))
    return groups


def reparent(graph: np.ndarray, lost: list[int], new_leader: int) -> np.ndarray:
    """The graph without the ``lost`` UAVs: their followers re-parented to their parents (to
    ``new_leader`` when a lost UAV had none), ``new_leader`` made the root. A follower whose
    parents changed flies l-ψ on the first of its new parents."""
    g = np.asarray(graph, dtype=int).copy()
    for gone in lost:
        heirs = [p for p in parents(g, gone)] or [new_leader]
        for child in np.flatnonzero(g[gone]):
            g[gone, child] = 0
            kept = [p for p in parents(g, child) if p != child]
            options = [p for p in kept + heirs if p != child and p not in lost]
            g[:, child] = 0
            if options and child != new_leader:
                g[options[0], child] = 1
        g[:, gone] = 0
        g[gone, :] = 0
    g[:, new_leader] = 0
    return g


class FtccSupervisor:
    """Team state (who is in, who leads, how fast) and the adapted formation, per tick.

    ``tick(t, fault_factors, intended, positions, yaws)`` returns ``(formation, events)``.
    """

    def __init__(
        self,
        names: list[str],
        airframes: list[Airframe],
        settings: SupervisorSettings | None = None,
        leader: int = 0,
    ):
        self.names = list(names)
        self.settings = settings or SupervisorSettings()
        self.landing_gamma = np.array([landing_fault_factor(a) for a in airframes])
        n = len(names)
        self.active = np.ones(n, dtype=bool)
        self.leader = leader
        self.fault_factor = np.zeros(n)
        self.speed_factor = 1.0
        self.team_changes = 0
        self._degraded_reported: set[int] = set()
        self._key = None
        self._adapted: Formation | None = None
        self._flown_graph: np.ndarray | None = None
        self._flown_version: int | None = None

    @property
    def lost(self) -> list[int]:
        return [int(i) for i in np.flatnonzero(~self.active)]

    # -- team -----------------------------------------------------------------------------------
    def update_team(self, t: float, fault_factors: np.ndarray, intended: Formation) -> list[dict]:
        """Read the fault factors: mark lost UAVs, promote a leader, set the speed."""
        events = []
        # Floats, not numpy: a tick reads a handful of UAVs (np.clip and np.nan_to_num on
        # three values cost more than the loop). NaN reads 0, as np.nan_to_num makes it.
        gamma = [
            0.0 if g != g else min(max(g, 0.0), 1.0)
            for g in np.asarray(fault_factors, dtype=float).reshape(-1).tolist()
        ]
        self.fault_factor = np.array(gamma)
        active = self.active.tolist()
        landing = self.landing_gamma.tolist()
        lost_now = [i for i, g in enumerate(gamma) if active[i] and g >= landing[i]]
        for i in lost_now:
            self.active[i] = False
            self.team_changes += 1
            events.append(
                {
                    "kind": "ftcc.lost",
                    "t_s": t,
                    "message": f"{self.names[i]} lost (gamma {gamma[i]:.2f}): leaves the team",
                    "uav": self.names[i],
                    "gamma": float(gamma[i]),
                }
            )
        if not self.active.any():
            return events
        if not self.active[self.leader]:
            old, self.leader = self.leader, self.promote(intended)
            events.append(
                {
                    "kind": "ftcc.leader",
                    "t_s": t,
                    "message": f"{self.names[self.leader]} takes over from {self.names[old]}",
                    "uav": self.names[self.leader],
                    "previous": self.names[old],
                }
            )
        active = self.active.tolist()
        degraded = [i for i, g in enumerate(gamma) if active[i] and g > 0.0]
        worst = max((gamma[i] for i in degraded), default=0.0)
        speed = max(self.settings.min_speed_factor, 1.0 - math.ceil(worst * 10.0 - 1e-9) / 10.0)
        for i in degraded:
            if i not in self._degraded_reported:
                self._degraded_reported.add(i)
                events.append(
                    {
                        "kind": "ftcc.degraded",
                        "t_s": t,
                        "message": f"{self.names[i]} degraded (gamma {gamma[i]:.2f}): team at"
                        f" {speed:.0%} speed",
                        "uav": self.names[i],
                        "gamma": float(gamma[i]),
                        "speed_factor": speed,
                    }
                )
        self.speed_factor = speed
        return events

    def promote(self, intended: Formation) -> int:
        """The active UAV whose intended slot is nearest the intended leader's (lowest index on
        ties)."""
        slots = np.asarray(intended.slots)
        ref = slots[intended.leader]
        candidates = [int(i) for i in np.flatnonzero(self.active)]
        return min(candidates, key=lambda i: (float(np.linalg.norm(slots[i] - ref)), i))

    # -- formation ------------------------------------------------------------------------------
    def adapt(
        self, t: float, intended: Formation, positions: np.ndarray, yaws: np.ndarray
    ) -> tuple[Formation, list[dict]]:
        """The formation the team flies for the ``intended`` one, with this team."""
        if not self.lost:
            out = Formation(
                intended.graph, intended.slots, intended.version, None, self.speed_factor
            )
            self._remember(out)
            return out, []
        key = (intended.version, tuple(self.active), self.leader)
        events = []
        if key != self._key:
            self._key = key
            self._adapted = self._reform(intended, positions, yaws)
            events.append(self._reform_event(t, self._adapted))
        out = Formation(
            self._adapted.graph,
            self._adapted.slots,
            self._adapted.version,
            self._adapted.active,
            self.speed_factor,
        )
        self._remember(out)
        return out, events

    def _remember(self, formation: Formation) -> None:
        if formation.version != self._flown_version:
            self._flown_graph, self._flown_version = formation.graph, formation.version

    def _reform(self, intended: Formation, positions: np.ndarray, yaws: np.ndarray) -> Formation:
        n = len(self.names)
        old_leader = intended.leader
        leader = self.leader
        graph = reparent(intended.graph, self.lost, leader)
        followers = [i for i in range(n) if self.active[i] and i != leader]
        # The shape is centred on the (new) leader; its followers' slots are grouped around it.
        # A lost leader's place is simply left empty: nobody has to move for it.
        slots_intended = np.asarray(intended.slots, dtype=float) - intended.slots[leader]
        members = [i for i in range(n) if i not in (leader, old_leader)]
        groups = slot_groups(slots_intended, leader, members)
        kept = []
        for group in groups.values():
            left = len(group) - sum(1 for m in group if m in self.lost)
            kept += group[:left]
        targets = slots_intended[kept]
        rel = rotate((positions[followers] - positions[leader])[:, :2], -yaws[leader])
        here = np.column_stack([rel, (positions[followers] - positions[leader])[:, 2]])
        cost = np.linalg.norm(here[:, None, :] - targets[None, :, :], axis=2)
        rows, cols = min_cost_assignment(cost)
        slots = np.zeros((n, 3))
        for r, c in zip(rows, cols, strict=True):
            slots[followers[r]] = targets[c]
        self._assignment = {
            self.names[followers[r]]: self.names[kept[c]] for r, c in zip(rows, cols, strict=True)
        }
        version = intended.version + VERSIONS_PER_TEAM * self.team_changes
        return Formation(graph, slots, version, self.active.copy(), self.speed_factor)

    def _reform_event(self, t: float, formation: Formation) -> dict:
        before = self._flown_graph if self._flown_graph is not None else formation.graph
        steps = transition_steps(transition(before, formation.graph), self.names)
        moves = ", ".join(f"{uav} to {slot}'s slot" for uav, slot in self._assignment.items())
        edges = "; ".join(f"{kind} {a}->{b}" for kind, a, b in steps) or "no edge changes"
        count = int(np.count_nonzero(self.active))
        return {
            "kind": "ftcc.reform",
            "t_s": t,
            "message": f"{count}-UAV formation led by {self.names[self.leader]}: {moves};"
            f" T = H - G: {edges}",
            "leader": self.names[self.leader],
            "uavs": count,
            "version": formation.version,
        }
