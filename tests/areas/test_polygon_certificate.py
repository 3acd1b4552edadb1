"""Polygon search areas and concave no-fly zones: the certificate against dense sampling.

The in-area certificate says the curve stays in the polygon (holes excluded) for every t; a
10,000-point sampling of the same curve must agree: never a certified curve with a sample
outside, and every curve whose samples keep clear of the boundary certified.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import shapely
from numpy.testing import assert_allclose
from shapely.geometry import Polygon

from planner import MissionError, build_context, parse_mission
from planner.curves import bernstein, certify

SHELL = [[0.0, 0.0], [200.0, 0.0], [200.0, 200.0], [100.0, 90.0], [0.0, 200.0]]  # a notch from the top
HOLE = [[40.0, 30.0], [40.0, 60.0], [70.0, 60.0], [70.0, 30.0]]
ZONE = [[120.0, 20.0], [170.0, 20.0], [170.0, 70.0], [145.0, 40.0], [120.0, 70.0]]  # concave
SAMPLES = 10_000


def mission(**edits: object) -> dict:
    m = {
        "version": 2, "name": "notch",
        "area": {"kind": "polygon", "vertices_m": SHELL, "holes_m": [HOLE]},
        "obstacles": [{"kind": "polygon", "vertices_m": ZONE}],
        "start": {"position_m": [10, 10]}, "duration_s": 30,
        "target": {"kind": "beta", "center_m": [150, 130], "extent_m": [80, 80], "alpha": 2},
        "planner": {"grid_points": 41},
    }
    m.update(copy.deepcopy(edits))
    return m


def certify_area(cpts: np.ndarray, m) -> certify.Bounds:
    a = m.area
    return certify(cpts, 30.0, hull_degree=2 * len(cpts), circles=m.circles(), polygons=m.polygons(),
                   area=(a.x_min_m, a.x_max_m, a.y_min_m, a.y_max_m), outside=m.area_outside())


def test_convex_parts_tile_the_concave_zone_and_the_outside_of_the_area():
    m = parse_mission(mission())
    zone = Polygon(ZONE)
    parts = [Polygon(p) for p in m.polygons()]
    assert len(parts) >= 2
    for p in parts:
        assert p.exterior.is_ccw and abs(p.convex_hull.area - p.area) < 1e-9 * p.area
    assert_allclose(shapely.union_all(parts).symmetric_difference(zone).area, 0.0, atol=1e-6)
    outside = shapely.union_all([Polygon(p) for p in m.area_outside()])
    area = Polygon(SHELL, [HOLE])
    box = shapely.box(0, 0, 200, 200)
    assert_allclose(outside.union(area).symmetric_difference(box).area, 0.0, atol=1e-6)
    assert_allclose(outside.intersection(area).area, 0.0, atol=1e-6)


def test_in_area_certificate_agrees_with_10000_samples_on_random_curves():
    m = parse_mission(mission(obstacles=[]))
    area = Polygon(SHELL, [HOLE])
    rng = np.random.default_rng(18)
    s = np.linspace(0.0, 1.0, SAMPLES)
    verdicts = {True: 0, False: 0}
    for _ in range(150):
        n = int(rng.integers(3, 7))
        centre = rng.uniform([10, 10], [190, 150])
        cpts = centre + rng.normal(scale=rng.uniform(5, 40), size=(n + 1, 2))
        cpts = np.clip(cpts, 0.0, 200.0)
        pts = bernstein.evaluate(cpts, s)
        inside = shapely.intersects_xy(area, pts[:, 0], pts[:, 1])
        clear = shapely.distance(area.boundary, shapely.points(pts)).min()
        b = certify_area(cpts, m)
        if b.in_area:
            assert inside.all(), "certified in the area, yet a sample is outside"
        elif inside.all() and clear > 0.05:
            pytest.fail(f"samples stay {clear:.3f} m inside the polygon, yet the certificate refuses")
        verdicts[bool(b.in_area)] += 1
    assert min(verdicts.values()) >= 20, verdicts  # both verdicts were exercised


def test_concave_zone_clearance_is_a_lower_bound_within_a_millimetre_of_the_sampled_distance():
    m = parse_mission(mission())
    zone = Polygon(ZONE)
    rng = np.random.default_rng(5)
    s = np.linspace(0.0, 1.0, SAMPLES)
    for _ in range(40):
        cpts = rng.uniform([100, 0], [190, 110], size=(6, 2))
        pts = bernstein.evaluate(cpts, s)
        sampled = shapely.distance(zone, shapely.points(pts)).min()
        lb = certify_area(cpts, m).clearance_min_m
        if sampled > 0:
            assert lb <= sampled + 1e-9 and lb >= sampled - 2e-3, (lb, sampled)
        else:
            assert lb <= 0.0


def test_grid_cells_outside_the_polygon_or_in_the_hole_carry_no_prior_mass():
    ctx = build_context(parse_mission(mission(target={"kind": "unknown", "speed_max_m_s": 1.0})))
    cells = ctx.grid.cells_xy
    area = Polygon(SHELL, [HOLE])
    inside = shapely.intersects_xy(area, cells[:, 0], cells[:, 1])
    zone = shapely.intersects_xy(Polygon(ZONE), cells[:, 0], cells[:, 1])
    assert (ctx.grid.x_max_m, ctx.grid.y_max_m) == (200.0, 200.0)  # the grid stays the bounding box
    free = ctx.free.ravel()
    assert (free == (inside & ~zone)).all()
    assert (ctx.prior.ravel()[~free] == 0).all() and ctx.prior.ravel()[free].min() > 0


@pytest.mark.parametrize(
    ("edit", "field", "words"),
    [
        (lambda d: d.update(version=4), "version", "version 4 is newer than this reader knows (version 3)"),
        (lambda d: d.update(version=1), "area", "a polygon area needs mission file version 2"),
        (lambda d: d["start"].update(position_m=[100, 150]), "start.position_m", "is outside the area"),
        (lambda d: d["start"].update(position_m=[50, 45]), "start.position_m", "is outside the area"),
        (lambda d: d["start"].update(position_m=[145, 30]), "start.position_m", "inside an obstacle"),
        (lambda d: d["area"].update(vertices_m=[[0, 0], [200, 200], [200, 0], [0, 200]]), "area",
         "self-intersection at [100"),
        (lambda d: d["area"].update(holes_m=[[[300, 300], [310, 300], [310, 310]]]), "area", "hole lies outside shell"),
        (lambda d: d.update(vehicle={"preset": "dji-matrice-100", "endurance_s": 40, "reserve_s": 15}),
         "duration_s", "30 s is longer than the vehicle's endurance: vehicle.endurance_s 40 s less "
                       "vehicle.reserve_s 15 s leaves 25 s"),
        (lambda d: d.update(vehicle={"preset": "dji-matrice-100", "reserve_s": 15}), "vehicle",
         "reserve_s (15) needs endurance_s"),
    ],
)
def test_bad_polygon_missions_are_refused_naming_the_field(edit, field, words):
    d = mission()
    edit(d)
    with pytest.raises(MissionError) as err:
        parse_mission(d)
    assert any(f == field and words in reason for f, reason in err.value.errors), err.value.errors


def test_a_version_1_rectangle_mission_still_loads():
    d = mission(version=1, area={"x_min_m": 0, "x_max_m": 200, "y_min_m": 0, "y_max_m": 200}, obstacles=[])
    m = parse_mission(d)
    assert m.version == 1 and m.area_outside() == ()
    assert parse_mission({k: v for k, v in d.items() if k != "version"}).version == 1


def test_the_solver_rows_for_the_outside_parts_agree_with_sampling_and_the_certificate():
    from planner.program import Clearance

    m = parse_mission(mission(obstacles=[]))
    parts = m.area_outside()
    rng = np.random.default_rng(7)
    s = np.linspace(0.0, 1.0, SAMPLES)
    n = 5
    rows = Clearance(degree=n, circles=np.zeros((0, 3)), polygons=(), safety_m=1.0, outside=parts)
    assert rows.count == len(parts)
    for _ in range(30):
        cpts = np.clip(rng.uniform([5, 5], [195, 150]) + rng.normal(scale=30, size=(n + 1, 2)), 0, 200)
        values, grads = rows.rows(cpts)
        distance = values / rows.SCALE + rows.margin_m  # no safety distance at the area's edge
        pts = bernstein.evaluate(cpts, s)
        for part, d in zip(parts, distance, strict=True):
            sampled = shapely.distance(Polygon(part), shapely.points(pts)).min()
            if sampled > 0:  # outside the part: the row is the distance, to a millimetre
                assert abs(d - sampled) < 1e-3, (d, sampled)
            else:
                assert d <= 1e-9
        certified_in = certify_area(cpts, m).in_area
        assert certified_in == bool((values > 0).all()) or abs(values).min() < 1e-3
