"""Shared helpers of the benchmarks: a fresh database, simulated data loaded through the stores,
timers and a table printer. Benchmarks are not tests: they print times and ratios."""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import psycopg
from sqlalchemy import Engine, create_engine
from sqlalchemy.engine import make_url

from service.db.engine import libpq_conninfo, migrate, normalise_url


def server_url() -> str:
    url = os.environ.get("BENTHIC_BENCH_DATABASE_URL") or os.environ.get("BENTHIC_TEST_DATABASE_URL")
    if url:
        return normalise_url(url)
    from service.db.embedded import ensure_cluster
    from service.settings import Settings

    return ensure_cluster(Settings().home).url()


def fresh_database(name: str) -> str:
    """Drop and create database ``name`` on the bench server and apply the migrations."""
    server = server_url()
    admin = libpq_conninfo(make_url(server).set(database="postgres").render_as_string(False))
    with psycopg.connect(admin, autocommit=True) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
        conn.execute(f'CREATE DATABASE "{name}"')
    url = make_url(server).set(database=name).render_as_string(False)
    migrate(url)
    return url


def engine(url: str) -> Engine:
    return create_engine(url, pool_size=4)


@contextmanager
def timer(times: dict[str, float], key: str) -> Iterator[None]:
    t0 = time.perf_counter()
    yield
    times[key] = time.perf_counter() - t0


def machine() -> str:
    cpu = "unknown CPU"
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{platform.system()} {platform.machine()}, {os.cpu_count()} cores, {cpu}, Python {platform.python_version()}"


@dataclass
class Row:
    name: str
    seconds: float
    note: str = ""


def print_rows(title: str, rows: list[Row], reference: str) -> None:
    ref = next(r.seconds for r in rows if r.name == reference)
    width = max(len(r.name) for r in rows)
    print(f"\n{title}\n{'-' * len(title)}")
    print(f"{'':{width}}  {'seconds':>9}  {'× ' + reference:>14}  note")
    for r in rows:
        print(f"{r.name:{width}}  {r.seconds:9.3f}  {r.seconds / ref:14.2f}  {r.note}")


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def api_server(
    url: str, data_dir: str, *args: str, log_path: str = "/tmp/benthic-bench-server.log"
) -> Iterator[str]:
    """``benthic serve`` as a separate process on a free port; yields its base URL."""
    import subprocess
    import sys
    from pathlib import Path

    import httpx

    port = free_port()
    env = {**os.environ, "BENTHIC_DATABASE_URL": url, "BENTHIC_DATA_DIR": data_dir}
    base = f"http://127.0.0.1:{port}"
    with Path(log_path).open("wb") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "service.cli", "serve", "--port", str(port), *args],
            cwd=Path(__file__).resolve().parent.parent,
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        try:
            deadline = time.monotonic() + 90
            while True:
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"server did not start; see {log_path}")
                try:
                    if httpx.get(base + "/healthz", timeout=1).status_code == 200:
                        break
                except httpx.HTTPError:
                    time.sleep(0.2)
            yield base
        finally:
            proc.terminate()
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
