"""Long polls of jobs: ``GET /v1/jobs/{id}?wait_s=N`` holds the request until the job changes.

A survey planner's script waits for its ingest job with a request per change instead of one per
poll (issue 14: a job-status poll cost ~5 ms of server CPU). Checked here: a held request answers
when the job's progress, status or message changes, and not before; a queued job that does not
change holds it for ``wait_s``; a finished job answers at once; many waiters share one poller and
none is left behind; the client loop (``poll_job``) sees every change and stops on a cancelled job;
bad ``wait_s`` values are refused by name.
"""

from __future__ import annotations

import asyncio
import itertools
import signal
import threading
import time
from pathlib import Path

import httpx
import psycopg
import pytest
from sqlalchemy import create_engine, text

from service.api.job_watch import JobWatch
from service.client.api import poll_job
from tests.conftest import start_server
from tests.test_job_integrity import app_client, new_site, post_views


def state(job: dict) -> tuple:
    return job["status"], job["progress"], job["message"]


def set_status(db_url: str, job_id: int, status: str, message: str) -> None:
    eng = create_engine(db_url)
    with eng.begin() as conn:
        conn.execute(
            text("UPDATE jobs SET status = :st, message = :m WHERE id = :id"),
            {"st": status, "m": message, "id": job_id},
        )
    eng.dispose()


def test_a_held_request_answers_when_the_running_job_changes(db_url: str, tmp_path: Path) -> None:
    # a real server whose jobs pause 2 s after their footprints: the job is running, unchanged
    server = start_server(db_url, tmp_path, env={"BENTHIC_TEST_PAUSE_AFTER_FOOTPRINTS_S": "2"})
    try:
        with server.http() as c:
            site = new_site(c, "long-poll-running", visits=2, n=10)
            assert poll_job(c, post_views(c, site["visits"][0], site["views"][0])["job_id"])["status"] == (
                "succeeded"
            )
            job_id = post_views(c, site["visits"][1], site["views"][1])["job_id"]
            deadline = time.monotonic() + 60
            while (before := c.get(f"/v1/jobs/{job_id}").json())["progress"] < 0.3:
                assert time.monotonic() < deadline, before
                time.sleep(0.05)
            assert before["status"] == "running"  # inside the 2 s pause
            t0 = time.monotonic()
            after = c.get(f"/v1/jobs/{job_id}", params={"wait_s": 30}).json()
            held = time.monotonic() - t0
            assert state(after) != state(before)
            assert held < 30  # answered by the change, not by the end of the wait

            # the client loop over a new job: every answer is a change, and it ends with the job
            seen: list[tuple] = []
            asks: list[str] = []
            third = post_views(
                c, site["visits"][1], [dict(v, depth=v["depth"] + 0.2) for v in site["views"][1]]
            )
            c.event_hooks["request"] = [lambda r: asks.append(str(r.url))]
            done = poll_job(c, third["job_id"], lambda j: seen.append(state(j)), poll_s=5.0)
            c.event_hooks["request"] = []
            assert done["status"] == "succeeded"
            assert seen[-1][0] == "succeeded"
            assert all(a != b for a, b in itertools.pairwise(seen)), seen
            assert len(asks) == len(seen)
            assert all("wait_s=" in a for a in asks)
    finally:
        server.stop()


def test_a_queued_job_holds_the_request_for_wait_s_and_a_finished_one_answers_at_once(
    db_url: str, tmp_path: Path
) -> None:
    with app_client(db_url, tmp_path, worker=False) as c:  # no worker: the job stays queued
        site = new_site(c, "long-poll-queued", visits=1, n=6)
        job_id = post_views(c, site["visits"][0], site["views"][0])["job_id"]
        t0 = time.monotonic()
        r = c.get(f"/v1/jobs/{job_id}", params={"wait_s": 0.6})
        assert r.status_code == 200 and r.json()["status"] == "queued"
        assert time.monotonic() - t0 >= 0.6
        assert c.app.state.job_watch.waiting == 0

        set_status(db_url, job_id, "failed", "failed on purpose")
        t0 = time.monotonic()
        r = c.get(f"/v1/jobs/{job_id}", params={"wait_s": 30})
        assert r.json()["status"] == "failed"
        assert time.monotonic() - t0 < 30

        assert c.get("/v1/jobs/999999999", params={"wait_s": 5}).status_code == 404


