"""Writing a visit's views and footprints: the tables of migrations 0017-0018 (no foreign key from
``footprints`` to ``views`` nor from ``views`` to ``visits``) against the same tables with the
keys of migrations 0001-0016, alternating in one run.

A foreign key makes PostgreSQL run an after-row trigger per written row (a lookup of the
referenced row and a ``FOR KEY SHARE`` lock of it). One simulated site's visits are stored once,
untimed. Each round then rewrites every visit, once with both keys present (added ``NOT VALID``:
rows already there are not re-checked, every new row is) and once without, in alternating order:
per visit, its footprints and views are deleted (untimed) and its views upserted as a request does
(``upsert_views``, timed) in one committed transaction, then its footprints written as the linking
job does (``replace_footprints``, timed) in another, after the views' commit as in the service
(a key check of rows the same transaction wrote is cheaper: one run that wrote both in one
transaction saw no cost of the footprints' key); an untimed VACUUM follows, so both modes see the
same tables.
It prints the median time of each write per row, and the ratios.

    .venv/bin/python bench/bench_write_keys.py [--views 5000] [--visits 4] [--rounds 7]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import psycopg
from sqlalchemy import create_engine, text

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import Row, fresh_database, machine, print_rows, store_simulated_site
from service.db.engine import libpq_conninfo
from service.db.footprints import replace_footprints
from service.db.sites import site_frame
from service.db.views import load_views, upsert_views
from service.geometry.footprints import footprints_for_views
from service.simulation.survey import simulate_site
from service.simulation.terrain import SITE_KINDS

KEYS = {  # name → (table, definition), as migrations 0001-0016 made them
    "footprints_site_id_view_id_fkey": (
        "footprints",
        "FOREIGN KEY (site_id, view_id) REFERENCES views (site_id, id) ON DELETE CASCADE",
    ),
    "views_site_id_visit_id_fkey": (
        "views",
        "FOREIGN KEY (site_id, visit_id) REFERENCES visits (site_id, id) ON DELETE CASCADE",
    ),
}
WITHOUT, WITH = "without the keys (0018)", "with the keys (0001-0016)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--views", type=int, default=5000, help="views per visit")
    ap.add_argument("--visits", type=int, default=4)
    ap.add_argument("--rounds", type=int, default=7)
    args = ap.parse_args()
    print(f"machine: {machine()}")
    sim = simulate_site(
        SITE_KINDS[0],
        seed=7,
        n_visits=args.visits,
        views_per_visit=args.views,
        lat0=-33.0,
        lon0=151.3,
        name="write-keys",
    )
    url = fresh_database("bench_write_keys")
    eng = create_engine(url)
    site_id, visit_ids = store_simulated_site(eng, sim)
    with eng.connect() as conn:
        frame = site_frame(conn, site_id)
    assert frame is not None
    admin = psycopg.connect(libpq_conninfo(url), autocommit=True)
    n = args.visits * args.views
    times: dict[tuple[str, str], list[float]] = {}
    for r in range(args.rounds):
        for keyed in [False, True] if r % 2 == 0 else [True, False]:
            if keyed:
                for name, (table, definition) in KEYS.items():
                    admin.execute(f"ALTER TABLE {table} ADD CONSTRAINT {name} {definition} NOT VALID")
            spent = {"views upsert": 0.0, "footprints COPY": 0.0}
            for vid, visit in zip(visit_ids, sim.visits, strict=True):
                with eng.begin() as conn:  # a request: the views
                    p = {"s": site_id, "v": vid}
                    conn.execute(text("DELETE FROM footprints WHERE site_id = :s AND visit_id = :v"), p)
                    conn.execute(text("DELETE FROM views WHERE site_id = :s AND visit_id = :v"), p)
                    t0 = time.perf_counter()
                    upsert_views(conn, site_id, vid, visit.views, frame)
                    spent["views upsert"] += time.perf_counter() - t0
                with eng.begin() as conn:  # the job, after the request's commit: the footprints
                    stored = load_views(conn, site_id, vid)
                    batch = footprints_for_views(stored.table, sim.camera, sim.extrinsics, frame)
                    t0 = time.perf_counter()
                    replace_footprints(conn, site_id, vid, stored.ids, batch)
                    spent["footprints COPY"] += time.perf_counter() - t0
            if keyed:
                for name, (table, _) in KEYS.items():
                    admin.execute(f"ALTER TABLE {table} DROP CONSTRAINT {name}")
            admin.execute("VACUUM views, footprints")
            for part, seconds in spent.items():
                times.setdefault((part, WITH if keyed else WITHOUT), []).append(seconds)
    admin.close()
    eng.dispose()
    for part in ("views upsert", "footprints COPY"):
        rows = [
            Row(
                mode,
                statistics.median(times[(part, mode)]),
                f"{1e6 * statistics.median(times[(part, mode)]) / n:.1f} µs a row",
            )
            for mode in (WITHOUT, WITH)
        ]
        print_rows(
            f"{part} of {n} rows ({args.visits} visits × {args.views} views), median of {args.rounds} rounds",
            rows,
            reference=WITHOUT,
        )


if __name__ == "__main__":
    main()
