"""The union of strictly convex quads from their uncovered edge pieces (service/geometry/quad_union.py),
against GEOS' union on hand-checked, degenerate and random sets."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from service.geometry.pair_statistics import coverage
from service.geometry.quad_union import union_of_convex_quads


def square(x: float, y: float, side: float = 1.0) -> np.ndarray:
    return np.array([[x, y], [x + side, y], [x + side, y + side], [x, y + side]], dtype=float)


def rotated(cx: float, cy: float, w: float, h: float, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    local = np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2
    return local @ np.array([[c, s], [-s, c]]) + [cx, cy]


def assert_same_as_geos(corners: np.ndarray, ours: shapely.Geometry | None, tol: float = 1e-12) -> None:
    assert ours is not None
    ref = shapely.union_all(shapely.polygons(corners))
    assert ours.is_valid
    assert ours.area == pytest.approx(ref.area, rel=tol, abs=tol)
    assert shapely.symmetric_difference(ours, ref).area <= tol * max(ref.area, 1.0)


def test_two_overlapping_squares_hand_checked() -> None:
    corners = np.stack([square(0, 0, 2), square(1, 1, 2)])
    u = union_of_convex_quads(corners)
    assert u is not None
    assert u.area == 7.0  # 4 + 4 - 1, exactly: every vertex is a corner or an integer crossing
    assert len(u.exterior.coords) - 1 == 8
    assert_same_as_geos(corners, u)


def test_orientation_does_not_matter() -> None:
    corners = np.stack([square(0, 0, 2), square(1, 1, 2)[::-1]])  # the second clockwise
    u = union_of_convex_quads(corners)
    assert u is not None and u.area == 7.0


def test_a_quad_inside_another_adds_nothing() -> None:
    corners = np.stack([square(0, 0, 4), rotated(2, 2, 1, 1, 0.3)])
    u = union_of_convex_quads(corners)
    assert u is not None
    assert u.area == 16.0 and len(u.exterior.coords) == 5


def test_disjoint_quads_give_a_multipolygon() -> None:
    corners = np.stack([square(0, 0), square(5, 0), square(0, 5)])
    u = union_of_convex_quads(corners)
    assert u is not None and u.geom_type == "MultiPolygon" and len(u.geoms) == 3
    assert u.area == 3.0


def test_a_ring_of_quads_keeps_its_hole() -> None:
    # four 3×1 bars around a 1×1 hole: area 12 - 0 ... the hole is 1×1 at (1, 1)
    bars = np.stack(
        [
            np.array([[0, 0], [3, 0], [3, 1], [0, 1]], float),
            np.array([[2, 0], [3, 0], [3, 3], [2, 3]], float),
            np.array([[0, 2], [3, 2], [3, 3], [0, 3]], float),
            np.array([[0, 0], [1, 0], [1, 3], [0, 3]], float),
        ]
    )
    u = union_of_convex_quads(bars)
    ref = shapely.union_all(shapely.polygons(bars))
    assert ref.area == 8.0 and len(ref.interiors) == 1
    assert_same_as_geos(bars, u)  # exact shared corners and collinear edges: the tie rule, no fallback
    assert u is not None and len(u.interiors) == 1


def test_a_rotated_ring_keeps_its_hole_exactly() -> None:
    # eight rotated bars around a centre, none on a common line: a hole, no ties
    bars = np.stack(
        [rotated(3 * np.cos(a), 3 * np.sin(a), 1.2, 3.0, a + 0.01) for a in np.arange(8) * np.pi / 4]
    )
    u = union_of_convex_quads(bars)
    assert_same_as_geos(bars, u)
    assert u is not None and u.geom_type == "Polygon" and len(u.interiors) == 1


def test_repeated_footprints_count_once() -> None:
    q = rotated(0, 0, 2, 1, 0.4)
    corners = np.stack([q, q, q, rotated(1, 0.2, 2, 1, 0.5)])
    u = union_of_convex_quads(corners)
    assert_same_as_geos(corners, u)


@pytest.mark.parametrize("seed", range(6))
def test_repeated_footprints_among_crossing_ones_need_no_fallback(seed: int) -> None:
    """Where an edge enters two exact copies at once, its piece must end at the keeper's (lower
    index) meeting point, the one the keeper's own piece ends at; else the rings do not close."""
    rng = np.random.default_rng(seed)
    base = [rotated(*rng.uniform(0, 4, 2), *rng.uniform(0.5, 3, 2), rng.uniform(0, np.pi)) for _ in range(6)]
    corners = np.stack([*base, base[0], base[2], base[0]])
    assert_same_as_geos(corners, union_of_convex_quads(corners))


def test_a_tiling_of_squares_sharing_edges() -> None:
    corners = np.stack([square(x, y) for x in range(5) for y in range(4)])
    u = union_of_convex_quads(corners)
    assert_same_as_geos(corners, u)
    assert u is not None and u.area == 20.0 and u.geom_type == "Polygon" and len(u.interiors) == 0


def test_squares_on_a_coarse_grid_with_exact_collinear_edges() -> None:
    rng = np.random.default_rng(3)
    corners = np.stack([square(*rng.integers(0, 10, 2), side=float(rng.integers(1, 4))) for _ in range(60)])
    assert_same_as_geos(corners, union_of_convex_quads(corners))


