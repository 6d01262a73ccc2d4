"""Fault detection and diagnosis of one UAV from its own data (Assumption 6).

Each UAV estimates the fault factor γ_i of each rotor (eq 19-21: ``F_i = (1 - γ_i) sat(F_i^c)``)
from the commands it sent and the motion it got, never from the injected value:

1. **What the rotors produced.** Over a control step [k-1, k] the inputs are held, so eq (1)
   integrates exactly for the angles and to second order for the thrust::

       U2 = Jxx Δφ̇/Δt + d_φ Δφ/Δt      (likewise U3 with θ, U4 with ψ)
       U1 = n̂ · (m Δv + m g Δt ẑ + k ∘ Δp) / Δt,   n̂ = mean body z axis over the step

   (Δ = value at k minus value at k-1, Euler angles and their rates from the odometry,
   ``d`` the angular drags, ``k`` the linear drags); ``F = M⁻¹ U`` gives the rotor forces.
2. **What they were asked for.** ``sat(M⁻¹ U^c)``, the commanded forces clipped to
   [0, F_max] (saturation comes before the fault).
3. **Effectiveness by recursive least squares** with exponential forgetting (time constant
   ``time_constant_s``): ``e_i = Σ F_i F_i^c / Σ (F_i^c)²``, ``γ̂_i^raw = 1 - e_i``.
4. **Common mode removed.** A force disturbance (a gust pushing along the thrust axis) looks
   like the same loss on all four rotors; a rotor fault does not. The mean of the two smallest
   raw estimates is taken as common mode and subtracted (assumption: at most two rotors fail
   at once), then γ̂ is clipped to [0, 1].
5. **Detection.** A rotor is faulty once ``γ̂_i >= detect_threshold`` for ``confirm_s``.

No update is made on the ground (the ground, not the rotors, holds the vehicle up), while the
vehicle is tilted beyond ``max_tilt_rad`` (tumbling), or when a rotor is asked for (almost)
nothing. No ROS.

Two backends compute :meth:`RotorFaultEstimator.update`: the numpy code of this module,
vectorised over vehicles (the readable reference), and :func:`ftcc_supervisor.kernels.update_rows`,
the same arithmetic as a compiled loop over vehicles (numba; numpy's per-call overhead on these
small arrays dominates for few vehicles). The backend is the process-wide
:data:`quad_dynamics.kernels.BACKEND` (``SWARM_BACKEND=numba|numpy``) unless the constructor is
given one; both give the same numbers (``tests/test_fdd_kernels.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from quad_dynamics.model import rotor_forces_from_inputs
from swarm_interfaces.airframe import Airframe, AirframeArrays
from swarm_interfaces.lazy import lazy_module
from swarm_interfaces.state import Odometry, body_rates_to_euler_rates, rotation_matrix

kernels = lazy_module("ftcc_supervisor.kernels")
"""The compiled kernels, loaded on first use (:mod:`swarm_interfaces.lazy`)."""


@dataclass(frozen=True)
class FddSettings:
    """Estimator and detector settings.

    Attributes
    ----------
    time_constant_s : forgetting time of the least squares [s].
    detect_threshold : γ̂ at or above which a rotor counts as faulty [-].
    confirm_s : how long γ̂ must stay above the threshold [s].
    min_command_n : rotor commands below this carry no information [N].
    ground_clearance_m : no updates below this altitude [m].
    max_tilt_rad : no updates beyond this roll or pitch: a tumbling vehicle (near the Euler
        singularity) tells nothing more about its rotors [rad].
    """

    time_constant_s: float = 0.25
    detect_threshold: float = 0.1
    confirm_s: float = 0.2
    min_command_n: float = 0.2
    ground_clearance_m: float = 0.05
    max_tilt_rad: float = 1.0


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi


class RotorFaultEstimator:
    """γ̂ per rotor for N vehicles (leading vehicle axis), updated once per control step.

    ``update(odom_k, commanded_inputs_k_minus_1)``: the odometry at step k and the inputs
    ``U1..U4`` commanded at step k-1 (held over the step). Returns γ̂ ``(N, 4)``;
    :attr:`faulty` ``(N, 4)`` says which rotors are detected as faulty and
    :attr:`detected_at_s` when (NaN: never).

    ``backend`` is ``"numba"`` or ``"numpy"`` (default: :data:`quad_dynamics.kernels.BACKEND`).
    The numpy code binds new arrays to :attr:`gamma`, :attr:`gamma_raw` and
    :attr:`detected_at_s` at each update; the compiled one writes into the bound arrays (copy
    them to keep a history). Either way they may be reset or replaced between updates.
    """

    def __init__(
        self,
        airframes: list[Airframe] | Airframe,
        control_period_s: float,
        settings: FddSettings | None = None,
        count: int | None = None,
        backend: str | None = None,
    ):
        if isinstance(airframes, Airframe):
            airframes = [airframes] * (count or 1)
        self.params = AirframeArrays(list(airframes))
        self.dt = float(control_period_s)
        self.settings = settings or FddSettings()
        n = len(self.params)
        self.forgetting = float(np.exp(-self.dt / self.settings.time_constant_s))
        self._sxy = np.zeros((n, 4))
        self._sxx = np.zeros((n, 4))
        self.gamma_raw = np.zeros((n, 4))
        self.gamma = np.zeros((n, 4))
        self.faulty = np.zeros((n, 4), dtype=bool)
        self.detected_at_s = np.full((n, 4), np.nan)
        self._above_since = np.full((n, 4), np.nan)
        self._prev: tuple | None = None
        self.backend = backend or kernels.BACKEND
        if self.backend not in ("numba", "numpy"):
            raise ValueError(f"backend must be numba or numpy (got {self.backend!r})")
        if self.backend == "numba" and not kernels.available():
            raise RuntimeError("the numba backend needs numba and SWARM_BACKEND=numba")
        p = self.params
        # Parameter arrays, once: k1..k3 [N s/m], Jxx..Jzz [kg m²], L k4, L k5, k6 [N m s].
        self._drag_linear = np.stack([p.drag_x_n_s_m, p.drag_y_n_s_m, p.drag_z_n_s_m], 1)
        self._inertia = np.stack([p.inertia_xx_kg_m2, p.inertia_yy_kg_m2, p.inertia_zz_kg_m2], 1)
        self._drag_angular = np.stack(
            [p.arm_length_m * p.drag_roll_n_s, p.arm_length_m * p.drag_pitch_n_s, p.drag_yaw_n_m_s],
            1,
        )
        self._weight_impulse = p.mass_kg * p.gravity_m_s2 * self.dt  # m g Δt [N s]
        # The same, packed for the compiled kernel (columns: kernels.PARAMETER_COLUMNS).
        self._kernel_params = np.ascontiguousarray(
            np.column_stack(
                [
                    p.mass_kg,
                    self._weight_impulse,
                    self._drag_linear,
                    self._inertia,
                    self._drag_angular,
                    p.arm_length_m,
                    p.yaw_moment_per_thrust_m,
                    p.rotor_thrust_max_n,
                ]
            )
        )
        s = self.settings
        self._kernel_settings = np.array(
            [
                self.dt,
                self.forgetting,
                s.ground_clearance_m,
                s.max_tilt_rad,
                s.min_command_n,
                s.detect_threshold,
                s.confirm_s - 1e-9,
            ]
        )
        # The previous sample for the kernel: p, v (world), euler, euler rates, body z axis.
        self._prev_buffer = np.zeros((n, 15))
        self._prev_views = tuple(self._prev_buffer[:, 3 * k : 3 * k + 3] for k in range(5))

    def forget_previous(self) -> None:
        """The next sample only starts a new step (what it folds in assumes samples one control
        period apart: in realtime, a late sample covers more, and a command missed its step)."""
        self._prev = None

    def produced_forces(self, odom: Odometry) -> np.ndarray | None:
        """Rotor forces ``(N, 4)`` [N] the motion since the previous call shows (None on the
        first call)."""
        p = self.params
        euler = odom.euler()
        rates = body_rates_to_euler_rates(euler, odom.angular_velocity)
        R = rotation_matrix(euler)
        velocity = np.einsum("nij,nj->ni", R, odom.linear_velocity)
        now = (odom.position.copy(), velocity, euler, rates, R[:, :, 2])
        prev, self._prev = self._prev, now
        if prev is None:
            return None
        p0, v0, e0, r0, z0 = prev
        p1, v1, e1, r1, z1 = now
        dt = self.dt
        axis = z0 + z1
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        force = p.mass_kg[:, None] * (v1 - v0) + self._drag_linear * (p1 - p0)
        force[:, 2] += self._weight_impulse
        u1 = np.sum(force * axis, axis=1) / dt
        torque = (self._inertia * (r1 - r0) + self._drag_angular * _wrap(e1 - e0)) / dt
        inputs = np.column_stack([u1, torque])
        return rotor_forces_from_inputs(inputs, p.arm_length_m, p.yaw_moment_per_thrust_m)

    def update(self, odom: Odometry, commanded_inputs: np.ndarray) -> np.ndarray:
        """Fold in the step [k-1, k]: ``odom`` at k, ``commanded_inputs`` ``(N, 4)`` U1 [N],
        U2..U4 [N m] sent at k-1. Returns γ̂ ``(N, 4)`` [-] (the first call only stores the
        sample)."""
        if self.backend == "numba":
            return self._update_compiled(odom, commanded_inputs)
        s, p = self.settings, self.params
        produced = self.produced_forces(odom)
        if produced is None:
            return self.gamma
        asked = rotor_forces_from_inputs(
            np.asarray(commanded_inputs, dtype=float), p.arm_length_m, p.yaw_moment_per_thrust_m
        )
        asked = np.clip(asked, 0.0, p.rotor_thrust_max_n[:, None])
        euler = odom.euler()
        usable = (odom.position[:, 2] > s.ground_clearance_m) & np.all(
            np.abs(euler[:, :2]) < s.max_tilt_rad, axis=1
        )
        informative = usable[:, None] & (asked > s.min_command_n)
        lam = self.forgetting
        self._sxy = np.where(informative, lam * self._sxy + asked * produced, self._sxy)
        self._sxx = np.where(informative, lam * self._sxx + asked * asked, self._sxx)
        known = self._sxx > 0
        effectiveness = np.where(known, self._sxy / np.where(known, self._sxx, 1.0), 1.0)
        self.gamma_raw = 1.0 - effectiveness
        common = np.mean(np.sort(self.gamma_raw, axis=1)[:, :2], axis=1, keepdims=True)
        self.gamma = np.clip(self.gamma_raw - common, 0.0, 1.0)
        self._detect(odom.stamp)
        return self.gamma

    def _update_compiled(self, odom: Odometry, commanded_inputs) -> np.ndarray:
        """:meth:`update` by :func:`kernels.update_rows` (same numbers as the numpy code)."""
        n = self._prev_buffer.shape[0]
        prev = self._prev
        if prev is not None and prev is not self._prev_views:
            for buffer, value in zip(self._prev_views, prev, strict=True):
                buffer[...] = value  # left by the numpy code (backend switched)
        if commanded_inputs is None and prev is None:
            commanded = np.zeros((n, 4))  # not used on the first call
        else:
            commanded = np.asarray(commanded_inputs, dtype=float)
        euler = odom.euler()
        ok = kernels.update_rows(
            prev is not None,
            float(odom.stamp),
            odom.position,
            euler,
            np.tan(euler[..., 1]),  # as body_rates_to_euler_rates computes it
            odom.linear_velocity,
            odom.angular_velocity,
            commanded,
            self._kernel_params,
            self._kernel_settings,
            self._prev_buffer,
            self._sxy,
            self._sxx,
            self.gamma_raw,
            self.gamma,
            self.faulty,
            self.detected_at_s,
            self._above_since,
        )
        if not ok:
            raise ValueError(f"odometry and commanded inputs must be for {n} vehicles")
        self._prev = self._prev_views
        return self.gamma

    def _detect(self, t: float) -> None:
        s = self.settings
        above = self.gamma >= s.detect_threshold
        self._above_since = np.where(
            above, np.where(np.isnan(self._above_since), t, self._above_since), np.nan
        )
        newly = above & ~self.faulty & (t - self._above_since >= s.confirm_s - 1e-9)
        self.detected_at_s = np.where(newly, t, self.detected_at_s)
        self.faulty |= newly

    @property
    def uav_fault_factor(self) -> np.ndarray:
        """γ_j of eq (21) per vehicle ``(N,)``: its worst rotor's γ̂."""
        return np.max(self.gamma, axis=1)
