"""OGC API queries on a million footprints: pages, counts, bbox selections and vector tiles.

A synthetic database (SQL ``generate_series``, no pipeline): ``--sites`` sites × 2 visits ×
``--views`` views, each view a camera position with a 2.5 m square footprint, and links between
neighbouring views of the two visits. Timed: the OGC API's SQL (``service.db.ogc``) for the
requests a GIS client sends. The baseline is what a server that counts exactly does
(``SELECT count(*)`` over the same selection, as tipg does for ``numberMatched``), on the same data.

    .venv/bin/python bench/bench_ogc.py [--sites 20] [--views 25000]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from sqlalchemy import text

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import Row, engine, fresh_database, machine, print_rows
from service.db import ogc as db

FILL = """
INSERT INTO sites (id, name, origin_lat, origin_lon)
  SELECT s, 'bench-' || s, -40 + s * 0.1, 145.0 FROM generate_series(1, :sites) s;
INSERT INTO visits (id, site_id, name, date, camera_width, camera_height, fx, fy, cx, cy, r_vc, t_vc)
  SELECT (s - 1) * 2 + v, s, 'bench-' || s || '-' || v, date '2010-01-01' + (v * 1000),
         1360, 1024, 1675, 1675, 680, 512, ARRAY[0,-1,0,1,0,0,0,0,1]::float8[], ARRAY[0,0,0]::float8[]
  FROM generate_series(1, :sites) s, generate_series(1, 2) v;
INSERT INTO views (site_id, visit_id, image, timestamp, lat, lon, depth, roll, pitch, heading, altitude, north, east)
  SELECT vi.site_id, vi.id, 'img-' || vi.id || '-' || i,
         extract(epoch FROM vi.date::timestamp) + i * 0.5,
         -40 + vi.site_id * 0.1 + ((i % 200) * 0.2 - 20) / 111000.0 + (vi.id % 2) * 0.3 / 111000.0,
         145.0 + ((i / 200) * 0.2 - (:views / 200) * 0.1) / 85000.0,
         30, 0, 0, 0, 2.0, (i % 200) * 0.2 - 20, (i / 200) * 0.2 - (:views / 200) * 0.1
  FROM visits vi, generate_series(0, :views - 1) i ORDER BY vi.id, i;
INSERT INTO footprints (site_id, view_id, visit_id, geom, area_m2, width_m, range_source)
  SELECT site_id, id, visit_id,
         ST_MakeEnvelope(lon - 1.25 / 85000.0, lat - 1.25 / 111000.0, lon + 1.25 / 85000.0, lat + 1.25 / 111000.0, 4326),
         6.25, 2.5, 'altitude'
  FROM views;
WITH l AS (
  SELECT a.site_id, a.visit_id AS visit_a, a.visit_id + 1 AS visit_b, a.id AS view_a,
         a.id + :views + d AS view_b, 0.3::float8 AS iou, 0.3::float8 AS distance_m
  FROM views a, generate_series(0, 1) d
  WHERE a.visit_id % 2 = 1 AND a.id + :views + d <= :views * 2 * :sites
), r AS (  -- blocks of 360 links in (view_a, view_b) order, in service/db/link_blocks.py's format
  SELECT l.*, (row_number() OVER (PARTITION BY site_id, visit_a, visit_b ORDER BY view_a, view_b) - 1) / 360 AS blk
  FROM l
)
INSERT INTO link_blocks (site_id, visit_a, visit_b, block, view_a0, view_a1, view_b0, view_b1, n,
                         max_distance_m, views_twkb, iou_distance)
  SELECT site_id, visit_a, visit_b, blk, min(view_a), max(view_a), min(view_b), max(view_b), count(*), max(distance_m),
         ST_AsTWKB(ST_Multi(ST_Collect(ST_MakePoint(view_a, view_b) ORDER BY view_a, view_b)), 0),
         string_agg(float8send(iou) || float8send(distance_m), ''::bytea ORDER BY view_a, view_b)
  FROM r GROUP BY site_id, visit_a, visit_b, blk;
