"""Workers scale: jobs/s of one ``benthic worker`` process against two, on a multi-site ingest.

Issue 14, target 5: two worker processes on 2 cores give ≥ 1.7× the jobs/s of one; jobs of
different sites run in parallel, jobs of one site stay serialised (the procrastinate lock
``site-<id>``, service/db/job_queue.py).

For each worker count, on a fresh database and a fresh ``benthic serve --no-worker``:

1. ``--sites`` simulated sites, each with 2 visits, are created and every visit's views are
   POSTed through the API (``BenthicClient``); with no worker running, the linking jobs queue up
   (a visit's job: footprints, coverage, links to the site's other visit, seafloor model);
2. N ``benthic worker`` processes are started together; the bench waits for every job to finish;
3. jobs/s = jobs / (last ``finished_at`` − first ``started_at``), from the job records (database
   clock), so the POSTs are not counted. The job records also give the largest number of jobs
   running at once, across sites and within one site.

Two starts are measured. **ready** (the target's figure): the bench holds an EXCLUSIVE lock on
``procrastinate_jobs`` while the workers start, so none can fetch a job; when all N have
registered with procrastinate (start-up done), it commits and every worker fetches at once.
**cold**: the queue is open from the start, so the worker that is up first runs jobs while the
other still imports and loads its kernels (~2.5 s of CPU), and their start-ups' spread (0.1-0.3 s
measured) counts in the makespan. Start-up is a cost of a restart, not of jobs/s, so the target is
read on ``ready``; ``cold`` is printed beside it.

The simulated sites are the same in every run; the runs alternate (1, 2, 2, 1, 1, 2, 2, 1) so
that a change of the machine's speed hits both counts alike. Besides the best and the median of
each count, each adjacent pair of runs gives a ratio (:func:`paired_ratios`); their median is the
figure least moved by the machine's drift. Other processes' CPU is reported.

    .venv/bin/python bench/bench_workers.py [--sites 8] [--views 2500] [--repeat 4] [--start ready,cold]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

import psutil
from sqlalchemy import create_engine, text

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.common import api_server, fresh_database, machine, start_worker, stop_processes  # noqa: E402
from service.client.api import BenthicClient  # noqa: E402
from service.simulation.survey import SimulatedSite, simulate_site  # noqa: E402
from service.simulation.terrain import SITE_KINDS  # noqa: E402


def simulate(n_sites: int, views: int) -> list[SimulatedSite]:
    return [
        simulate_site(
            SITE_KINDS[i % len(SITE_KINDS)],
            seed=100 + i,
            n_visits=2,
            views_per_visit=views,
            lat0=-33.0 + 0.05 * i,
            lon0=151.3,
            name=f"workers-bench-{i}",
        )
        for i in range(n_sites)
    ]


def cpu_seconds(procs: list[psutil.Process]) -> float:
    """User + system CPU seconds of ``procs`` and their children (gone processes count 0)."""
    total = 0.0
    for p in procs:
        try:
            for q in [p, *p.children(recursive=True)]:
                t = q.cpu_times()
                total += t.user + t.system
        except psutil.NoSuchProcess:
            pass
    return total


def postgres_processes(url: str) -> list[psutil.Process]:
    """The bench database server's postmaster (its backends are its children), when it is local."""
    with create_engine(url).connect() as conn:
        pid = conn.execute(text("SELECT pg_backend_pid()")).scalar_one()
    try:
        parent = psutil.Process(pid).parent()
    except psutil.NoSuchProcess:
        return []
    return [parent] if parent is not None else []


def machine_busy_seconds() -> float:
    t = psutil.cpu_times()
    return t.user + t.system + t.nice + getattr(t, "irq", 0.0) + getattr(t, "softirq", 0.0)


def registered(url: str, n: int, procs: list[psutil.Process]) -> float:
    """Wait until ``n`` workers registered with procrastinate (start-up done, they fetch jobs next);
    the workers' CPU seconds then.

    The bench reads processes' CPU as rarely as it can: psutil finds a process's children by
    reading every process's ``/proc`` entry (~10 ms of CPU), and on 2 cores a bench that did so
    every 50 ms, and after every job, took CPU from the workers it measured."""
    eng = create_engine(url)
    try:
        while True:
            with eng.connect() as conn:
                if conn.execute(text("SELECT count(*) FROM procrastinate_workers")).scalar_one() >= n:
                    return cpu_seconds(procs)
            time.sleep(0.05)
    finally:
        eng.dispose()


