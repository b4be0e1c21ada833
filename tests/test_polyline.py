"""vinejax.polyline against closed forms: straight lines, an L, a regular polygon."""

import math

import numpy as np
import pytest

from vinejax import polyline
from vinejax.errors import InputError

L_SHAPE = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]])   # legs 3 and 4, length 7


def test_cumulative_length_and_length():
    np.testing.assert_allclose(polyline.cumulative_length(L_SHAPE), [0.0, 3.0, 7.0])
    assert polyline.length(L_SHAPE) == pytest.approx(7.0)
    assert polyline.length(L_SHAPE[:1]) == 0.0 and polyline.length(np.zeros((0, 2))) == 0.0
    assert polyline.cumulative_length(np.zeros((0, 2))).shape == (0,)
    # a regular N-gon inscribed in a circle of radius r: perimeter 2 N r sin(pi / N)
    n, r = 12, 5.0
    a = np.linspace(0.0, 2 * math.pi, n + 1)
    ngon = r * np.stack([np.cos(a), np.sin(a)], axis=1)
    assert polyline.length(ngon) == pytest.approx(2 * n * r * math.sin(math.pi / n), rel=1e-12)


def test_point_at_clamps_and_skips_repeated_vertices():
    poly = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 0.0], [3.0, 4.0]])
    got = polyline.point_at(poly, np.array([-1.0, 0.0, 1.5, 3.0, 5.0, 7.0, 9.0]))
    np.testing.assert_allclose(got, [[0, 0], [0, 0], [1.5, 0], [3, 0], [3, 2], [3, 4], [3, 4]])
    assert polyline.point_at(poly, 2.0).shape == (2,)
    assert polyline.point_at(poly, np.zeros((2, 3))).shape == (2, 3, 2)


def test_resample_uniform_in_arc_length():
    q = polyline.resample(L_SHAPE, 8)                  # 7 / 7 = 1 apart
    np.testing.assert_allclose(q, [[0, 0], [1, 0], [2, 0], [3, 0], [3, 1], [3, 2], [3, 3], [3, 4]],
                               atol=1e-12)
    line = np.array([[1.0, 1.0], [4.0, 5.0]])
    np.testing.assert_allclose(polyline.resample(line, 6), np.linspace(line[0], line[1], 6))
    assert polyline.resample(L_SHAPE[:1], 5) is None
    assert polyline.resample(np.zeros((3, 2)), 5) is None


def test_project_closed_forms():
    pts = np.array([[1.0, 2.0],     # above the first leg: foot (1, 0), distance 2
                    [5.0, 3.0],     # right of the second leg: foot (3, 3), distance 2
                    [-3.0, -4.0],   # before the start: foot (0, 0), distance 5
                    [4.0, 1.0]])    # right of the corner region, nearer the second leg
    pr = polyline.project(L_SHAPE, pts)
    np.testing.assert_allclose(pr.distance, [2.0, 2.0, 5.0, 1.0])
    np.testing.assert_allclose(pr.foot, [[1, 0], [3, 3], [0, 0], [3, 1]])
    np.testing.assert_allclose(pr.s, [1.0, 6.0, 0.0, 4.0])
    np.testing.assert_allclose(pr.t, [1 / 3, 1.75, 0.0, 1.25])
    np.testing.assert_allclose(pr.tangent, [[1, 0], [0, 1], [1, 0], [0, 1]])
    np.testing.assert_allclose(polyline.distance(L_SHAPE, pts), pr.distance)
    one = polyline.project(L_SHAPE, np.array([1.0, 2.0]))       # a single (2,) point
    assert one.distance.shape == (1,) and one.s[0] == pytest.approx(1.0)


def test_project_points_on_a_curve_give_their_arc_length():
    # points on a convex arc project onto themselves: distance 0, s the arc length used to make them
    a = np.linspace(0.0, math.pi / 2, 40)
    arc = 10.0 * np.stack([np.cos(a), np.sin(a)], axis=1)
    s = np.random.default_rng(0).uniform(0.0, polyline.length(arc), 25)
    pr = polyline.project(arc, polyline.point_at(arc, s))
    np.testing.assert_allclose(pr.distance, 0.0, atol=1e-9)
    np.testing.assert_allclose(pr.s, s, atol=1e-9)


def test_project_degenerate_polylines():
    pr = polyline.project(np.array([[2.0, 2.0]]), np.array([[5.0, 6.0]]))
    assert pr.distance[0] == pytest.approx(5.0) and pr.s[0] == 0.0 and pr.t[0] == 0.0
    np.testing.assert_array_equal(pr.tangent, [[0.0, 0.0]])
    with pytest.raises(InputError):
        polyline.project(np.zeros((0, 2)), np.zeros((1, 2)))


def _reference_distance(poly: np.ndarray, pts: np.ndarray) -> tuple[list[float], list[int]]:
    """Distance of each point to each segment in plain Python floats, the nearest (first on a tie)."""
    out, seg = [], []
    for px, py in pts:
        best, arg = math.inf, -1
        for i in range(len(poly) - 1):
            (ax, ay), (bx, by) = poly[i], poly[i + 1]
            dx, dy = bx - ax, by - ay
            n = math.sqrt(dx * dx + dy * dy)
            rx, ry = px - ax, py - ay
            f = min(max((rx * dx + ry * dy) / max(n * n, 1e-300), 0.0), 1.0)
            qx, qy = rx - f * dx, ry - f * dy
            d = math.sqrt(qx * qx + qy * qy)
            if d < best:
                best, arg = d, i
        out.append(best)
        seg.append(arg)
    return out, seg


def test_project_and_distance_equal_a_per_segment_loop_bit_for_bit():
    # random polylines with repeated vertices (zero-length segments) and points on vertices
    rng = np.random.default_rng(3)
    for _ in range(40):
        poly = np.round(rng.normal(size=(int(rng.integers(2, 30)), 2)) * 50.0)
        poly[1::4] = poly[0::4][: len(poly[1::4])]
        pts = rng.normal(size=(int(rng.integers(1, 12)), 2)) * 60.0
        pts[0] = poly[-1]
        ref, seg = _reference_distance(poly, pts)
        pr = polyline.project(poly, pts)
        assert pr.distance.tolist() == ref
        assert np.all((pr.t >= seg) & (pr.t <= np.asarray(seg) + 1.0))   # the foot is on that segment
        assert polyline.distance(poly, pts).tolist() == ref


def test_within_equals_the_distance_test_bit_for_bit():
    # long random walks (the boxed path), repeated vertices, points on and near the line, and
    # tolerances equal to a point's own distance (the test's tie)
    rng = np.random.default_rng(5)
    for _ in range(30):
        poly = np.round(np.cumsum(rng.normal(size=(int(rng.integers(2, 120)), 2)) * 8.0, axis=0))
        poly[1::5] = poly[0::5][: len(poly[1::5])]
        pts = poly[rng.integers(0, len(poly), 10)] + rng.normal(size=(10, 2)) * rng.uniform(0.5, 30.0)
        pts[0] = poly[-1]
        ref, _ = _reference_distance(poly, pts)
        for tol in (0.0, 3.0, 12.5, ref[1], ref[2]):
            assert polyline.within(poly, pts, tol).tolist() == [d <= tol for d in ref]
    assert polyline.within(L_SHAPE, np.zeros((0, 2)), 1.0).shape == (0,)
