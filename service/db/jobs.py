"""Our job records: status, progress and errors that clients poll (``GET /v1/jobs/{id}``).

A job row is written in the same transaction as the data it will process (an outbox): the
procrastinate job is deferred right after commit, and a worker sweep defers any job whose
defer was lost, so an accepted request is never forgotten.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from sqlalchemy import Connection, Engine, text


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
    created_at: Any
    started_at: Any
    finished_at: Any

    def as_dict(self) -> dict[str, Any]:
        out = {
            k: getattr(self, k)
            for k in (
                "id",
                "kind",
                "status",
                "progress",
                "message",
                "error",
                "attempts",
                "site_id",
                "visit_id",
                "params",
                "result",
            )
        }
        for k in ("created_at", "started_at", "finished_at"):
            v = getattr(self, k)
            out[k] = v.isoformat() if v is not None else None
        return out


def create_job(
    conn: Connection,
    kind: str,
    *,
    site_id: int | None,
    visit_id: int | None,
    params: dict[str, Any] | None = None,
) -> int:
    return int(
        conn.execute(
            text(
                "INSERT INTO jobs (kind, site_id, visit_id, params) VALUES (:k, :s, :v, CAST(:p AS jsonb)) RETURNING id"
            ),
            {"k": kind, "s": site_id, "v": visit_id, "p": json.dumps(params or {})},
        ).scalar_one()
    )


def get_job(conn: Connection, job_id: int) -> JobRecord | None:
    row = conn.execute(
        text(
            "SELECT id, kind, status, progress, message, error, attempts, site_id, visit_id, params, result, "
            "created_at, started_at, finished_at FROM jobs WHERE id = :id"
        ),
        {"id": job_id},
    ).first()
    return None if row is None else JobRecord(**row._asdict())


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


class JobReporter:
    """Progress reporting from inside a task; each update is its own short transaction."""

    def __init__(self, engine: Engine, job_id: int) -> None:
        self.engine = engine
        self.job_id = job_id

    def start(self) -> JobRecord | None:
        with self.engine.begin() as conn:
            conn.execute(
                text(
                    "UPDATE jobs SET status = 'running', attempts = attempts + 1, started_at = now(), "
                    "heartbeat_at = now(), error = NULL, progress = 0 WHERE id = :id AND status <> 'succeeded'"
                ),
                {"id": self.job_id},
            )
            return get_job(conn, self.job_id)

    def progress(self, fraction: float, message: str) -> None:
        with self.engine.begin() as conn:
            conn.execute(
                text("UPDATE jobs SET progress = :p, message = :m, heartbeat_at = now() WHERE id = :id"),
                {"p": max(0.0, min(1.0, fraction)), "m": message, "id": self.job_id},
            )

    def succeed(self, result: dict[str, Any]) -> None:
        with self.engine.begin() as conn:
            conn.execute(
                text(
                    "UPDATE jobs SET status = 'succeeded', progress = 1, message = 'done', result = CAST(:r AS jsonb), "
                    "finished_at = now(), heartbeat_at = now() WHERE id = :id"
                ),
                {"r": json.dumps(result), "id": self.job_id},
            )

    def fail(self, error: str) -> None:
        with self.engine.begin() as conn:
            conn.execute(
                text(
                    "UPDATE jobs SET status = 'failed', error = :e, finished_at = now(), heartbeat_at = now() "
                    "WHERE id = :id"
                ),
                {"e": error, "id": self.job_id},
            )


def ground_truth_is_current(conn: Connection, visit_id: int) -> bool:
    """True when every view of the visit has a footprint and no job of the visit is queued or running."""
    missing = conn.execute(
        text(
            "SELECT count(*) FROM views v LEFT JOIN footprints f ON f.site_id = v.site_id AND f.view_id = v.id "
            "WHERE v.visit_id = :v AND f.view_id IS NULL"
        ),
        {"v": visit_id},
    ).scalar_one()
    pending = conn.execute(
        text("SELECT count(*) FROM jobs WHERE visit_id = :v AND status IN ('queued', 'running')"),
        {"v": visit_id},
    ).scalar_one()
    return not missing and not pending
