"""Fuzz the coverage union (service/geometry/quad_union.py) against GEOS' union (`make fuzz`; a short
pass with a fixed seed runs in `make test`).

Sets of 2–300 strictly convex quads in ten kinds meant to break it: integer and half-integer
grids (exact shared edges and corners), random rotated rectangles, exact repeats, survey tracks,
axis-aligned rectangles, tilings, copies nudged by 1e-15–1e-9 m (crossing within rounding),
diamonds touching grid cells' edges at one point (T-junctions) and sets at UTM-size offsets. Each set's union must be valid and agree with ``shapely.union_all`` to
a symmetric difference of 1e-9 of its area; declining (``None``, the caller then uses GEOS) is
allowed and counted. A wrong set (or one that raises) is saved as ``.npy`` under ``--out`` and the run fails.

    .venv/bin/python scripts/fuzz_quad_union.py [--sets 9000] [--seed N]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import shapely

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from service.geometry.quad_union import union_of_convex_quads

TOLERANCE = 1e-9  # symmetric difference / union area


def rectangle(cx: float, cy: float, w: float, h: float, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2 @ np.array([[c, s], [-s, c]]) + [cx, cy]


def random_rectangles(
    rng: np.random.Generator, n: int, spread: float, angle: bool = True
) -> list[np.ndarray]:
    return [
        rectangle(
            *rng.uniform(0, spread, 2), *rng.uniform(0.3, 4, 2), rng.uniform(0, np.pi) if angle else 0.0
        )
        for _ in range(n)
    ]


def grid_boxes(rng: np.random.Generator, n: int, unit: float) -> list[np.ndarray]:
    boxes = rng.integers(0, 12, (n, 4)) + np.array([0, 0, 1, 1])
    return [np.array([[x, y], [x + w, y], [x + w, y + h], [x, y + h]], float) * unit for x, y, w, h in boxes]


def repeats(rng: np.random.Generator, n: int, nudge: bool) -> list[np.ndarray]:
    base = random_rectangles(rng, max(2, n // 5), 8.0)
    picks = [base[i] for i in rng.integers(0, len(base), n)]
    if not nudge:
        return picks
    return [q + rng.choice([0.0, 1e-15, -1e-15, 1e-13, 1e-9]) * rng.standard_normal((4, 2)) for q in picks]


def track(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    heading, step = rng.uniform(0, np.pi), rng.uniform(0.02, 0.5)
    return [
        rectangle(
            s * np.cos(heading),
            s * np.sin(heading) + rng.normal(0, 0.05),
            2.4 * rng.uniform(0.9, 1.1),
            1.8,
            heading + rng.normal(0, 0.03),
        )
        for s in np.arange(n) * step
    ]


def tiling(rng: np.random.Generator, _n: int) -> list[np.ndarray]:
    side = float(rng.choice([1.0, 0.1, 0.3, 2.5]))
    nx, ny = rng.integers(1, 15, 2)
    return [
        np.array([[x, y], [x + 1, y], [x + 1, y + 1], [x, y + 1]], float) * side
        for x in range(nx)
        for y in range(ny)
    ]


def touching_diamonds(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """Unit cells of a grid and diamonds inscribed in other cells: corners touching edges from
    outside at their midpoints (T-junctions), exactly."""
    cells = rng.integers(0, 8, (n, 2)).astype(float)
    diamond = rng.random(n) < 0.4
    return [
        np.array([[x + 0.5, y], [x + 1, y + 0.5], [x + 0.5, y + 1], [x, y + 0.5]])
        if d
        else np.array([[x, y], [x + 1, y], [x + 1, y + 1], [x, y + 1]])
        for (x, y), d in zip(cells, diamond, strict=True)
    ]


KINDS: dict[str, Callable[[np.random.Generator, int], list[np.ndarray]]] = {
    "integer grid": lambda rng, n: grid_boxes(rng, n, 1.0),
    "half grid": lambda rng, n: grid_boxes(rng, n, 0.5),
    "random": lambda rng, n: random_rectangles(rng, n, 20.0),
    "exact repeats": lambda rng, n: repeats(rng, n, nudge=False),
    "track": track,
    "axis-aligned": lambda rng, n: random_rectangles(rng, n, 15.0, angle=False),
    "tiling": tiling,
    "nudged copies": lambda rng, n: repeats(rng, n, nudge=True),
    "T-junctions": touching_diamonds,
    "UTM offsets": lambda rng, n: [q + np.array([5e5, 5.2e6]) for q in random_rectangles(rng, n, 40.0)],
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sets", type=int, default=9000, help="sets to try, spread evenly over the kinds")
    ap.add_argument("--seed", type=int, default=None, help="the generator's seed (default: a new one)")
    ap.add_argument(
        "--out",
        type=Path,
        default=Path(tempfile.gettempdir()) / "fuzz-quad-union",
        help="where wrong sets are saved",
    )
    args = ap.parse_args()
    seed = int(np.random.SeedSequence().entropy % 2**32) if args.seed is None else args.seed
    rng = np.random.default_rng(seed)
    names = list(KINDS)
    tried = dict.fromkeys(names, 0)
    declined = dict.fromkeys(names, 0)
    worst = dict.fromkeys(names, 0.0)
    wrong = 0
    t0 = time.perf_counter()
    for i in range(args.sets):
        kind = names[i % len(names)]
        corners = np.stack(KINDS[kind](rng, int(rng.integers(2, 300))))
        tried[kind] += 1
        try:
            ours = union_of_convex_quads(corners)
        except Exception as exc:  # an exception is as wrong as a wrong union
            wrong += 1
            args.out.mkdir(parents=True, exist_ok=True)
            path = args.out / f"seed{seed}-set{i}.npy"
            np.save(path, corners)
            print(f"WRONG: {kind} set {i} raised {type(exc).__name__}: {exc}; saved {path}")
            continue
        if ours is None:
            declined[kind] += 1
            continue
        ref = shapely.union_all(shapely.polygons(corners))
        err = shapely.symmetric_difference(ours, ref).area / max(ref.area, 1e-300)
        worst[kind] = max(worst[kind], err)
        if err > TOLERANCE or not ours.is_valid:
            wrong += 1
            args.out.mkdir(parents=True, exist_ok=True)
            path = args.out / f"seed{seed}-set{i}.npy"
            np.save(path, corners)
            print(
                f"WRONG: {kind} set {i}: |ours Δ GEOS| / area {err:.2e}, valid {ours.is_valid}; saved {path}"
            )
    print(f"quad_union fuzz, seed {seed}: {args.sets} sets in {time.perf_counter() - t0:.1f} s")
    print(f"{'kind':14s} {'sets':>5s} {'declined':>8s} {'worst |Δ|/area':>15s}")
    for kind in names:
        print(f"{kind:14s} {tried[kind]:5d} {declined[kind]:8d} {worst[kind]:15.1e}")
    print(f"{wrong} wrong" + (" (saved under " + str(args.out) + ")" if wrong else ""))
    return 1 if wrong else 0


if __name__ == "__main__":
    raise SystemExit(main())
