"""Ground truth for a simulated paper-scale dataset, end to end through the public API.

Five simulated sites after the paper's (4, 4, 3, 3, 3 visits; per-visit view counts of the
paper's visit-pair table, scaled by --scale), 21 temporal visit pairs. Timed: every visit's
views POSTed to a real ``benthic serve`` (JSON), its worker computing footprints and all links,
then the statistics of all 21 pairs. The baseline is the naive PostGIS SQL a user would write
for the links alone (ST_Intersection / ST_Union over ST_Intersects), run on the same
footprints for the same 21 pairs.

    .venv/bin/python bench/bench_dataset.py [--scale 1.0] [--no-baseline] [--upload json|npz] [--workers N]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path

from sqlalchemy import text

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.bench_linking import NAIVE_SQL
from bench.common import (
    Row,
    api_server,
    engine,
    fresh_database,
    machine,
    print_rows,
    start_worker,
    stop_processes,
)
from service.client.api import BenthicClient
from service.pipelines.benchmark import temporal_pairs
from service.simulation.survey import paper_scale


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scale", type=float, default=1.0, help="multiplies the paper's per-visit view counts")
    ap.add_argument("--concurrency", type=int, default=2, help="jobs the server's worker runs at once")
    ap.add_argument(
        "--workers",
        type=int,
        default=0,
        help="separate benthic worker processes (0: the server's in-process worker runs the jobs)",
    )
    ap.add_argument("--no-baseline", action="store_true")
    ap.add_argument(
        "--upload",
        choices=("json", "npz"),
        default="json",
        help="the views body: JSON views, or NumPy columns (application/x-npz)",
    )
    args = ap.parse_args()
    t = time.perf_counter()
    sites = paper_scale(seed=0, views_scale=args.scale)
    print(
        f"simulated {sum(s.n_views for s in sites)} views in {time.perf_counter() - t:.1f} s (not timed below)"
    )
    url = fresh_database("benthic_bench_dataset")
    times: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as data, ExitStack() as stack:
        if args.workers:
            workers = [start_worker(url, data, Path(data) / f"worker-{k}.log") for k in range(args.workers)]
            stack.callback(stop_processes, workers)
            serve_args: tuple[str, ...] = ("--no-worker",)
        else:
            serve_args = ("--concurrency", str(args.concurrency))
        base, key = stack.enter_context(api_server(url, data, *serve_args))
        api = BenthicClient(base, key)
        visit_ids: dict[str, list[tuple[int, str, object]]] = {}
        t0 = time.perf_counter()
        jobs = []
        for sim in sites:
            site = api.fresh_site(sim.name)
            visit_ids[sim.name] = []
            for visit in sim.visits:
                v = api.ensure_visit(site["id"], visit.name, visit.date, sim.camera, sim.extrinsics)
                jobs.append(api.post_views(v["id"], visit.views, npz=args.upload == "npz")["job_id"])
                visit_ids[sim.name].append((v["id"], visit.name, visit.date))
        times["POST views (all visits)"] = time.perf_counter() - t0
        results = [api.wait_job(j, poll_s=0.05) for j in jobs]
        times["+ footprints and links (worker)"] = time.perf_counter() - t0 - times["POST views (all visits)"]
        t1 = time.perf_counter()
        pairs = [(q, d) for vs in visit_ids.values() for q, d in temporal_pairs(vs)]
        stats = [api.get(f"/v1/visit-pairs/{q[0]}/{d[0]}/stats") for q, d in pairs]
        times["+ statistics of all pairs"] = time.perf_counter() - t1
        total = time.perf_counter() - t0
    n_links = sum(p["links"] for r in results for p in r["result"]["pairs"])
    n_links_07 = sum(s["links"] for s in stats)
    print(f"machine: {machine()}")
    print(
        f"{sum(s.n_views for s in sites)} views, {len(stats)} temporal pairs, {n_links} links stored (IoU > 0), "
        f"{n_links_07} with IoU > 0.07"
    )
    for k, v in times.items():
        print(f"  {k:<34} {v:7.2f} s")
    eng = engine(url)
    with eng.connect() as conn:  # on disk, indexes included (issue 14: ≤ 24 B a stored link)
        stored, size = conn.execute(
            text("SELECT sum(n), pg_total_relation_size('link_blocks') FROM link_blocks")
        ).one()
    eng.dispose()
    print(
        f"  link storage: {size / 1e6:.1f} MB for {stored} links, {size / max(stored, 1):.1f} B a stored link"
    )
    rows = [
        Row("benthic-vpr: views → footprints, links, stats", total, f"through the API ({args.upload} views)")
    ]
    if not args.no_baseline:
        eng = engine(url)
        with eng.begin() as conn:
            conn.execute(text("CREATE TABLE naive_links (view_a bigint, view_b bigint, iou float8)"))
            tb = time.perf_counter()
            for (q, _, _), (d, _, _) in pairs:
                site_id = conn.execute(
                    text("SELECT site_id FROM visits WHERE id = :v"), {"v": q}
                ).scalar_one()
                conn.execute(text(NAIVE_SQL), {"s": site_id, "a": d, "b": q})
            rows.append(Row("naive PostGIS SQL, links only", time.perf_counter() - tb, "same footprints"))
        eng.dispose()
    print_rows("ground truth of the whole simulated dataset", rows, rows[0].name)


if __name__ == "__main__":
    main()
