"""Fire-front model against closed forms (eq 17-18, Richards 1990) and the FBP relations."""

import math

import numpy as np
import pytest

from fire_gcs.fbp import (
    accelerated_distance,
    acceleration_factor,
    flank_rate,
    length_to_breadth,
    rates_from_fbp,
)
from fire_gcs.fire_model import (
    FireFront,
    SpreadRates,
    ellipse_front,
    polygon_area,
    polygon_perimeter,
    support,
    wind_axes,
)

RATES = SpreadRates(a=0.05, b=0.15, c=0.10, theta=math.radians(30))
IGNITION = np.array([10.0, -5.0])


def ellipse_residual(points, ignition, rates, t):
    """|(x/(a t))² + ((y - c t)/(b t))² - 1| in the wind frame, per vertex."""
    ex, ey = wind_axes(rates.theta)
    rel = points - ignition
    x, y = rel @ ex, rel @ ey
    return np.abs((x / (rates.a * t)) ** 2 + ((y - rates.c * t) / (rates.b * t)) ** 2 - 1.0)


def test_point_ignition_stays_on_the_exact_ellipse():
    front = FireFront.from_ignition(IGNITION, RATES, radius_m=0.05, max_spacing_m=1e9)
    front.advance(600.0, 1.0)
    t = front.t
    assert np.max(ellipse_residual(front.points, IGNITION, RATES, t)) < 1e-6
    exact_area = math.pi * RATES.a * RATES.b * t * t
    assert front.area == pytest.approx(exact_area, rel=1e-4)
    ex, ey = wind_axes(RATES.theta)
    head = np.max((front.points - IGNITION) @ ey)
    assert head == pytest.approx(RATES.head_rate * t, rel=1e-6)
    back = -np.min((front.points - IGNITION) @ ey)
    assert back == pytest.approx(RATES.back_rate * t, rel=1e-6)


def test_area_and_perimeter_do_not_depend_on_wind_direction():
    areas, perimeters = [], []
    for theta in np.radians([0, 37, 90, 200, 333]):
        rates = SpreadRates(RATES.a, RATES.b, RATES.c, float(theta))
        front = FireFront.from_ignition(IGNITION, rates, max_spacing_m=1e9)
        front.advance(300.0, 1.0)
        areas.append(front.area)
        perimeters.append(front.perimeter)
    np.testing.assert_allclose(areas, areas[0], rtol=1e-9)
    np.testing.assert_allclose(perimeters, perimeters[0], rtol=1e-9)


def test_wind_shift_gives_the_minkowski_sum_of_the_two_ellipses():
    first = SpreadRates(0.04, 0.12, 0.08, math.radians(0))
    second = SpreadRates(0.04, 0.12, 0.08, math.radians(90))
    t1, t2 = 300.0, 300.0

    def field(points, t):
        r = first if t < t1 else second
        return r.a, r.b, r.c, r.theta

    front = FireFront.from_ignition(IGNITION, first, radius_m=0.05, max_spacing_m=1e9)
    front.rates = field
    front.advance(t1 + t2 - front.t, 1.0)
    directions = np.stack(
        [np.cos(phi := np.linspace(0, 2 * np.pi, 720, endpoint=False)), np.sin(phi)], 1
    )
    # Support functions add: h(front) = h(E1 t1) + h(E2 t2) (+ the tiny initial ellipse).
    expected = support(ellipse_front(IGNITION, first, t1, 2000), directions) + support(
        ellipse_front(np.zeros(2), second, t2, 2000), directions
    )
    got = support(front.points, directions)
    scale = np.max(expected - directions @ IGNITION)
    assert np.max(np.abs(got - expected)) / scale < 2e-3


def test_clockwise_input_is_reoriented():
    ccw = ellipse_front(IGNITION, RATES, 10.0, 100)
    front = FireFront(ccw[::-1], RATES)
    assert front.reoriented and polygon_area(front.points) > 0
    np.testing.assert_allclose(front.points, ccw)
    with pytest.raises(ValueError, match="collinear"):
        FireFront(np.array([[0, 0], [1, 1], [2, 2.0]]), RATES)


def test_resampling_keeps_the_front_and_bounds_spacing():
    front = FireFront.from_ignition(IGNITION, RATES, vertices=60, max_spacing_m=1.0)
    front.advance(900.0, 1.0)
    spacing = np.linalg.norm(np.roll(front.points, -1, 0) - front.points, axis=1)
    assert spacing.max() <= 1.0 + 1e-9
    assert front.area == pytest.approx(math.pi * RATES.a * RATES.b * front.t**2, rel=5e-3)


