"""``strictly_convex``: the fast path that spares GEOS' validity checks must never pass a ring
GEOS would find invalid, and must pass the ordinary footprints of a survey."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from service.domain.views import ViewInputError
from service.geometry.footprints import check_footprints
from service.geometry.pair_statistics import coverage
from service.geometry.quads import strictly_convex

SQUARE = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]


def quads(*rings: list[list[float]]) -> np.ndarray:
    return np.asarray(rings, dtype=np.float64)


def test_hand_checked_rings() -> None:
    rings = quads(
        SQUARE,  # counter-clockwise square: turns (1, 1, 1, 1)
        SQUARE[::-1],  # clockwise: (-1, -1, -1, -1)
        [[0, 0], [1, 1], [1, 0], [0, 1]],  # bow-tie: turns -1, 1, -1, 1 (crosses at (0.5, 0.5))
        [[0, 0], [2, 0], [1, 0.5], [1, 2]],  # dart: simple, valid, but one reflex turn
        [[0, 0], [1, 0], [2, 0], [1, 1]],  # a corner on the line of its neighbours: turn 0
        [[0, 0], [1, 0], [1, 0], [0, 1]],  # a repeated corner: a zero edge
        [[0, 0], [1, 0], [np.nan, 1], [0, 1]],  # a corner that is not finite
        [[0, 0], [1, 0], [2, 0], [3, 0]],  # all on one line: zero area
    )
    assert strictly_convex(rings).tolist() == [True, True, False, False, False, False, False, False]
    # each of the refused ones, apart from the dart and the collinear corner, is invalid for GEOS
    valid = shapely.is_valid(shapely.polygons(np.nan_to_num(rings[:6])))
    assert valid.tolist() == [True, True, False, True, True, True]


def test_near_parallel_edges_are_left_to_geos() -> None:
    # a square whose TR corner is pushed out by a turn sine of 1e-14, below the trusted 1e-12
    ring = quads([[0, 0], [1, 0], [1 + 1e-14, 1], [1, 2]])  # TR is 1e-14 off the line BR-(1, 2)
    sines = []
    for i in range(4):
        e0 = ring[0, (i + 1) % 4] - ring[0, i]
        e1 = ring[0, (i + 2) % 4] - ring[0, (i + 1) % 4]
        sines.append(float((e0[0] * e1[1] - e0[1] * e1[0]) / np.linalg.norm(e0) / np.linalg.norm(e1)))
    assert min(abs(x) for x in sines) < 1e-12
    assert not strictly_convex(ring)[0]
    # a clear turn of 1e-9 (sine) still counts
    assert strictly_convex(quads([[0, 0], [1, 0], [1 + 1e-9, 1], [0, 1]]))[0]


def test_never_passes_what_geos_refuses() -> None:
    rng = np.random.default_rng(7)
    # random rings (bow-ties, darts and convex quads), some squeezed towards a line, at the
    # scale of footprints in degrees and in metres
    base = rng.uniform(-1, 1, (20000, 4, 2))
    squeeze = rng.uniform(0, 1, (20000, 1, 1)) ** 8
    base[..., 1] *= squeeze[..., 0]
    for scale, offset in ((1e-5, np.array([148.0, -33.0])), (3.0, np.array([120.0, -40.0]))):
        rings = base * scale + offset
        fast = strictly_convex(rings)
        polys = shapely.polygons(rings)
        assert fast.sum() > 4000  # the random set holds many convex quads
        assert shapely.is_valid(polys[fast]).all()
        assert (shapely.area(polys[fast]) > 0).all()
        # and every ring GEOS finds invalid is refused
        assert not fast[~shapely.is_valid(polys)].any()


def test_shape_is_checked() -> None:
    with pytest.raises(ValueError, match=r"\(N, 4, 2\)"):
        strictly_convex(np.zeros((3, 5, 2)))


class _Views:
    """The part of a ViewTable that check_footprints names a view by."""

    def where(self, i: int) -> dict[str, object]:
        return {"image": f"img-{i}.jpg", "index": i}


def test_check_footprints_still_refuses_a_bow_tie_and_keeps_a_dart() -> None:
    lonlat = quads(SQUARE, [[0, 0], [2, 0], [1, 0.5], [1, 2]]) * 1e-5 + [148.0, -33.0]
    check_footprints(lonlat, _Views())  # type: ignore[arg-type]  # the dart is valid: no error
    bad = quads(SQUARE, SQUARE, [[0, 0], [1, 1], [1, 0], [0, 1]]) * 1e-5 + [148.0, -33.0]
    with pytest.raises(ViewInputError, match=r"img-2\.jpg.*degenerate \(Self-intersection"):
        check_footprints(bad, _Views())  # type: ignore[arg-type]


def test_coverage_repairs_only_what_needs_it() -> None:
    # a bow-tie (two triangles of area 0.25 each) and a unit square far away: 1.5 m² in all
    ne = quads([[0, 0], [1, 1], [1, 0], [0, 1]], [[10, 10], [11, 10], [11, 11], [10, 11]])
    assert coverage(ne).area == pytest.approx(1.5, abs=1e-12)
    # overlapping squares: the union's area in closed form (two unit squares sharing a 0.5 × 1 strip)
    two = quads(SQUARE, [[0.5, 0], [1.5, 0], [1.5, 1], [0.5, 1]])
    assert coverage(two).area == pytest.approx(1.5, abs=1e-12)
