"""Test databases on a real PostGIS: one template with migrations applied, cloned per test module.

``BENTHIC_TEST_DATABASE_URL`` (e.g. the compose file's PostGIS) is used when set; otherwise the
embedded cluster under .benthic/ is started (as the postgres user when we are root).
"""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import psycopg
import pytest
from sqlalchemy.engine import make_url

ROOT = Path(__file__).resolve().parent.parent
TEMPLATE = f"benthic_test_template_{os.getpid()}"


def _server_url() -> str:
    url = os.environ.get("BENTHIC_TEST_DATABASE_URL")
    if url:
        from service.db.engine import normalise_url

        return normalise_url(url)
    from service.db.embedded import ensure_cluster
    from service.settings import Settings

    return ensure_cluster(Settings().home).url()


def _admin(url: str) -> psycopg.Connection:
    from service.db.engine import libpq_conninfo

    return psycopg.connect(
        libpq_conninfo(make_url(url).set(database="postgres").render_as_string(False)), autocommit=True
    )


@pytest.fixture(scope="session")
def template_url() -> Iterator[str]:
    from service.db.engine import migrate

    server = _server_url()
    with _admin(server) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{TEMPLATE}"')
        conn.execute(f'CREATE DATABASE "{TEMPLATE}"')
    url = make_url(server).set(database=TEMPLATE).render_as_string(False)
    migrate(url)
    from service.db.engine import engine_for

    engine_for(url).dispose()
    yield url
    with _admin(server) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{TEMPLATE}" WITH (FORCE)')


@pytest.fixture(scope="module")
def db_url(template_url: str, request: pytest.FixtureRequest) -> Iterator[str]:
    """A fresh database for this test module, cloned from the migrated template."""
    name = "bt_" + re.sub(r"\W", "_", request.module.__name__.split(".")[-1])[:40] + f"_{os.getpid()}"
    with _admin(template_url) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
        conn.execute(f'CREATE DATABASE "{name}" TEMPLATE "{TEMPLATE}"')
    url = make_url(template_url).set(database=name).render_as_string(False)
    yield url
    from service.db.engine import engine_for

    engine_for(url).dispose()
    with _admin(template_url) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def _use_database(url: str, monkeypatch: pytest.MonkeyPatch, tmp: Path) -> None:
    from service.settings import get_settings
    from workers.app import get_app

    monkeypatch.setenv("BENTHIC_DATABASE_URL", url)
    monkeypatch.setenv("BENTHIC_DATA_DIR", str(tmp))
    get_settings.cache_clear()
    get_app.cache_clear()


@pytest.fixture(scope="module")
def client(db_url: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[httpx.Client]:
    """The app in-process (TestClient) with its in-process worker, on this module's database."""
    from fastapi.testclient import TestClient

    from service.api.app import create_app

    mp = pytest.MonkeyPatch()
    _use_database(db_url, mp, tmp_path_factory.mktemp("data"))
    with TestClient(create_app(run_worker=True, database_url=db_url)) as c:
        yield c
    mp.undo()
    from service.settings import get_settings
    from workers.app import get_app

    get_settings.cache_clear()
    get_app.cache_clear()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class LiveServer:
    def __init__(self, url: str, proc: subprocess.Popen[bytes], log: Path) -> None:
        self.url, self.proc, self.log = url, proc, log

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()


def start_server(db_url: str, tmp: Path, *args: str, env: dict[str, str] | None = None) -> LiveServer:
    """``benthic serve`` as a real process on a free port."""
    port = free_port()
    log = tmp / f"server-{port}.log"
    full_env = {
        **os.environ,
        "BENTHIC_DATABASE_URL": db_url,
        "BENTHIC_DATA_DIR": str(tmp / "data"),
        **(env or {}),
    }
    proc = subprocess.Popen(
        [sys.executable, "-m", "service.cli", "serve", "--port", str(port), *args],
        cwd=ROOT,
        env=full_env,
        stdout=log.open("wb"),
        stderr=subprocess.STDOUT,
    )
    base = f"http://127.0.0.1:{port}"
    deadline = time.time() + 60
    while time.time() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"server exited: {log.read_text()[-3000:]}")
        try:
            if httpx.get(base + "/healthz", timeout=1).status_code == 200:
                return LiveServer(base, proc, log)
        except httpx.HTTPError:
            time.sleep(0.2)
    proc.kill()
    raise RuntimeError(f"server did not start: {log.read_text()[-3000:]}")


def wait_job(client: httpx.Client, job_id: int, timeout: float = 120) -> dict:
    deadline = time.time() + timeout
    while time.time() < deadline:
        job = client.get(f"/v1/jobs/{job_id}").json()
        if job["status"] in ("succeeded", "failed"):
            return job
        time.sleep(0.1)
    raise AssertionError(f"job {job_id} did not finish: {job}")
