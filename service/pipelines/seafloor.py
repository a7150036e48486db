"""A site's seafloor model (issue 12): rebuilt when its visits change, served as GeoTIFF, PNG and JSON.

The model is the gridded seafloor of :mod:`service.geometry.seafloor` (every view's corner points
and nadir point; the paper's inverse projection, eqs. inverse_projective_mapping and
transform_point_camera_to_local). It is rebuilt:

- by the linking job (``process_visit``) as its last step, in the job's transaction, so the model
  belongs to the footprints and links readers see; when another job of the site is already
  queued, the last of them rebuilds it once (:func:`rebuild_or_leave_to_next`);
- by a ``seafloor_model`` job (``POST /v1/sites/{id}/seafloor``, and after a visit is deleted).

Jobs of one site run one at a time, so two rebuilds never race. A rebuild keeps the site's cell
size and gap limit unless the job names new ones. While a site has no model yet, readers get
:class:`~service.errors.Conflict` (a job that will build it is queued or running) or
:class:`~service.errors.NotFound` (nothing will).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy import Connection, Engine

from service.db import jobs as job_store
from service.db import seafloor as store
from service.db.sites import get_site, list_visits, lock_site_shared, site_frame
from service.db.views import load_views
from service.domain.jobs import Progress, SubmittedJob
from service.errors import Conflict, InvalidInput, NotFound
from service.geometry.seafloor import DEFAULT_CELL_M, DEFAULT_MAX_GAP_M, SeafloorModel, model_from_visits
from service.planning.rasters import seafloor_metadata
from service.settings import Settings

MIN_CELL_M, MAX_CELL_M = 0.05, 10.0
MAX_CELLS = 16_000_000  # 1 km × 1 km at 0.25 m; a larger site gets coarser cells (see grid_cell)


def grid_cell(cell_m: float, extent_n_m: float, extent_e_m: float) -> float:
    """``cell_m``, doubled until the grid over the extent has at most :data:`MAX_CELLS` cells."""
    while (extent_n_m / cell_m + 1) * (extent_e_m / cell_m + 1) > MAX_CELLS:
        cell_m *= 2.0
    return cell_m


def rebuild_seafloor(
    conn: Connection,
    site_id: int,
    *,
    cell_m: float | None = None,
    max_gap_m: float | None = None,
    job_id: int | None = None,
) -> dict[str, Any]:
    """Rebuild and store the site's model from every visit's views, in the caller's transaction
    (which holds the site's job lock). Returns what a job reports; no model when no view has a
    corner range or an altitude."""
    frame = site_frame(conn, site_id)
    before = store.model_info(conn, site_id)
    cell = cell_m if cell_m is not None else (before.cell_m if before else DEFAULT_CELL_M)
    gap = max_gap_m if max_gap_m is not None else (before.max_gap_m if before else DEFAULT_MAX_GAP_M)
    versions = store.visit_versions(conn, site_id)
    visits = [v for v in list_visits(conn, site_id) if v.views > 0]
    if frame is None or not visits:
        store.delete_model(conn, site_id)
        return {"built": False, "reason": "the site has no views"}
    stored = [load_views(conn, site_id, v.id) for v in visits]
    north = np.concatenate([s.north for s in stored])
    east = np.concatenate([s.east for s in stored])
    ranges = np.concatenate(
        [s.table.altitude for s in stored]
        + [np.ravel(s.table.corner_ranges) for s in stored if s.table.corner_ranges is not None]
    )
    ranges = ranges[np.isfinite(ranges)]
    reach = float(ranges.max()) if ranges.size else 0.0  # a footprint lies within its range of the camera
    cell = grid_cell(cell, float(np.ptp(north)) + 2 * reach, float(np.ptp(east)) + 2 * reach)
    try:
        model = model_from_visits(
            [(s.table, v.camera, v.extrinsics) for s, v in zip(stored, visits, strict=True)],
            frame,
            cell_m=cell,
            max_gap_m=gap,
            sources=[f"visit {v.id} ({v.name})" for v in visits],
        )
    except ValueError as exc:  # no seafloor points: no view has corner ranges or an altitude
        store.delete_model(conn, site_id)
        return {"built": False, "reason": str(exc)}
    metadata = seafloor_metadata(model)
    store.replace_model(
        conn,
        site_id,
        data=model.to_npz(),
        metadata=metadata,
        visit_versions={str(v.id): versions[str(v.id)] for v in visits},
        job_id=job_id,
    )
    return {
        "built": True,
        "rows": model.shape[0],
        "cols": model.shape[1],
        "cell_m": model.cell_m,
        "points": model.n_points,
        "views": model.n_views,
        "modelled_area_m2": model.modelled_area_m2,
    }


def rebuild_or_leave_to_next(conn: Connection, site_id: int) -> dict[str, Any]:
    """The last step of a job that changed a site's views (``process_visit``): rebuild the model,
    unless a queued job of the site will rebuild it anyway.

    Visits posted one after another queue one linking job each; a rebuild per job would grid the
    site's views once per visit (quadratic in the visits). The queued job starts after this one
    commits (jobs of a site run one at a time) and rebuilds from every visit, so meanwhile the
    model reads as not up to date with that job pending (``seafloor_state``). Should that job fail,
    :func:`rebuild_after_failed_job` queues a ``seafloor_model`` job in its place."""
    later = store.next_model_job(conn, site_id)
    if later is not None:
        return {
            "built": False,
            "rebuilt_by_job": later,
            "reason": f"job {later} of this site is queued and rebuilds the model from every visit",
        }
    return rebuild_seafloor(conn, site_id)


def _viewed_versions(conn: Connection, site_id: int) -> dict[str, int]:
    """The view versions of the site's visits that hold views, as a model records them."""
    return {k: v for k, v in store.visit_versions(conn, site_id).items() if v > 0}


def rebuild_after_failed_job(engine: Engine, site_id: int) -> int | None:
    """After a job that would have rebuilt the site's model failed (its transaction rolled back):
    a ``seafloor_model`` job when the model is behind the visits and no other job will rebuild
    it, else None. Earlier jobs may have left their rebuild to the failed one
    (:func:`rebuild_or_leave_to_next`). The job row is not deferred here: the workers' sweep
    defers rows whose defer is missing (docs/architecture.md, "How a job runs")."""
    with engine.begin() as conn:
        if store.pending_model_job(conn, site_id) is not None:
            return None
        info = store.model_info(conn, site_id)
        current = _viewed_versions(conn, site_id)
        behind = bool(current) if info is None else current != info.visit_versions
        if not behind:
            return None
        return submit_seafloor_job(conn, site_id).job_id


def run_seafloor_job(
    engine: Engine, settings: Settings, params: dict[str, Any], progress: Progress
) -> dict[str, Any]:
    """The ``seafloor_model`` job kind: rebuild the site's model in one transaction."""
    site_id = int(params["site_id"])
    with engine.begin() as conn:
        lock_site_shared(conn, site_id)
        progress(0.1, f"rebuilding the seafloor model of site {site_id}")
        result = rebuild_seafloor(
            conn,
            site_id,
            cell_m=params.get("cell_m"),
            max_gap_m=params.get("max_gap_m"),
            job_id=params.get("job_id"),
        )
        progress(0.95, "storing the seafloor model")
    return result


def check_grid(cell_m: float | None, max_gap_m: float | None) -> None:
    if cell_m is not None and not MIN_CELL_M <= cell_m <= MAX_CELL_M:
        raise InvalidInput(f"must be within {MIN_CELL_M:g}-{MAX_CELL_M:g} m, got {cell_m:g}", field="cell_m")
    if max_gap_m is not None and not 0 <= max_gap_m <= 100:
        raise InvalidInput(f"must be within 0-100 m, got {max_gap_m:g}", field="max_gap_m")


def submit_seafloor_job(
    conn: Connection,
    site_id: int,
    *,
    cell_m: float | None = None,
    max_gap_m: float | None = None,
    actor: str | None = None,
) -> SubmittedJob:
    """A ``seafloor_model`` job of the site in the caller's transaction; a request without grid
    settings joins a queued one."""
    check_grid(cell_m, max_gap_m)
    if cell_m is None and max_gap_m is None:
        queued = store.queued_model_job(conn, site_id)
        if queued is not None:
            return SubmittedJob(queued, site_id, defer=False, status="queued", joined=True)
    params: dict[str, Any] = {"site_id": site_id}
    if cell_m is not None:
        params["cell_m"] = cell_m
    if max_gap_m is not None:
        params["max_gap_m"] = max_gap_m
    job_id = job_store.create_job(
        conn, "seafloor_model", site_id=site_id, visit_id=None, params=params, created_by=actor
    )
    job_store.record_own_id(conn, job_id)
    return SubmittedJob(job_id, site_id, defer=True)


def request_rebuild(
    engine: Engine, site_id: int, cell_m: float | None, max_gap_m: float | None, actor: str | None = None
) -> SubmittedJob:
    with engine.begin() as conn:
        get_site(conn, site_id)
        return submit_seafloor_job(conn, site_id, cell_m=cell_m, max_gap_m=max_gap_m, actor=actor)


def _missing(conn: Connection, site_id: int) -> Exception:
    """Why a site has no model: a job will build it (Conflict) or nothing will (NotFound)."""
    pending = store.pending_model_job(conn, site_id)
    if pending is not None:
        return Conflict(
            f"site {site_id} has no seafloor model yet: job {pending} will build it; poll /v1/jobs/{pending}",
            job_id=pending,
        )
    if not any(v > 0 for v in store.visit_versions(conn, site_id).values()):
        return NotFound(f"site {site_id} has no seafloor model: it has no views yet")
    return NotFound(
        f"site {site_id} has no seafloor model: its visits hold no seafloor points (no corner ranges and no "
        f"altitudes); POST /v1/sites/{site_id}/seafloor rebuilds it"
    )


@dataclass
class SeafloorState:
    info: store.ModelInfo
    up_to_date: bool  # built from every visit's current views and no job will change it
    pending_job_id: int | None


def seafloor_state(engine: Engine, site_id: int) -> SeafloorState:
    with engine.connect() as conn:
        get_site(conn, site_id)
        info = store.model_info(conn, site_id)
        if info is None:
            raise _missing(conn, site_id)
        pending = store.pending_model_job(conn, site_id)
        current = _viewed_versions(conn, site_id)
    return SeafloorState(info, pending is None and current == info.visit_versions, pending)


def seafloor_model(engine: Engine, site_id: int) -> SeafloorModel:
    """The site's stored model (NotFound / Conflict while it has none)."""
    with engine.connect() as conn:
        get_site(conn, site_id)
        stored = store.load_model_data(conn, site_id)
        if stored is None:
            raise _missing(conn, site_id)
    return SeafloorModel.from_npz(stored[0])


def stored_model(conn: Connection, site_id: int) -> tuple[SeafloorModel, Any]:
    """(model, built_at) in the caller's connection; Conflict when the site has none (a plan needs it)."""
    stored = store.load_model_data(conn, site_id)
    if stored is None:
        exc = _missing(conn, site_id)
        raise exc if isinstance(exc, Conflict) else Conflict(exc.args[0])
    return SeafloorModel.from_npz(stored[0]), stored[1]
