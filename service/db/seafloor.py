"""A site's seafloor model: one row per site (``seafloor_models``), the model as a compressed ``.npz``.

Written by the linking job as its last step and by the ``seafloor_model`` job, in their
transactions; read by ``GET /v1/sites/{id}/seafloor`` and by plans. Every statement pins its site.
"""

from __future__ import annotations

import datetime as dt
import json
from dataclasses import dataclass
from typing import Any

from sqlalchemy import Connection, text

# Jobs whose end changes a site's seafloor model (the linking job rebuilds it as its last step).
MODEL_JOB_KINDS = ("process_visit", "range_fusion", "seafloor_model")


@dataclass(frozen=True)
class ModelInfo:
    """A stored model's numbers, without the grid."""

    site_id: int
    cell_m: float
    max_gap_m: float
    rows: int
    cols: int
    points: int
    views: int
    modelled_area_m2: float
    visit_versions: dict[str, int]
    metadata: dict[str, Any]
    job_id: int | None
    built_at: dt.datetime


_INFO = "site_id, cell_m, max_gap_m, rows, cols, points, views, modelled_area_m2, visit_versions, metadata, job_id, built_at"


def replace_model(
    conn: Connection,
    site_id: int,
    *,
    data: bytes,
    metadata: dict[str, Any],
    visit_versions: dict[str, int],
    job_id: int | None,
) -> None:
    """Store the site's model (replacing the one before) in the caller's transaction."""
    grid = metadata["grid"]
    conn.execute(text("DELETE FROM seafloor_models WHERE site_id = :s"), {"s": site_id})
    conn.execute(
        text(
            "INSERT INTO seafloor_models (site_id, cell_m, max_gap_m, rows, cols, points, views, "
            "modelled_area_m2, visit_versions, metadata, model, job_id) VALUES (:s, :cell, :gap, :rows, "
            ":cols, :points, :views, :area, CAST(:versions AS jsonb), CAST(:meta AS jsonb), :data, :job)"
        ),
        {
            "s": site_id,
            "cell": grid["cell_m"],
            "gap": metadata["max_gap_m"],
            "rows": grid["rows"],
            "cols": grid["cols"],
            "points": metadata["points"],
            "views": metadata["views"],
            "area": metadata["modelled_area_m2"],
            "versions": json.dumps(visit_versions),
            "meta": json.dumps(metadata),
            "data": data,
            "job": job_id,
        },
    )


def delete_model(conn: Connection, site_id: int) -> None:
    conn.execute(text("DELETE FROM seafloor_models WHERE site_id = :s"), {"s": site_id})


def model_info(conn: Connection, site_id: int) -> ModelInfo | None:
    row = conn.execute(
        text(f"SELECT {_INFO} FROM seafloor_models WHERE site_id = :s"), {"s": site_id}
    ).first()
    return None if row is None else ModelInfo(**row._asdict())


def load_model_data(conn: Connection, site_id: int) -> tuple[bytes, dt.datetime] | None:
    """The stored ``.npz`` and when it was built, or None."""
    row = conn.execute(
        text("SELECT model, built_at FROM seafloor_models WHERE site_id = :s"), {"s": site_id}
    ).first()
    return None if row is None else (bytes(row.model), row.built_at)


def pending_model_job(conn: Connection, site_id: int) -> int | None:
    """The oldest queued or running job of the site whose end rebuilds its model, or None."""
    return conn.execute(
        text(
            "SELECT min(id) FROM jobs WHERE site_id = :s AND status IN ('queued', 'running') AND kind = ANY(:k)"
        ),
        {"s": site_id, "k": list(MODEL_JOB_KINDS)},
    ).scalar()


def next_model_job(conn: Connection, site_id: int) -> int | None:
    """The oldest queued (not yet started) job of the site whose end rebuilds its model, or None.

    Jobs of one site run one at a time in id order, so such a job starts after the caller's job
    commits and rebuilds the model from every visit as they are then."""
    return conn.execute(
        text("SELECT min(id) FROM jobs WHERE site_id = :s AND status = 'queued' AND kind = ANY(:k)"),
        {"s": site_id, "k": list(MODEL_JOB_KINDS)},
    ).scalar()


def queued_model_job(conn: Connection, site_id: int) -> int | None:
    """A queued (not yet started) ``seafloor_model`` job of the site, row-locked, or None: a new
    request joins it (the lock makes the worker's start wait for the request's commit)."""
    return conn.execute(
        text(
            "SELECT id FROM jobs WHERE site_id = :s AND kind = 'seafloor_model' AND status = 'queued' "
            "ORDER BY id DESC LIMIT 1 FOR UPDATE"
        ),
        {"s": site_id},
    ).scalar()


def visit_versions(conn: Connection, site_id: int) -> dict[str, int]:
    """{visit id: content_version} of the site's visits (the state a model is built from)."""
    rows = conn.execute(
        text("SELECT id, content_version FROM visits WHERE site_id = :s ORDER BY id"), {"s": site_id}
    ).all()
    return {str(r.id): int(r.content_version) for r in rows}