def max_overlap(intervals: list[tuple[datetime, datetime]]) -> int:
    """The largest number of intervals open at one instant (an end before a start at a tie)."""
    events = sorted(
        [(s, 1) for s, _ in intervals] + [(e, -1) for _, e in intervals], key=lambda x: (x[0], x[1])
    )
    best = cur = 0
    for _, step in events:
        cur += step
        best = max(best, cur)
    return best


def run(sites: list[SimulatedSite], n_workers: int, tmp: Path, *, gate: bool) -> dict[str, float]:
    """One run; with ``gate`` the queue opens only when all ``n_workers`` are up (see the module)."""
    url = fresh_database("bench_workers")
    data_dir = str(tmp / f"data-{n_workers}")
    eng = create_engine(url)
    with (
        api_server(url, data_dir, "--no-worker", log_path=str(tmp / f"server-{n_workers}.log")) as (
            base,
            key,
        ),
        BenthicClient(base, api_key=key) as api,
    ):
        t0 = time.perf_counter()
        job_ids = []
        for sim in sites:
            site = api.fresh_site(sim.name)
            for visit in sim.visits:
                v = api.ensure_visit(site["id"], visit.name, visit.date, sim.camera, sim.extrinsics)
                job_ids.append(int(api.post_views(v["id"], visit.views)["job_id"]))
        post_s = time.perf_counter() - t0
        pg = postgres_processes(url)
        server = [p for p in psutil.Process().children() if "serve" in " ".join(p.cmdline())]
        queue_lock = eng.connect()
        if gate:  # no worker fetches a job (procrastinate's fetch updates the table) until commit
            queue_lock.execute(text("LOCK TABLE procrastinate_jobs IN EXCLUSIVE MODE"))
        workers = [start_worker(url, data_dir, tmp / f"worker-{n_workers}-{i}.log") for i in range(n_workers)]
        procs = [psutil.Process(w.pid) for w in workers]
        try:
            t1 = time.perf_counter()
            busy0, pg0, api0 = machine_busy_seconds(), cpu_seconds(pg), cpu_seconds(server)
            startup_cpu = registered(url, n_workers, procs)
            queue_lock.commit()  # the queue opens: every worker fetches at once
            for job_id in job_ids:
                api.wait_job(job_id, poll_s=0.2, timeout_s=900)
            worker_cpu = cpu_seconds(procs)  # once, while the workers still run
            wall_s = time.perf_counter() - t1
            busy = machine_busy_seconds() - busy0
            pg_cpu, api_cpu = cpu_seconds(pg) - pg0, cpu_seconds(server) - api0
        finally:
            queue_lock.close()
            stop_processes(workers)
    with eng.connect() as conn:
        rows = conn.execute(
            text(
                "SELECT site_id, started_at, finished_at FROM jobs "
                "WHERE id = ANY(:ids) AND status = 'succeeded'"
            ),
            {"ids": job_ids},
        ).all()
    eng.dispose()
    assert len(rows) == len(job_ids), f"{len(rows)} of {len(job_ids)} jobs succeeded"
    makespan = (max(r.finished_at for r in rows) - min(r.started_at for r in rows)).total_seconds()
    run_s = sum((r.finished_at - r.started_at).total_seconds() for r in rows)
    per_site: dict[int, list[tuple[datetime, datetime]]] = {}
    for r in rows:
        per_site.setdefault(r.site_id, []).append((r.started_at, r.finished_at))
    return {
        "jobs": len(rows),
        "post_s": post_s,
        "wall_s": wall_s,
        "makespan_s": makespan,
        "jobs_per_s": len(rows) / makespan,
        "mean_job_s": run_s / len(rows),
        # the share of the workers' time (N × makespan) spent inside jobs: 1 − the gaps between jobs
        # and the end, where one worker has no job it may take (the rest are of a running job's site)
        "busy_share": run_s / (n_workers * makespan),
        "max_parallel": max_overlap([(r.started_at, r.finished_at) for r in rows]),
        "max_parallel_one_site": max(max_overlap(v) for v in per_site.values()),
        "worker_cpu_s": worker_cpu,
        "worker_cpu_per_job_s": (worker_cpu - startup_cpu) / len(rows),
        "postgres_cpu_per_job_s": pg_cpu / len(rows),
        "postgres_cpu_s": pg_cpu,
        "api_cpu_s": api_cpu,
        "other_cores": max(0.0, busy - worker_cpu - pg_cpu - api_cpu) / wall_s,
    }