INSERT INTO link_pairs (site_id, visit_a, visit_b, n_links, stored_min_iou)
  SELECT site_id, visit_a, visit_b, count(*), 0.0 FROM links GROUP BY 1, 2, 3;
INSERT INTO visit_coverage (site_id, visit_id, geom, local_wkb, area_m2, footprints)
  SELECT site_id, visit_id, ST_Multi(ST_Envelope(ST_Collect(geom))), '\\x00', 0, count(*) FROM footprints GROUP BY 1, 2;
ANALYZE;
"""


def timed(fn, repeat: int = 3) -> float:  # type: ignore[no-untyped-def]
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sites", type=int, default=20)
    ap.add_argument("--views", type=int, default=25_000, help="views per visit (2 visits per site)")
    args = ap.parse_args()
    n = args.sites * 2 * args.views
    print(f"{machine()}\nOGC API on {n:,} footprints ({args.sites} sites × 2 visits × {args.views:,} views)")
    eng = engine(fresh_database("bench_ogc"))
    t0 = time.perf_counter()
    with eng.begin() as conn:
        for stmt in FILL.split(";\n"):
            if stmt.strip():
                conn.execute(text(stmt), {"sites": args.sites, "views": args.views})
    with eng.connect() as conn:
        counts = {
            t: conn.execute(text(f"SELECT count(*) FROM {t}")).scalar() for t in ("footprints", "links")
        }
    print(f"filled in {time.perf_counter() - t0:.1f} s: {counts}")
    lat = -40 + args.sites * 0.1  # the last site's centre
    site_box = (145.0 - 2 / 85000, lat - 2 / 111000, 145.0 + 2 / 85000, lat + 2 / 111000)  # 4 m × 4 m
    everything = db.FeatureFilter()
    small = db.FeatureFilter(bbox=site_box)
    visit = db.FeatureFilter(equals={"visit_id": 3})
    rows: list[Row] = []
    with eng.connect() as conn:

        def exact(flt: db.FeatureFilter, coll: str = "footprints") -> None:
            db.feature_page(conn, coll, flt, 100, 0)
            db.count_matched(conn, coll, flt, exact_count_limit=10**12)

        cases = [
            ("first page, whole layer", "footprints", everything, 0),
            (f"page at offset {n // 2:,}", "footprints", everything, n // 2),
            (f"one visit ({args.views:,}), first page", "footprints", visit, 0),
            ("bbox 4 m × 4 m", "footprints", small, 0),
            ("cameras, bbox 4 m × 4 m", "cameras", small, 0),
            ("links, bbox 4 m × 4 m", "links", small, 0),
            ("links, first page", "links", everything, 0),
            ("links of one image (a map click)", "links", db.FeatureFilter(equals={"view_id": n - 7}), 0),
        ]
        for name, coll, flt, offset in cases:
            page = db.feature_page(conn, coll, flt, 100, offset)
            t = timed(lambda c=coll, f=flt, o=offset: db.feature_page(conn, c, f, 100, o))
            note = f"numberMatched {page.number_matched:,}{' (estimate)' if page.matched_is_estimate else ''}"
            rows.append(Row(f"{coll}: {name}", t, note))
        base = timed(lambda: exact(everything), repeat=2)
        rows.append(
            Row("baseline: first page + exact count(*)", base, "what an exactly counting server does")
        )
        site = db.FeatureFilter(equals={"site_id": args.sites})
        for z, note in ((16, "a whole 35 m site in one tile"), (20, "a 38 m tile")):
            x = int((145.0 + 180) / 360 * 2**z)
            y = int((1 - math.asinh(math.tan(math.radians(lat))) / math.pi) / 2 * 2**z)
            size = len(db.vector_tile(conn, "footprints", z, x, y, site, 20_000))
            t = timed(lambda z=z, x=x, y=y: db.vector_tile(conn, "footprints", z, x, y, site, 20_000))
            rows.append(Row(f"tile z{z} footprints", t, f"{size / 1e6:.2f} MB, {note}"))
    print_rows("OGC API queries (best of 3)", rows, "footprints: first page, whole layer")


if __name__ == "__main__":
    main()
