"""Formation control of section 4.2: the follower setpoints of eq (15)-(16) enhanced with eq (8).

For each follower the *target* is where the formation wants it now, computed from its parents'
odometry:

* l-ψ (one parent p, slot offset ``o`` in p's frame, eq 14)::

      p* = p_p + Rz(ψ_p) o,   v* = v_p + ψ̇_p ẑ × Rz(ψ_p) o,
      a* = a_p + ψ̈_p ẑ × Rz(ψ_p) o - ψ̇_p² Rz(ψ_p) o

  (a turning leader rotates the offset with it, so the formation does not shear);
* l-l (parents a, b at distances d_a, d_b, on a given side of the line a -> b): p* is the
  intersection of the two circles on that side; v*, a* are its finite differences.

``a_p`` and ``ψ̈_p`` are the parent's acceleration and yaw acceleration, estimated as finite
differences of its odometry velocity and yaw rate over one control period. The formation
error ``e = p* - p_F`` (eq 15, the world-frame image of ``d^d - d``) and its rate drive the
sliding mode of eq (16) + (8)::

    s = ė + λ e,      a_F = a* + λ ė + k sat(s / ρ)

which is eq (16) (``Ẍ_F = Ẍ_L + λ(Ẋ_L - Ẋ_F)``, the equivalent control of s = ė + λe) with the
position term and the switching term of eq (8). The follower's own LQR + SMC controller then
tracks the setpoint ``(p*, v*, a_F, ψ_p)``.

Reconfiguration: when a new formation version arrives, each follower blends from its old target
to its new one with a minimum-jerk profile whose peak rate is at most
``max_reconfiguration_speed_m_s``; blends whose straight paths would bring two followers closer
than the minimum separation are staggered (index order). Finally the safety layer pushes every
commanded position at least ``min_separation_m`` away from every other UAV's current position
and removes velocity and acceleration toward it: whatever the formation asks, no two UAVs are
commanded closer.

A UAV that is the formation's leader (a follower promoted after a fault) or has left the team
gets no formation setpoint from here: its row holds its current position and the caller
replaces it (the leader's reference, the UAV's own landing).

Pure numpy; imports neither rclpy nor messages.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from formation_controller.geometry import circle_intersection, rotate
from formation_controller.graph import L_L, L_PSI, Formation
from quad_controller.smc import SmcGains, saturation
from swarm_interfaces.state import Odometry, Setpoint, body_rates_to_euler_rates


@dataclass(frozen=True)
class FormationGains:
    """Gains of the formation SMC and limits of reconfiguration and separation.

    Attributes
    ----------
    smc : λ [1/s], k [m/s²], ρ [m/s] of eq (16) + (8), the same on x, y and z.
    max_reconfiguration_speed_m_s : peak speed of a follower's target during a blend [m/s].
    min_transition_s : shortest blend [s].
    min_separation_m : no two UAVs are ever commanded closer than this [m].
    separation_margin_m : the safety layer keeps commanded positions this much further out,
        so that tracking lag does not eat into ``min_separation_m`` [m].
    """

    smc: SmcGains = SmcGains(slope=1.0, switching_gain=0.5, boundary_layer=0.5)
    max_reconfiguration_speed_m_s: float = 0.6
    min_transition_s: float = 3.0
    min_separation_m: float = 0.5
    separation_margin_m: float = 0.3

    @property
    def command_separation_m(self) -> float:
        return self.min_separation_m + self.separation_margin_m


MIN_JERK_PEAK = 1.875  # peak / mean speed of 10s³ - 15s⁴ + 6s⁵


def min_jerk(u: float) -> tuple[float, float, float]:
    """Shape ``s(u)`` and its first two derivatives with respect to ``u`` in [0, 1]."""
    if u <= 0.0:
        return 0.0, 0.0, 0.0
    if u >= 1.0:
        return 1.0, 0.0, 0.0
    return (
        10 * u**3 - 15 * u**4 + 6 * u**5,
        30 * u**2 - 60 * u**3 + 30 * u**4,
        60 * u - 180 * u**2 + 120 * u**3,
    )


@dataclass
class _Blend:
    """A follower moving from an old target (a formation, or a fixed point) to a new one."""

    old: Formation | None
    old_point: np.ndarray | None
    start_s: float
    duration_s: float
    climb_m: float = 0.0
    """Height of the vertical detour flown mid-blend (0: straight path)."""
    old_velocity: np.ndarray | None = None
    """With ``old_point``: the old target coasts from it at this velocity from ``start_s``."""


class FormationController:
    """Setpoints of the followers ``followers`` (indices into the team of ``count`` UAVs).

    Parameters
    ----------
    followers : indices of the UAVs this object controls (all followers in the in-process
        simulator, one in a ROS FormationNode).
    initial_positions : (count, 3) start positions; before the first formation each follower's
        target is its start position, so take-off blends into the formation.
    gains : formation gains.
    control_period_s : control period [s] (finite differences).
    """

    def __init__(
        self,
        followers: list[int],
        initial_positions: np.ndarray,
        gains: FormationGains | None = None,
        control_period_s: float = 0.01,
    ):
        self.followers = list(followers)
        self.gains = gains or FormationGains()
        self.dt = float(control_period_s)
        self.initial_positions = np.asarray(initial_positions, dtype=float)
        self.formation: Formation | None = None
        self.blends: dict[int, _Blend] = {}
        self._prev_velocity: np.ndarray | None = None
        self._prev_yaw_rate: np.ndarray | None = None
        self._prev_ll: dict[tuple[int, int], tuple] = {}
        """l-l target of the last step per (follower, version): (t, p*, v*, a*)."""
        self.last_targets: np.ndarray = np.zeros((len(self.followers), 3))

    # -- formation changes ----------------------------------------------------------------------
    def set_formation(self, formation: Formation, t: float, odom: Odometry) -> None:
        """Switch to ``formation`` (T = H - G applied) at time ``t`` [s], blending smoothly."""
        if self.formation is not None and formation.version == self.formation.version:
            return
        kin = self._kinematics(odom)
        old = self.formation
        plans = []
        flown = self.flown_by_formation(formation)
        for m in list(self.blends):
            if m not in flown:
                del self.blends[m]
        gone = ~formation.active_mask
        coasting = {}
        for m in flown:
            if old is not None and self._depends_on(old, m, gone):
                # Its old target hangs on a UAV that has left (falling, landing): start from
                # where m is, coasting at its velocity, not from the lost UAV's motion.
                coasting[m] = (kin["p"][m].copy(), kin["v"][m].copy())
                start = coasting[m][0]
            elif old is not None:
                start = self._target(old, m, kin, t)[0]
            else:
                start = self._hold_point(m)
            end = self._target(formation, m, kin, t)[0]
            dist = float(np.linalg.norm(end - start))
            duration = max(
                self.gains.min_transition_s,
                MIN_JERK_PEAK * dist / self.gains.max_reconfiguration_speed_m_s,
            )
            plans.append([m, start, end, t, duration])
        climbs = self._detours(plans, kin["p"])
        self._stagger(plans)
        for m, _start, _end, start_s, duration in plans:
            if m in coasting:
                point, velocity = coasting[m]
                point = point + velocity * (start_s - t)
                self.blends[m] = _Blend(None, point, start_s, duration, climbs[m], velocity)
                continue
            hold = None if old is not None else self._hold_point(m)
            self.blends[m] = _Blend(old, hold, start_s, duration, climbs[m])
        self.formation = formation

    @staticmethod
    def _depends_on(formation: Formation, m: int, gone: np.ndarray) -> bool:
        """Whether m's target in ``formation`` derives from a UAV in ``gone`` (through its
        chain of parents)."""
        frontier, seen = list(formation.parents(m)), set()
        while frontier:
            p = frontier.pop()
            if gone[p]:
                return True
            if p not in seen:
                seen.add(p)
                frontier += formation.parents(p)
        return False

    def flown_by_formation(self, formation: Formation | None = None) -> list[int]:
        """The UAVs of :attr:`followers` that are followers of ``formation`` (default: the one
        in force)."""
        formation = formation if formation is not None else self.formation
        roles = formation.roles()
        return [m for m in self.followers if roles[m] in (L_PSI, L_L)]

    def _hold_point(self, m: int) -> np.ndarray:
        return self.initial_positions[m].copy()

    def _detours(self, plans: list, positions: np.ndarray) -> dict[int, float]:
        """Followers whose straight path passes near another UAV (where it is now or where it
        will be) fly over it: a vertical detour of twice the command separation."""
        sep = self.gains.command_separation_m
        ends = {m: end for m, _s, end, _t, _d in plans}
        climbs = {}
        for m, start, end, _t, _d in plans:
            others = [positions[j] for j in range(positions.shape[0]) if j != m]
            others += [e for j, e in ends.items() if j != m]
            climbs[m] = 0.0
            for u in np.linspace(0.05, 0.95, 19):
                point = start + (end - start) * u
                if any(np.linalg.norm(point - q) < sep for q in others):
                    climbs[m] = 2.0 * sep
                    break
        return climbs

    def _stagger(self, plans: list) -> None:
        """Delay blends whose straight paths would pass closer than the minimum separation."""
        sep = self.gains.command_separation_m
        for _ in range(len(plans)):
            moved = False
            for j in range(len(plans)):
                for i in range(j):
                    if self._paths_conflict(plans[i], plans[j], sep):
                        start = plans[i][3] + plans[i][4]
                        if plans[j][3] < start:
                            plans[j][3] = start
                            moved = True
            if not moved:
                return

    @staticmethod
    def _paths_conflict(a, b, sep: float) -> bool:
        t0 = min(a[3], b[3])
        t1 = max(a[3] + a[4], b[3] + b[4])
        for t in np.linspace(t0, t1, 50):
            pa = a[1] + (a[2] - a[1]) * min_jerk((t - a[3]) / a[4])[0]
            pb = b[1] + (b[2] - b[1]) * min_jerk((t - b[3]) / b[4])[0]
            if np.linalg.norm(pa - pb) < sep:
                return True
        return False

    # -- per-step -------------------------------------------------------------------------------
    def _kinematics(self, odom: Odometry) -> dict:
        euler = odom.euler()
        rates = body_rates_to_euler_rates(euler, odom.angular_velocity)
        velocity = odom.world_velocity()
        if self._prev_velocity is None:
            accel = np.zeros_like(velocity)
            yaw_accel = np.zeros(len(velocity))
        else:
            accel = (velocity - self._prev_velocity) / self.dt
            yaw_accel = (rates[:, 2] - self._prev_yaw_rate) / self.dt
        return {
            "p": odom.position,
            "v": velocity,
            "a": accel,
            "yaw": euler[:, 2],
            "yaw_rate": rates[:, 2],
            "yaw_accel": yaw_accel,
        }

    def _target(self, formation: Formation, m: int, kin: dict, t: float):
        """(p*, v*, a*, yaw, yaw rate) of follower m under ``formation``."""
        role = formation.roles()[m]
        if role == L_PSI:
            (p,) = formation.parents(m)
            off = formation.edge_offset(m)
            yaw, yaw_rate = kin["yaw"][p], kin["yaw_rate"][p]
            r_xy = rotate(off[:2], yaw)
            pos = kin["p"][p] + np.array([r_xy[0], r_xy[1], off[2]])
            spin = np.array([-yaw_rate * r_xy[1], yaw_rate * r_xy[0], 0.0])
            vel = kin["v"][p] + spin
            yaw_accel = kin["yaw_accel"][p]
            acc = (
                kin["a"][p]
                + yaw_accel * np.array([-r_xy[1], r_xy[0], 0.0])
                - yaw_rate**2 * np.array([r_xy[0], r_xy[1], 0.0])
            )
            return pos, vel, acc, yaw, yaw_rate
        if role == L_L:
            a, b = formation.parents(m)
            d_a, d_b, side, dz = formation.ll_geometry(m)
            xy = circle_intersection(kin["p"][a][:2], kin["p"][b][:2], d_a, d_b, side)
            pos = np.array([xy[0], xy[1], 0.5 * (kin["p"][a][2] + kin["p"][b][2]) + dz])
            key = (m, formation.version)
            memory = self._prev_ll.get(key)
            if memory is not None and memory[0] == t:  # asked twice in one step
                _, pos, vel, acc = memory
            elif memory is not None:
                _, prev_pos, prev_vel, _ = memory
                vel = (pos - prev_pos) / self.dt
                acc = (vel - prev_vel) / self.dt
            else:
                vel = 0.5 * (kin["v"][a] + kin["v"][b])
                acc = np.zeros(3)
            self._prev_ll[key] = (t, pos, vel, acc)
            return pos, vel, acc, kin["yaw"][a], kin["yaw_rate"][a]
        raise ValueError(f"UAV {m} is the leader of this formation, not a follower")

    def _blended_target(self, m: int, kin: dict, t: float):
        new = self._target(self.formation, m, kin, t)
        blend = self.blends.get(m)
        if blend is None:
            return new
        u = (t - blend.start_s) / blend.duration_s
        if u >= 1.0:
            del self.blends[m]
            return new
        if blend.old is not None:
            old = self._target(blend.old, m, kin, t)
        elif blend.old_velocity is not None:
            v = blend.old_velocity
            old = (blend.old_point + v * (t - blend.start_s), v, np.zeros(3), new[3], 0.0)
        else:
            old = (blend.old_point, np.zeros(3), np.zeros(3), new[3], 0.0)
        s, ds, dds = min_jerk(u)
        ds, dds = ds / blend.duration_s, dds / blend.duration_s**2
        dp, dv = new[0] - old[0], new[1] - old[1]
        pos = old[0] + s * dp
        vel = old[1] + s * dv + ds * dp
        acc = old[2] + s * (new[2] - old[2]) + 2 * ds * dv + dds * dp
        if blend.climb_m:
            # Vertical detour h·16u²(1-u)²: zero with zero slope at both ends, h at mid-blend.
            T = blend.duration_s
            bump = 16 * u * u * (1 - u) ** 2
            dbump = 16 * (2 * u - 6 * u**2 + 4 * u**3) / T
            ddbump = 16 * (2 - 12 * u + 12 * u**2) / T**2
            pos = pos + np.array([0.0, 0.0, blend.climb_m * bump])
            vel = vel + np.array([0.0, 0.0, blend.climb_m * dbump])
            acc = acc + np.array([0.0, 0.0, blend.climb_m * ddbump])
        return pos, vel, acc, new[3], new[4]

    def compute(self, t: float, odom: Odometry) -> Setpoint:
        """Setpoints of ``followers`` at time ``t`` [s] from every UAV's odometry (N rows)."""
        if self.formation is None:
            raise RuntimeError("no formation set")
        kin = self._kinematics(odom)
        g = self.gains.smc
        out = Setpoint.hold(t, kin["p"][self.followers], kin["yaw"][self.followers])
        flown = self.flown_by_formation()
        for row, m in enumerate(self.followers):
            if m not in flown:
                continue
            pos, vel, acc, yaw, yaw_rate = self._blended_target(m, kin, t)
            self.last_targets[row] = pos
            err = pos - kin["p"][m]
            err_rate = vel - kin["v"][m]
            s = err_rate + g.slope * err
            accel = acc + g.slope * err_rate + g.switching_gain * saturation(s, g.boundary_layer)
            out.position[row], out.velocity[row], out.acceleration[row] = pos, vel, accel
            out.yaw[row], out.yaw_rate[row] = yaw, yaw_rate
        self._separate(out, kin["p"])
        self._prev_velocity = kin["v"]
        self._prev_yaw_rate = kin["yaw_rate"]
        return out

    def _separate(self, sp: Setpoint, positions: np.ndarray) -> None:
        """Safety layer: no commanded position closer than the minimum separation to another
        UAV's current position; no commanded velocity or acceleration toward it there."""
        sep = self.gains.command_separation_m
        flown = self.flown_by_formation()
        for row, m in enumerate(self.followers):
            if m not in flown:
                continue
            for _ in range(2):
                for j in range(positions.shape[0]):
                    if j == m:
                        continue
                    r = sp.position[row] - positions[j]
                    dist = float(np.linalg.norm(r))
                    if dist >= sep:
                        continue
                    if dist < 1e-9:
                        r = positions[m] - positions[j]
                        dist = float(np.linalg.norm(r)) or 1.0
                        if not np.any(r):
                            r = np.array([1.0, 0.0, 0.0])
                    unit = r / dist
                    sp.position[row] = positions[j] + unit * sep
                    for vec in (sp.velocity, sp.acceleration):
                        toward = float(vec[row] @ unit)
                        if toward < 0.0:
                            vec[row] = vec[row] - toward * unit
