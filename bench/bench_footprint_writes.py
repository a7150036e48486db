"""Writing a visit's footprints: the table of migration 0017 (no foreign key to ``views``) against the
same table with the key of migrations 0001-0016, alternating in one run.

The linking job replaces a visit's footprints with ``replace_footprints`` (DELETE, then one
binary COPY). A foreign key makes PostgreSQL run an after-row trigger per written footprint (a
lookup of the view and a ``FOR KEY SHARE`` lock, which writes the view's row). Here one simulated
site's visits are stored once (untimed); then each round replaces every visit's footprints, once
with the key present (added ``NOT VALID``: rows already there are not re-checked, every new row
is) and once without, in alternating order, each in its own committed transaction followed by an
untimed VACUUM so both see the same table. It prints the median time per visit and per footprint
and the ratio.

    .venv/bin/python bench/bench_footprint_writes.py [--views 5000] [--visits 4] [--rounds 7]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import psycopg
from sqlalchemy import create_engine

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import Row, fresh_database, machine, print_rows, store_simulated_site
from service.db.engine import libpq_conninfo
from service.db.footprints import replace_footprints
from service.db.sites import site_frame
from service.db.views import load_views
from service.geometry.footprints import footprints_for_views
from service.simulation.survey import simulate_site
from service.simulation.terrain import SITE_KINDS

KEY = "footprints_site_id_view_id_fkey"
ADD_KEY = (
    f"ALTER TABLE footprints ADD CONSTRAINT {KEY} FOREIGN KEY (site_id, view_id) "
    "REFERENCES views (site_id, id) ON DELETE CASCADE NOT VALID"
)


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
        name="fp-writes",
    )
    url = fresh_database("bench_footprint_writes")
    eng = create_engine(url)
    site_id, visit_ids = store_simulated_site(eng, sim)
    with eng.connect() as conn:
        frame = site_frame(conn, site_id)
        assert frame is not None
        prepared = []
        for vid in visit_ids:
            stored = load_views(conn, site_id, vid)
            prepared.append(
                (vid, stored.ids, footprints_for_views(stored.table, sim.camera, sim.extrinsics, frame))
            )
    admin = psycopg.connect(libpq_conninfo(url), autocommit=True)
    n = sum(len(ids) for _, ids, _ in prepared)
    times: dict[str, list[float]] = {"without the key (0017)": [], "with the key (0001-0016)": []}
    for r in range(args.rounds):
        order = [False, True] if r % 2 == 0 else [True, False]
        for keyed in order:
            if keyed:
                admin.execute(ADD_KEY)
            t0 = time.perf_counter()
            for vid, ids, batch in prepared:
                with eng.begin() as conn:
                    replace_footprints(conn, site_id, vid, ids, batch)
            elapsed = time.perf_counter() - t0
            if keyed:
                admin.execute(f"ALTER TABLE footprints DROP CONSTRAINT {KEY}")
            admin.execute("VACUUM footprints")
            times["with the key (0001-0016)" if keyed else "without the key (0017)"].append(elapsed)
    admin.close()
    eng.dispose()
    rows = [
        Row(name, statistics.median(ts), f"{1e6 * statistics.median(ts) / n:.1f} µs a footprint")
        for name, ts in times.items()
    ]
    print_rows(
        f"replacing {n} footprints ({args.visits} visits × {args.views} views), median of {args.rounds} rounds",
        rows,
        reference="without the key (0017)",
    )


if __name__ == "__main__":
    main()
