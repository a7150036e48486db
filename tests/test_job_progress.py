"""Job progress is written at most every ``min_interval_s``; the latest report of a burst is written
when the interval is up, and nothing is written after the job's end.

A job of 2,500 views takes ~0.3 s and reports 6 stages; each written report was a transaction, a
notification and a woken long poll of every watching client (issue 14, target 5: the watching API
took CPU from the second worker). Checked on a real job row: a burst is one write, of its last
report; a report after the interval is written at once; a job that ends drops its kept report; a
cancellation that the timer's write finds raises at the job's next report; and a real linking job
whose stages come within the interval notifies only its start and its end.
"""

from __future__ import annotations

import time
from pathlib import Path

import psycopg
import pytest
from sqlalchemy import Engine, create_engine, text

from service.db import jobs as job_store
from service.db.engine import libpq_conninfo
from service.db.jobs import JobCancelled, JobReporter, create_job
from service.pipelines.jobs import run_job
from service.settings import Settings
from tests.test_job_integrity import app_client, new_site, post_views


@pytest.fixture(scope="module")
def engine(db_url: str) -> Engine:
    return create_engine(db_url)


def new_job(engine: Engine) -> int:
    with engine.begin() as conn:
        return create_job(conn, "process_visit", site_id=None, visit_id=None)


def row(engine: Engine, job_id: int) -> tuple[str, float, str | None]:
    with engine.connect() as conn:
        r = conn.execute(
            text("SELECT status, progress, message FROM jobs WHERE id = :id"), {"id": job_id}
        ).one()
    return r.status, r.progress, r.message


def until(condition: object, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():  # type: ignore[operator]
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


def test_a_burst_of_reports_is_one_write_of_the_last(engine: Engine) -> None:
    job = new_job(engine)
    reporter = JobReporter(engine, job, min_interval_s=0.4)
    reporter.start()
    for i in range(20):
        reporter.progress(i / 20, f"step {i}")
    assert reporter.writes == 0 and row(engine, job) == ("running", 0.0, None)
    until(lambda: reporter.writes == 1)
    assert row(engine, job) == ("running", 0.95, "step 19")
    time.sleep(0.6)  # no second write of the same report
    assert reporter.writes == 1
    reporter.progress(0.97, "after the interval")  # 0.6 s since the write: written at once
    assert reporter.writes == 2 and row(engine, job) == ("running", 0.97, "after the interval")
    reporter.close()


def test_a_job_that_ends_drops_its_kept_report(engine: Engine) -> None:
    job = new_job(engine)
    reporter = JobReporter(engine, job, min_interval_s=0.3)
    reporter.start()
    reporter.progress(0.5, "kept")
    reporter.succeed({"ok": True})
    time.sleep(0.6)
    assert reporter.writes == 0 and row(engine, job) == ("succeeded", 1.0, "done")


def test_a_cancellation_found_by_the_timer_raises_at_the_next_report(engine: Engine) -> None:
    job = new_job(engine)
    reporter = JobReporter(engine, job, min_interval_s=0.3)
    reporter.start()
    reporter.progress(0.1, "kept")
    with engine.begin() as conn:
        conn.execute(
            text("UPDATE jobs SET status = 'cancelled', message = 'by hand' WHERE id = :id"), {"id": job}
        )
    until(lambda: reporter.writes == 1)
    with pytest.raises(JobCancelled):
        reporter.progress(0.2, "next")
    assert row(engine, job) == ("cancelled", 0.0, "by hand")


def test_a_cancellation_found_by_a_direct_write_raises_at_once(engine: Engine) -> None:
    job = new_job(engine)
    reporter = JobReporter(engine, job, min_interval_s=0.0)
    reporter.start()
    reporter.progress(0.1, "written")
    assert row(engine, job) == ("running", 0.1, "written")
    with engine.begin() as conn:
        conn.execute(text("UPDATE jobs SET status = 'cancelled' WHERE id = :id"), {"id": job})
    with pytest.raises(JobCancelled):
        reporter.progress(0.2, "refused")


def test_a_linking_job_reports_through_the_interval(
    db_url: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(job_store, "PROGRESS_INTERVAL_S", 30.0)  # longer than the jobs, however slow
    with app_client(db_url, tmp_path, worker=False) as c:
        site = new_site(c, "progress-short", visits=2, n=14)
        jobs = [
            post_views(c, v, views)["job_id"] for v, views in zip(site["visits"], site["views"], strict=True)
        ]
    settings = Settings(database_url=db_url, data_dir=tmp_path)  # type: ignore[arg-type]
    engine = create_engine(db_url)
    with psycopg.connect(libpq_conninfo(db_url), autocommit=True) as listener:
        listener.execute("LISTEN benthic_jobs")
        for job in jobs:
            assert run_job(engine, settings, job) == "succeeded"
        notified = [n.payload for n in listener.notifies(timeout=1.0)]
    # per job: 'running' and 'succeeded'; its stage reports fall within the interval and the end
    # drops them (a reporter that wrote each sent 14 notifications here)
    assert sorted(notified) == sorted(str(j) for j in jobs for _ in range(2)), notified
    engine.dispose()
