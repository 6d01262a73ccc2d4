"""Sensor footprints, detection noise, two-sensor confirmation; sweep and perimeter paths."""

import math

import numpy as np
import pytest

from fire_gcs.detection import DetectionModel, SensorSpec
from fire_gcs.fire_model import FireFront, SpreadRates, ellipse_front, outward_normals, support
from fire_gcs.planning import (
    clip_half_plane,
    gaussian_smoothed,
    lawnmower,
    orbit_ring,
    perimeter_path,
    ramp_times,
    rounded_polyline,
)

RATES = SpreadRates(a=0.02, b=0.05, c=0.03, theta=0.0)


def small_fire(centre=(50.0, 50.0), t=200.0):
    return FireFront(ellipse_front(np.array(centre), RATES, t, 120), RATES)


def test_footprint_radius_follows_altitude_and_field_of_view():
    spec = SensorSpec(field_of_view_rad=math.radians(90))
    assert spec.footprint_radius(5.0) == pytest.approx(5.0)
    assert spec.footprint_radius(0.0) == 0.0
    assert SensorSpec(math.radians(60)).footprint_radius(10.0) == pytest.approx(
        10 * math.tan(math.radians(30))
    )


def test_detection_when_burning_area_is_in_the_footprint():
    fire = small_fire()
    model = DetectionModel([SensorSpec(), SensorSpec()])
    over, away = np.array([[50.0, 52.0, 8.0], [0.0, 0.0, 8.0]])
    found = model.look(1.0, np.array([over, away]), fire.points, fire.contains)
    assert [d.uav for d in found] == [0] and found[0].genuine
    # Footprint edge: the front is 4 m (lateral) from the centre; a UAV 6 m off-side sees it
    # only when its footprint radius exceeds ~2 m.
    edge = np.array([[50.0 + 4.0 + 2.5, 50.0 + 6.0, 2.0]])  # radius 1.15 m: no
    assert not model.look(2.0, np.vstack([edge, [away]]), fire.points, fire.contains)


def test_confirmation_needs_a_second_uav_and_rejects_a_lone_spurious_hit():
    fire = small_fire()
    model = DetectionModel([SensorSpec(), SensorSpec(), SensorSpec()], confirmation_window_s=100.0)
    over = np.array([50.0, 52.0, 8.0])
    far = np.array([0.0, 0.0, 8.0])
    model.look(1.0, np.array([over, far, far]), fire.points, fire.contains)
    assert model.first_alarm is not None and not model.confirmed
    model.look(2.0, np.array([over, far, far]), fire.points, fire.contains)  # same UAV again
    assert not model.confirmed
    model.look(3.0, np.array([far, over, far]), fire.points, fire.contains)  # another sensor
    assert model.confirmed and model.alarm.uav == 0 and model.confirmation.uav == 1

    noisy = DetectionModel(
        [SensorSpec(false_positive_rate=1.0), SensorSpec()], seed=3, confirmation_window_s=10.0
    )
    nothing = np.array([[0.0, 0.0, 8.0], [300.0, 300.0, 8.0]])
    noisy.look(0.0, nothing, fire.points, fire.contains)
    assert noisy.first_alarm is not None and not noisy.first_alarm.genuine
    for t in range(1, 30):
        noisy.sensors[0] = SensorSpec(false_positive_rate=0.0)
        noisy.look(float(t), nothing, fire.points, fire.contains)
    assert not noisy.confirmed and len(noisy.rejected) == 1


def test_noise_is_reproducible_per_seed():
    fire = small_fire()
    spec = SensorSpec(miss_probability=0.3, false_positive_rate=0.05)
    runs = []
    for _ in range(2):
        model = DetectionModel([spec, spec], seed=42)
        rng = np.random.default_rng(0)
        seen = []
        for t in range(200):
            positions = np.column_stack([rng.uniform(30, 70, (2, 2)), np.full(2, 6.0)])
            seen += model.look(float(t), positions, fire.points, fire.contains)
        runs.append([(d.t_s, d.uav, d.genuine) for d in seen])
    assert runs[0] == runs[1] and len(runs[0]) > 0
    genuine = [g for _, _, g in runs[0]]
    assert any(genuine) and not all(genuine)


