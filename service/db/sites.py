"""Sites and visits: lookups that every layer above needs."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from sqlalchemy import Connection, text

from service.geometry.camera_model import Camera, Extrinsics
from service.geometry.geodesy import LocalFrame


class NotFound(LookupError):
    """An id that names nothing; the API turns it into 404."""


@dataclass
class VisitInfo:
    id: int
    site_id: int
    name: str
    date: object
    camera: Camera
    extrinsics: Extrinsics


def get_visit(conn: Connection, visit_id: int) -> VisitInfo:
    row = conn.execute(
        text(
            "SELECT id, site_id, name, date, camera_width, camera_height, fx, fy, cx, cy, r_vc, t_vc "
            "FROM visits WHERE id = :id"
        ),
        {"id": visit_id},
    ).first()
    if row is None:
        raise NotFound(f"visit {visit_id} does not exist")
    camera = Camera(row.camera_width, row.camera_height, row.fx, row.fy, row.cx, row.cy)
    extrinsics = Extrinsics(
        np.asarray(row.r_vc, dtype=np.float64).reshape(3, 3), np.asarray(row.t_vc, dtype=np.float64)
    )
    return VisitInfo(row.id, row.site_id, row.name, row.date, camera, extrinsics)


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
    """The site's local frame; the first ingest fixes its reference point (row-locked)."""
    row = conn.execute(
        text("SELECT origin_lat, origin_lon FROM sites WHERE id = :id FOR UPDATE"), {"id": site_id}
    ).first()
    if row is None:
        raise NotFound(f"site {site_id} does not exist")
    if row.origin_lat is None:
        conn.execute(
            text("UPDATE sites SET origin_lat = :lat, origin_lon = :lon WHERE id = :id"),
            {"lat": lat, "lon": lon, "id": site_id},
        )
        return LocalFrame(lat, lon)
    return LocalFrame(row.origin_lat, row.origin_lon)


def site_visits(conn: Connection, site_id: int) -> list[tuple[int, str, object]]:
    """(visit id, name, date) of a site, oldest first."""
    rows = conn.execute(
        text("SELECT id, name, date FROM visits WHERE site_id = :s ORDER BY date, id"), {"s": site_id}
    ).all()
    return [(r.id, r.name, r.date) for r in rows]
