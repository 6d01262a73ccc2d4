"""First-order sliding-mode control laws (eq 6-8, 12-13, 22-25), derived from s = ė + λe.

Every channel of the source (altitude z, yaw ψ, roll φ, pitch θ) has the form::

    q̈ = b·u - d·q̇ + f0          (b > 0 input gain, d >= 0 damping, f0 known drift)

with tracking error ``e = q_r - q`` (eq 5). The sliding surface of eq (22)-(23) is
``s = ė + λe`` with ``λ > 0``; on ``s = 0`` the error decays as ``e(t) = e(0)·exp(-λt)``.
Differentiating (eq 24)::

    ṡ = ë + λė = q̈_r - q̈ + λė = q̈_r - b·u + d·q̇ - f0 + λė

Choosing the *equivalent control* û that makes ṡ = 0 and adding the switching term of eq (8)::

    û = (q̈_r + λė + d·q̇ - f0) / b,       u = û + (k / b)·sat(s / ρ)

gives ``ṡ = -k·sat(s/ρ)``, so ``½ d(s²)/dt = -k·|s| <= -η|s|`` outside the boundary layer
``|s| <= ρ`` (the reaching condition of eq 25 with η = k) and ``ṡ = -(k/ρ)s`` inside it.

Signs against the source: with ``e = r - x`` the law carries ``+λė`` and ``+k·sat(s)``. The source's
eq (6)-(8), (12)-(13) print ``-λė`` and ``-k·sgn(s)``, which is the same law written for
``e = x - r``; with ``e = r - x`` as eq (5) defines it, those signs would diverge
(``ṡ = +k·sgn(s)``).
The test ``test_smc_converges`` checks the derived signs by simulation.

Per channel this gives (m mass, J inertia, L arm, k1..k6 drag of eq 1)::

    U1 = m / (cos θ cos φ) · (g + z̈_r + λz·ėz + (k3/m)·ż + kz·sat(sz/ρz))          (eq 6 + 8)
    U2 = Jxx · (φ̈_r + λφ·ėφ + kφ·sat(sφ/ρφ)) + L·k4·φ̇                            (eq 12 + 8)
    U3 = Jyy · (θ̈_r + λθ·ėθ + kθ·sat(sθ/ρθ)) + L·k5·θ̇                            (eq 13 + 8)
    U4 = Jzz · (ψ̈_r + λψ·ėψ + kψ·sat(sψ/ρψ)) + k6·ψ̇                              (eq 7 + 8)

This module imports neither rclpy nor any message type.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SmcGains:
    """Gains of one sliding-mode channel.

    Attributes
    ----------
    slope : λ, slope of the sliding line s = ė + λe [1/s].
    switching_gain : k of eq (8) in units of the channel's acceleration [m/s² or rad/s²].
    boundary_layer : ρ, width of the saturation layer around s = 0 [units of s: m/s or rad/s].
    """

    slope: float
    switching_gain: float
    boundary_layer: float


def saturation(s: np.ndarray, boundary_layer: float) -> np.ndarray:
    """``sat(s/ρ)``: ``sgn(s)`` for ``|s| > ρ``, ``s/ρ`` inside (the source's chattering fix)."""
    return np.clip(s / boundary_layer, -1.0, 1.0)


def sliding_surface(error: np.ndarray, error_rate: np.ndarray, slope: float) -> np.ndarray:
    """``s = ė + λe`` (eq 23)."""
    return error_rate + slope * error


def sliding_acceleration(
    error: np.ndarray,
    error_rate: np.ndarray,
    reference_acceleration: np.ndarray,
    gains: SmcGains,
) -> np.ndarray:
    """Acceleration ``q̈_r + λė + k·sat(s/ρ)`` that makes ``ṡ = -k·sat(s/ρ)`` (see module doc)."""
    s = sliding_surface(error, error_rate, gains.slope)
    return (
        reference_acceleration
        + gains.slope * error_rate
        + gains.switching_gain * saturation(s, gains.boundary_layer)
    )


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Wrap to ``[-π, π)`` [rad]."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi
