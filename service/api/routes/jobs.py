"""Job status and progress."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query
from sqlalchemy import text

from service.api.dependencies import EngineDep
from service.api.schemas import JobOut
from service.db.jobs import get_job
from service.db.sites import NotFound

router = APIRouter(prefix="/v1", tags=["jobs"])


@router.get("/jobs/{job_id}", response_model=JobOut)
def job_status(job_id: int, engine: EngineDep) -> JobOut:
    """status queued | running | succeeded | failed, progress in [0, 1], message, error."""
    with engine.connect() as conn:
        job = get_job(conn, job_id)
    if job is None:
        raise NotFound(f"job {job_id} does not exist")
    return JobOut(**job.as_dict())


@router.get("/jobs", response_model=list[JobOut])
def list_jobs(
    engine: EngineDep, site_id: int | None = None, limit: Annotated[int, Query(ge=1, le=1000)] = 100
) -> list[JobOut]:
    with engine.connect() as conn:
        ids = (
            conn.execute(
                text(
                    "SELECT id FROM jobs WHERE (CAST(:s AS int) IS NULL OR site_id = :s) ORDER BY id DESC LIMIT :l"
                ),
                {"s": site_id, "l": max(1, min(limit, 1000))},
            )
            .scalars()
            .all()
        )
        return [JobOut(**get_job(conn, i).as_dict()) for i in ids]  # type: ignore[union-attr]
