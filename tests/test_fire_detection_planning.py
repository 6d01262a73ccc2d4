"""Sensor footprints, detection noise, two-sensor confirmation; sweep and perimeter paths."""

import math

import numpy as np
import pytest

from fire_gcs.detection import DetectionModel, SensorSpec
from fire_gcs.fire_model import FireFront, SpreadRates, ellipse_front, outward_normals
from fire_gcs.planning import lawnmower, offset_polygon, perimeter_path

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
        for t in range(200):
            positions = np.column_stack([rng.uniform(30, 70, (2, 2)), np.full(2, 6.0)])
            model.look(float(t), positions, fire.points, fire.contains)
        runs.append([(d.t_s, d.uav, d.genuine) for d in model.detections])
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


def test_perimeter_path_orbits_at_the_offset_and_starts_near_the_leader():
    fire = small_fire()
    leader = np.array([80.0, 40.0])
    times, points = perimeter_path(
        fire.points, 5.0, 6.0, speed_m_s=1.5, start_from=leader, t_start=30.0, laps=1.0
    )
    assert times[0] == 30.0 and np.all(np.diff(times) > 0)
    assert np.all(points[:, 2] == 6.0)
    # Every path point is ~5 m outside the front.
    d = np.min(np.linalg.norm(points[:, None, :2] - fire.points[None], axis=2), axis=1)
    assert np.all(np.abs(d - 5.0) < 0.5)
    start = offset_polygon(fire.points, 5.0)
    assert (
        np.linalg.norm(points[0, :2] - leader)
        <= np.min(np.linalg.norm(start - leader, axis=1)) + 2.0
    )
    speed = np.linalg.norm(np.diff(points[:, :2], axis=0), axis=1) / np.diff(times)
    np.testing.assert_allclose(speed, 1.5, rtol=1e-9)
    # Counter-clockwise around the fire: positive signed area of the path.
    x, y = points[:-1, 0], points[:-1, 1]
    assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0
    assert np.all(np.isfinite(outward_normals(fire.points)))