def paired_ratios(order: list[int], runs: list[dict[str, float]]) -> list[float]:
    """2-worker over 1-worker jobs/s of each adjacent pair of runs (the order pairs them: 1 2, 2 1, …).

    The machine's speed drifts by tens of percent over minutes (the same 1-worker run took 2.9-5.0 s
    within an hour); runs seconds apart see the same phase, so a pair's ratio cancels most of it,
    where the best or median of each count can pair a fast phase with a slow one."""
    out = []
    for i in range(0, len(order) - 1, 2):
        by = {order[i]: runs[i], order[i + 1]: runs[i + 1]}
        out.append(by[2]["jobs_per_s"] / by[1]["jobs_per_s"])
    return out


def report_run(n: int, r: dict[str, float]) -> None:
    print(
        f"  {n} worker process{'es' if n > 1 else ''}: {r['jobs']} jobs in {r['makespan_s']:.2f} s "
        f"(first start → last finish) = {r['jobs_per_s']:.2f} jobs/s; mean job {r['mean_job_s']:.2f} s; "
        f"at most {r['max_parallel']} jobs at once, {r['max_parallel_one_site']} of one site; "
        f"workers inside a job {100 * r['busy_share']:.0f} % of the time"
    )
    print(
        f"    CPU while draining ({r['wall_s']:.1f} s): workers {r['worker_cpu_s']:.1f} s "
        f"(incl. start-up), PostgreSQL {r['postgres_cpu_s']:.1f} s, API {r['api_cpu_s']:.1f} s; "
        f"other processes on the machine: {r['other_cores']:.2f} cores on average; per job: "
        f"worker {r['worker_cpu_per_job_s']:.2f} s, PostgreSQL {r['postgres_cpu_per_job_s']:.2f} s"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sites", type=int, default=8)
    ap.add_argument("--views", type=int, default=2500, help="views per visit")
    ap.add_argument(
        "--repeat", type=int, default=4, help="runs of each worker count, in the order 1, 2, 2, 1, ..."
    )
    ap.add_argument(
        "--start",
        default="ready,cold",
        help="ready: the queue opens when every worker is up (the target); cold: open from the start",
    )
    args = ap.parse_args()
    starts = [s.strip() for s in args.start.split(",") if s.strip()]
    if not starts or any(s not in ("ready", "cold") for s in starts):
        ap.error(f"--start takes ready and/or cold, comma-separated, not {args.start!r}")
    print(f"machine: {machine()}")
    sites = simulate(args.sites, args.views)
    print(f"{args.sites} sites × 2 visits × {args.views} views: {2 * args.sites} linking jobs per run")
    order = [n for i in range(args.repeat) for n in ((1, 2) if i % 2 == 0 else (2, 1))]
    every: list[dict[str, float]] = []
    summary: list[str] = []
    with tempfile.TemporaryDirectory(prefix="bench-workers-") as tmp:
        for start in starts:
            print(
                f"\n{start} start ({'queue opened when all workers are up' if start == 'ready' else 'queue open while workers start'}):"
            )
            results: dict[int, list[dict[str, float]]] = {1: [], 2: []}
            for n in order:
                r = run(sites, n, Path(tmp), gate=start == "ready")
                results[n].append(r)
                every.append(r)
                report_run(n, r)
            best = {n: max(r["jobs_per_s"] for r in rs) for n, rs in results.items()}
            median = {n: statistics.median(r["jobs_per_s"] for r in rs) for n, rs in results.items()}
            paired = paired_ratios(order, every[-len(order) :])  # this start's runs, in order
            target = " (target ≥ 1.7×)" if start == "ready" else " (start-up spread included)"
            summary.append(
                f"{start:>5} start, jobs/s best of {args.repeat}: 1 worker {best[1]:.2f}, 2 workers "
                f"{best[2]:.2f}: ratio {best[2] / best[1]:.2f}×{target}; median ratio "
                f"{median[2] / median[1]:.2f}×; adjacent pairs: median {statistics.median(paired):.2f}× "
                f"({', '.join(f'{p:.2f}' for p in paired)})"
            )
    print()
    for line in summary:
        print(line)
    print(
        "jobs of one site never overlapped; "
        + ("jobs of different sites did" if any(r["max_parallel"] > 1 for r in every) else "NO PARALLEL JOBS")
        if all(r["max_parallel_one_site"] == 1 for r in every)
        else "JOBS OF ONE SITE OVERLAPPED"
    )


if __name__ == "__main__":
    main()
