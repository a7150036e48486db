"""Registering one visit's point cloud to another's as a job, reading the result, and the site's τ.

Reads like the paper's section "Geometric Reconstruction and Registration": the request checks
the pair and the stages (a configuration of the supplementary table, or an explicit list) and
writes a job → the worker opens both stored clouds and runs the four-stage pipeline
(:func:`service.registration.pipeline.register`: FPFH + RANSAC estimating a similarity, then
coloured ICP with the scale fixed), reporting progress per stage → the similarity, the per-stage
numbers and the final error distribution are stored for the pair.

Registration error. The pipeline reports two distributions of the final stage's correspondence
distances: ``errors`` (each source point's nearest target point, below the largest stage
threshold: the paper's eq. geometric_registration_distance) and ``errors_mutual`` (mutual nearest
neighbours only, which leaves out the spill-over at the edges of the visits' common coverage).
The p99 of ``errors``, the paper's definition, is the pair's t_e (``registration_error_m``); the
mutual one is reported beside it (docs/architecture.md, "Registration").

The site's τ (eq. lower_footprint_iou_estimate): t_e = the largest p99 over the site's registered
pairs (or a given value); a and the FOV from the visit whose footprint short side
2·a·tan(FOV/2) is the smallest (its mean altitude and its camera's FOV along the image's short
side), which is the lowest average altitude when the visits share a camera.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from typing import Any

from sqlalchemy import Engine

from service.db import jobs as job_store
from service.db import point_clouds as cloud_store
from service.db import registrations as registration_store
from service.db.sites import get_site, get_visit, lock_site_shared
from service.domain.jobs import Progress, SubmittedJob
from service.domain.sites import VisitInfo
from service.errors import Conflict, InvalidInput, NotFound
from service.files.point_clouds import open_cloud
from service.geometry.thresholds import footprint_side
from service.registration.pipeline import (
    Cloud,
    RegistrationError,
    RegistrationOptions,
    StageEvent,
    register,
)
from service.registration.site_threshold import short_side_fov_deg, site_iou_threshold
from service.registration.stages import StageConfigError, parse_stages
from service.settings import Settings

log = logging.getLogger("benthic.registration")
JOB_KIND = "registration"


class RegistrationFailed(Conflict):
    """The pipeline ran but found no transform (its message names the stage and the reason)."""


def _pair(engine: Engine, source_visit_id: int, target_visit_id: int) -> tuple[VisitInfo, VisitInfo]:
    if source_visit_id == target_visit_id:
        raise InvalidInput("source and target must be two different visits", field="target_visit_id")
    with engine.connect() as conn:
        source = get_visit(conn, source_visit_id)
        target = get_visit(conn, target_visit_id)
    if source.site_id != target.site_id:
        raise InvalidInput(
            f"visits {source_visit_id} and {target_visit_id} belong to different sites "
            f"({source.site_id}, {target.site_id}); registration pairs visits of one site",
            field="target_visit_id",
        )
    return source, target


def _stages(config: str | None, stages: Sequence[Mapping[str, object]] | None) -> list[dict[str, object]]:
    try:
        return [s.to_dict() for s in parse_stages(config, stages)]
    except StageConfigError as exc:
        field = "config" if config is not None and stages is None else "stages"
        raise InvalidInput(str(exc), field=field) from None


def submit_registration(
    engine: Engine,
    source_visit_id: int,
    target_visit_id: int,
    *,
    config: str | None = None,
    stages: Sequence[Mapping[str, object]] | None = None,
    seed: int = 0,
    actor: str | None = None,
) -> tuple[SubmittedJob, list[dict[str, object]]]:
    """Check the pair, both clouds and the stages, and write the registration job; returns it and
    the stages it will run."""
    plan = _stages(config, stages)
    source, target = _pair(engine, source_visit_id, target_visit_id)
    with engine.begin() as conn:
        clouds = {}
        for role, visit in (("source", source), ("target", target)):
            row = cloud_store.get_cloud(conn, visit.site_id, visit.id)
            if row is None:
                raise Conflict(
                    f"the {role} visit {visit.id} has no point cloud; PUT /v1/visits/{visit.id}/point-cloud first"
                )
            if not row.has_colors and any(s["method"] == "colored_icp" for s in plan):
                raise Conflict(
                    f"the {role} visit {visit.id}'s point cloud has no colours (red, green, blue); "
                    "colored_icp stages need them"
                )
            clouds[role] = row
        if clouds["source"].crs != clouds["target"].crs:
            raise Conflict(
                f"the clouds are in different CRSs (source {clouds['source'].crs}, target "
                f"{clouds['target'].crs}); upload both in one projected CRS"
            )
        job_id = job_store.create_job(
            conn,
            JOB_KIND,
            site_id=source.site_id,
            visit_id=source.id,
            params={
                "source_visit_id": source.id,
                "target_visit_id": target.id,
                "config": config,
                "stages": plan,
                "seed": int(seed),
                "created_by": actor,
            },
            created_by=actor,
        )
        job_store.record_own_id(conn, job_id)
    return SubmittedJob(job_id, source.site_id, defer=True), plan


def _progress_of(progress: Progress) -> Any:
    def on_stage(event: StageEvent) -> None:
        n = event.n_stages
        where = f"stage {event.index + 1}/{n} ({event.stage.method}, voxel {event.stage.voxel_m} m)"
        if event.status == "started":
            progress(0.05 + 0.9 * event.index / n, f"{where}: running")
        else:
            r = event.report
            assert r is not None
            progress(
                0.05 + 0.9 * (event.index + 1) / n,
                f"{where}: fitness {r.fitness:.3f}, inlier RMSE {r.inlier_rmse * 1000:.1f} mm, "
                f"{r.seconds:.1f} s",
            )

    return on_stage


def run_registration(
    engine: Engine, settings: Settings, params: dict[str, Any], progress: Progress
) -> dict[str, Any]:
    """The job: register the source cloud to the target's and store the pair's registration."""
    source_id, target_id = int(params["source_visit_id"]), int(params["target_visit_id"])
    source, target = _pair(engine, source_id, target_id)
    data_dir = settings.resolved_data_dir
    with engine.connect() as conn:
        rows = {
            role: cloud_store.get_cloud(conn, v.site_id, v.id)
            for role, v in (("source", source), ("target", target))
        }
    for role, row in rows.items():
        if row is None:
            raise Conflict(f"the {role} visit's point cloud was removed before the job ran")
    src_row, tgt_row = rows["source"], rows["target"]
    assert src_row is not None and tgt_row is not None
    src = open_cloud(data_dir, src_row.path, source_id)
    tgt = open_cloud(data_dir, tgt_row.path, target_id)
    progress(
        0.02,
        f"registering visit {source_id} ({src.n_points:,d} points) to visit {target_id} "
        f"({tgt.n_points:,d} points)",
    )
    try:
        result = register(
            Cloud.from_file(src),
            Cloud.from_file(tgt),
            stages=params["stages"],
            options=RegistrationOptions(seed=int(params.get("seed", 0))),
            crs=src_row.crs,
            progress=_progress_of(progress),
        )
    except RegistrationError as exc:
        raise RegistrationFailed(str(exc)) from exc
    record = result.to_dict()
    with engine.begin() as conn:
        lock_site_shared(conn, source.site_id)
        get_visit(conn, source_id)
        get_visit(conn, target_id)  # neither was deleted meanwhile
        registration_store.store_registration(
            conn,
            source.site_id,
            source_id,
            target_id,
            job_id=int(params["job_id"]) if "job_id" in params else None,
            config=params.get("config"),
            stages=list(params["stages"]),
            crs=src_row.crs,
            result=record,
            p99_m=result.errors.p99,
            p99_mutual_m=result.errors_mutual.p99,
            source_cloud_version=src_row.version,
            target_cloud_version=tgt_row.version,
            created_by=params.get("created_by"),
        )
    progress(0.98, "stored the registration")
    return {
        "source_visit_id": source_id,
        "target_visit_id": target_id,
        "scale": result.scale,
        "rotation_angle_deg": result.rotation_angle_deg,
        "translation_m": result.translation_m,
        "registration_error_m": result.errors.p99,
        "registration_error_mutual_m": result.errors_mutual.p99,
        "seconds": result.seconds,
        "registration": f"/v1/visit-pairs/{source_id}/{target_id}/registration",
    }


def registration_out(
    row: registration_store.RegistrationRow, current: Mapping[str, str | None]
) -> dict[str, Any]:
    """The wire form of a stored registration (the issue's fields, plus where it came from)."""
    r = dict(row.result)
    return {
        "site_id": row.site_id,
        "source_visit_id": row.source_visit_id,
        "target_visit_id": row.target_visit_id,
        "job_id": row.job_id,
        "config": row.config,
        "crs": row.crs,
        "origin": r["origin"],
        "scale": r["scale"],
        "rotation": r["rotation"],
        "translation": r["translation"],
        "matrix": r["matrix"],
        "rotation_angle_deg": r["rotation_angle_deg"],
        "translation_m": r["translation_m"],
        "stages": r["stages"],
        "errors": r["errors"],
        "errors_mutual": r["errors_mutual"],
        "registration_error_m": row.p99_m,
        "registration_error_definition": "p99 of errors (nearest target point of each final-stage source point)",
        "seed": r.get("seed"),
        "seconds": r.get("seconds"),
        "open3d_version": r.get("open3d_version"),
        "source_cloud_version": row.source_cloud_version,
        "target_cloud_version": row.target_cloud_version,
        "clouds_current": current.get("source") == row.source_cloud_version
        and current.get("target") == row.target_cloud_version,
        "computed_at": row.computed_at.isoformat() if row.computed_at is not None else None,
    }


def get_registration(engine: Engine, source_visit_id: int, target_visit_id: int) -> dict[str, Any]:
    source, target = _pair(engine, source_visit_id, target_visit_id)
    with engine.connect() as conn:
        row = registration_store.get_registration(conn, source.site_id, source.id, target.id)
        current = {
            role: (None if c is None else c.version)
            for role, c in (
                ("source", cloud_store.get_cloud(conn, source.site_id, source.id)),
                ("target", cloud_store.get_cloud(conn, target.site_id, target.id)),
            )
        }
    if row is None:
        raise NotFound(
            f"visit {source_visit_id} has not been registered to visit {target_visit_id}; "
            f"POST /v1/visit-pairs/{source_visit_id}/{target_visit_id}/registration first"
        )
    return registration_out(row, current)


# --------------------------------------------------------------------------------------------------
# τ from the site's own registration


def site_threshold(engine: Engine, site_id: int, registration_error: float | None = None) -> dict[str, Any]:
    """τ by the paper's equation with the site's own inputs, and each input (see the module docstring)."""
    if registration_error is not None and not (math.isfinite(registration_error) and registration_error > 0):
        raise InvalidInput(
            f"registration_error must be a positive finite number of metres (got {registration_error!r})",
            field="registration_error",
        )
    with engine.connect() as conn:
        get_site(conn, site_id)
        pairs = registration_store.site_pair_errors(conn, site_id)
        altitudes = registration_store.visit_mean_altitudes(conn, site_id)
        cameras = {vid: get_visit(conn, vid).camera for vid in altitudes}  # a few rows of a small table
    candidates = [(vid, a, short_side_fov_deg(cameras[vid])) for vid, a in altitudes.items()]
    if not candidates:
        raise Conflict(
            f"site {site_id} has no visit with footprints and altitudes yet; a (the lowest mean altitude) "
            "comes from a linked visit's views"
        )
    visit_id, altitude, fov = min(candidates, key=lambda c: footprint_side(c[1], c[2]))
    try:
        threshold = site_iou_threshold(
            visit_mean_altitudes_m=[altitude],
            fov_deg=fov,
            p99_errors_m=[p.p99_m for p in pairs],
            registration_error_m=registration_error,
        )
    except ValueError as exc:
        if isinstance(exc, InvalidInput):
            raise
        raise Conflict(f"site {site_id}: {exc}") from None
    return {
        "site_id": site_id,
        **threshold.to_dict(),
        "altitude_visit_id": visit_id,
        "footprint_short_side_m": footprint_side(altitude, fov),
        "visit_altitudes": [{"visit_id": v, "mean_altitude_m": a} for v, a in altitudes.items()],
        "pairs": [
            {
                "source_visit_id": p.source_visit_id,
                "target_visit_id": p.target_visit_id,
                "registration_error_m": p.p99_m,
                "registration_error_mutual_m": p.p99_mutual_m,
            }
            for p in pairs
        ],
    }


def site_tau(engine: Engine, *, site_id: int | None = None, visit_id: int | None = None) -> float:
    """τ of the site named by ``site_id`` or by one of its visits (``min_iou=site``)."""
    if site_id is None:
        if visit_id is None:
            raise InvalidInput("min_iou=site needs a request about a site or a visit", field="min_iou")
        with engine.connect() as conn:
            site_id = get_visit(conn, visit_id).site_id
    try:
        return float(site_threshold(engine, site_id)["tau"])
    except Conflict as exc:
        raise InvalidInput(f"min_iou=site: {exc.message}", field="min_iou") from None
