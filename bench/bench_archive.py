"""An archive-size database: ≥ 1,000,000 views over ≥ 50 simulated sites, through the API, with two
worker processes (issue 14, target 4).

Each site is simulated at the paper's view density (side = 35 m × sqrt(views per visit / 2,300)),
two visits each, kinds in turn (coral, reef plateau, boulders, ...). A ``benthic serve --no-worker``
takes every POST; ``--workers`` separate ``benthic worker`` processes compute footprints and links.

Reported:
- ingest: views/s and links/s from the first POST of the archive sites to their last job done;
- database bytes per view (views + footprints + coverage) and per stored link (links, indexes
  included: ``pg_total_relation_size``), and the whole database per view;
- p50/p99 of four requests on site 1 (links of its pair at IoU > 0.07, its recall, its footprints
  in a 10 m bbox, OGC footprint items in that bbox) from two servers side by side: one on a
  database that holds site 1 alone, one on the archive database with all sites. Their ratio is the
  growth with the number of sites (target: within 20 %); the same requests on the last site show a
  site ingested late is served as fast. Both databases are at rest (VACUUM ANALYZE, autovacuum
  idle), and the servers take turns request by request, so the machine's drift over the minutes of
  the ingest does not enter the ratio.

    .venv/bin/python bench/bench_archive.py [--sites 50] [--views-per-visit 10000] [--workers 2]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
from sqlalchemy import text

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import api_server, engine, fresh_database, machine, start_worker, stop_processes
from service.client.api import BenthicClient
from service.simulation.survey import SITE_KINDS, SimulatedSite, simulate_site

KINDS = [k for k in SITE_KINDS if k != "flat"]
MODEL = "toy"
DIM = 64


@dataclass
class SiteHandles:
    name: str
    site_id: int
    visits: list[int]
    lat0: float
    lon0: float


def simulate(i: int, views_per_visit: int) -> SimulatedSite:
    side = 35.0 * float(np.sqrt(views_per_visit / 2300))
    lat0, lon0 = -33.0 - 0.02 * (i // 10), 151.0 + 0.02 * (i % 10)
    return simulate_site(
        KINDS[i % len(KINDS)],
        seed=100 + i,
        n_visits=2,
        site_size_m=side,
        views_per_visit=views_per_visit,
        lat0=lat0,
        lon0=lon0,
        name=f"archive-{i:03d}",
    )


def post_site(api: BenthicClient, sim: SimulatedSite) -> tuple[SiteHandles, list[int]]:
    site = api.fresh_site(sim.name, "bench_archive")
    visits, jobs = [], []
    for visit in sim.visits:
        v = api.ensure_visit(site["id"], visit.name, visit.date, sim.camera, sim.extrinsics)
        jobs.append(api.post_views(v["id"], visit.views)["job_id"])
        visits.append(v["id"])
    handles = SiteHandles(sim.name, site["id"], visits, sim.frame.lat0, sim.frame.lon0)
    return handles, jobs


def put_descriptors(api: BenthicClient, sim: SimulatedSite, handles: SiteHandles) -> None:
    """Descriptors that make recall non-trivial: each view's vector is its position plus noise."""
    rng = np.random.default_rng(handles.site_id)
    proj = rng.normal(size=(3, DIM))
    for vid, visit in zip(handles.visits, sim.visits, strict=True):
        v = visit.views
        xyz = np.column_stack([v.lat * 1.1e5, v.lon * 0.9e5, v.depth])
        x = (xyz @ proj + rng.normal(scale=2.0, size=(len(v), DIM))).astype(np.float32)
        api.put_descriptors(vid, MODEL, x, list(v.image))


def requests_of(h: SiteHandles) -> dict[str, tuple[str, dict[str, str]]]:
    d = 10.0 / 1.1e5  # a 10 m box (in latitude degrees) around the site's centre
    bbox = f"{h.lon0 - d},{h.lat0 - d},{h.lon0 + d},{h.lat0 + d}"
    q, db = h.visits[1], h.visits[0]
    return {
        "links (pair, IoU > 0.07)": (f"/v1/visit-pairs/{q}/{db}/links", {"min_iou": "0.07"}),
        "recall (K = 1,5,10,20)": (f"/v1/visit-pairs/{q}/{db}/recall", {"model": MODEL}),
        "footprints in a 10 m bbox": (f"/v1/visits/{q}/footprints", {"bbox": bbox}),
        "OGC footprint items, bbox": (
            "/ogc/collections/footprints/items",
            {"bbox": bbox, "limit": "100", "site_id": str(h.site_id)},
        ),
    }


