"""Leader-frame geometry of eq (14): where a follower sits relative to its leader.

The leader frame has its origin at the leader, x along the leader's heading ψ_L, y to its left,
z up. Eq (14) gives the follower's offset ``d = (d_x, d_y)`` in that frame::

    d_x = -(X_L - X_F) cos ψ_L - (Y_L - Y_F) sin ψ_L
    d_y =  (X_L - X_F) sin ψ_L - (Y_L - Y_F) cos ψ_L

i.e. ``d = Rz(-ψ_L) (p_F - p_L)``. A formation slot is also given as a distance ``d`` [m] and
an angle ``α`` [rad] measured from the leader's heading, counter-clockwise (left positive):
``d_x = d cos α``, ``d_y = d sin α``, so 5 m at 150° is behind-left and at 210° behind-right.

Pure numpy; every function takes a leading batch axis.
"""

from __future__ import annotations

import numpy as np


def world_to_leader_frame(follower_xy, leader_xy, leader_yaw) -> np.ndarray:
    """Eq (14): follower offset ``(…, 2)`` [m] in the leader's yaw frame."""
    f, l = np.asarray(follower_xy, dtype=float), np.asarray(leader_xy, dtype=float)
    c, s = np.cos(leader_yaw), np.sin(leader_yaw)
    dx_world = l[..., 0] - f[..., 0]
    dy_world = l[..., 1] - f[..., 1]
    return np.stack([-dx_world * c - dy_world * s, dx_world * s - dy_world * c], axis=-1)


def leader_frame_to_world(offset_xy, leader_xy, leader_yaw) -> np.ndarray:
    """Inverse of eq (14): world position ``(…, 2)`` of a leader-frame offset."""
    d, l = np.asarray(offset_xy, dtype=float), np.asarray(leader_xy, dtype=float)
    c, s = np.cos(leader_yaw), np.sin(leader_yaw)
    return np.stack(
        [l[..., 0] + c * d[..., 0] - s * d[..., 1], l[..., 1] + s * d[..., 0] + c * d[..., 1]],
        axis=-1,
    )


def rotate(vec_xy, yaw) -> np.ndarray:
    """``Rz(yaw)`` applied to ``(…, 2)`` vectors."""
    v = np.asarray(vec_xy, dtype=float)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], axis=-1)


def distance_angle_to_offset(distance, angle) -> np.ndarray:
    """``(d [m], α [rad])`` -> leader-frame offset ``(d cos α, d sin α)``."""
    d, a = np.asarray(distance, dtype=float), np.asarray(angle, dtype=float)
    return np.stack([d * np.cos(a), d * np.sin(a)], axis=-1)


def offset_to_distance_angle(offset_xy) -> tuple[np.ndarray, np.ndarray]:
    """Leader-frame offset -> ``(d [m], α [rad] in [0, 2π))``."""
    o = np.asarray(offset_xy, dtype=float)
    return np.hypot(o[..., 0], o[..., 1]), np.mod(np.arctan2(o[..., 1], o[..., 0]), 2 * np.pi)


def circle_intersection(centre_a, centre_b, radius_a, radius_b, side) -> np.ndarray:
    """The intersection of two horizontal circles on the given side of the line a -> b.

    ``side = +1`` is left of the direction a -> b, ``-1`` right. When the circles do not meet
    (parents too close or too far apart for the distances) the nearest feasible point is
    returned: on the line a-b at ``radius_a`` from a (or the best compromise), so the l-l
    follower never receives a NaN.
    """
    a, b = np.asarray(centre_a, dtype=float), np.asarray(centre_b, dtype=float)
    ra, rb = np.asarray(radius_a, dtype=float), np.asarray(radius_b, dtype=float)
    ab = b - a
    dist = np.maximum(np.hypot(ab[..., 0], ab[..., 1]), 1e-9)
    unit = ab / dist[..., None]
    normal_left = np.stack([-unit[..., 1], unit[..., 0]], axis=-1)
    along = (dist**2 + ra**2 - rb**2) / (2 * dist)
    h2 = ra**2 - along**2
    h = np.sqrt(np.maximum(h2, 0.0))
    return a + unit * along[..., None] + normal_left * (np.asarray(side) * h)[..., None]


def side_of(point, centre_a, centre_b) -> np.ndarray:
    """+1 when ``point`` lies left of the directed line a -> b, -1 right (0 on it)."""
    a, b, p = (np.asarray(v, dtype=float) for v in (centre_a, centre_b, point))
    cross = (b[..., 0] - a[..., 0]) * (p[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (
        p[..., 0] - a[..., 0]
    )
    return np.sign(cross)