def test_lawnmower_covers_the_area_within_half_a_swath():
    pts = lawnmower([0, 0], [100, 60], swath_m=15.0, altitude_m=6.0, along="y")
    assert np.all(pts[:, 2] == 6.0)
    xs = np.unique(pts[:, 0])
    assert np.max(np.diff(xs)) <= 15.0 + 1e-9 and xs[0] <= 7.5 and xs[-1] >= 92.5
    grid = np.stack(np.meshgrid(np.linspace(0, 100, 41), np.linspace(0, 60, 25)), -1)
    assert np.max(np.min(np.abs(grid[..., 0, None] - xs), axis=-1)) <= 7.5 + 1e-9
    with pytest.raises(ValueError, match="empty coverage area"):
        lawnmower([0, 0], [0, 10], 5.0, 6.0)


def distance_to_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    a, b = polygon, np.roll(polygon, -1, axis=0)
    d = b - a
    rel = points[:, None, :] - a[None]
    u = np.clip(np.sum(rel * d, 2) / np.sum(d * d, 1), 0.0, 1.0)
    return np.min(np.linalg.norm(rel - u[..., None] * d, axis=2), axis=1)


def signed_area(xy: np.ndarray) -> float:
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def test_orbit_ring_is_convex_smooth_and_clears_the_front_by_the_offset():
    # A front with a dent and a spike: the ring must stay convex and clear both.
    fire = small_fire().points.copy()
    fire[10] += 8.0 * outward_normals(fire)[10]
    fire[60] -= 3.0 * outward_normals(fire)[60]
    ring = orbit_ring(fire, 2.0, smoothing_rad=0.25)
    assert signed_area(ring) > 0
    edges = np.roll(ring, -1, axis=0) - ring
    turn = np.cross(edges, np.roll(edges, -1, axis=0))
    assert np.all(turn > 0)  # convex, counter-clockwise
    # Clearance: the support function exceeds the front's by the offset in every direction...
    phi = np.linspace(0, 2 * np.pi, 3600, endpoint=False)
    dirs = np.stack([np.cos(phi), np.sin(phi)], 1)
    assert np.min(support(ring, dirs) - support(fire, dirs)) >= 2.0 - 1e-3
    # ...so every ring point is at least the offset from the front, and it touches somewhere.
    dist = distance_to_polygon(ring, fire)
    assert dist.min() >= 2.0 - 1e-3 and dist.min() < 2.1
    # Radius of curvature (arc length over turning angle) never below the offset.
    heading = np.unwrap(np.arctan2(edges[:, 1], edges[:, 0]))
    arc = np.linalg.norm(edges, axis=1)
    radius = 0.5 * (arc + np.roll(arc, -1)) / np.diff(np.append(heading, heading[0] + 2 * np.pi))
    assert radius.min() >= 2.0 * 0.99


def test_perimeter_path_joins_tangentially_from_outside():
    fire = small_fire()
    leader = np.array([80.0, 40.0])
    times, points = perimeter_path(
        fire.points, 5.0, 6.0, speed_m_s=1.5, start_from=leader, t_start=30.0, laps=1.0
    )
    assert times[0] == 30.0 and np.all(np.diff(times) > 0)
    assert np.all(points[:, 2] == 6.0)
    np.testing.assert_array_equal(points[0, :2], leader)
    # The straight join meets the orbit along its direction of travel.
    join = points[1, :2] - points[0, :2]
    along = points[2, :2] - points[1, :2]
    cos = join @ along / np.linalg.norm(join) / np.linalg.norm(along)
    assert cos > np.cos(np.radians(20))
    # Every orbit point is at least 5 m outside the front.
    assert np.min(distance_to_polygon(points[1:, :2], fire.points)) >= 5.0 - 1e-3
    speed = np.linalg.norm(np.diff(points[:, :2], axis=0), axis=1) / np.diff(times)
    np.testing.assert_allclose(speed, 1.5, rtol=1e-9)
    assert signed_area(points[1:-1, :2]) > 0  # counter-clockwise by default


