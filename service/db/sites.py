"""Sites and visits: creation, lookups with their counts, the site frame, and site deletion.

``sites`` and ``visits`` are small tables (a Citus reference table each in docs/scaling.md);
every statement here that reads a growing table (views, footprints, ...) filters on ``site_id``.
"""

from __future__ import annotations

import datetime as dt
import json
from typing import Any

import numpy as np
from sqlalchemy import Connection, text
from sqlalchemy.engine import Row
from sqlalchemy.exc import OperationalError

from service.db.engine import set_local_timeout
from service.domain.sites import NO_PORTAL, Site, VisitInfo, VisitPortal
from service.errors import Conflict, NotFound
from service.geometry.camera_model import Camera, Extrinsics
from service.geometry.geodesy import LocalFrame

_VISIT_COLUMNS = (
    "v.id, v.site_id, v.name, v.date, v.camera_width, v.camera_height, v.fx, v.fy, v.cx, v.cy, v.r_vc, v.t_vc, "
    "v.key, v.platform, v.campaign_key, v.campaign_name, v.external_id"
)

# Views and footprints per visit of one site, in one pass over each table.
_VISIT_COUNTS = (
    "LEFT JOIN (SELECT visit_id, count(*) AS n FROM views WHERE site_id = :s GROUP BY visit_id) vc "
    "ON vc.visit_id = v.id "
    "LEFT JOIN (SELECT visit_id, count(*) AS n FROM footprints WHERE site_id = :s GROUP BY visit_id) fc "
    "ON fc.visit_id = v.id"
)


def _visit(row: Row[Any], views: int = 0, footprints: int = 0) -> VisitInfo:
    camera = Camera(row.camera_width, row.camera_height, row.fx, row.fy, row.cx, row.cy)
    extrinsics = Extrinsics(
        np.asarray(row.r_vc, dtype=np.float64).reshape(3, 3), np.asarray(row.t_vc, dtype=np.float64)
    )
    portal = VisitPortal(row.key, row.platform, row.campaign_key, row.campaign_name, row.external_id)
    return VisitInfo(row.id, row.site_id, row.name, row.date, camera, extrinsics, views, footprints, portal)


def get_visit(conn: Connection, visit_id: int) -> VisitInfo:
    row = conn.execute(
        text(f"SELECT {_VISIT_COLUMNS} FROM visits v WHERE v.id = :id"), {"id": visit_id}
    ).first()
    if row is None:
        raise NotFound(f"visit {visit_id} does not exist")
    return _visit(row)


def get_visit_counted(conn: Connection, visit_id: int) -> VisitInfo:
    """The visit with its numbers of views and footprints."""
    site_id = get_visit(conn, visit_id).site_id
    row = conn.execute(
        text(
            f"SELECT {_VISIT_COLUMNS}, coalesce(vc.n, 0) AS n_views, coalesce(fc.n, 0) AS n_footprints "
            f"FROM visits v {_VISIT_COUNTS} WHERE v.site_id = :s AND v.id = :id"
        ),
        {"s": site_id, "id": visit_id},
    ).one()
    return _visit(row, row.n_views, row.n_footprints)


def visit_id_by_key(conn: Connection, site_id: int, key: str) -> int | None:
    """The visit of the site with this portal key, if any."""
    return conn.execute(
        text("SELECT id FROM visits WHERE site_id = :s AND key = :k"), {"s": site_id, "k": key}
    ).scalar()


def list_visits(conn: Connection, site_id: int) -> list[VisitInfo]:
    """The site's visits, oldest first, with their counts (one statement)."""
    rows = conn.execute(
        text(
            f"SELECT {_VISIT_COLUMNS}, coalesce(vc.n, 0) AS n_views, coalesce(fc.n, 0) AS n_footprints "
            f"FROM visits v {_VISIT_COUNTS} WHERE v.site_id = :s ORDER BY v.date, v.id"
        ),
        {"s": site_id},
    ).all()
    return [_visit(r, r.n_views, r.n_footprints) for r in rows]


def create_visit(
    conn: Connection,
    site_id: int,
    name: str,
    date: dt.date,
    camera: Camera,
    extrinsics: Extrinsics,
    created_by: str | None = None,
    portal: VisitPortal = NO_PORTAL,
) -> int:
    get_site(conn, site_id)
    if conn.execute(
        text("SELECT 1 FROM visits WHERE site_id = :s AND name = :n"), {"s": site_id, "n": name}
    ).first():
        raise Conflict(f"site {site_id} already has a visit named {name!r}")
    return int(
        conn.execute(
            text(
                "INSERT INTO visits (site_id, name, date, camera_width, camera_height, fx, fy, cx, cy, r_vc, t_vc, "
                "created_by, key, platform, campaign_key, campaign_name, external_id) VALUES (:s, :n, :d, :w, :h, "
                ":fx, :fy, :cx, :cy, :r, :t, :by, :key, :platform, :ckey, :cname, :ext) RETURNING id"
            ),
            {
                "key": portal.key,
                "platform": portal.platform,
                "ckey": portal.campaign_key,
                "cname": portal.campaign_name,
                "ext": portal.external_id,
                "by": created_by,
                "s": site_id,
                "n": name,
                "d": date,
                "w": camera.width,
                "h": camera.height,
                "fx": camera.fx,
                "fy": camera.fy,
                "cx": camera.cx,
                "cy": camera.cy,
                "r": extrinsics.rotation.ravel().tolist(),
                "t": extrinsics.translation.tolist(),
            },
        ).scalar_one()
    )


