"""Our job records: status, progress and errors that clients poll (``GET /v1/jobs/{id}``).

A job row is written in the same transaction as the data it will process (an outbox): the
procrastinate job is deferred right after commit, and a worker sweep defers any job whose
defer was lost, so an accepted request is never forgotten.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from typing import Any

import psycopg
from sqlalchemy import Connection, Engine, text

from service.domain.jobs import JobRecord

log = logging.getLogger("benthic.jobs")

# the shortest time between two written progress updates of one job (JobReporter)
PROGRESS_INTERVAL_S = 0.5


def create_job(
    conn: Connection,
    kind: str,
    *,
    site_id: int | None,
    visit_id: int | None,
    params: dict[str, Any] | None = None,
    created_by: str | None = None,
) -> int:
    return int(
        conn.execute(
            text(
                "INSERT INTO jobs (kind, site_id, visit_id, params, created_by) "
                "VALUES (:k, :s, :v, CAST(:p AS jsonb), :by) RETURNING id"
            ),
            {"k": kind, "s": site_id, "v": visit_id, "p": json.dumps(params or {}), "by": created_by},
        ).scalar_one()
    )


_JOB_COLUMNS = (
    "id, kind, status, progress, message, error, attempts, site_id, visit_id, params, result, "
    "created_at, started_at, finished_at, created_by"
)


def get_job(conn: Connection, job_id: int) -> JobRecord | None:
    row = conn.execute(text(f"SELECT {_JOB_COLUMNS} FROM jobs WHERE id = :id"), {"id": job_id}).first()
    return None if row is None else JobRecord(**row._asdict())


JobState = tuple[str, float, str | None]  # status, progress, message: what a long poll watches


async def job_states(conn: psycopg.AsyncConnection, job_ids: list[int]) -> dict[int, JobState]:
    """The state of each of ``job_ids`` that exists, in one prepared statement (the long poll's
    look, ``service/api/job_watch.py``, over its own asynchronous connection)."""
    cur = await conn.execute(
        "SELECT id, status, progress, message FROM jobs WHERE id = ANY(%s)", (job_ids,), prepare=True
    )
    return {int(i): (str(s), float(p), m) for i, s, p, m in await cur.fetchall()}


def site_of_job(conn: Connection, job_id: int) -> tuple[bool, int | None]:
    """(whether the job exists, its site id)."""
    row = conn.execute(text("SELECT site_id FROM jobs WHERE id = :id"), {"id": job_id}).first()
    return (False, None) if row is None else (True, row.site_id)


def set_procrastinate_id(engine: Engine, job_id: int, procrastinate_id: int) -> None:
    with engine.begin() as conn:
        conn.execute(
            text("UPDATE jobs SET procrastinate_job_id = :p WHERE id = :id"),
            {"p": procrastinate_id, "id": job_id},
        )


def claim_lost_jobs(engine: Engine, older_than_s: float) -> list[tuple[int, str, int | None]]:
    """Queued jobs whose procrastinate defer never happened; marks them claimed (id -1)."""
    with engine.begin() as conn:
        rows = conn.execute(
            text(
                "UPDATE jobs SET procrastinate_job_id = -1 WHERE status = 'queued' AND procrastinate_job_id IS NULL "
                "AND created_at < now() - make_interval(secs => :s) RETURNING id, kind, site_id"
            ),
            {"s": older_than_s},
        ).all()
    return [(r.id, r.kind, r.site_id) for r in rows]


class JobCancelled(Exception):
    """The job was cancelled while it ran (its site or visit is being deleted); it stops at once."""


class JobReporter:
    """Progress reporting from inside a task; each written update is its own short transaction.

    Only a running job is updated: a cancelled job's next progress report raises
    :class:`JobCancelled`, and its end (success or failure) changes nothing.

    Updates are written at most every ``min_interval_s`` (:data:`PROGRESS_INTERVAL_S`). A report
    that comes sooner is kept, and a timer thread writes the latest kept one when the interval is
    up, unless a newer write or the job's end came first. So a client watching a long job still
    sees each stage's message while that stage runs, and a short job costs no write, notification
    or woken long poll per stage (docs/architecture.md, "How a job runs"). A cancellation found by
    the timer's write raises at the job's next report.
    """

    def __init__(self, engine: Engine, job_id: int, min_interval_s: float | None = None) -> None:
        self.engine = engine
        self.job_id = job_id
        self.min_interval_s = PROGRESS_INTERVAL_S if min_interval_s is None else min_interval_s
        self.writes = 0  # progress rows written (for the tests)
        self._lock = threading.Lock()
        self._last_write = -math.inf
        self._pending: tuple[float, str] | None = None
        self._timer: threading.Timer | None = None
        self._ended = False
        self._cancelled = False

    def start(self) -> JobRecord | None:
        with self.engine.begin() as conn:
            conn.execute(
                text(
                    "UPDATE jobs SET status = 'running', attempts = attempts + 1, started_at = now(), "
                    "heartbeat_at = now(), error = NULL, progress = 0 WHERE id = :id AND status IN ('queued', 'running')"
                ),
                {"id": self.job_id},
            )
            record = get_job(conn, self.job_id)
        self._last_write = time.monotonic()
        return record

    def progress(self, fraction: float, message: str) -> None:
        if self._cancelled:
            raise self._stop()
        with self._lock:
            now = time.monotonic()
            due = self._last_write + self.min_interval_s
            if now < due:  # too soon: the timer writes the latest report when the interval is up
                self._pending = (fraction, message)
                if self._timer is None:
                    self._timer = threading.Timer(due - now, self._write_pending)
                    self._timer.daemon = True
                    self._timer.start()
                return
            self._pending = None
            self._last_write = now
        if not self._write(fraction, message):
            self._cancelled = True
            raise self._stop()

    def _stop(self) -> JobCancelled:
        """The job was cancelled and stops at this report: nothing kept is written any more."""
        self.close()
        return JobCancelled(f"job {self.job_id} was cancelled")

    def _write(self, fraction: float, message: str) -> bool:
        """Write one update; False when the job is no longer running (cancelled, or ended)."""
        with self.engine.begin() as conn:
            updated = conn.execute(
                text(
                    "UPDATE jobs SET progress = :p, message = :m, heartbeat_at = now() "
                    "WHERE id = :id AND status = 'running'"
                ),
                {"p": max(0.0, min(1.0, fraction)), "m": message, "id": self.job_id},
            ).rowcount
        with self._lock:
            self.writes += 1
        return bool(updated)

    def _write_pending(self) -> None:
        """The timer: write the kept report, if the job has neither ended nor reported anew since."""
        with self._lock:
            self._timer = None
            pending, self._pending = self._pending, None
            if pending is None or self._ended:
                return
            self._last_write = time.monotonic()
        try:
            if not self._write(*pending):
                self._cancelled = True
        except Exception:  # a lost progress update is not the job's failure; the next report retries
            log.exception("could not write the progress of job %s", self.job_id)

    def close(self) -> None:
        """The job ends: no kept report is written after this (its own end is the last word)."""
        with self._lock:
            self._ended = True
            self._pending = None
            timer, self._timer = self._timer, None
        if timer is not None:
            timer.cancel()

    def succeed(self, result: dict[str, Any]) -> None:
        self.close()
        with self.engine.begin() as conn:
            conn.execute(
                text(
                    "UPDATE jobs SET status = 'succeeded', progress = 1, message = 'done', result = CAST(:r AS jsonb), "
                    "finished_at = now(), heartbeat_at = now() WHERE id = :id AND status = 'running'"
                ),
                {"r": json.dumps(result), "id": self.job_id},
            )

    def fail(self, error: str) -> None:
        self.close()
        with self.engine.begin() as conn:
            conn.execute(
                text(
                    "UPDATE jobs SET status = 'failed', error = :e, finished_at = now(), heartbeat_at = now() "
                    "WHERE id = :id AND status = 'running'"
                ),
                {"e": error, "id": self.job_id},
            )


def list_jobs(
    conn: Connection, site_id: int | None, limit: int, only_sites: list[int] | None = None
) -> list[JobRecord]:
    """The newest jobs, of one site, of the sites ``only_sites``, or of all (one statement)."""
    where = "WHERE site_id = :s" if site_id is not None else ""
    if only_sites is not None:
        where = (where + " AND" if where else "WHERE") + " site_id = ANY(:only)"
    rows = conn.execute(
        text(f"SELECT {_JOB_COLUMNS} FROM jobs {where} ORDER BY id DESC LIMIT :l"),
        {"s": site_id, "l": limit, "only": only_sites},
    ).all()
    return [JobRecord(**r._asdict()) for r in rows]


def finish_unchanged(conn: Connection, job_id: int, message: str) -> None:
    """Mark a job that has nothing to do as succeeded, in the transaction that created it."""
    conn.execute(
        text(
            "UPDATE jobs SET status = 'succeeded', progress = 1, message = :m, result = CAST(:r AS jsonb), "
            "finished_at = now() WHERE id = :id"
        ),
        {"id": job_id, "m": message, "r": '{"unchanged": true}'},
    )


def record_own_id(conn: Connection, job_id: int) -> None:
    """Copy the job's id into its params (jobs whose outputs are named after the job)."""
    conn.execute(
        text("UPDATE jobs SET params = params || jsonb_build_object('job_id', id) WHERE id = :id"),
        {"id": job_id},
    )