def test_perimeter_path_from_on_the_orbit_is_already_under_way_and_either_way_round():
    fire = small_fire()
    ring = orbit_ring(fire.points, 5.0)
    leader = ring[100] + 0.3 * outward_normals(ring)[100]
    for clockwise in (False, True):
        times, points = perimeter_path(
            fire.points, 5.0, 6.0, 1.0, leader, 50.0, laps=1.0, spacing_m=0.5, clockwise=clockwise
        )
        # Due at the nearest orbit point at t_start, with a few points of lead-in before it.
        due = int(np.argmin(np.abs(times - 50.0)))
        assert times[due] == 50.0 and due == 3
        assert np.linalg.norm(points[due, :2] - leader) < 0.6
        assert (signed_area(points[:-1, :2]) < 0) == clockwise


def test_rounded_sweep_turns_on_arcs_without_overshoot():
    sweep = lawnmower([0, 0], [48, 60], swath_m=12.0, altitude_m=6.0)
    path = rounded_polyline(sweep, radius_m=6.0, spacing_m=0.5, smoothing_m=0.0)
    # The U-turn between lanes x = 6 and x = 18 at the north end is a semicircle of radius 6.
    turn = path[(path[:, 1] > 54.0 + 1e-9) & (path[:, 0] > 6.0) & (path[:, 0] < 18.0)]
    assert len(turn) > 20
    np.testing.assert_allclose(np.hypot(turn[:, 0] - 12.0, turn[:, 1] - 54.0), 6.0, atol=1e-9)
    # Smoothed: never outside the swept rectangle's lanes, spacing about 0.5 m.
    smooth = rounded_polyline(sweep, radius_m=6.0, spacing_m=0.5, smoothing_m=1.5)
    assert smooth[:, 1].max() <= 60.0 + 1e-9 and smooth[:, 1].min() >= -1e-9
    assert smooth[:, 0].min() >= 6.0 - 1e-9 and smooth[:, 0].max() <= 42.0 + 1e-9
    step = np.linalg.norm(np.diff(smooth, axis=0), axis=1)
    assert step.max() < 0.55


def test_ramp_times_accelerate_cruise_and_stop():
    arc = np.linspace(0.0, 20.0, 2001)
    t = ramp_times(arc, speed_m_s=1.5, accel_m_s2=0.5)
    # Closed form: 3 s to reach 1.5 m/s over 2.25 m, cruise, 3 s to stop.
    assert t[-1] == pytest.approx(3.0 + (20.0 - 4.5) / 1.5 + 3.0, rel=1e-12)
    speed = np.diff(arc) / np.diff(t)
    assert speed.max() == pytest.approx(1.5, rel=1e-9) and speed[0] < 0.1 and speed[-1] < 0.1
    accel = np.diff(speed) / np.diff(t[:-1])
    assert np.max(np.abs(accel[10:-10])) < 0.5 * 1.05  # (finite differences: not at the very ends)
    # A path too short to cruise: a triangle peaking at sqrt(a s).
    short = ramp_times(np.linspace(0, 2.0, 201), 1.5, 0.5)
    assert short[-1] == pytest.approx(2 * np.sqrt(2.0 / 0.5), rel=1e-9)


def test_clip_half_plane_keeps_the_part_below_the_line():
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    clipped = clip_half_plane(square, [0.0, 1.0], 1.5)
    np.testing.assert_allclose(clipped, [[0, 0], [2, 0], [2, 1.5], [0, 1.5]], atol=1e-12)


@pytest.mark.parametrize("sigma", [0.3, 2.5, 7.0, 40.0])
def test_the_path_smoothing_equals_scipys_gaussian_filter(sigma):
    """``gaussian_smoothed`` (written out: scipy.ndimage costs a process 26 MB) equals
    ``scipy.ndimage.gaussian_filter1d(..., mode="nearest")``, also for a kernel wider than the
    path (σ = 40 rows on 60), and keeps a straight line straight away from its ends."""
    from scipy.ndimage import gaussian_filter1d

    rng = np.random.default_rng(11)
    rows = np.cumsum(rng.normal(size=(60, 2)), axis=0) * 5.0
    np.testing.assert_allclose(
        gaussian_smoothed(rows, sigma),
        gaussian_filter1d(rows, sigma, axis=0, mode="nearest"),
        rtol=1e-12,
        atol=1e-12,
    )
    line = np.column_stack([np.arange(40.0), 2.0 * np.arange(40.0)])
    inner = slice(int(4 * sigma + 0.5), 40 - int(4 * sigma + 0.5))
    np.testing.assert_allclose(gaussian_smoothed(line, sigma)[inner], line[inner], atol=1e-9)
