"""Processing a visit: its footprints, then its links to every other visit of the site.

Reads like the method (the paper, "Estimating Image Seafloor Footprints" then "Evaluation
Protocol"): load the views → compute the footprints → store them with the visit's coverage →
for each other visit of the site: candidate pairs (an in-memory STRtree by default), exact IoU,
keep IoU > the stored floor, store with the pair's statistics → rebuild the site's seafloor model
(left to the next queued job of the site when there is one).
Every step replaces what it writes, so a retried (crashed) job leaves no duplicates
(docs/architecture.md, "How a job runs").
"""

from __future__ import annotations

import time
from typing import Any

from sqlalchemy import Connection, Engine

from service.db import footprints as footprint_store
from service.db import jobs as job_store
from service.db import links as link_store
from service.db.coverage import replace_coverage
from service.db.engine import set_local_timeout
from service.db.sites import (
    content_version,
    get_visit,
    lock_site_shared,
    set_linked_version,
    site_frame,
    site_visits,
)
from service.db.views import load_views
from service.domain.jobs import Progress, SubmittedJob
from service.geometry import polygon_iou, quad_union, seafloor
from service.geometry.footprints import footprints_for_views
from service.pipelines.seafloor import rebuild_or_leave_to_next
from service.settings import Settings


def warm_up() -> None:
    """Load the numba kernels of the linking job (the IoU clipper, the coverage union, the seafloor
    gridding) into this process. ``benthic serve`` and ``benthic worker`` call it at start-up,
    before they serve or take a job, so the first job does not spend ~0.75 s loading them from
    numba's cache."""
    polygon_iou.warm_up()
    quad_union.warm_up()
    seafloor.warm_up()


def process_visit(engine: Engine, settings: Settings, visit_id: int, progress: Progress) -> dict[str, Any]:
    """Footprints, coverage, links to every other visit, the pairs' statistics and, last, the site's
    seafloor model (:mod:`service.pipelines.seafloor`), all in one transaction.

    Readers see the previous complete state until the commit, and a failure (or a cancellation)
    leaves it untouched: the visit's ``linked_version`` then still lags its views, so re-sending the
    views runs the job again (docs/architecture.md, "How a job runs"). The job holds a share lock of
    its site, so deleting the site or a visit waits for the transaction's end.
    """
    with engine.begin() as conn:
        set_local_timeout(conn, "statement_timeout", settings.job_statement_timeout_s)
        visit = get_visit(conn, visit_id)
        lock_site_shared(conn, visit.site_id)
        version = content_version(conn, visit_id)
        frame = site_frame(conn, visit.site_id)
        stored = load_views(conn, visit.site_id, visit_id)
        if frame is None or len(stored.ids) == 0:
            set_linked_version(conn, visit_id, version)
            return {"views": 0, "footprints": 0, "pairs": [], "version": version}
        progress(0.05, f"computing {len(stored.ids)} footprints")
        batch = footprints_for_views(stored.table, visit.camera, visit.extrinsics, frame)
        footprint_store.replace_footprints(conn, visit.site_id, visit_id, stored.ids, batch)
        replace_coverage(
            conn,
            visit.site_id,
            visit_id,
            batch.corners_local[..., [1, 0]],
            frame,
            stored.table.altitude,
            batch.width_m,
        )
        others = [v for v, _, _ in site_visits(conn, visit.site_id) if v != visit_id]
        progress(0.3, f"{len(stored.ids)} footprints; linking to {len(others)} visits")
        if settings.test_pause_after_footprints_s:
            time.sleep(settings.test_pause_after_footprints_s)
        pairs = []
        own = footprint_store.load_footprints(conn, visit.site_id, visit_id) if others else None
        for i, other in enumerate(others):
            n = link_store.compute_pair_links(
                conn,
                visit.site_id,
                visit_id,
                other,
                settings.stored_min_iou,
                candidates=settings.link_candidates,
                summary_min_iou=settings.default_min_iou,
                footprints_x=own,
            )
            pairs.append({"visit_id": other, "links": n})
            progress(0.3 + 0.65 * (i + 1) / len(others), f"linked to visit {other}: {n} links")
        progress(0.96, "rebuilding the site's seafloor model")
        seafloor = rebuild_or_leave_to_next(conn, visit.site_id)
        set_linked_version(conn, visit_id, version)
        progress(0.98, "committing footprints, links and the seafloor model")
    return {
        "views": len(stored.ids),
        "footprints": len(stored.ids),
        "pairs": pairs,
        "version": version,
        "seafloor": seafloor,
    }


def submit_linking(
    conn: Connection,
    site_id: int,
    visit_id: int,
    changed: bool,
    params: dict[str, Any],
    unchanged_message: str,
    created_by: str | None = None,
) -> SubmittedJob:
    """The linking job for a request that wrote (or re-sent) a visit's views, in the request's transaction.

    - A queued job of the visit has not read the views yet: the request joins it (its row lock makes
      the worker's start wait for this commit).
    - A running job read the views before this request: joined only when nothing changed.
    - Otherwise a new job, unless nothing changed and the stored footprints and links are of the
      current views (then it is recorded as succeeded at once).
    """
    pending = job_store.pending_job(conn, site_id, visit_id, "process_visit")
    if pending is not None and (pending[1] == "queued" or not changed):
        return SubmittedJob(pending[0], site_id, defer=False, status=pending[1], joined=True)
    needs = changed or not job_store.links_are_current(conn, site_id, visit_id)
    job_id = job_store.create_job(
        conn, "process_visit", site_id=site_id, visit_id=visit_id, params=params, created_by=created_by
    )
    if not needs:
        job_store.finish_unchanged(conn, job_id, unchanged_message)
        return SubmittedJob(job_id, site_id, defer=False, status="succeeded")
    return SubmittedJob(job_id, site_id, defer=True)
