"""Tests for service.evaluation.location_truth (location-based ground truth)."""

from __future__ import annotations

import numpy as np
import pytest

from service.evaluation.location_truth import distance_threshold, horizontal_distances, location_links


def _brute_force(q: np.ndarray, d: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    out_q, out_d, out_dist = [], [], []
    for i in range(q.shape[0]):
        for j in range(d.shape[0]):
            dist = np.hypot(q[i, 0] - d[j, 0], q[i, 1] - d[j, 1])
            if dist <= r:
                out_q.append(i)
                out_d.append(j)
                out_dist.append(dist)
    return np.array(out_q, dtype=np.int64), np.array(out_d, dtype=np.int64), np.array(out_dist)


def test_horizontal_distances_hand_worked() -> None:
    q = np.array([[0.0, 0.0], [10.0, 10.0]])
    d = np.array([[3.0, 4.0], [10.0, 11.5], [0.0, 0.0]])
    dist = horizontal_distances(q, d, np.array([0, 1, 0, 1]), np.array([0, 1, 2, 2]))
    np.testing.assert_allclose(dist, [5.0, 1.5, 0.0, np.hypot(10, 10)])


def test_distance_threshold_linear_interpolation() -> None:
    # Sorted [1, 2, 3, 4, 5]; position (5 - 1) · 0.95 = 3.8 → 4 + 0.8 · (5 - 4) = 4.8
    assert distance_threshold(np.array([5.0, 1.0, 3.0, 2.0, 4.0])) == pytest.approx(4.8)
    assert distance_threshold(np.array([5.0, 1.0, 3.0, 2.0, 4.0]), 50.0) == pytest.approx(3.0)
    assert distance_threshold(np.array([2.5])) == pytest.approx(2.5)
    # Ten values 0..9 → position 9 · 0.95 = 8.55 → 8.55
    assert distance_threshold(np.arange(10.0)) == pytest.approx(8.55)


@pytest.mark.parametrize(
    ("distances", "percentile"),
    [(np.array([]), 95.0), (np.array([1.0, np.nan]), 95.0), (np.array([1.0]), 101.0), (np.array([-1.0]), 95)],
)
def test_distance_threshold_validation(distances: np.ndarray, percentile: float) -> None:
    with pytest.raises(ValueError):
        distance_threshold(distances, percentile)


def test_location_links_hand_worked_with_exact_boundary() -> None:
    q = np.array([[0.0, 0.0], [100.0, 0.0]])
    d = np.array([[3.0, 4.0], [0.0, 5.0], [0.0, 5.000001], [1.0, 1.0], [100.0, 0.0]])
    lq, ld, dist = location_links(q, d, 5.0)
    # (0,0): 5 exactly (kept), (0,1): 5 exactly (kept), (0,2): > 5 (dropped), (0,3): √2, (1,4): 0
    np.testing.assert_array_equal(lq, [0, 0, 0, 1])
    np.testing.assert_array_equal(ld, [0, 1, 3, 4])
    np.testing.assert_allclose(dist, [5.0, 5.0, np.sqrt(2.0), 0.0])


def test_location_links_zero_radius_keeps_coincident_points() -> None:
    q = np.array([[1.0, 2.0], [0.0, 0.0]])
    d = np.array([[1.0, 2.0], [1.0, 2.0 + 1e-9]])
    lq, ld, dist = location_links(q, d, 0.0)
    np.testing.assert_array_equal(lq, [0])
    np.testing.assert_array_equal(ld, [0])
    np.testing.assert_array_equal(dist, [0.0])


@pytest.mark.parametrize("seed", range(25))
def test_location_links_equal_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    nq, nd = int(rng.integers(1, 60)), int(rng.integers(1, 60))
    if seed % 2:
        # Integer grid: many pairs exactly at the threshold (Pythagorean distances such as 5).
        q = rng.integers(0, 12, size=(nq, 2)).astype(np.float64)
        d = rng.integers(0, 12, size=(nd, 2)).astype(np.float64)
        r = float(rng.choice([0.0, 1.0, 2.0, 5.0, np.sqrt(2.0), 10.0]))
    else:
        q = rng.uniform(-20, 20, size=(nq, 2)) + 1e5  # large offsets like projected coordinates
        d = rng.uniform(-20, 20, size=(nd, 2)) + 1e5
        # Threshold equal to an actual pair distance, computed with the canonical formula.
        i, j = int(rng.integers(nq)), int(rng.integers(nd))
        r = float(np.hypot(q[i, 0] - d[j, 0], q[i, 1] - d[j, 1]))
    lq, ld, dist = location_links(q, d, r)
    bq, bd, bdist = _brute_force(q, d, r)
    np.testing.assert_array_equal(lq, bq)
    np.testing.assert_array_equal(ld, bd)
    np.testing.assert_array_equal(dist, bdist)
    if seed % 2 == 0:
        assert np.any((lq == i) & (ld == j)), "the pair defining the threshold must be included"
    np.testing.assert_array_equal(horizontal_distances(q, d, lq, ld), dist)


def test_location_links_empty_inputs() -> None:
    lq, ld, dist = location_links(np.zeros((0, 2)), np.zeros((3, 2)), 1.0)
    assert lq.size == ld.size == dist.size == 0
    assert lq.dtype == np.int64
    lq, ld, dist = location_links(np.zeros((2, 2)), np.full((3, 2), 100.0), 1.0)
    assert lq.size == 0


@pytest.mark.parametrize(
    "call",
    [
        lambda: location_links(np.zeros((2, 3)), np.zeros((2, 2)), 1.0),
        lambda: location_links(np.zeros((2, 2)), np.zeros((2, 2)), -1.0),
        lambda: location_links(np.zeros((2, 2)), np.zeros((2, 2)), float("nan")),
        lambda: location_links(np.array([[0.0, np.inf]]), np.zeros((2, 2)), 1.0),
        lambda: horizontal_distances(np.zeros((2, 2)), np.zeros((2, 2)), np.array([0, 2]), np.array([0, 1])),
        lambda: horizontal_distances(np.zeros((2, 2)), np.zeros((2, 2)), np.array([0]), np.array([0, 1])),
        lambda: horizontal_distances(np.zeros((2, 2)), np.zeros((2, 2)), np.array([0.0]), np.array([0])),
    ],
)
def test_validation(call) -> None:
    with pytest.raises(ValueError):
        call()