def test_many_waiters_share_one_poller_and_all_wake_on_cancellation(db_url: str, tmp_path: Path) -> None:
    with app_client(db_url, tmp_path, worker=False) as c:
        site = new_site(c, "long-poll-many", visits=2, n=6)
        jobs = [
            post_views(c, v, views)["job_id"] for v, views in zip(site["visits"], site["views"], strict=True)
        ]
        answers: list[tuple[int, dict, float]] = []

        def wait(job_id: int) -> None:
            t0 = time.monotonic()
            job = c.get(f"/v1/jobs/{job_id}", params={"wait_s": 40}).json()
            answers.append((job_id, job, time.monotonic() - t0))

        threads = [threading.Thread(target=wait, args=(jobs[i % 2],)) for i in range(6)]
        for t in threads:
            t.start()
        deadline = time.monotonic() + 20
        while c.app.state.job_watch.waiting < 6:
            assert time.monotonic() < deadline, c.app.state.job_watch.waiting
            time.sleep(0.02)
        set_status(db_url, jobs[0], "cancelled", "cancelled: on purpose")
        set_status(db_url, jobs[1], "cancelled", "cancelled: on purpose too")
        for t in threads:
            t.join(60)
        assert len(answers) == 6
        assert all(job["status"] == "cancelled" and held < 40 for _, job, held in answers), answers
        assert {job_id for job_id, _, _ in answers} == set(jobs)
        assert c.app.state.job_watch.waiting == 0


def test_poll_job_returns_a_cancelled_job_instead_of_waiting_out_its_timeout(
    db_url: str, tmp_path: Path
) -> None:
    with app_client(db_url, tmp_path, worker=False) as c:
        site = new_site(c, "long-poll-cancelled", visits=1, n=6)
        job_id = post_views(c, site["visits"][0], site["views"][0])["job_id"]
        threading.Timer(
            0.5, set_status, (db_url, job_id, "cancelled", "cancelled: the visit is being deleted")
        ).start()
        job = poll_job(c, job_id, timeout_s=120)
        assert job["status"] == "cancelled" and job["message"] == "cancelled: the visit is being deleted"


def test_bad_wait_s_is_refused_by_name(db_url: str, tmp_path: Path) -> None:
    with app_client(db_url, tmp_path, worker=False) as c:
        site = new_site(c, "long-poll-bad", visits=1, n=6)
        job_id = post_views(c, site["visits"][0], site["views"][0])["job_id"]
        for wait_s in ("-1", "61", "nan", "inf", "soon"):
            r = c.get(f"/v1/jobs/{job_id}", params={"wait_s": wait_s})
            assert r.status_code == 422, (wait_s, r.text)
            assert "wait_s" in r.text, (wait_s, r.text)
        assert c.app.state.job_watch.waiting == 0


def test_stopping_the_server_answers_held_requests_at_once(db_url: str, tmp_path: Path) -> None:
    # uvicorn waits for open requests before it stops; a held long poll must not hold it for 60 s
    server = start_server(db_url, tmp_path, "--no-worker")  # the job stays queued
    try:
        with server.http(timeout=120) as c:
            site = new_site(c, "long-poll-shutdown", visits=1, n=6)
            job_id = post_views(c, site["visits"][0], site["views"][0])["job_id"]
            answer: list[httpx.Response] = []
            held = threading.Thread(
                target=lambda: answer.append(c.get(f"/v1/jobs/{job_id}", params={"wait_s": 60}))
            )
            held.start()
            time.sleep(1.0)  # the request is held by now
            assert held.is_alive()
            t0 = time.monotonic()
            server.proc.terminate()
            held.join(60)
            assert answer and answer[0].status_code == 200 and answer[0].json()["status"] == "queued"
            assert server.proc.wait(60) in (0, -signal.SIGTERM)  # uvicorn re-raises the signal it handled
            assert time.monotonic() - t0 < 30  # SIGTERM ended it, not the end of the 60 s hold
    finally:
        server.stop()


