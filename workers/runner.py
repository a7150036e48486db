"""Running workers: deferring our jobs, recovering lost and stalled ones, the worker loop."""

from __future__ import annotations

import asyncio
import contextlib
import logging

import procrastinate

from service.db.engine import get_engine
from service.db.jobs import claim_lost_jobs, set_procrastinate_id
from service.settings import get_settings
from workers.tasks import RUN_JOB

log = logging.getLogger("benthic.worker")


def job_lock(site_id: int | None) -> str | None:
    """Jobs of one site run one at a time: links read the footprints of every visit of the site."""
    return None if site_id is None else f"site-{site_id}"


async def defer_job(app: procrastinate.App, job_id: int, site_id: int | None) -> int:
    task = app.tasks[RUN_JOB]
    pid = await task.configure(lock=job_lock(site_id)).defer_async(job_id=job_id)
    await asyncio.to_thread(set_procrastinate_id, get_engine(), job_id, pid)
    return pid


async def recover(app: procrastinate.App, stall_seconds: float) -> None:
    """Retry jobs of workers that stopped heartbeating, and defer jobs whose defer was lost."""
    for job in await app.job_manager.get_stalled_jobs(seconds_since_heartbeat=stall_seconds):
        log.warning("retrying stalled job %s (worker %s stopped)", job.id, job.worker_id)
        await app.job_manager.retry_job(job)
    for job_id, _kind, site_id in await asyncio.to_thread(claim_lost_jobs, get_engine(), 10.0):
        log.warning("deferring job %s whose defer was lost", job_id)
        await defer_job(app, job_id, site_id)


async def recovery_loop(app: procrastinate.App, stall_seconds: float, every: float) -> None:
    while True:
        try:
            await recover(app, stall_seconds)
        except Exception:  # keep the loop alive; the next round retries
            log.exception("job recovery round failed")
        await asyncio.sleep(every)


async def run_worker(
    app: procrastinate.App, *, concurrency: int = 1, install_signal_handlers: bool = True
) -> None:
    """The worker loop plus recovery; the app must be open."""
    settings = get_settings()
    stall = settings.job_stall_seconds
    heartbeat = max(0.5, min(10.0, stall / 4))
    recovery = asyncio.create_task(recovery_loop(app, stall, max(1.0, stall / 2)))
    try:
        await app.run_worker_async(
            queues=None,
            concurrency=concurrency,
            install_signal_handlers=install_signal_handlers,
            update_heartbeat_interval=heartbeat,
            stalled_worker_timeout=stall,
            wait=True,
        )
    finally:
        recovery.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await recovery
