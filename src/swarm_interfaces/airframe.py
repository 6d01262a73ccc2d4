"""Airframe parameters of the quadrotor model of eq (1)-(2): the vehicle description shared by
the dynamics (truth) and the controller (nominal model).

The default airframe is a small quadrotor of about 1 kg. Its mass, arm length and inertia are
those of the Quanser Qball-X4 as used by the source's own group (Ghamry & Zhang, ICUAS 2015,
the source's reference [1]; Quanser Qball-X4 user manual): m = 1.4 kg, L = 0.2 m,
Jxx = Jyy = 0.03 kg m², Jzz = 0.04 kg m². The remaining numbers are stated assumptions, chosen to
be typical of that class of vehicle:

* rotor thrust limit F_max = 7.0 N per rotor, a thrust-to-weight ratio of about 2;
* yaw moment constant K_yaw = 0.015 N m per N of thrust (propeller torque-to-thrust ratio of a
  10" propeller);
* drag k1 = k2 = k3 = 0.1 N s/m (translational) and k4 = k5 = 0.012 N s, k6 = 0.012 N m s
  (rotational): small, as the source says they may be neglected at low speed.

Every field can be overridden per UAV in the mission file (``uavs[i].airframe``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields, replace

import numpy as np

GRAVITY_M_S2 = 9.81


@dataclass(frozen=True)
class Airframe:
    """Physical parameters of one quadrotor (SI units throughout).

    Attributes
    ----------
    mass_kg : m [kg].
    arm_length_m : L, motor-to-centre distance [m] (eq 2).
    yaw_moment_per_thrust_m : K_yaw, yaw moment per newton of rotor thrust [N m / N] (eq 2).
    inertia_xx_kg_m2, inertia_yy_kg_m2, inertia_zz_kg_m2 : Jxx, Jyy, Jzz [kg m²].
    drag_x_n_s_m, drag_y_n_s_m, drag_z_n_s_m : k1, k2, k3 translational drag [N s/m] (eq 1).
    drag_roll_n_s, drag_pitch_n_s : k4, k5 rotational drag, multiplied by L in eq (1) [N s].
    drag_yaw_n_m_s : k6 yaw drag [N m s].
    rotor_thrust_max_n : F_max, each rotor's thrust lies in [0, F_max] [N].
    gravity_m_s2 : g [m/s²].
    """

    mass_kg: float = 1.4
    arm_length_m: float = 0.2
    yaw_moment_per_thrust_m: float = 0.015
    inertia_xx_kg_m2: float = 0.03
    inertia_yy_kg_m2: float = 0.03
    inertia_zz_kg_m2: float = 0.04
    drag_x_n_s_m: float = 0.1
    drag_y_n_s_m: float = 0.1
    drag_z_n_s_m: float = 0.1
    drag_roll_n_s: float = 0.012
    drag_pitch_n_s: float = 0.012
    drag_yaw_n_m_s: float = 0.012
    rotor_thrust_max_n: float = 7.0
    gravity_m_s2: float = GRAVITY_M_S2

    @property
    def hover_thrust_n(self) -> float:
        """Total thrust that balances gravity, m g [N]."""
        return self.mass_kg * self.gravity_m_s2

    def with_overrides(self, **overrides: float) -> Airframe:
        return replace(self, **overrides)

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))

    def validate(self) -> list[tuple[str, str]]:
        """Physical consistency problems as ``(field, reason)`` pairs (empty when valid)."""
        problems = []
        for name in self.field_names():
            value = getattr(self, name)
            if not isinstance(value, int | float) or value != value or abs(value) == float("inf"):
                problems.append((name, f"must be a finite number (got {value!r})"))
            elif name.startswith("drag_") and value < 0:
                problems.append((name, f"must be >= 0 (got {value!r})"))
            elif not name.startswith("drag_") and value <= 0:
                problems.append((name, f"must be > 0 (got {value!r})"))
        if not problems and 4 * self.rotor_thrust_max_n <= self.hover_thrust_n:
            problems.append(
                (
                    "rotor_thrust_max_n",
                    f"4 x {self.rotor_thrust_max_n} N cannot lift {self.hover_thrust_n:.3f} N",
                )
            )
        return problems


DEFAULT_AIRFRAME = Airframe()


class AirframeArrays:
    """Airframe parameters of ``N`` vehicles as ``(N,)`` arrays (vectorised over vehicles)."""

    def __init__(self, airframes: Sequence[Airframe]):
        if not airframes:
            raise ValueError("at least one airframe is required")
        self.airframes = tuple(airframes)
        for name in Airframe.field_names():
            setattr(self, name, np.array([getattr(a, name) for a in airframes], dtype=float))

    def __len__(self) -> int:
        return len(self.airframes)