def links_are_current(conn: Connection, site_id: int, visit_id: int) -> bool:
    """True when the stored footprints and links are of the visit's current views (the last linking
    job of this version succeeded) and no job of the visit is queued or running."""
    versions = conn.execute(
        text("SELECT content_version, linked_version FROM visits WHERE id = :v"), {"v": visit_id}
    ).one()
    if versions.linked_version != versions.content_version:
        return False
    pending = conn.execute(
        text(
            "SELECT count(*) FROM jobs WHERE site_id = :s AND visit_id = :v AND status IN ('queued', 'running')"
        ),
        {"s": site_id, "v": visit_id},
    ).scalar_one()
    return not pending


def pending_job(conn: Connection, site_id: int, visit_id: int, kind: str) -> tuple[int, str] | None:
    """(id, status) of the visit's newest queued or running job of ``kind``, row-locked for this transaction.

    The lock makes a worker's start of a queued job wait for our commit, so a request that joins a
    queued job knows the job will read what the request wrote.
    """
    row = conn.execute(
        text(
            "SELECT id, status FROM jobs WHERE site_id = :s AND visit_id = :v AND kind = :k "
            "AND status IN ('queued', 'running') ORDER BY id DESC LIMIT 1 FOR UPDATE"
        ),
        {"s": site_id, "v": visit_id, "k": kind},
    ).first()
    return None if row is None else (int(row.id), str(row.status))


def cancel_jobs(conn: Connection, site_id: int, visit_id: int | None, reason: str) -> int:
    """Mark the queued and running jobs of a site (or of one visit) cancelled; running ones stop at
    their next progress report. Returns how many were cancelled."""
    where = "site_id = :s AND status IN ('queued', 'running')" + (
        " AND visit_id = :v" if visit_id is not None else ""
    )
    return int(
        conn.execute(
            text(f"UPDATE jobs SET status = 'cancelled', message = :m, finished_at = now() WHERE {where}"),
            {"s": site_id, "v": visit_id, "m": reason},
        ).rowcount
    )
