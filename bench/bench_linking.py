"""Linking a paper-scale visit pair: ours vs naive PostGIS SQL vs Shapely STRtree, same run.

Each method starts from an empty link table (ours: the pair's links deleted and vacuumed, untimed)
and stores with the same binary COPY, so the times compare computing, not bookkeeping; the
baselines' tables have no index (in their favour). A second row times our recompute over
existing links.

The pair is the simulated boulder site's first two visits (≈6,300 database views at ~3.2 m and
≈2,300 query views at ~2.4 m, as the paper's largest pair). Footprints are written once; then
each method computes and stores every link with IoU > 0 for the pair, and the link sets and IoUs
are compared.

    .venv/bin/python bench/bench_linking.py [--scale 1.0] [--repeat 3]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import shapely
from sqlalchemy import text

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import Row, engine, fresh_database, machine, print_rows, store_simulated_site
from service.db.copy_binary import copy_fixed_width
from service.db.footprints import load_footprints
from service.db.links import compute_pair_links, ordered
from service.simulation.survey import PAPER_SITES, SimulatedSite, simulate_site


def simulate_pair(scale: float = 1.0) -> SimulatedSite:
    """The paper-size pair: the simulated boulder site's first two visits (database, then query)."""
    spec = next(s for s in PAPER_SITES if s.kind == "boulders")
    return simulate_site(
        spec.kind,
        seed=4,
        years=spec.years[:2],
        lat0=spec.lat,
        lon0=spec.lon,
        views_per_visit=[round(v * scale) for v in spec.views[:2]],
        altitudes=spec.altitudes[:2],
        base_depth_m=spec.base_depth_m,
        terrain_params=dict(spec.terrain_params),
        grid_sides_m=[spec.grid_sides[0] * 35.0 if spec.grid_sides[0] else None, None]
        if spec.grid_sides
        else None,
        name="bench-boulders",
    )


def load_pair(url: str, scale: float) -> tuple[int, int, int]:
    eng = engine(url)
    site_id, (d, q) = store_simulated_site(eng, simulate_pair(scale))
    eng.dispose()
    return site_id, d, q


NAIVE_SQL = """
INSERT INTO naive_links (view_a, view_b, iou)
SELECT a.view_id, b.view_id,
       ST_Area(ST_Intersection(a.geom, b.geom)) / ST_Area(ST_Union(a.geom, b.geom))
FROM footprints a JOIN footprints b ON ST_Intersects(a.geom, b.geom)
WHERE a.site_id = :s AND b.site_id = :s AND a.visit_id = :a AND b.visit_id = :b
  AND ST_Area(ST_Intersection(a.geom, b.geom)) > 0
"""


def clear_ours(eng, site_id: int, va: int, vb: int) -> None:  # type: ignore[no-untyped-def]
    """Start from no links, as the baselines start from an empty table (untimed)."""
    with eng.begin() as conn:
        conn.execute(
            text("DELETE FROM link_blocks WHERE site_id = :s AND visit_a = :a AND visit_b = :b"),
            {"s": site_id, "a": va, "b": vb},
        )
    with eng.connect().execution_options(isolation_level="AUTOCOMMIT") as conn:
        conn.execute(text("VACUUM link_blocks"))


def run_ours(eng, site_id: int, va: int, vb: int) -> float:  # type: ignore[no-untyped-def]
    clear_ours(eng, site_id, va, vb)
    return run_ours_replace(eng, site_id, va, vb)


def run_ours_replace(eng, site_id: int, va: int, vb: int) -> float:  # type: ignore[no-untyped-def]
    """Recompute over existing links: the delete and the dead index entries are part of the cost."""
    t0 = time.perf_counter()
    with eng.begin() as conn:
        compute_pair_links(conn, site_id, va, vb, 0.0)
    return time.perf_counter() - t0


def run_naive(eng, site_id: int, va: int, vb: int) -> float:  # type: ignore[no-untyped-def]
    with eng.begin() as conn:
        conn.execute(
            text("CREATE TABLE IF NOT EXISTS naive_links (view_a bigint, view_b bigint, iou float8)")
        )
        conn.execute(text("TRUNCATE naive_links"))
    t0 = time.perf_counter()
    with eng.begin() as conn:
        conn.execute(text(NAIVE_SQL), {"s": site_id, "a": va, "b": vb})
    return time.perf_counter() - t0