def test_suppression_slows_the_front_where_it_is_applied():
    free = FireFront.from_ignition(IGNITION, RATES, max_spacing_m=1e9)
    fought = FireFront.from_ignition(IGNITION, RATES, max_spacing_m=1e9)
    free.advance(200.0, 1.0)
    fought.advance(200.0, 1.0)
    ex, ey = wind_axes(RATES.theta)
    head_point = fought.points[np.argmax((fought.points - IGNITION) @ ey)]
    hit = fought.suppress(head_point, 5.0, until_s=fought.t + 300.0, factor=0.2)
    assert hit > 0
    free.advance(300.0, 1.0)
    fought.advance(300.0, 1.0)
    assert fought.area < free.area
    assert np.max((fought.points - IGNITION) @ ey) < np.max((free.points - IGNITION) @ ey) - 3


def test_a_pickled_front_with_releases_comes_back_the_same():
    """A ground station's checkpoint pickles its front (releases as columns): the copy holds
    the same releases, bit for bit, and spreads as the original does."""
    import pickle

    front = FireFront.from_ignition(IGNITION, RATES, vertices=90)
    front.advance(60.0, 1.0)
    rng = np.random.default_rng(5)
    for _ in range(7):
        centre = front.points[int(rng.integers(0, len(front.points)))]
        front.suppress(centre, 3.0, until_s=front.t + rng.uniform(5, 50), factor=rng.random())
        front.advance(2.0, 1.0)
    copy = pickle.loads(pickle.dumps(front, protocol=pickle.HIGHEST_PROTOCOL))
    assert len(copy.suppression) == len(front.suppression) == 7
    for got, want in zip(copy.suppression, front.suppression, strict=True):
        assert got[0].dtype == want[0].dtype and np.array_equal(got[0], want[0])
        assert got[1:] == want[1:] and all(type(v) is float for v in got[1:])
    for f in (front, copy):
        f.advance(40.0, 1.0)
    assert np.array_equal(copy.points, front.points) and copy.t == front.t
    assert len(copy.suppression) == len(front.suppression) < 7  # some ran out, alike
    empty = pickle.loads(pickle.dumps(FireFront.from_ignition(IGNITION, RATES)))
    assert empty.suppression == []


def test_suppression_factor_is_the_closed_form_and_runs_out():
    front = FireFront.from_ignition(IGNITION, RATES, vertices=90, max_spacing_m=1e9)
    front.advance(100.0, 1.0)
    near = front.points[0]
    front.suppress(near, 4.0, until_s=front.t + 10.0, factor=0.25)
    front.suppress(near + [6.0, 0.0], 2.0, until_s=front.t + 20.0, factor=0.5)
    a, b, c, _ = front.rates_at(front.t)
    d1 = np.sum((front.points - near) ** 2, axis=1) / 4.0**2
    d2 = np.sum((front.points - near - [6.0, 0.0]) ** 2, axis=1) / 2.0**2
    factor = np.minimum(1 - 0.75 * np.exp(-d1), 1 - 0.5 * np.exp(-d2))
    np.testing.assert_allclose(a, RATES.a * factor, rtol=1e-14)
    np.testing.assert_allclose(b, RATES.b * factor, rtol=1e-14)
    # The first release runs out after 10 s, the second after 20 s; then the rates are uniform.
    _, b_15, _, _ = front.rates_at(front.t + 15.0)
    assert len(front.suppression) == 1
    np.testing.assert_allclose(b_15, RATES.b * (1 - 0.5 * np.exp(-d2)), rtol=1e-14)
    _, b_25, _, _ = front.rates_at(front.t + 25.0)
    assert front.suppression == [] and np.all(b_25 == RATES.b)
    # A release added after the rates were computed counts from the next step on.
    front.suppress(near, 4.0, until_s=front.t + 100.0, factor=0.25)
    _, b_new, _, _ = front.rates_at(front.t + 26.0)
    np.testing.assert_allclose(b_new, RATES.b * (1 - 0.75 * np.exp(-d1)), rtol=1e-14)


def test_point_in_polygon():
    front = FireFront(ellipse_front(IGNITION, RATES, 100.0, 200), RATES)
    ex, ey = wind_axes(RATES.theta)
    centre = IGNITION + RATES.c * 100.0 * ey
    inside = front.contains(np.array([centre, centre + 0.9 * RATES.a * 100 * ex]))
    outside = front.contains(np.array([centre + 1.1 * RATES.a * 100 * ex]))
    assert inside.all() and not outside.any()