def test_a_waiter_that_comes_while_the_poller_stops_gets_a_new_one(
    db_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    # the poller decides to stop, then closes its connection (an await): a request that comes
    # meanwhile must not be left to wait out its whole hold
    close = psycopg.AsyncConnection.close

    async def slow_close(self: psycopg.AsyncConnection) -> None:
        await asyncio.sleep(0.5)
        await close(self)

    monkeypatch.setattr(psycopg.AsyncConnection, "close", slow_close)
    gone = ("queued", 0.0, None)  # job -1 does not exist: the first look wakes its waiter

    async def scenario() -> tuple[float, float]:
        watch = JobWatch(create_engine(db_url), interval_s=0.01)
        t0 = time.monotonic()
        await watch.until_changed(-1, gone, 20)
        first = time.monotonic() - t0
        await asyncio.sleep(0.1)  # the poller has seen nobody waiting and is closing
        t0 = time.monotonic()
        await watch.until_changed(-1, gone, 20)
        return first, time.monotonic() - t0

    first, second = asyncio.run(scenario())
    assert first < 20 and second < 20  # both woken by a look, not by the end of the hold


def _new_job(db_url: str) -> int:
    from service.db.jobs import create_job

    eng = create_engine(db_url)
    with eng.begin() as conn:
        job_id = create_job(conn, "test-notify", site_id=None, visit_id=None)
    eng.dispose()
    return job_id


def test_jobs_notify_changes_of_status_progress_message_and_deletion_not_heartbeats(db_url: str) -> None:
    from service.api.job_watch import CHANNEL

    job_id = _new_job(db_url)
    listener = psycopg.connect(db_url.replace("postgresql+psycopg://", "postgresql://"), autocommit=True)
    writer = psycopg.connect(db_url.replace("postgresql+psycopg://", "postgresql://"), autocommit=True)
    try:
        listener.execute(f"LISTEN {CHANNEL}")

        def heard() -> list[str]:
            return [n.payload for n in listener.notifies(timeout=0.3)]

        for change, expected in (
            ("heartbeat_at = now()", []),  # a heartbeat changes nothing a waiter sees
            ("progress = 0.5", [str(job_id)]),
            ("progress = 0.5", []),  # the same value again: no change
            ("message = 'half way'", [str(job_id)]),
            ("status = 'running'", [str(job_id)]),
        ):
            writer.execute(f"UPDATE jobs SET {change} WHERE id = %s", (job_id,))
            assert heard() == expected, change
        with writer.transaction():  # delivered at commit, not before
            writer.execute("UPDATE jobs SET progress = 0.75 WHERE id = %s", (job_id,))
            assert heard() == []
        assert heard() == [str(job_id)]
        writer.execute("DELETE FROM jobs WHERE id = %s", (job_id,))
        assert heard() == [str(job_id)]
    finally:
        listener.close()
        writer.close()


def test_a_held_request_costs_no_statement_until_its_job_changes(db_url: str) -> None:
    # with the safety-net re-read pushed out of the test's way, only the join's read and the
    # notification's read may run: a poller looking every 20 ms would run ~100 statements here
    job_id = _new_job(db_url)
    eng = create_engine(db_url)

    def progress_later() -> None:
        time.sleep(2.0)
        with eng.begin() as conn:
            conn.execute(text("UPDATE jobs SET progress = 0.25 WHERE id = :id"), {"id": job_id})

    async def scenario() -> tuple[float, int, int]:
        watch = JobWatch(eng, recheck_s=3600)
        writer = threading.Thread(target=progress_later)
        t0 = time.monotonic()
        writer.start()
        await watch.until_changed(job_id, ("queued", 0.0, None), 30)
        woke = time.monotonic() - t0
        reads = watch.reads
        writer.join()
        await asyncio.sleep(0.1)
        return woke, reads, watch.waiting

    try:
        woke, reads, waiting = asyncio.run(scenario())
    finally:
        eng.dispose()
    assert 1.9 < woke < 10  # woken by the change (2 s in), not by the 30 s hold, nor before
    assert reads == 2, reads  # the join's read, then the notified job's read
    assert waiting == 0
