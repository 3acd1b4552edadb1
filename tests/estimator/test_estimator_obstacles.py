import math

import numpy as np
import pytest

from estimator.errors import ObstacleError
from estimator.grid import Grid
from estimator.obstacles import Obstacles

TRIANGLE_CW = np.array([[20.0, 20.0], [30.0, 40.0], [40.0, 20.0]])


def test_polygon_normalised_to_ccw_and_inputs_not_mutated():
    given = TRIANGLE_CW.copy()
    ob = Obstacles(polygons=(given,))
    poly = ob.polygons[0]
    area2 = np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
    assert area2 > 0
    np.testing.assert_array_equal(given, TRIANGLE_CW)


@pytest.mark.parametrize(
    "poly, words",
    [
        ([[0, 0], [4, 0], [1, 1], [0, 4]], "convex"),  # dart (reflex vertex)
        ([[0, 0], [1, 0], [2, 0]], "zero area"),
        ([[0, 0], [1, 0], [1, 0], [0, 1]], "repeated"),
        ([[0, 0], [1, 1]], r"v >= 3"),
        # pentagram: every turn is left but it winds twice
        ([[math.cos(a), math.sin(a)] for a in np.arange(5) * 4 * math.pi / 5], "simple"),
        ([[0, 0], [1, np.nan], [0, 1]], "finite"),
    ],
)
def test_bad_polygons(poly, words):
    with pytest.raises(ObstacleError, match=words):
        Obstacles(polygons=(np.array(poly, dtype=float),))


@pytest.mark.parametrize(
    "circles, words",
    [([[0, 0, -1]], "radius must be > 0"), ([[0, 0, 0]], "radius"), ([[0, 0]], r"\(k, 3\)")],
)
def test_bad_circles(circles, words):
    with pytest.raises(ObstacleError, match=words):
        Obstacles(circles=np.array(circles, dtype=float))


def test_contains_boundary_inside():
    ob = Obstacles(circles=np.array([[0.0, 0.0, 2.0]]), polygons=(np.array([[4.0, 0], [8, 0], [8, 4], [4, 4]]),))
    pts = np.array([[2.0, 0.0], [0.0, 2.0001], [4.0, 2.0], [8.0, 4.0], [6, 2], [3.99, 2.0], [1.0, 1.0]])
    assert ob.contains(pts).tolist() == [True, False, True, True, True, False, True]


def test_free_mask():
    g = Grid(0.0, 4.0, 0.0, 4.0, 5)
    ob = Obstacles(circles=np.array([[0.0, 0.0, 1.0]]), polygons=(np.array([[3, 3], [4, 3], [4, 4], [3, 4.0]]),))
    free = ob.free_mask(g)
    expected = np.ones((5, 5), bool)
    expected[0, 0] = expected[0, 1] = expected[1, 0] = False
    expected[3:, 3:] = False
    np.testing.assert_array_equal(free, expected)


def _orient(p, q, r):
    return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])


def _segments_cross(p1, p2, q1, q2):
    d1, d2 = _orient(q1, q2, p1), _orient(q1, q2, p2)
    d3, d4 = _orient(p1, p2, q1), _orient(p1, p2, q2)
    if ((d1 > 0) != (d2 > 0)) and ((d3 > 0) != (d4 > 0)) and d1 * d2 < 0 and d3 * d4 < 0:
        return True
    return False


def _point_in_poly(p, poly):
    n = len(poly)
    return all(_orient(poly[k], poly[(k + 1) % n], p) >= 0 for k in range(n))


def _oracle_blocks(a, b, circles, polys):
    out = np.zeros((len(a), len(b)), bool)
    for i, p in enumerate(a):
        for j, q in enumerate(b):
            hit = False
            for cx, cy, r in circles:
                # roots of |p + t (q - p) - c|^2 = r^2, or an endpoint inside
                dx, dy = q[0] - p[0], q[1] - p[1]
                fx, fy = p[0] - cx, p[1] - cy
                A = dx * dx + dy * dy
                B = 2 * (fx * dx + fy * dy)
                C = fx * fx + fy * fy - r * r
                if C <= 0 or (q[0] - cx) ** 2 + (q[1] - cy) ** 2 <= r * r:
                    hit = True
                elif A > 0:
                    disc = B * B - 4 * A * C
                    if disc >= 0:
                        t1 = (-B - math.sqrt(disc)) / (2 * A)
                        t2 = (-B + math.sqrt(disc)) / (2 * A)
                        hit |= (0 <= t1 <= 1) or (0 <= t2 <= 1)
            for poly in polys:
                if _point_in_poly(p, poly) or _point_in_poly(q, poly):
                    hit = True
                for k in range(len(poly)):
                    if _segments_cross(p, q, poly[k], poly[(k + 1) % len(poly)]):
                        hit = True
            out[i, j] = hit
    return out