def lock_visit(conn: Connection, visit_id: int) -> None:
    """Serialise writers of one visit's views for the rest of the transaction.

    The site's lock comes first (always site, then visit, as a deletion takes them): a deletion,
    which takes the site exclusively, then waits for the writer's commit, and a writer that comes
    after it finds the visit gone. That is what keeps a view from outliving its visit; no foreign
    key checks it row by row (migration 0018).

    The site's lock is a share lock (:func:`lock_site_shared`, compatible with running jobs and
    other writers), except while the site has no frame yet: then this writer may set it
    (:func:`ensure_site_frame` updates the site's row), so it takes the row lock an update takes
    (``FOR NO KEY UPDATE``) at once. Two first writers then queue at the site instead of each
    holding a share lock the other's update waits for while it waits for the visit (a deadlock)."""
    row = conn.execute(
        text(
            "SELECT v.site_id, s.origin_lat IS NULL AS unframed FROM visits v "
            "JOIN sites s ON s.id = v.site_id WHERE v.id = :v"
        ),
        {"v": visit_id},
    ).first()
    if row is not None:  # a site deleted meanwhile leaves no visit: the statement below says so
        _lock_site_row(conn, row.site_id, "NO KEY UPDATE" if row.unframed else "SHARE")
    if conn.execute(text("SELECT 1 FROM visits WHERE id = :v FOR UPDATE"), {"v": visit_id}).first() is None:
        raise NotFound(f"visit {visit_id} does not exist")


def _site_query(where: str) -> str:
    return (
        "SELECT s.id, s.name, s.description, s.origin_lat, s.origin_lon, count(v.id) AS visits "
        f"FROM sites s LEFT JOIN visits v ON v.site_id = s.id {where} GROUP BY s.id ORDER BY s.id"
    )


def get_site(conn: Connection, site_id: int) -> Site:
    row = conn.execute(text(_site_query("WHERE s.id = :id")), {"id": site_id}).first()
    if row is None:
        raise NotFound(f"site {site_id} does not exist")
    return Site(**row._asdict())


def list_sites(conn: Connection, only: list[int] | None = None) -> list[Site]:
    """Every site, or only those of ``only``."""
    if only is None:
        return [Site(**r._asdict()) for r in conn.execute(text(_site_query(""))).all()]
    rows = conn.execute(text(_site_query("WHERE s.id = ANY(:ids)")), {"ids": only}).all()
    return [Site(**r._asdict()) for r in rows]


def sites_of_visits(conn: Connection, visit_ids: list[int]) -> dict[int, int]:
    """visit id -> its site id, for the visits that exist."""
    rows = conn.execute(text("SELECT id, site_id FROM visits WHERE id = ANY(:ids)"), {"ids": visit_ids})
    return {r.id: r.site_id for r in rows}


def create_site(conn: Connection, name: str, description: str | None) -> int:
    if conn.execute(text("SELECT 1 FROM sites WHERE name = :n"), {"n": name}).first():
        raise Conflict(f"a site named {name!r} already exists")
    return int(
        conn.execute(
            text("INSERT INTO sites (name, description) VALUES (:n, :d) RETURNING id"),
            {"n": name, "d": description},
        ).scalar_one()
    )


# Tables that hold rows of a site, children first; ``delete_site`` empties them in this order.
SITE_TABLES = (
    "plan_views",
    "plans",
    "seafloor_models",
    "original_view_poses",
    "pose_adjustments",
    "registrations",
    "point_clouds",
    "link_blocks",
    "link_pairs",
    "visit_coverage",
    "footprints",
    "descriptor_sets",
    "prediction_sets",
    "jobs",
    "views",
    "visits",
)


def _lock_site_row(conn: Connection, site_id: int, strength: str) -> bool:
    """Lock the site's row ``FOR <strength>`` for the rest of the transaction; False if it is gone."""
    return (
        conn.execute(text(f"SELECT 1 FROM sites WHERE id = :s FOR {strength}"), {"s": site_id}).first()
        is not None
    )


def lock_site_shared(conn: Connection, site_id: int) -> None:
    """The share lock of a site for the rest of the transaction, taken by every job and by every
    writer of a visit's views (:func:`lock_visit`): deletions wait for it."""
    if not _lock_site_row(conn, site_id, "SHARE"):
        raise NotFound(f"site {site_id} does not exist")