@pytest.mark.parametrize("wsv", [0.0, 5.0, 10.0, 20.0, 30.0, 50.0])
def test_fbp_length_to_breadth_and_derived_rates(wsv):
    lb = 1 + 8.729 * (1 - math.exp(-0.030 * wsv)) ** 2.155
    assert length_to_breadth(wsv) == pytest.approx(lb, rel=1e-12)
    hros, bros = 12.0, 1.5
    assert flank_rate(hros, bros, wsv) == pytest.approx((hros + bros) / (2 * lb), rel=1e-12)
    rates = rates_from_fbp(hros, bros, wsv, math.radians(45))
    assert rates.b == pytest.approx((hros + bros) / 2 / 60, rel=1e-12)
    assert rates.c == pytest.approx((hros - bros) / 2 / 60, rel=1e-12)
    assert rates.a == pytest.approx((hros + bros) / (2 * lb) / 60, rel=1e-12)
    assert rates.head_rate * 60 == pytest.approx(hros) and rates.back_rate * 60 == pytest.approx(
        bros
    )
    # Length over breadth of the resulting ellipse is LB.
    assert (rates.b / rates.a) == pytest.approx(lb, rel=1e-12)


def test_fbp_calm_air_is_circular_and_acceleration_builds_up():
    assert length_to_breadth(0.0) == 1.0
    assert acceleration_factor(0.0) == 0.0
    assert acceleration_factor(3600.0) == pytest.approx(1 - math.exp(-0.115 * 60))
    # D(t) is the integral of ROS(t): check by quadrature.
    t = np.linspace(0, 20 * 60, 20001)
    ros = 5.0 * np.array([acceleration_factor(v) for v in t]) / 60.0  # m/s
    quad = float(np.sum(0.5 * (ros[1:] + ros[:-1]) * np.diff(t)))
    assert accelerated_distance(5.0, 20 * 60) == pytest.approx(quad, rel=1e-6)


def test_bad_rates_are_refused_with_the_reason():
    with pytest.raises(ValueError, match="need 0 <= c <= b"):
        SpreadRates(a=0.1, b=0.1, c=0.2)
    with pytest.raises(ValueError, match="head >= back"):
        rates_from_fbp(1.0, 2.0, 10.0)
    assert polygon_perimeter(np.array([[0, 0], [1, 0], [1, 1], [0, 1.0]])) == 4.0


def test_swallowtail_loops_are_cut():
    from fire_gcs.fire_model import remove_loops

    # A square whose top edge folds back on itself (a small clockwise loop).
    pts = np.array([[0, 0], [4, 0], [4, 4], [2.5, 4], [1.5, 5], [1.5, 3.5], [2.5, 4.5], [0, 4.0]])
    cut = remove_loops(pts)
    assert len(cut) < len(pts)
    assert polygon_area(cut) > 0
    # No two non-adjacent edges cross any more.
    assert len(remove_loops(cut)) == len(cut)


def _numpy_only(monkeypatch):
    """Run the fire model's numpy reference instead of its compiled kernels."""
    import types

    from fire_gcs import detection, fire_model

    plain = types.SimpleNamespace(COMPILED=False)
    monkeypatch.setattr(fire_model, "_kernels", plain)
    monkeypatch.setattr(detection, "_kernels", plain)


def _burn(rates, seconds: float) -> FireFront:
    """A front under two suppressant releases and a wind shift, with loops to cut."""
    front = FireFront.from_ignition(IGNITION, rates, vertices=120, max_spacing_m=1.5)
    front.suppress(IGNITION + [0.0, 3.0], 2.0, 200.0, 0.1)
    front.suppress(IGNITION + [2.0, -1.0], 3.0, 120.0, 0.4)
    front.advance(seconds, 0.5)
    return front