def test_blocks_against_loop_oracle():
    rng = np.random.default_rng(11)
    circles = np.array([[10.0, 10.0, 3.0], [25.0, 5.0, 2.5]])
    polys = (np.array([[20.0, 20.0], [30.0, 20.0], [25.0, 28.0]]), np.array([[2.0, 25.0], [8.0, 25.0], [8.0, 31.0], [2.0, 31.0]]))
    ob = Obstacles(circles=circles, polygons=polys)
    a = rng.uniform(0.0, 35.0, (25, 2))
    b = rng.uniform(0.0, 35.0, (120, 2))
    got = ob.blocks(a, b)
    want = _oracle_blocks(a, b, circles, ob.polygons)
    assert got.shape == (25, 120)
    assert 0.1 < got.mean() < 0.9
    np.testing.assert_array_equal(got, want)


def test_blocks_hand_cases():
    ob = Obstacles(circles=np.array([[5.0, 0.0, 1.0]]), polygons=(np.array([[5.0, 5.0], [6.0, 5.0], [6.0, 6.0], [5.0, 6.0]]),))
    a = np.array([[0.0, 0.0]])
    b = np.array([[10.0, 0.0], [10.0, 1.0], [10.0, 3.0], [4.5, 0.0], [5.5, 5.5], [10.0, 10.0], [0.0, 0.0], [4.0, 0.0]])
    assert ob.blocks(a, b).tolist() == [[True, True, False, True, True, True, False, True]]
    # (4, 0) lies on the circle: blocked. Towards (10, 1) the line passes 5 * 0.1 / sqrt(1.01) < 1 from
    # the centre: blocked; towards (10, 3) it passes 1.5 / sqrt(1.09) > 1 away: free.


def test_blocks_no_obstacles_all_false():
    ob = Obstacles.none()
    assert ob.empty
    assert not ob.blocks(np.zeros((3, 2)), np.ones((4, 2))).any()


def test_blocks_pairs_is_the_diagonal_of_blocks():
    rng = np.random.default_rng(12)
    ob = Obstacles(circles=np.array([[10.0, 10.0, 4.0]]), polygons=(np.array([[20.0, 20.0], [30.0, 20.0], [25.0, 28.0]]),))
    a = rng.uniform(0.0, 35.0, (300, 2))
    b = rng.uniform(0.0, 35.0, (300, 2))
    np.testing.assert_array_equal(ob.blocks_pairs(a, b), np.diag(ob.blocks(a, b)))
    with pytest.raises(ObstacleError, match="both be"):
        ob.blocks_pairs(a, b[:10])


def test_equality_and_hash():
    a = Obstacles(circles=np.array([[1.0, 2.0, 3.0]]), polygons=(TRIANGLE_CW,))
    b = Obstacles(circles=np.array([[1.0, 2.0, 3.0]]), polygons=(TRIANGLE_CW[::-1].copy(),))
    assert a == b and hash(a) == hash(b)  # the CW triangle is stored reversed, i.e. exactly as b
    assert a != Obstacles.none()


def test_collinear_vertex_accepted_and_contains_matches_hull_oracle():
    from scipy.spatial import ConvexHull, Delaunay

    rect = Obstacles(polygons=(np.array([[0.0, 0.0], [2.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]]),))
    assert rect.contains(np.array([[3.0, 1.0], [5.0, 1.0]])).tolist() == [True, False]
    rng = np.random.default_rng(6)
    for _ in range(5):
        cloud = rng.uniform(0.0, 10.0, (12, 2))
        hull = cloud[ConvexHull(cloud).vertices]
        ob = Obstacles(polygons=(hull[::-1].copy(),))  # clockwise input, normalised
        pts = rng.uniform(-1.0, 11.0, (500, 2))
        want = Delaunay(hull).find_simplex(pts) >= 0
        np.testing.assert_array_equal(ob.contains(pts), want)