@pytest.mark.parametrize("seed", range(12))
def test_random_rotated_quads_match_geos(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 400))
    spread = float(rng.choice([2.0, 10.0, 60.0]))
    corners = np.stack(
        [
            rotated(*rng.uniform(0, spread, 2), *rng.uniform(0.5, 3, 2), rng.uniform(0, np.pi))
            for _ in range(n)
        ]
    )
    assert_same_as_geos(corners, union_of_convex_quads(corners))


def test_a_dense_track_matches_geos() -> None:
    """A lawn-mower survey's footprints, 95 % overlap along track, jittered heading and altitude."""
    rng = np.random.default_rng(7)
    quads = []
    for lane in range(6):
        for s in np.arange(0, 30, 0.1):
            x = s if lane % 2 == 0 else 30 - s
            quads.append(
                rotated(
                    x,
                    lane * 1.6 + rng.normal(0, 0.05),
                    *(np.array([2.4, 1.8]) * rng.uniform(0.9, 1.1)),
                    rng.normal(0, 0.03),
                )
            )
    corners = np.stack(quads)
    assert_same_as_geos(corners, union_of_convex_quads(corners), tol=1e-11)


def test_non_finite_corners_are_left_to_geos() -> None:
    corners = np.stack([square(0, 0), square(0.5, 0.5)])
    corners[1, 2, 0] = np.nan
    assert union_of_convex_quads(corners) is None


def test_empty_input() -> None:
    assert union_of_convex_quads(np.zeros((0, 4, 2))).is_empty


def test_coverage_uses_it_and_keeps_non_convex_footprints() -> None:
    convex = np.stack([rotated(i * 0.3, 0, 2, 1, 0.1 * i) for i in range(20)])
    bow_tie = np.array([[[10, 0], [12, 2], [12, 0], [10, 2]]], float)  # two triangles of area 1 each
    dart = np.array([[[20, 0], [22, 1], [20, 2], [21, 1]]], float)
    corners = np.concatenate([convex, bow_tie, dart])
    got = coverage(corners)
    polys = shapely.polygons(corners)
    ref = shapely.union_all(shapely.make_valid(polys))
    assert got.area == pytest.approx(ref.area, rel=1e-12)
    assert shapely.symmetric_difference(got, ref).area < 1e-9


def test_coverage_falls_back_to_geos_on_near_copies() -> None:
    """Copies nudged by 1e-13 m cross each other within rounding: the edge pieces do not close,
    the fast union declines, and coverage() gives GEOS' union."""
    rng = np.random.default_rng(5)
    base = np.stack([rotated(*rng.uniform(0, 6, 2), 2.0, 1.5, rng.uniform(0, np.pi)) for _ in range(8)])
    corners = np.concatenate([base, base + 1e-13 * rng.standard_normal(base.shape)])
    assert union_of_convex_quads(corners) is None  # so this test exercises the fallback
    got = coverage(corners)
    ref = shapely.union_all(shapely.polygons(corners))
    assert got.is_valid and got.area == pytest.approx(ref.area, rel=1e-12)
    assert shapely.symmetric_difference(got, ref).area < 1e-12 * ref.area


def test_footprints_far_apart_on_a_line_keep_the_grid_small() -> None:
    """Footprints 10,000 km apart: the cap on grid cells coarsens the grid (6,049 cells → 757), and
    the union stays exact."""
    corners = np.stack(
        [rotated(0, 0, 2, 1.5, 0.2), rotated(1e7, 1.0, 2, 1.5, 0.3), rotated(1e7 + 1, 1.5, 2, 1.5, 0.1)]
    )
    assert_same_as_geos(corners, union_of_convex_quads(corners))


def test_a_corner_touching_an_edge_from_outside_is_left_to_geos() -> None:
    """A diamond inside an L of two bars touches each bar's inner edge at one point (a T-junction):
    the pieces are not noded there and the polygonizer's face is invalid. The union declines, and
    coverage() answers with GEOS (it used to raise a TopologyException)."""
    corners = np.array(
        [
            [[0, 0], [6, 0], [6, 1], [0, 1]],
            [[0, 0], [1, 0], [1, 6], [0, 6]],
            [[3, 1], [5, 3], [3, 5], [1, 3]],
        ],
        float,
    )
    assert union_of_convex_quads(corners) is None
    got, ref = coverage(corners), shapely.union_all(shapely.polygons(corners))
    assert got.area == ref.area == 19.0 and shapely.symmetric_difference(got, ref).area == 0.0


def test_many_large_quads_among_small_ones_stay_exact() -> None:
    """Half the quads 700× the median: a grid of median-sized cells would list each in ~10^5 cells;
    the entry cap coarsens it, and the union stays exact."""
    rng = np.random.default_rng(0)
    big = [rotated(*rng.uniform(0, 1000, 2), 700, 700, rng.uniform(0, 3)) for _ in range(400)]
    small = [rotated(*rng.uniform(0, 1000, 2), 1, 1, rng.uniform(0, 3)) for _ in range(420)]
    corners = np.stack(big + small)
    assert_same_as_geos(corners, union_of_convex_quads(corners))
