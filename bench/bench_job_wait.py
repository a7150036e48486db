"""Waiting for a job: CPU of a client polling GET /v1/jobs/{id} against the long poll (?wait_s=).

A script that waits for an ingest job would poll the job every 50 ms (what the benches and the
CLI did); ``poll_job`` now asks with ``wait_s`` and the server holds the request until the job
changes (docs/architecture.md, "How a job runs"). Both wait the same ``--seconds`` for a job that
stays queued (``benthic serve --no-worker``), in turns; the CPU of the server, PostgreSQL and this
client is measured for each and compared. A PostgreSQL backend that ends within a measurement
is not counted; the long poll's own connection closes once nobody waits, so its PostgreSQL
figure can read low (0.00-0.07 s per 10 s seen).

    .venv/bin/python bench/bench_job_wait.py [--seconds 10] [--repeat 2]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import httpx
import psutil

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.bench_workers import cpu_seconds, postgres_processes
from bench.common import Row, api_server, fresh_database, machine, print_rows

CAMERA = {"width": 100, "height": 80, "fx": 100.0, "fy": 100.0, "cx": 50.0, "cy": 40.0}


def queued_job(h: httpx.Client) -> int:
    """A job that stays queued: the server has no worker."""
    site = h.post("/v1/sites", json={"name": "job-wait"}).json()["id"]
    visit = h.post(
        f"/v1/sites/{site}/visits", json={"name": "v", "date": "2020-01-01", "camera": CAMERA}
    ).json()["id"]
    views = [
        {"image": f"i{i}", "lat": -41.25 + i * 1e-6, "lon": 148.34, "depth": 30.0, "roll": 0.0}
        | {"pitch": 0.0, "heading": 0.0, "altitude": 2.0}
        for i in range(5)
    ]
    r = h.post(f"/v1/visits/{visit}/views", json={"views": views})
    r.raise_for_status()
    return int(r.json()["job_id"])


def wait(h: httpx.Client, job_id: int, seconds: float, long_poll: bool) -> int:
    """Wait ``seconds`` for the job; returns the requests sent."""
    t0, n = time.monotonic(), 0
    while (left := seconds - (time.monotonic() - t0)) > 0.005:
        if long_poll:
            h.get(f"/v1/jobs/{job_id}", params={"wait_s": round(left, 3)}).raise_for_status()
        else:
            h.get(f"/v1/jobs/{job_id}").raise_for_status()
            time.sleep(min(0.05, left))
        n += 1
    return n


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0, help="seconds of waiting per measurement")
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    url = fresh_database("benthic_bench_job_wait")
    pg = postgres_processes(url)
    totals: dict[str, list[float]] = {"poll every 50 ms": [], "long poll (wait_s)": []}
    asked: dict[str, int] = {}
    with api_server(url, "/tmp/benthic-bench-job-wait", "--no-worker") as (base, key):
        server = [p for p in psutil.Process().children() if "serve" in " ".join(p.cmdline())]
        with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {key}"}, timeout=120) as h:
            job_id = queued_job(h)
            for _ in range(args.repeat):
                for name in totals:
                    before = [cpu_seconds(server), cpu_seconds(pg), time.process_time()]
                    asked[name] = wait(h, job_id, args.seconds, long_poll=name.startswith("long"))
                    after = [cpu_seconds(server), cpu_seconds(pg), time.process_time()]
                    spent = [b - a for a, b in zip(before, after, strict=True)]
                    totals[name].append(sum(spent))
                    print(
                        f"  {name:<20} {asked[name]:4d} requests; CPU server {spent[0]:.3f} s, "
                        f"PostgreSQL {spent[1]:.3f} s, client {spent[2]:.3f} s"
                    )
    print(f"machine: {machine()}")
    rows = [Row(name, min(v), f"{asked[name]} requests; best of {args.repeat}") for name, v in totals.items()]
    print_rows(
        f"CPU seconds (server + PostgreSQL + client) while waiting {args.seconds:g} s for a job",
        rows,
        "long poll (wait_s)",
    )


if __name__ == "__main__":
    main()