def latencies(
    targets: list[tuple[httpx.Client, SiteHandles]], repeat: int
) -> list[dict[str, tuple[float, float, float, int]]]:
    """(first, p50, p99 seconds, bytes) of each request, for each (server, site) target.

    The targets are measured side by side: in each round every request goes to every target, in
    an order that rotates from round to round, so the machine's drift over minutes (10–40 % here)
    and any stall land on all of them alike."""
    reqs = [requests_of(h) for _, h in targets]
    times: list[dict[str, list[float]]] = [{name: [] for name in r} for r in reqs]
    sizes: list[dict[str, int]] = [{} for _ in targets]
    for rnd in range(repeat + 1):
        for name in reqs[0]:
            for k in range(len(targets)):
                t = (k + rnd) % len(targets)
                path, params = reqs[t][name]
                t0 = time.perf_counter()
                r = targets[t][0].get(path, params=params)
                times[t][name].append(time.perf_counter() - t0)
                if r.status_code != 200:
                    raise RuntimeError(f"{name}: {r.status_code} {r.text[:200]}")
                sizes[t][name] = len(r.content)
    out = []
    for t in range(len(targets)):
        res = {}
        for name, series in times[t].items():
            warm = np.array(series[1:])
            res[name] = (
                series[0],
                float(np.percentile(warm, 50)),
                float(np.percentile(warm, 99)),
                sizes[t][name],
            )
        out.append(res)
    return out


def settle(url: str) -> float:
    """VACUUM ANALYZE, then wait for autovacuum to be idle: both latency measurements are taken on
    a database at rest, with fresh statistics, rather than one of them beside autovacuum's work on
    the rows just written. Returns the seconds it took."""
    t0 = time.perf_counter()
    eng = engine(url)
    with eng.connect().execution_options(isolation_level="AUTOCOMMIT") as conn:
        conn.execute(text("VACUUM (ANALYZE)"))
        for _ in range(600):
            busy = conn.execute(
                text("SELECT count(*) FROM pg_stat_activity WHERE backend_type = 'autovacuum worker'")
            ).scalar_one()
            if not busy:
                break
            time.sleep(0.5)
    eng.dispose()
    return time.perf_counter() - t0


def wait_all(api: BenthicClient, jobs: list[int]) -> None:
    for job in jobs:
        api.wait_job(job, poll_s=0.5, timeout_s=7200)


def db_sizes(url: str) -> dict[str, float]:
    eng = engine(url)
    with eng.connect() as conn:
        n_views = conn.execute(text("SELECT count(*) FROM views")).scalar_one()
        n_links = conn.execute(text("SELECT coalesce(sum(n), 0) FROM link_blocks")).scalar_one()

        def size(*tables: str) -> int:
            return sum(
                conn.execute(
                    text("SELECT pg_total_relation_size(CAST(:t AS regclass))"), {"t": t}
                ).scalar_one()
                for t in tables
            )

        out = {
            "views": float(n_views),
            "links": float(n_links),
            "view_bytes": size("views", "footprints", "visit_coverage") / max(n_views, 1),
            "link_bytes": size("link_blocks") / max(n_links, 1),
            "db_bytes": float(conn.execute(text("SELECT pg_database_size(current_database())")).scalar_one()),
        }
    eng.dispose()
    return out


