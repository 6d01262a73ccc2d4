"""LQR design for the outer (position) loop on the linear model of eq (9)-(10).

Per horizontal axis the source linearises eq (1) about hover (eq 9)::

    ẍ = g θ,      ÿ = -g φ

so each axis is the state-space model of eq (10), ``ẋ_s = A x_s + B u``, with state
``x_s = [e, ė]`` (position and velocity error [m, m/s]) or, with an integral state,
``x_s = [e, ė, ∫e]`` [m, m/s, m s], and input ``u`` the tilt angle [rad]::

    A = [[0, 1], [0, 0]],             B = [[0], [g]]
    A = [[0, 1, 0], [0, 0, 0], [1, 0, 0]],   B = [[0], [g], [0]]

The gain of ``u = -K x_s`` minimises the cost of eq (11), ``J = ∫ x_sᵀ Q x_s + uᵀ R u dt``, with
``Q = diag(q_position, q_velocity[, q_integral])`` and ``R = r_tilt``; it comes from the
continuous algebraic Riccati equation (:func:`solve_lqr`, scipy's solver) once per design,
never per step.
The controller uses it as a desired acceleration ``a = g u``, which is the same law written in
the variable the rest of the cascade speaks.

**Designed once per run.** Every controller process of a ROS run needs the same few designs,
and the node processes keep scipy out (memory). The orchestrator designs them before it starts
the nodes (:func:`save_designs` into the run's folder) and points its children at the file
(:data:`DESIGNS_ENV`); :func:`design_axis_lqr` returns a design found there, the very numbers
the orchestrator's design gave (JSON keeps every bit of a float), and designs only what is
missing. Within a process each design is made once. (The design used python-control's
``lqr``, whose import, with scipy.signal and matplotlib, cost every run 1.3-1.5 s of wall time;
``tests/test_controller.py`` checks :func:`solve_lqr` against it.)
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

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


DESIGNS_ENV = "SWARM_LQR_DESIGNS"
"""Environment variable: a JSON file of designs made before (:func:`save_designs`)."""

_designs: dict[tuple, LqrDesign] = {}
"""The designs this process has made or read, by :func:`_design_key`."""
_read_from: str | None = None


def _design_key(weights: LqrWeights, gravity: float) -> tuple:
    return (
        float(weights.position),
        float(weights.velocity),
        float(weights.integral),
        float(weights.tilt),
        float(gravity),
    )


def _read_designs() -> None:
    """Add the designs of the file :data:`DESIGNS_ENV` names (once per file)."""
    global _read_from
    path = os.environ.get(DESIGNS_ENV)
    if not path or path == _read_from:
        return
    _read_from = path
    for entry in json.loads(Path(path).read_text()):
        arrays = {name: np.array(entry[name], dtype=float) for name in "ABQRKP"}
        poles = np.array(entry["poles_real"]) + 1j * np.array(entry["poles_imag"])
        _designs.setdefault(tuple(entry["key"]), LqrDesign(**arrays, poles=poles))


def save_designs(path: Path) -> Path:
    """Write every design this process holds to ``path`` (JSON), for :data:`DESIGNS_ENV`."""
    entries = [
        {
            "key": list(key),
            **{name: getattr(d, name).tolist() for name in "ABQRKP"},
            "poles_real": np.real(d.poles).tolist(),
            "poles_imag": np.imag(d.poles).tolist(),
        }
        for key, d in _designs.items()
    ]
    path.write_text(json.dumps(entries) + "\n")
    return path


def design_axis_lqr(weights: LqrWeights = LqrWeights(), gravity: float = GRAVITY_M_S2) -> LqrDesign:
    """The per-axis position LQR of eq (9)-(11): designed with :func:`solve_lqr`, or the same
    design made before in this process or by the orchestrator (:data:`DESIGNS_ENV`)."""
    key = _design_key(weights, gravity)
    _read_designs()
    if key not in _designs:
        _designs[key] = _solve_axis_lqr(weights, gravity)
    return _designs[key]


def solve_lqr(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(K, P, poles)`` of the infinite-horizon LQR of ``ẋ = A x + B u``, cost
    ``∫ xᵀ Q x + uᵀ R u dt`` (eq 11): ``P`` solves the continuous algebraic Riccati equation
    ``Aᵀ P + P A - P B R⁻¹ Bᵀ P + Q = 0``, ``K = R⁻¹ Bᵀ P`` (``u = -K x``), and ``poles`` are
    the eigenvalues of ``A - B K``."""
    from scipy.linalg import solve_continuous_are  # only the processes that design load scipy

    P = solve_continuous_are(A, B, Q, R)
    K = np.linalg.solve(R, B.T @ P)
    return K, P, np.linalg.eigvals(A - B @ K)


def _solve_axis_lqr(weights: LqrWeights, gravity: float) -> LqrDesign:
    if weights.integral > 0.0:
        A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
        B = np.array([[0.0], [gravity], [0.0]])
        Q = np.diag([weights.position, weights.velocity, weights.integral])
    else:
        A = np.array([[0.0, 1.0], [0.0, 0.0]])
        B = np.array([[0.0], [gravity]])
        Q = np.diag([weights.position, weights.velocity])
    R = np.array([[weights.tilt]])
    K, P, poles = solve_lqr(A, B, Q, R)
    return LqrDesign(
        A=A, B=B, Q=Q, R=R, K=np.asarray(K, dtype=float), P=np.asarray(P), poles=np.asarray(poles)
    )
