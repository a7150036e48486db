"""Ground truth that a failed, cancelled or duplicated job can never leave stale or half-written.

Each test builds its own app (and worker) with the settings it needs: a statement timeout that
makes linking fail, a pause that holds a job inside its transaction, or no worker at all so that a
job stays queued.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url

from service.api.app import create_app
from service.db.sites import SITE_TABLES
from service.settings import Settings
from tests.conftest import make_key, wait_job
from tests.tcp_proxy import TcpProxy
from tests.test_api_ground_truth import CAMERA, make_views
from workers.runner import in_process_worker


@contextlib.contextmanager
def app_client(
    db_url: str, data_dir: Path, *, worker: bool = True, **settings: object
) -> Iterator[TestClient]:
    s = Settings(database_url=db_url, data_dir=data_dir, **settings)  # type: ignore[arg-type]
    app = create_app(db_url, settings=s, background=[in_process_worker()] if worker else [])
    with TestClient(app, headers={"Authorization": f"Bearer {make_key(db_url)}"}) as c:
        yield c


def new_site(c: httpx.Client, name: str, visits: int = 2, n: int = 14) -> dict:
    sid = c.post("/v1/sites", json={"name": name}).json()["id"]
    out: dict = {"site": sid, "visits": [], "views": []}
    for k in range(visits):
        vid = c.post(
            f"/v1/sites/{sid}/visits", json={"name": f"v{k}", "date": f"201{k}-03-01", "camera": CAMERA}
        ).json()["id"]
        out["visits"].append(vid)
        out["views"].append(make_views(f"v{k}", 10 + k, n=n, alt=2.0 + 0.3 * k))
    return out


def post_views(c: httpx.Client, vid: int, views: list[dict]) -> dict:
    r = c.post(f"/v1/visits/{vid}/views", json={"views": views})
    assert r.status_code == 202, r.text
    return r.json()


def rows_of_site(db_url: str, site_id: int) -> dict[str, int]:
    eng = create_engine(db_url)
    with eng.connect() as conn:
        out = {
            t: conn.execute(text(f"SELECT count(*) FROM {t} WHERE site_id = :s"), {"s": site_id}).scalar_one()
            for t in SITE_TABLES
        }
        out["sites"] = conn.execute(
            text("SELECT count(*) FROM sites WHERE id = :s"), {"s": site_id}
        ).scalar_one()
    eng.dispose()
    return out


def derived(c: httpx.Client, q: int, d: int) -> tuple[object, ...]:
    """What the linking job writes: links, footprints (geometry, area, width, range source), coverage, stats."""
    features = c.get(f"/v1/visits/{q}/footprints").json()["features"]
    footprints = [
        (f["geometry"], {k: v for k, v in f["properties"].items() if k != "altitude"}) for f in features
    ]
    return (
        c.get(f"/v1/visit-pairs/{q}/{d}/links", params={"min_iou": 0}).content,
        footprints,
        c.get(f"/v1/visits/{q}/coverage").content,
        c.get(f"/v1/visit-pairs/{q}/{d}/stats").content,
    )


def test_failed_linking_keeps_the_previous_state_and_a_resend_repairs_it(db_url: str, tmp_path: Path) -> None:
    with app_client(db_url, tmp_path) as c:
        site = new_site(c, "atomic")
        for vid, views in zip(site["visits"], site["views"], strict=True):
            assert wait_job(c, post_views(c, vid, views)["job_id"])["status"] == "succeeded"
        d, q = site["visits"]
        before = derived(c, q, d)
    changed = [
        dict(v, altitude=v["altitude"] + 0.4, corner_ranges=[r + 0.4 for r in v["corner_ranges"]])
        for v in site["views"][1]
    ]

    with app_client(
        db_url, tmp_path, job_statement_timeout_s=0.001
    ) as c:  # every linking statement times out
        job = wait_job(c, post_views(c, q, changed)["job_id"])
        assert job["status"] == "failed"
        assert "statement timeout" in job["error"] and "reference" in job["error"], job["error"]
        for leak in ("Traceback", "SELECT", "/", "np.", "0x"):
            assert leak not in job["error"], job["error"]
        assert (
            derived(c, q, d) == before
        )  # footprints, coverage, links and statistics: the old complete state
        stored = c.get(f"/v1/visits/{q}/views").json()["views"]
        assert stored[0]["altitude"] == pytest.approx(changed[0]["altitude"])  # the views themselves are new

    with app_client(db_url, tmp_path) as c:
        again = post_views(c, q, changed)  # the same (already stored) views: the job must run again
        assert again["unchanged"] == len(changed) and again["status"] == "queued", again
        assert wait_job(c, again["job_id"])["status"] == "succeeded"
        after = derived(c, q, d)
        assert after[0] != before[0] and after[1] != before[1]
        props = [f["properties"] for f in c.get(f"/v1/visits/{q}/footprints").json()["features"]]
        assert props[0]["altitude"] == pytest.approx(changed[0]["altitude"])
        settled = post_views(c, q, changed)  # now everything is current: nothing to do
        assert settled["status"] == "succeeded" and not settled["joined"]


def test_deleting_a_site_during_its_running_job_leaves_no_row(db_url: str, tmp_path: Path) -> None:
    with app_client(db_url, tmp_path, test_pause_after_footprints_s=2.0) as c:
        site = new_site(c, "doomed-during-job", n=10)
        first = post_views(c, site["visits"][0], site["views"][0])
        assert wait_job(c, first["job_id"])["status"] == "succeeded"
        running = post_views(c, site["visits"][1], site["views"][1])["job_id"]
        deadline = time.time() + 60
        while c.get(f"/v1/jobs/{running}").json()["status"] != "running":
            assert time.time() < deadline
            time.sleep(0.05)
        assert c.delete(f"/v1/sites/{site['site']}").status_code == 204
        assert c.get(f"/v1/jobs/{running}").status_code == 404
        time.sleep(3.0)  # past the job's pause: a job that was not stopped would write now
        assert all(n == 0 for n in rows_of_site(db_url, site["site"]).values()), rows_of_site(
            db_url, site["site"]
        )


def test_a_post_that_finds_its_visit_queued_joins_that_job(db_url: str, tmp_path: Path) -> None:
    with app_client(db_url, tmp_path, worker=False) as c:  # no worker: jobs stay queued
        site = new_site(c, "joining", visits=1, n=6)
        vid, views = site["visits"][0], site["views"][0]
        first = post_views(c, vid, views)
        assert first["status"] == "queued" and not first["joined"]
        same = post_views(c, vid, views)
        assert same["job_id"] == first["job_id"] and same["joined"] and same["status"] == "queued"
        newer = [dict(v, depth=v["depth"] + 0.5) for v in views]
        joined = post_views(c, vid, newer)
        assert joined["job_id"] == first["job_id"] and joined["joined"] and joined["updated"] == len(views)
        assert (
            len(
                [
                    j
                    for j in c.get("/v1/jobs", params={"site_id": site["site"]}).json()
                    if j["visit_id"] == vid
                ]
            )
            == 1
        )
    with app_client(db_url, tmp_path) as c:  # a worker runs the one job, which reads the newest views
        job = wait_job(c, first["job_id"])
        assert job["status"] == "succeeded" and job["result"]["version"] == 2
        done = post_views(c, vid, newer)
        assert done["status"] == "succeeded" and done["job_id"] != first["job_id"]


def test_deleting_a_visit_removes_it_with_its_links_and_keeps_the_others(db_url: str, tmp_path: Path) -> None:
    with app_client(db_url, tmp_path) as c:
        site = new_site(c, "three-visits", visits=3, n=6)
        for vid, views in zip(site["visits"], site["views"], strict=True):
            assert wait_job(c, post_views(c, vid, views)["job_id"])["status"] == "succeeded"
        a, b, gone = site["visits"]
        keep = c.get(f"/v1/visit-pairs/{b}/{a}/links", params={"min_iou": 0}).content
        assert c.get(f"/v1/visit-pairs/{gone}/{a}/links", params={"min_iou": 0}).json()["count"] > 0
        assert c.delete(f"/v1/visits/{gone}").status_code == 204
        assert c.get(f"/v1/visits/{gone}").status_code == 404
        assert c.get(f"/v1/visit-pairs/{gone}/{a}/links").status_code == 404
        assert c.get(f"/v1/visit-pairs/{b}/{a}/links", params={"min_iou": 0}).content == keep
        pairs = c.get(f"/v1/sites/{site['site']}/visit-pairs").json()
        assert {(p["query_visit_id"], p["db_visit_id"]) for p in pairs} == {(b, a)}
        eng = create_engine(db_url)
        with eng.connect() as conn:
            left = {
                t: conn.execute(
                    text(f"SELECT count(*) FROM {t} WHERE site_id = :s AND visit_id = :v"),
                    {"s": site["site"], "v": gone},
                ).scalar_one()
                for t in ("views", "footprints", "visit_coverage", "jobs", "descriptor_sets")
            }
            pair_rows = conn.execute(
                text("SELECT count(*) FROM link_pairs WHERE site_id = :s AND (visit_a = :v OR visit_b = :v)"),
                {"s": site["site"], "v": gone},
            ).scalar_one()
        eng.dispose()
        assert not any(left.values()) and pair_rows == 0
        assert c.delete(f"/v1/visits/{gone}").status_code == 404


def test_a_database_outage_answers_json_503_and_the_api_recovers_by_itself(
    db_url: str, tmp_path: Path
) -> None:
    url = make_url(db_url)
    proxy = TcpProxy(int(url.port or 5432))
    through_proxy = url.set(port=proxy.port).render_as_string(hide_password=False)
    with app_client(through_proxy, tmp_path, worker=False) as c:
        assert c.get("/v1/sites").status_code == 200
        assert c.get("/readyz").json()["status"] == "ready"
        proxy.cut()
        r = c.get("/v1/sites")
        assert r.status_code == 503 and r.headers["content-type"].startswith("application/json")
        assert int(r.headers["retry-after"]) > 0 and "database" in r.json()["detail"]
        assert c.get("/readyz").status_code == 503
        assert c.get("/healthz").status_code == 200
        proxy.restore()
        deadline = time.time() + 30
        while c.get("/v1/sites").status_code != 200:
            assert time.time() < deadline, "the API did not recover"
            time.sleep(0.5)
        assert c.get("/readyz").status_code == 200
    proxy.cut()


def test_options_allow_and_cors(db_url: str, tmp_path: Path) -> None:
    with app_client(db_url, tmp_path, worker=False) as c:
        r = c.options("/v1/sites")
        assert r.status_code == 204 and r.headers["allow"] == "GET, HEAD, POST, OPTIONS"
        r = c.request("PATCH", "/v1/sites/1")
        assert r.status_code == 405 and r.headers["allow"] == "GET, HEAD, DELETE, OPTIONS"
        assert (
            "access-control-allow-origin"
            not in c.get("/v1/sites", headers={"Origin": "http://map.example"}).headers
        )
    with app_client(db_url, tmp_path, worker=False, cors_origins=["http://map.example"]) as c:
        pre = c.options(
            "/v1/sites",
            headers={"Origin": "http://map.example", "Access-Control-Request-Method": "POST"},
        )
        assert pre.status_code == 200 and pre.headers["access-control-allow-origin"] == "http://map.example"
        assert "POST" in pre.headers["access-control-allow-methods"]
        got = c.get("/v1/sites", headers={"Origin": "http://map.example"})
        assert got.headers["access-control-allow-origin"] == "http://map.example"
        other = c.get("/v1/sites", headers={"Origin": "http://evil.example"})
        assert "access-control-allow-origin" not in other.headers


def test_concurrent_posts_of_the_same_views_make_one_job(db_url: str, tmp_path: Path) -> None:
    with app_client(db_url, tmp_path, worker=False) as c:
        site = new_site(c, "eight-writers", visits=1, n=5)
        vid, views = site["visits"][0], site["views"][0]
        results: list[dict] = []

        def send() -> None:
            results.append(post_views(c, vid, views))

        threads = [threading.Thread(target=send) for _ in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert len(results) == 8, "a writer was refused (a deadlock of the site and visit locks?)"
        assert len({r["job_id"] for r in results}) == 1
        assert sum(r["inserted"] for r in results) == len(views)