def print_latencies(title: str, one: dict, many: dict, last: dict) -> None:
    print(f"\n{title}")
    print(
        f"{'request':28} {'bytes':>10} {'1 site p50':>11} {'p99':>7} {'all p50':>9} {'p99':>7} "
        f"{'last p50':>9} {'p99':>7} {'all/1 p50':>10} {'first 1':>8} {'first all':>9}"
    )
    for name, (f1, p50_1, p99_1, size) in one.items():
        fa, p50_a, p99_a, _ = many[name]
        _, p50_l, p99_l, _ = last[name]
        print(
            f"{name:28} {size:10d} {p50_1 * 1e3:9.1f}ms {p99_1 * 1e3:5.0f}ms {p50_a * 1e3:7.1f}ms "
            f"{p99_a * 1e3:5.0f}ms {p50_l * 1e3:7.1f}ms {p99_l * 1e3:5.0f}ms {p50_a / p50_1:10.2f} "
            f"{f1 * 1e3:6.0f}ms {fa * 1e3:7.0f}ms"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sites", type=int, default=50)
    ap.add_argument("--views-per-visit", type=int, default=10_000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=30, help="timed repetitions of each request")
    args = ap.parse_args()
    total = args.sites * 2 * args.views_per_visit
    print(machine())
    print(
        f"{args.sites} sites × 2 visits × {args.views_per_visit:,} views = {total:,} views; {args.workers} workers"
    )
    url = fresh_database("benthic_bench_archive")
    url_one = fresh_database("benthic_bench_archive_one")  # site 1 alone, served beside the archive
    with tempfile.TemporaryDirectory() as data, tempfile.TemporaryDirectory() as data_one:
        log_dir = Path(data) / "logs"
        log_dir.mkdir()
        workers = [start_worker(url, data, log_dir / f"worker-{k}.log") for k in range(args.workers)]
        try:
            with (
                api_server(url, data, "--no-worker", log_path=str(log_dir / "server.log")) as (base, key),
                BenthicClient(base, key, timeout=3600) as api,
                api_server(url_one, data_one, log_path=str(log_dir / "server-one.log")) as (
                    base_one,
                    key_one,
                ),
                BenthicClient(base_one, key_one, timeout=3600) as api_one,
            ):
                first_sim = simulate(0, args.views_per_visit)
                alone, jobs = post_site(api_one, first_sim)  # the same site, alone in its database
                wait_all(api_one, jobs)
                put_descriptors(api_one, first_sim, alone)
                first, jobs = post_site(api, first_sim)
                wait_all(api, jobs)
                put_descriptors(api, first_sim, first)
                del first_sim

                sim_s = 0.0
                post_s = 0.0
                t0 = time.perf_counter()
                all_jobs: list[int] = []
                last: SiteHandles | None = None
                last_sim: SimulatedSite | None = None
                for i in range(1, args.sites):
                    ts = time.perf_counter()
                    sim = simulate(i, args.views_per_visit)
                    sim_s += time.perf_counter() - ts
                    tp = time.perf_counter()
                    last, jobs = post_site(api, sim)
                    post_s += time.perf_counter() - tp
                    all_jobs += jobs
                    last_sim = sim
                    if i % 5 == 0:
                        done = sum(1 for j in all_jobs if api.get(f"/v1/jobs/{j}")["status"] == "succeeded")
                        print(
                            f"  posted {i + 1}/{args.sites} sites ({(i + 1) * 2 * args.views_per_visit:,} views), "
                            f"{done}/{len(all_jobs)} jobs done, {time.perf_counter() - t0:.0f} s",
                            flush=True,
                        )
                wait_all(api, all_jobs)
                ingest_s = time.perf_counter() - t0 - sim_s  # simulation is ours, not the service's
                assert last is not None and last_sim is not None
                put_descriptors(api, last_sim, last)
                sizes = db_sizes(url)
                archive_views = (args.sites - 1) * 2 * args.views_per_visit
                with engine(url).connect() as conn:
                    archive_links = conn.execute(
                        text("SELECT coalesce(sum(n), 0) FROM link_blocks WHERE site_id <> :s"),
                        {"s": first.site_id},
                    ).scalar_one()
                rest = settle(url) + settle(url_one)
                print(f"both databases at rest (VACUUM ANALYZE, autovacuum idle) in {rest:.1f} s")
                one_site, many, last_lat = latencies(
                    [(api_one.http, alone), (api.http, first), (api.http, last)], args.repeat
                )
        finally:
            stop_processes(workers)

    print(
        f"\nIngest of {args.sites - 1} sites after the first ({archive_views:,} views, {archive_links:,} links)"
    )
    print(
        f"  {ingest_s:.0f} s (simulation time excluded; of it {post_s:.0f} s in POSTs): "
        f"{archive_views / ingest_s:,.0f} views/s, {archive_links / ingest_s:,.0f} links/s with {args.workers} workers"
    )
    print(
        f"Database: {int(sizes['views']):,} views, {int(sizes['links']):,} stored links (IoU > stored floor); "
        f"{sizes['view_bytes']:.0f} B per view (views + footprints + coverage), "
        f"{sizes['link_bytes']:.1f} B per link (links table + indexes), "
        f"{sizes['db_bytes'] / 1e9:.2f} GB in all ({sizes['db_bytes'] / sizes['views']:.0f} B per view)"
    )
    print_latencies(
        f"Requests on site 1 from a server of a 1-site database and, side by side, of the {args.sites}-site archive (and on its last site)",
        one_site,
        many,
        last_lat,
    )


if __name__ == "__main__":
    main()
