"""LQR design for the outer (position) loop on the linear model of eq (9)-(10).

Per horizontal axis the source linearises eq (1) about hover (eq 9)::

    ẍ = g θ,      ÿ = -g φ

so each axis is the state-space model of eq (10), ``ẋ_s = A x_s + B u``, with state
``x_s = [e, ė]`` (position and velocity error [m, m/s]) or, with an integral state,
``x_s = [e, ė, ∫e]`` [m, m/s, m s], and input ``u`` the tilt angle [rad]::

    A = [[0, 1], [0, 0]],             B = [[0], [g]]
    A = [[0, 1, 0], [0, 0, 0], [1, 0, 0]],   B = [[0], [g], [0]]

The gain of ``u = -K x_s`` minimises the cost of eq (11), ``J = ∫ x_sᵀ Q x_s + uᵀ R u dt``, with
``Q = diag(q_position, q_velocity[, q_integral])`` and ``R = r_tilt``; it comes from
``control.lqr`` (the continuous algebraic Riccati equation) once per design, never per step.
The controller uses it as a desired acceleration ``a = g u``, which is the same law written in
the variable the rest of the cascade speaks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm_interfaces.airframe import GRAVITY_M_S2


@dataclass(frozen=True)
class LqrWeights:
    """Weights of eq (11) for one horizontal axis.

    The defaults equal a unit weight on commanded acceleration ``a = g·θ`` (``r_tilt = g²``,
    since ``r_tilt·θ² = (r_tilt/g²)·a²``) and give a
    critically damped closed loop with ``K·g = [2.0 1/s², 2.8 1/s]``.

    Attributes
    ----------
    position : q1 on position error [1/m²].
    velocity : q2 on velocity error [s²/m²].
    integral : q3 on the integral of position error [1/(m² s²)]; 0 leaves the integral state out.
    tilt : r on the tilt input [1/rad²].
    """

    position: float = 4.0
    velocity: float = 3.84
    integral: float = 0.0
    tilt: float = GRAVITY_M_S2**2


@dataclass(frozen=True)
class LqrDesign:
    """The result of one LQR design: matrices, gain, Riccati solution and closed-loop poles."""

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    K: np.ndarray
    P: np.ndarray
    poles: np.ndarray

    @property
    def has_integral(self) -> bool:
        return self.A.shape[0] == 3

    def riccati_residual(self) -> float:
        """Max abs entry of ``AᵀP + PA - PBR⁻¹BᵀP + Q`` (zero for an exact solution)."""
        A, B, Q, R, P = self.A, self.B, self.Q, self.R, self.P
        res = A.T @ P + P @ A - P @ B @ np.linalg.solve(R, B.T @ P) + Q
        return float(np.max(np.abs(res)))


def design_axis_lqr(weights: LqrWeights = LqrWeights(), gravity: float = GRAVITY_M_S2) -> LqrDesign:
    """Design the per-axis position LQR of eq (9)-(11) with ``control.lqr``."""
    import control  # heavy (scipy.signal, matplotlib): only the processes that design pay for it

    if weights.integral > 0.0:
        A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
        B = np.array([[0.0], [gravity], [0.0]])
        Q = np.diag([weights.position, weights.velocity, weights.integral])
    else:
        A = np.array([[0.0, 1.0], [0.0, 0.0]])
        B = np.array([[0.0], [gravity]])
        Q = np.diag([weights.position, weights.velocity])
    R = np.array([[weights.tilt]])
    K, P, poles = control.lqr(A, B, Q, R)
    return LqrDesign(
        A=A, B=B, Q=Q, R=R, K=np.asarray(K, dtype=float), P=np.asarray(P), poles=np.asarray(poles)
    )
