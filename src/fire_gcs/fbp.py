"""Spread rates from what a user has, after the Canadian Forest Fire Behavior Prediction (FBP)
System: head and back rates of spread and the wind speed.

Length-to-breadth ratio of an elliptical fire (FBP, wind speed WSV in km/h)::

    LB = 1 + 8.729 (1 - exp(-0.030 WSV))^2.155

flank rate of spread ``FROS = (HROS + BROS) / (2 LB)``; the ellipse of eq (17) then has
``b = (HROS + BROS) / 2`` (semi-axis rate along the wind), ``c = (HROS - BROS) / 2`` (centre
drift) and ``a = FROS`` (lateral). FBP tabulates rates in m/min; the fire model works in m/s:
:func:`rates_from_fbp` converts.

Point-ignition acceleration (FBP): from a point the rate of spread builds up as
``ROS(t) = ROS_eq (1 - exp(-α t))`` with t in minutes and ``α = 0.115 /min`` for open fuels
(grass, slash); the distance travelled is ``D(t) = ROS_eq (t + (exp(-α t) - 1) / α)``.
"""

from __future__ import annotations

import math

from fire_gcs.fire_model import SpreadRates

M_PER_MIN_TO_M_PER_S = 1.0 / 60.0
OPEN_FUEL_ACCELERATION_PER_MIN = 0.115


def length_to_breadth(wind_speed_km_h: float) -> float:
    """FBP length-to-breadth ratio LB for a wind speed WSV [km/h] (1 in calm air)."""
    if not math.isfinite(wind_speed_km_h) or wind_speed_km_h < 0:
        raise ValueError(f"wind speed must be a finite value >= 0 km/h (got {wind_speed_km_h})")
    return 1.0 + 8.729 * (1.0 - math.exp(-0.030 * wind_speed_km_h)) ** 2.155


def flank_rate(head_rate: float, back_rate: float, wind_speed_km_h: float) -> float:
    """FROS = (HROS + BROS) / (2 LB), in the units of the rates given."""
    return (head_rate + back_rate) / (2.0 * length_to_breadth(wind_speed_km_h))


def rates_from_fbp(
    head_rate_m_min: float,
    back_rate_m_min: float,
    wind_speed_km_h: float,
    wind_direction_rad: float = 0.0,
) -> SpreadRates:
    """Eq (17)'s (a, b, c) [m/s] from FBP head and back rates [m/min] and the wind."""
    if not head_rate_m_min >= back_rate_m_min >= 0 or head_rate_m_min <= 0:
        raise ValueError(
            f"need head rate > 0 and head >= back >= 0 (got HROS={head_rate_m_min}, "
            f"BROS={back_rate_m_min} m/min)"
        )
    k = M_PER_MIN_TO_M_PER_S
    b = 0.5 * (head_rate_m_min + back_rate_m_min) * k
    c = 0.5 * (head_rate_m_min - back_rate_m_min) * k
    a = flank_rate(head_rate_m_min, back_rate_m_min, wind_speed_km_h) * k
    return SpreadRates(a=a, b=b, c=c, theta=wind_direction_rad)


def acceleration_factor(t_s: float, alpha_per_min: float = OPEN_FUEL_ACCELERATION_PER_MIN) -> float:
    """``ROS(t) / ROS_eq = 1 - exp(-α t)`` for a point ignition, t in seconds."""
    return 1.0 - math.exp(-alpha_per_min * t_s / 60.0)


def accelerated_distance(
    ros_eq_m_min: float, t_s: float, alpha_per_min: float = OPEN_FUEL_ACCELERATION_PER_MIN
) -> float:
    """Distance [m] travelled from a point ignition in ``t_s`` seconds."""
    t = t_s / 60.0
    return ros_eq_m_min * (t + (math.exp(-alpha_per_min * t) - 1.0) / alpha_per_min)
