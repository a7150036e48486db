"""A visit's coverage (the union of its footprints): ours vs GEOS' cascaded union vs PostGIS, same run.

The visits are the simulated paper dataset's (17 visits, 47,022 views at ``--scale 1``; the
linking job computes each visit's coverage once). Their metric footprints are computed once,
untimed, exactly as the job does. Then, per visit:

- **ours**: ``service.geometry.pair_statistics.coverage``, the edge-piece union of the strictly
  convex footprints (``service/geometry/quad_union.py``) with its GEOS fallback;
- **shapely.union_all**: what the job did before, GEOS' cascaded union of all footprints;
- **PostGIS ST_Union**: ``SELECT ST_Union(geom) FROM t WHERE visit = …`` over a table of the same
  metric polygons (loaded untimed; the result is fetched as WKB).

It reports the time of each over all visits, the ratios, how many visits fell back to GEOS, and
the largest symmetric-difference area between ours and GEOS' union relative to the union's area.

    .venv/bin/python bench/bench_coverage_union.py [--scale 1.0] [--repeat 3] [--no-postgis]
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import psycopg
import shapely

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import Row, fresh_database, machine, print_rows
from service.db.engine import libpq_conninfo
from service.geometry import quad_union
from service.geometry.footprints import footprints_for_views
from service.geometry.pair_statistics import coverage
from service.geometry.quads import strictly_convex
from service.simulation.survey import paper_scale


def visit_corners(scale: float) -> list[tuple[str, np.ndarray]]:
    """(name, (N, 4, 2) east/north corners) of every visit of the simulated paper dataset."""
    out = []
    for site in paper_scale(0, views_scale=scale):
        for visit in site.visits:
            batch = footprints_for_views(visit.views, site.camera, site.extrinsics, site.frame)
            out.append((f"{site.name}/{visit.name}", batch.corners_local[..., [1, 0]]))
    return out


def geos_union(corners: np.ndarray) -> shapely.Geometry:
    """The job's former coverage: GEOS' cascaded union of all footprints (non-convex ones repaired)."""
    polys = shapely.polygons(corners)
    repair = ~strictly_convex(corners)
    if repair.any():
        polys[repair] = shapely.make_valid(polys[repair])
    return shapely.union_all(polys)


def best_of(repeat: int, fn: Callable[[], object]) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def postgis_seconds(visits: list[tuple[str, np.ndarray]], repeat: int) -> float:
    url = fresh_database("bench_coverage_union")
    with psycopg.connect(libpq_conninfo(url), autocommit=True) as conn:
        conn.execute("CREATE TABLE fp (visit int, geom geometry(Polygon))")
        with conn.cursor().copy("COPY fp (visit, geom) FROM STDIN") as copy:
            for i, (_, corners) in enumerate(visits):
                for wkb in shapely.to_wkb(shapely.polygons(corners), hex=True):
                    copy.write_row((i, wkb))
        conn.execute("CREATE INDEX ON fp (visit)")
        conn.execute("VACUUM ANALYZE fp")

        def run() -> None:
            for i in range(len(visits)):
                conn.execute("SELECT ST_AsBinary(ST_Union(geom)) FROM fp WHERE visit = %s", (i,)).fetchone()

        return best_of(repeat, run)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scale", type=float, default=1.0, help="views per visit × this (2 = twice the paper's)")
    ap.add_argument("--repeat", type=int, default=3, help="best of this many runs of each method")
    ap.add_argument("--no-postgis", action="store_true", help="skip the PostGIS ST_Union baseline")
    args = ap.parse_args()

    print(machine())
    t0 = time.perf_counter()
    visits = visit_corners(args.scale)
    n_views = sum(len(c) for _, c in visits)
    print(
        f"{len(visits)} visits, {n_views:,} footprints (simulated and projected in {time.perf_counter() - t0:.1f} s)"
    )
    quad_union.warm_up()

    worst, fell_back, pieces = 0.0, 0, 0
    for _, corners in visits:
        ours, ref = coverage(corners), geos_union(corners)
        worst = max(worst, shapely.symmetric_difference(ours, ref).area / ref.area)
        convex = corners[strictly_convex(corners)]
        fell_back += quad_union.union_of_convex_quads(convex) is None
        pieces += shapely.get_num_coordinates(ours)

    rows = [
        Row("ours (edge pieces)", best_of(args.repeat, lambda: [coverage(c) for _, c in visits])),
        Row("shapely.union_all", best_of(args.repeat, lambda: [geos_union(c) for _, c in visits])),
    ]
    if not args.no_postgis:
        rows.append(Row("PostGIS ST_Union", postgis_seconds(visits, args.repeat), "incl. WKB of the result"))
    rows[0].note = f"{fell_back} of {len(visits)} visits fell back to GEOS"
    print_rows(
        f"Coverage of {len(visits)} visits, {n_views:,} footprints (best of {args.repeat})",
        rows,
        "ours (edge pieces)",
    )
    print(
        f"\nper footprint: ours {rows[0].seconds / n_views * 1e6:.1f} µs, GEOS {rows[1].seconds / n_views * 1e6:.1f} µs"
    )
    print(f"largest |ours Δ GEOS| / area over visits: {worst:.1e}; {pieces:,} vertices in all unions")


if __name__ == "__main__":
    main()
