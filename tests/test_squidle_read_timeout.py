"""A Squidle+ ``/api`` read that runs past ``BENTHIC_READ_STATEMENT_TIMEOUT_S`` is cancelled in
PostgreSQL and answered, Flask-Restless style, with a 422 that says how to narrow the search; the
next request is served as usual.

A read is made to run long without depending on the machine's speed: another transaction holds
an ACCESS EXCLUSIVE lock on the tables the read needs, so the read waits until its statement
timeout cancels it. A timer releases the lock after 60 s, so a read that is not cancelled fails
the test instead of hanging it.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from urllib.parse import quote

import httpx
import psycopg
import pytest
from sqapi.api import SQAPI
from sqapi.request import SQAPIException

from service.db.engine import libpq_conninfo
from tests.conftest import start_server
from tests.test_api_layer import make_site

N_VIEWS = 25
CANCELLED = "ran longer than {} s and was cancelled; narrow it with more filters"


@pytest.fixture(scope="module")
def visits(client: httpx.Client) -> tuple[int, int]:
    """Two linked visits of one site, of ``N_VIEWS`` views each."""
    site = make_site(client, "api-read-timeout")
    assert [len(v) for v in site["views"]] == [N_VIEWS, N_VIEWS]
    return site["visits"][0], site["visits"][1]


@contextmanager
def tables_locked(db_url: str) -> Iterator[None]:
    """Views and link blocks locked against every read until the block ends (or 60 s pass)."""
    conn = psycopg.connect(libpq_conninfo(db_url))
    release = threading.Timer(60.0, conn.rollback)
    try:
        conn.execute("LOCK TABLE views, link_blocks IN ACCESS EXCLUSIVE MODE")
        release.start()
        yield
    finally:
        release.cancel()
        conn.rollback()
        conn.close()


def q(obj: dict) -> str:
    return quote(json.dumps(obj, separators=(",", ":")))


def urls(visits: tuple[int, int], media_id: int) -> list[str]:
    a, b = visits
    pair = {
        "filters": [
            {"name": "deployment_id", "op": "eq", "val": a},
            {"name": "other_deployment_id", "op": "eq", "val": b},
        ]
    }
    return [
        f"/api/media?q={q({'filters': [{'name': 'deployment_id', 'op': 'eq', 'val': a}]})}&results_per_page=10",
        f"/api/media/{media_id}",
        f"/api/media_link?q={q(pair)}",
        f"/api/media_link/export?q={q(pair)}",
    ]


def test_an_api_read_past_its_timeout_is_cancelled_with_a_restless_422(
    client: httpx.Client, db_url: str, visits: tuple[int, int], monkeypatch: pytest.MonkeyPatch
) -> None:
    media = client.get(
        f"/api/media?q={q({'filters': [{'name': 'deployment_id', 'op': 'eq', 'val': visits[0]}]})}"
    )
    assert media.status_code == 200 and media.json()["num_results"] == N_VIEWS
    targets = urls(visits, media.json()["objects"][0]["id"])
    before = [client.get(u) for u in targets]
    assert all(r.status_code == 200 for r in before), [r.text for r in before]
    assert before[2].json()["num_results"] > 0  # the pair is linked: the link reads have rows to read

    monkeypatch.setattr(client.app.state.settings, "read_statement_timeout_s", 0.5)  # type: ignore[attr-defined]
    with tables_locked(db_url):
        during = [client.get(u) for u in targets]
    for url, r in zip(targets, during, strict=True):
        assert r.status_code == 422, (url, r.status_code, r.text)
        assert CANCELLED.format("0.5") in r.json()["message"], (url, r.text)  # Flask-Restless' field
    monkeypatch.undo()
    after = [client.get(u) for u in targets]
    assert [r.content for r in after] == [r.content for r in before]


def test_sqapi_sees_the_cancelled_search_and_its_message(
    client: httpx.Client, db_url: str, visits: tuple[int, int], tmp_path: Path
) -> None:
    server = start_server(db_url, tmp_path, env={"BENTHIC_READ_STATEMENT_TIMEOUT_S": "1"}, scope="read")
    try:
        api = SQAPI(host=server.url, api_key=server.api_key, verbosity=0)
        search = api.get("/api/media").filter("deployment_id", "eq", visits[1])
        assert search.execute().json()["num_results"] == N_VIEWS
        with tables_locked(db_url), pytest.raises(SQAPIException) as cancelled:
            api.get("/api/media").filter("deployment_id", "eq", visits[1]).execute()
        assert cancelled.value.status_code == 422
        assert CANCELLED.format("1") in str(cancelled.value)
        again = api.get("/api/media").filter("deployment_id", "eq", visits[1]).execute().json()
        assert again["num_results"] == N_VIEWS
    finally:
        server.stop()