def test_compiled_fire_kernels_agree_with_the_numpy_reference(monkeypatch):
    from fire_gcs import kernels
    from fire_gcs.detection import sees_fire

    if not kernels.COMPILED:
        pytest.skip("SWARM_BACKEND=numpy: only the reference path exists")
    field = lambda pts, t: (0.05, 0.15 + 0.05 * np.tanh(pts[:, 0] - 10.0), 0.08, 0.3 * t / 300)  # noqa: E731
    probes = IGNITION + np.array([[0.0, 0.0], [3.0, 4.0], [-6.0, 1.0], [40.0, 40.0]])
    fronts, areas, inside, seen = [], [], [], []
    for compiled in (True, False):
        if not compiled:
            _numpy_only(monkeypatch)
        front = _burn(field, 60.0)
        fronts.append(front.points)
        front.advance(240.0, 0.5)
        areas.append(front.area)
        inside.append(front.contains(probes))
        seen.append([sees_fire(front.points, front.contains, p, 1.0) for p in probes])
    # libm's sin, cos and exp against numpy's vectorised ones: the same to rounding ...
    assert fronts[0].shape == fronts[1].shape
    np.testing.assert_allclose(fronts[0], fronts[1], rtol=0, atol=1e-12)
    # ... until a resampling threshold falls the other way (here after about 80 s): the fronts
    # then differ in their vertices, and the areas by the resampling's discretisation error
    # (0.09 % here), not more.
    assert areas[0] > 1500.0
    assert areas[0] == pytest.approx(areas[1], rel=3e-3)
    assert inside[0].tolist() == inside[1].tolist() == [True, True, True, False]
    assert seen[0] == seen[1] == [True, True, True, False]


def test_compiled_loop_cut_finds_the_same_crossing(monkeypatch):
    from fire_gcs import kernels
    from fire_gcs.fire_model import remove_loops

    if not kernels.COMPILED:
        pytest.skip("SWARM_BACKEND=numpy: only the reference path exists")
    rng = np.random.default_rng(4)
    # Star-shaped polygons with random folds: many crossings, several loops each.
    cases = []
    for _ in range(40):
        s = np.linspace(0, 2 * np.pi, 60, endpoint=False) + rng.normal(0.0, 0.08, 60)
        r = 10.0 + rng.normal(0.0, 0.5, 60)
        cases.append(np.stack([r * np.cos(s), r * np.sin(s)], axis=1))
    compiled = [remove_loops(c) for c in cases]
    _numpy_only(monkeypatch)
    reference = [remove_loops(c) for c in cases]
    assert sum(len(c) < 60 for c in compiled) >= 10  # loops were cut
    for a, b in zip(compiled, reference, strict=True):
        assert np.array_equal(a, b)


@pytest.mark.parametrize("factors", ["varied", "one outside [0, 1]", "one for all"])
def test_the_suppression_kernel_skips_only_releases_that_round_to_one(factors):
    """Releases beyond ``NEGLIGIBLE_D2`` are skipped (those beyond the reach in x are not even
    looked at), and the factors stay bit for bit those of every release evaluated (a plain loop
    over ``math.exp``): a far release's term is exactly 1.0, which cannot lower the minimum. A
    factor outside [0, 1] makes the reach infinite. With one factor for all (a mission's), the
    nearest release decides, and the factors are still those of the plain loop."""
    import math

    from fire_gcs import kernels

    rng = np.random.default_rng(11)
    points = rng.uniform(-60.0, 60.0, (400, 2))
    centres = rng.uniform(-60.0, 60.0, (50, 2))
    radii = rng.uniform(1.0, 8.0, 50)
    slows = np.concatenate([[0.0, 1.0], rng.uniform(0.0, 1.0, 48)])
    if factors == "one outside [0, 1]":
        slows[7] = 1.5
    elif factors == "one for all":
        slows[:] = 0.2
    by_x = np.argsort(centres[:, 0])
    centres, radii, slows = centres[by_x].copy(), radii[by_x].copy(), slows[by_x].copy()
    reach = kernels.release_reach(radii, slows)
    if factors == "one outside [0, 1]":
        assert reach == math.inf
    else:
        assert 6.17 * radii.max() > reach > 6.16 * radii.max()  # sqrt(38) = 6.164
    got = np.empty(len(points))
    kernels.suppression_rows(points, centres, radii, slows, reach, got)
    want, skipped = np.empty(len(points)), 0
    for i, (x, y) in enumerate(points):
        terms = []
        for (cx, cy), r, slow in zip(centres, radii, slows, strict=True):
            d2 = ((x - cx) * (x - cx) + (y - cy) * (y - cy)) / (r * r)
            term = 1.0 - (1.0 - slow) * math.exp(-d2)
            if d2 > kernels.NEGLIGIBLE_D2:
                assert term == 1.0  # what makes the skip exact
                skipped += 1
            terms.append(term)
        want[i] = min(1.0, min(terms))
    assert skipped > 0.8 * points.shape[0] * centres.shape[0]  # most pairs are far
    assert np.array_equal(got, want)
    assert np.sum(got < 1.0) > 50  # and the near ones do slow vertices
