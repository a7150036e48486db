"""Job status and progress."""

from __future__ import annotations

from dataclasses import asdict
from typing import Annotated

from fastapi import APIRouter, Query, Request
from starlette.concurrency import run_in_threadpool

from service.api.dependencies import EngineDep
from service.api.job_watch import JobWatch
from service.api.schemas import JobOut
from service.api.security import PrincipalDep
from service.domain.jobs import FINISHED_STATUSES
from service.pipelines import jobs as uc

router = APIRouter(prefix="/v1", tags=["jobs"])


MAX_WAIT_S = 60.0


@router.get("/jobs/{job_id}", response_model=JobOut)
async def job_status(
    job_id: int,
    engine: EngineDep,
    request: Request,
    wait_s: Annotated[
        float,
        Query(
            ge=0,
            le=MAX_WAIT_S,
            description="a long poll: while the job is queued or running, answer once its status, "
            f"progress or message changes, or after this many seconds (at most {MAX_WAIT_S:g}); "
            "0 answers at once",
        ),
    ] = 0.0,
) -> JobOut:
    """status queued | running | succeeded | failed | cancelled, progress in [0, 1], message, error.

    A client waiting for a job passes ``wait_s`` and asks again when the answer comes: it sees
    every change as soon as the server does, with a request per change instead of one per poll."""
    job = await run_in_threadpool(uc.get_job, engine, job_id)
    if wait_s > 0 and job.status not in FINISHED_STATUSES:
        watch: JobWatch = request.app.state.job_watch
        await watch.until_changed(job_id, (job.status, job.progress, job.message), wait_s)
        job = await run_in_threadpool(uc.get_job, engine, job_id)
    return JobOut(**asdict(job))


@router.get("/jobs", response_model=list[JobOut])
def list_jobs(
    engine: EngineDep,
    principal: PrincipalDep,
    site_id: Annotated[int | None, Query(ge=1, le=2**31 - 1, description="only jobs of this site")] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
) -> list[JobOut]:
    """The newest jobs first, of one site or of all (a site-limited API key sees its sites')."""
    return [JobOut(**asdict(j)) for j in uc.list_jobs(engine, site_id, limit, principal.site_ids)]