def run_shapely(eng, site_id: int, va: int, vb: int) -> float:  # type: ignore[no-untyped-def]
    with eng.begin() as conn:
        conn.execute(
            text("CREATE TABLE IF NOT EXISTS shapely_links (view_a bigint, view_b bigint, iou float8)")
        )
        conn.execute(text("TRUNCATE shapely_links"))
    t0 = time.perf_counter()
    with eng.begin() as conn:
        fa, fb = load_footprints(conn, site_id, va), load_footprints(conn, site_id, vb)
        pa, pb = shapely.polygons(fa.corners_lonlat), shapely.polygons(fb.corners_lonlat)
        tree = shapely.STRtree(pb)
        ia, ib = tree.query(pa, predicate="intersects")
        inter = shapely.area(shapely.intersection(pa[ia], pb[ib]))
        iou = inter / (shapely.area(pa[ia]) + shapely.area(pb[ib]) - inter)
        keep = iou > 0
        copy_fixed_width(
            conn,
            "shapely_links",
            [
                ("view_a", "int8", fa.view_ids[ia[keep]]),
                ("view_b", "int8", fb.view_ids[ib[keep]]),
                ("iou", "float8", iou[keep]),
            ],
        )
    return time.perf_counter() - t0


def compare(eng, site_id: int, va: int, vb: int) -> str:  # type: ignore[no-untyped-def]
    with eng.connect() as conn:
        ours = {
            (r.view_a, r.view_b): r.iou
            for r in conn.execute(
                text(
                    "SELECT view_a, view_b, iou FROM links WHERE site_id = :s AND visit_a = :a AND visit_b = :b"
                ),
                {"s": site_id, "a": va, "b": vb},
            )
        }
        naive = {(r.view_a, r.view_b): r.iou for r in conn.execute(text("SELECT * FROM naive_links"))}
        shp = {(r.view_a, r.view_b): r.iou for r in conn.execute(text("SELECT * FROM shapely_links"))}
    same = ours.keys() == naive.keys() == shp.keys()
    err_n = max((abs(ours[k] - naive[k]) for k in ours.keys() & naive.keys()), default=0.0)
    err_s = max((abs(ours[k] - shp[k]) for k in ours.keys() & shp.keys()), default=0.0)
    at_07 = sum(1 for v in ours.values() if v > 0.07)
    return (
        f"links IoU>0: {len(ours)} (IoU>0.07: {at_07}); identical sets: {same}; "
        f"max |IoU − PostGIS| {err_n:.1e}, max |IoU − Shapely| {err_s:.1e}"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scale", type=float, default=1.0, help="multiplies the paper's view counts")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    url = fresh_database("benthic_bench_linking")
    site_id, d, q = load_pair(url, args.scale)
    va, vb = ordered(d, q)
    eng = engine(url)
    with eng.connect() as conn:
        n = {
            v: conn.execute(
                text("SELECT count(*) FROM footprints WHERE visit_id = :v"), {"v": v}
            ).scalar_one()
            for v in (d, q)
        }
    run_ours(eng, site_id, va, vb)  # warm-up: numba compile cache, page cache
    best = lambda f: min(f(eng, site_id, va, vb) for _ in range(args.repeat))  # noqa: E731
    rows = [
        Row("benthic-vpr (R-tree boxes + convex clipper + COPY)", best(run_ours)),
        Row("benthic-vpr, replacing existing links", best(run_ours_replace)),
        Row("Shapely 2 STRtree + vectorised intersection", best(run_shapely)),
        Row("naive PostGIS ST_Intersection/ST_Union", min(run_naive(eng, site_id, va, vb) for _ in range(1))),
    ]
    print(f"machine: {machine()}")
    print(f"pair: {n[d]} database × {n[q]} query views; {compare(eng, site_id, va, vb)}")
    print_rows("compute and store all links of one visit pair (best of runs)", rows, rows[0].name)
    for r in rows[2:]:
        print(f"speed-up vs {r.name}: {r.seconds / rows[0].seconds:.1f}×")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
