"""Micro-benchmark: numba convex clipper (pair_iou) vs vectorised shapely IoU (pair_iou_shapely).

Realistic candidate pairs: two visits of ~1.6 × 1.2 m footprints (random heading, small
perspective distortion) packed densely over a 35 × 35 m site at lon 148.34, lat -41.25, metres
turned into degrees with a local scale; candidates from ``STRtree.query(predicate="intersects")``
(the in-memory analogue of the linking step's ``ST_Intersects`` join), trimmed to ``--pairs``.
Both methods run in the same process on the same pairs; the kernel's first call (numba compile,
or load from the on-disk cache) is timed separately.

    .venv/bin/python bench/bench_iou_kernel.py [--pairs 200000] [--repeat 5] [--seed 0]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import shapely

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from service.geometry.polygon_iou import fallback_mask, pair_iou, pair_iou_shapely

LON0, LAT0 = 148.34, -41.25
SITE_M = 35.0
WIDTH_M, HEIGHT_M = 1.6, 1.2
M_PER_DEG_LAT = 111_132.954 - 559.822 * math.cos(2 * math.radians(LAT0))
M_PER_DEG_LON = 111_412.84 * math.cos(math.radians(LAT0))


def footprints(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 4, 2) lon/lat corners: 1.6 × 1.2 m rectangles, random heading, perspective jitter."""
    centre = rng.uniform(0.0, SITE_M, (n, 2))
    half = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64) * 0.5
    scale = 1.0 + rng.normal(0.0, 0.05, (n, 1, 1))  # altitude variation
    local = half[None] * np.array([WIDTH_M, HEIGHT_M]) * scale
    local = local * (1.0 + rng.normal(0.0, 0.04, (n, 4, 1)))  # per-corner range: keystone-like distortion
    heading = rng.uniform(0.0, 2 * np.pi, n)
    c, s = np.cos(heading)[:, None], np.sin(heading)[:, None]
    east = c * local[..., 0] - s * local[..., 1] + centre[:, None, 0]
    north = s * local[..., 0] + c * local[..., 1] + centre[:, None, 1]
    return np.stack([LON0 + east / M_PER_DEG_LON, LAT0 + north / M_PER_DEG_LAT], axis=-1)


def candidate_pairs(corners_a: np.ndarray, corners_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(ia, ib) of every intersecting pair, via an STRtree over B."""
    tree = shapely.STRtree(shapely.polygons(corners_b))
    ia, ib = tree.query(shapely.polygons(corners_a), predicate="intersects")
    return ia.astype(np.int64), ib.astype(np.int64)


def best_of(fn: Callable[[], np.ndarray], repeat: int) -> tuple[float, np.ndarray]:
    best, out = math.inf, np.empty(0)
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=200_000, help="candidate pairs to time (default 200000)")
    parser.add_argument("--repeat", type=int, default=5, help="timed runs per method; best is reported")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)

    # Candidate pairs grow with n²/site area: ~0.8 pairs per view pair overlap at this density.
    n = max(16, int(math.sqrt(args.pairs * SITE_M**2 / 7.0)))
    t0 = time.perf_counter()
    corners_q, corners_d = footprints(rng, n), footprints(rng, n)
    ia, ib = candidate_pairs(corners_q, corners_d)
    while ia.size < args.pairs:  # density estimate too low: add views
        n = int(n * 1.2)
        corners_q, corners_d = footprints(rng, n), footprints(rng, n)
        ia, ib = candidate_pairs(corners_q, corners_d)
    keep = np.sort(rng.choice(ia.size, args.pairs, replace=False))
    ia, ib = ia[keep], ib[keep]
    t_setup = time.perf_counter() - t0

    t0 = time.perf_counter()
    pair_iou(corners_q[:1], corners_d[:1], ia[:0] + 0, ib[:0] + 0)  # empty input does not reach the kernel
    pair_iou(corners_q, corners_d, ia[:1], ib[:1])
    t_first = time.perf_counter() - t0

    t_shapely, ref = best_of(lambda: pair_iou_shapely(corners_q, corners_d, ia, ib), args.repeat)
    t_kernel, got = best_of(lambda: pair_iou(corners_q, corners_d, ia, ib), args.repeat)
    t_exact, exact = best_of(lambda: pair_iou(corners_q, corners_d, ia, ib, geos_rounding=False), args.repeat)
    n_fallback = int(fallback_mask(corners_q, corners_d, ia, ib).sum())
    diff = np.abs(got - ref)
    diff_exact = np.abs(exact - ref)

    print(
        f"site {SITE_M:.0f} x {SITE_M:.0f} m, {n} + {n} footprints {WIDTH_M} x {HEIGHT_M} m, "
        f"{ia.size} candidate pairs (setup {t_setup:.2f} s), best of {args.repeat}"
    )
    print(f"links with IoU > 0.07: {int((ref > 0.07).sum())}, pairs sent to GEOS fallback: {n_fallback}")
    print(f"kernel first call (compile or cache load): {t_first:.3f} s")
    print(
        f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs (timings are noisy on a busy machine)"
    )
    print()
    print(f"{'method':<38} {'time [ms]':>10} {'ns/pair':>9} {'speed-up':>9} {'max |d IoU| vs shapely':>23}")
    rows = [
        ("shapely intersection+area (baseline)", t_shapely, 0.0),
        ("pair_iou (numba, GEOS rounding)", t_kernel, float(diff.max())),
        ("pair_iou (numba, geos_rounding=False)", t_exact, float(diff_exact.max())),
    ]
    for name, t, d in rows:
        print(f"{name:<38} {t * 1e3:>10.1f} {t / ia.size * 1e9:>9.0f} {t_shapely / t:>8.1f}x {d:>23.2e}")


if __name__ == "__main__":
    main()
