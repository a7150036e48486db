"""Jobs: the kinds of work a worker does, how one job runs, and how clients read jobs back.

A request that starts work writes a job record in its own transaction (``service.db.jobs``),
then defers it through the app's :class:`JobQueue`; a worker calls :func:`run_job` with the id
(docs/architecture.md, "How a job runs"). ``run_job`` is safe to call again after a crash:
every job kind replaces what it writes.
"""

from __future__ import annotations

import logging
import uuid
from collections.abc import Callable, Collection
from typing import Any, Protocol

import psycopg
from sqlalchemy import Engine
from sqlalchemy.exc import DBAPIError

from service.db import jobs as job_store
from service.db.seafloor import MODEL_JOB_KINDS
from service.domain.jobs import JobRecord, Progress
from service.errors import NotFound, ServiceError
from service.pipelines.linking import process_visit
from service.pipelines.range_fusion import run_range_fusion
from service.pipelines.registration import run_registration
from service.pipelines.seafloor import rebuild_after_failed_job, run_seafloor_job
from service.pipelines.squidle_import import run_squidle_import
from service.settings import Settings

log = logging.getLogger("benthic.jobs")


class JobQueue(Protocol):
    """Where the API and CLI hand job records to workers (``service.db.job_queue`` implements it)."""

    async def defer(self, job_id: int, site_id: int | None) -> None: ...


JobKind = Callable[[Engine, Settings, dict[str, Any], Progress], dict[str, Any]]

# kind -> (engine, settings, job params, progress) -> result
JOB_KINDS: dict[str, JobKind] = {
    "process_visit": lambda engine, settings, params, progress: process_visit(
        engine, settings, int(params["visit_id"]), progress
    ),
    "range_fusion": run_range_fusion,
    "seafloor_model": run_seafloor_job,
    # the import runs each new batch's linking job itself (it holds the site's job lock)
    "squidle_import": lambda engine, settings, params, progress: run_squidle_import(
        engine, settings, params, progress, run_linking=lambda job_id: run_job(engine, settings, job_id)
    ),
    "registration": run_registration,
}


def run_job(engine: Engine, settings: Settings, job_id: int) -> str:
    """Run job ``job_id`` to completion; returns its final status."""
    reporter = job_store.JobReporter(engine, job_id)
    record = reporter.start()
    if record is None:
        log.warning("job %s does not exist; nothing to do", job_id)
        return "missing"
    if record.status == "succeeded":
        return "succeeded"
    kind = JOB_KINDS.get(record.kind)
    if kind is None:
        reporter.fail(f"unknown job kind {record.kind!r}")
        return "failed"
    try:
        result = kind(engine, settings, record.params or {}, reporter.progress)
    except job_store.JobCancelled:  # the reporter raised it, and writes nothing more
        log.info("job %s was cancelled; its transaction rolled back", job_id)
        return "cancelled"
    except Exception as exc:  # a job's failure is data for the client, not a crash
        reference = uuid.uuid4().hex[:12]
        log.exception("job %s failed (reference %s)", job_id, reference)
        reporter.fail(f"{describe_failure(exc)} (reference {reference})")
        if record.kind in MODEL_JOB_KINDS and record.kind != "seafloor_model" and record.site_id is not None:
            _queue_model_rebuild(engine, record.site_id, job_id)
        return "failed"
    reporter.succeed(result)
    return "succeeded"


def _queue_model_rebuild(engine: Engine, site_id: int, failed_job: int) -> None:
    """The site's model rebuild that a failed job would have done (and earlier jobs may have left to it)."""
    try:
        queued = rebuild_after_failed_job(engine, site_id)
    except Exception:  # the failure is already recorded; the rebuild can be requested by hand
        log.exception("could not queue the seafloor rebuild after job %s failed", failed_job)
        return
    if queued is not None:
        log.info("job %s failed; seafloor model job %s queued for site %s", failed_job, queued, site_id)


def describe_failure(exc: Exception) -> str:
    """What a client may read of a job's failure: a refusal's own message, the database's one-line
    reason, or "internal error". The traceback, SQL and paths go to the log only, under the reference."""
    if isinstance(exc, ServiceError):
        return exc.message
    if isinstance(exc, DBAPIError | psycopg.Error):
        diag = getattr(exc.orig if isinstance(exc, DBAPIError) else exc, "diag", None)
        primary = getattr(diag, "message_primary", None)
        return f"database error: {primary}" if primary else "database error"
    return "internal error"


def get_job(engine: Engine, job_id: int) -> JobRecord:
    with engine.connect() as conn:
        job = job_store.get_job(conn, job_id)
    if job is None:
        raise NotFound(f"job {job_id} does not exist")
    return job


def list_jobs(
    engine: Engine, site_id: int | None, limit: int, only_sites: Collection[int] | None = None
) -> list[JobRecord]:
    """The newest jobs, of one site or of all (of ``only_sites`` for a site-limited API key)."""
    with engine.connect() as conn:
        return job_store.list_jobs(conn, site_id, limit, None if only_sites is None else sorted(only_sites))