def lock_site_for_delete(conn: Connection, site_id: int, wait_s: float) -> None:
    """The exclusive lock of a site (waits at most ``wait_s`` for running jobs' transactions to end)."""
    set_local_timeout(conn, "lock_timeout", wait_s)
    try:
        found = _lock_site_row(conn, site_id, "UPDATE")
    except OperationalError as exc:
        if getattr(exc.orig, "sqlstate", None) == "55P03":  # lock_not_available
            raise Conflict(
                f"a job of site {site_id} is still finishing; try the deletion again in a few seconds"
            ) from None
        raise
    set_local_timeout(conn, "lock_timeout", 0)
    if not found:
        raise NotFound(f"site {site_id} does not exist")


def delete_site(conn: Connection, site_id: int) -> None:
    """Delete the site and every row that belongs to it (caller holds the transaction and the lock)."""
    for table in SITE_TABLES:
        conn.execute(text(f"DELETE FROM {table} WHERE site_id = :s"), {"s": site_id})
    conn.execute(text("DELETE FROM sites WHERE id = :s"), {"s": site_id})


def delete_visit(conn: Connection, site_id: int, visit_id: int) -> None:
    """Delete a visit and every row of it, with its links to other visits (caller holds the site lock)."""
    p = {"s": site_id, "v": visit_id}
    conn.execute(
        text(
            "DELETE FROM registrations WHERE site_id = :s AND (source_visit_id = :v OR target_visit_id = :v)"
        ),
        p,
    )
    for table in ("original_view_poses", "pose_adjustments", "point_clouds"):
        conn.execute(text(f"DELETE FROM {table} WHERE site_id = :s AND visit_id = :v"), p)
    for table in ("link_blocks", "link_pairs"):
        conn.execute(text(f"DELETE FROM {table} WHERE site_id = :s AND (visit_a = :v OR visit_b = :v)"), p)
    conn.execute(
        text("DELETE FROM prediction_sets WHERE site_id = :s AND (query_visit_id = :v OR db_visit_id = :v)"),
        p,
    )
    for table in ("visit_coverage", "footprints", "descriptor_sets", "jobs", "views"):
        conn.execute(text(f"DELETE FROM {table} WHERE site_id = :s AND visit_id = :v"), p)
    conn.execute(text("DELETE FROM visits WHERE site_id = :s AND id = :v"), p)


def content_version(conn: Connection, visit_id: int) -> int:
    return int(
        conn.execute(text("SELECT content_version FROM visits WHERE id = :v"), {"v": visit_id}).scalar_one()
    )


def bump_content_version(conn: Connection, visit_id: int) -> None:
    """The visit's views changed (in this transaction): its footprints and links are out of date."""
    conn.execute(
        text("UPDATE visits SET content_version = content_version + 1 WHERE id = :v"), {"v": visit_id}
    )


def set_linked_version(conn: Connection, visit_id: int, version: int) -> None:
    """The visit's footprints and links, written in this transaction, are of views version ``version``."""
    conn.execute(text("UPDATE visits SET linked_version = :n WHERE id = :v"), {"n": version, "v": visit_id})


def set_visit_source(conn: Connection, visit_id: int, fmt: str, meta: dict[str, Any] | None) -> None:
    """The visit's survey file format and file metadata (``service.ingest.file_meta``), replacing the
    previous file's; kept as ``json`` text."""
    conn.execute(
        text("UPDATE visits SET source_format = :f, source_meta = CAST(:m AS json) WHERE id = :v"),
        {"f": fmt, "m": None if meta is None else json.dumps(meta, ensure_ascii=False), "v": visit_id},
    )


def visit_source(conn: Connection, visit_id: int) -> tuple[str | None, dict[str, Any] | None]:
    """(format, metadata) of the visit's last survey file; (None, None) when it had none."""
    row = conn.execute(
        text("SELECT source_format, source_meta FROM visits WHERE id = :v"), {"v": visit_id}
    ).first()
    if row is None:
        raise NotFound(f"visit {visit_id} does not exist")
    return row.source_format, row.source_meta


def site_frame(conn: Connection, site_id: int) -> LocalFrame | None:
    row = conn.execute(
        text("SELECT origin_lat, origin_lon FROM sites WHERE id = :id"), {"id": site_id}
    ).first()
    if row is None:
        raise NotFound(f"site {site_id} does not exist")
    if row.origin_lat is None:
        return None
    return LocalFrame(row.origin_lat, row.origin_lon)


def ensure_site_frame(conn: Connection, site_id: int, lat: float, lon: float) -> LocalFrame:
    """The site's local frame; the first ingest fixes its reference point.

    Only that first ingest writes the site row (``UPDATE ... WHERE origin_lat IS NULL`` is atomic),
    so later ingests never wait on a running job's share lock of the site.
    """
    conn.execute(
        text("UPDATE sites SET origin_lat = :lat, origin_lon = :lon WHERE id = :id AND origin_lat IS NULL"),
        {"lat": lat, "lon": lon, "id": site_id},
    )
    frame = site_frame(conn, site_id)
    assert frame is not None
    return frame


def site_visits(conn: Connection, site_id: int) -> list[tuple[int, str, dt.date]]:
    """(visit id, name, date) of a site, oldest first."""
    rows = conn.execute(
        text("SELECT id, name, date FROM visits WHERE site_id = :s ORDER BY date, id"), {"s": site_id}
    ).all()
    return [(r.id, r.name, r.date) for r in rows]
