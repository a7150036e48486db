"""A job as clients see it: what it does, how far it got, and how it ended."""

from __future__ import annotations

import datetime as dt
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

JOB_STATUSES = ("queued", "running", "succeeded", "failed", "cancelled")
FINISHED_STATUSES = ("succeeded", "failed", "cancelled")  # a job in one of these no longer changes


@dataclass
class JobRecord:
    id: int
    kind: str
    status: str
    progress: float
    message: str | None
    error: str | None
    attempts: int
    site_id: int | None
    visit_id: int | None
    params: dict[str, Any] | None
    result: dict[str, Any] | None
    created_at: dt.datetime | None
    started_at: dt.datetime | None
    finished_at: dt.datetime | None
    created_by: str | None = None  # name of the API key that made the job


@dataclass(frozen=True)
class SubmittedJob:
    """The job a request started or joined.

    ``defer``: a new job record that the workers must be handed; ``status``: queued, running or (for
    a request that changed nothing) succeeded; ``joined``: an existing job of the visit does the work.
    """

    job_id: int
    site_id: int
    defer: bool
    status: str = "queued"
    joined: bool = False


# A job reports progress as (fraction in [0, 1], message).
Progress = Callable[[float, str], None]
