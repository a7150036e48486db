"""The order of links and the count of valid queries, against the plain numpy they replace.

``links_above`` sorts by one stable key instead of ``np.lexsort``, ``candidate_pairs`` returns its
pairs ordered by the first visit's rows, and ``distinct_count`` marks values instead of sorting
them (issue 14, CPU of the linking job). Each must give exactly what the plain form gives.
"""

from __future__ import annotations

import numpy as np
import pytest

from service.geometry.linking import candidate_pairs, links_above
from service.geometry.pair_statistics import distinct_count, link_summary
from service.geometry.polygon_iou import pair_iou

QUAD = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64) * 1e-5


def quads(rng: np.random.Generator, n: int) -> np.ndarray:
    centre = np.array([148.34, -41.25]) + rng.uniform(0, 3e-4, (n, 1, 2))
    return centre + QUAD * rng.uniform(0.5, 2.0, (n, 1, 1))


def test_candidate_pairs_are_every_box_overlap_ordered_by_the_first_rows() -> None:
    rng = np.random.default_rng(5)
    a, b = quads(rng, 300), quads(rng, 200)
    ia, ib = candidate_pairs(a, b)
    assert np.all(np.diff(ia) >= 0)
    lo_a, hi_a, lo_b, hi_b = a.min(1), a.max(1), b.min(1), b.max(1)
    overlap = np.all((lo_a[:, None] <= hi_b[None]) & (lo_b[None] <= hi_a[:, None]), axis=2)
    want = set(zip(*np.nonzero(overlap), strict=True))
    assert len(want) > 300
    assert set(zip(ia.tolist(), ib.tolist(), strict=True)) == want
    assert len(ia) == len(want)


def test_links_are_in_lexsort_order_whatever_order_the_candidates_come_in() -> None:
    rng = np.random.default_rng(6)
    a, b = quads(rng, 300), quads(rng, 200)
    ia, ib = candidate_pairs(a, b)
    shuffled = rng.permutation(len(ia))
    ne_a = (rng.normal(size=300), rng.normal(size=300))
    ne_b = (rng.normal(size=200), rng.normal(size=200))
    for order in (np.arange(len(ia)), shuffled, shuffled[::-1]):
        links = links_above(a, b, ne_a, ne_b, ia[order], ib[order], 0.05)
        assert len(links) > 100
        # the reference: keep, then np.lexsort((ib, ia)), as before
        iou = pair_iou(a, b, ia[order], ib[order])
        keep = iou > 0.05
        ka, kb, kiou = ia[order][keep], ib[order][keep], iou[keep]
        ref = np.lexsort((kb, ka))
        assert np.array_equal(links.ia, ka[ref])
        assert np.array_equal(links.ib, kb[ref])
        assert np.array_equal(links.iou, kiou[ref])
        dist = np.hypot(ne_a[0][ka[ref]] - ne_b[0][kb[ref]], ne_a[1][ka[ref]] - ne_b[1][kb[ref]])
        assert np.array_equal(links.distance_m, dist)


@pytest.mark.parametrize(
    "values",
    [
        np.array([], dtype=np.int64),
        np.array([7]),
        np.array([3, 3, 3]),
        np.array([0, 5, 2, 5, 0, 9]),  # row indices, unsorted
        np.array([-4, -4, 2, 1]),
        np.array([10**12, 10**12 + 5, 3]),  # view ids: far apart, counted by np.unique
        np.random.default_rng(7).integers(0, 2000, 5000),
        np.random.default_rng(8).integers(0, 10**9, 5000),
    ],
)
def test_distinct_count_is_the_number_of_unique_values(values: np.ndarray) -> None:
    assert distinct_count(values) == len(np.unique(values))


def test_link_summary_counts_valid_queries_and_the_95th_percentile() -> None:
    # 5 links of 3 queries; p95 of [1, 2, 3, 4, 10] by linear interpolation = 4 + 0.8 × 6 = 8.8
    s = link_summary(np.array([4, 1, 4, 9, 1]), np.array([1.0, 2.0, 3.0, 4.0, 10.0]))
    assert (s.links, s.valid_queries) == (5, 3)
    assert s.p95_m == pytest.approx(8.8)
