"""Views of a visit: idempotent bulk upsert and columnar load."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from sqlalchemy import Connection, text

from service.db.copy import copy_rows, pg_array
from service.geometry.geodesy import LocalFrame
from service.views_table import ViewTable

_COLUMNS = (
    "image",
    "timestamp",
    "lat",
    "lon",
    "depth",
    "roll",
    "pitch",
    "heading",
    "altitude",
    "corner_ranges",
    "rotation_local_camera",
    "footprint_given",
    "north",
    "east",
)


@dataclass
class UpsertResult:
    inserted: int
    updated: int
    unchanged: int


def _nan_to_none(x: float) -> float | None:
    return None if not np.isfinite(x) else float(x)


def upsert_views(
    conn: Connection, site_id: int, visit_id: int, views: ViewTable, frame: LocalFrame
) -> UpsertResult:
    """Insert new views and update changed ones, keyed by (visit, image); one COPY, one statement."""
    north, east = frame.to_local(views.lat, views.lon)
    n = len(views)
    ts = views.timestamp if views.timestamp is not None else np.full(n, np.nan)
    cr = views.corner_ranges
    rlc = views.rotation_local_camera
    fp = views.footprint_lonlat

    def rows():  # type: ignore[no-untyped-def]
        for i in range(n):
            ranges = None
            if cr is not None and np.isfinite(cr[i]).any():
                ranges = [None if not np.isfinite(v) else float(v) for v in cr[i]]
            yield (
                views.image[i],
                _nan_to_none(ts[i]),
                float(views.lat[i]),
                float(views.lon[i]),
                float(views.depth[i]),
                float(views.roll[i]),
                float(views.pitch[i]),
                float(views.heading[i]),
                _nan_to_none(views.altitude[i]),
                ranges,
                None if rlc is None else pg_array(rlc[i].ravel()),
                None if fp is None else pg_array(fp[i].ravel()),
                float(north[i]),
                float(east[i]),
            )

    conn.execute(
        text(
            "CREATE TEMP TABLE IF NOT EXISTS incoming_views (image text, timestamp float8, lat float8, "
            "lon float8, depth float8, roll float8, pitch float8, heading float8, altitude float8, "
            "corner_ranges float8[], rotation_local_camera float8[], footprint_given float8[], north float8, "
            "east float8) ON COMMIT DELETE ROWS"
        )
    )
    copy_rows(conn, "incoming_views", _COLUMNS, rows())
    cols = ", ".join(_COLUMNS)
    excluded = ", ".join(f"EXCLUDED.{c}" for c in _COLUMNS[1:])
    current = ", ".join(f"views.{c}" for c in _COLUMNS[1:])
    result = conn.execute(
        text(
            f"INSERT INTO views (site_id, visit_id, {cols}) SELECT :s, :v, {cols} FROM incoming_views "
            f"ON CONFLICT (site_id, visit_id, image) DO UPDATE SET ({', '.join(_COLUMNS[1:])}) = ({excluded}) "
            f"WHERE ({current}) IS DISTINCT FROM ({excluded}) "
            "RETURNING (xmax = 0) AS inserted"
        ),
        {"s": site_id, "v": visit_id},
    ).all()
    inserted = sum(1 for r in result if r.inserted)
    updated = len(result) - inserted
    return UpsertResult(inserted, updated, n - len(result))


@dataclass
class StoredViews:
    ids: np.ndarray
    table: ViewTable
    north: np.ndarray
    east: np.ndarray


def load_views(conn: Connection, visit_id: int) -> StoredViews:
    rows = conn.execute(
        text(f"SELECT id, {', '.join(_COLUMNS)} FROM views WHERE visit_id = :v ORDER BY id"), {"v": visit_id}
    ).all()
    n = len(rows)

    def col(name: str) -> np.ndarray:
        return np.array(
            [np.nan if getattr(r, name) is None else getattr(r, name) for r in rows], dtype=np.float64
        )

    corner = np.full((n, 4), np.nan)
    rlc = None
    fp = None
    for i, r in enumerate(rows):
        if r.corner_ranges is not None:
            corner[i] = [np.nan if v is None else v for v in r.corner_ranges]
    if n and rows[0].rotation_local_camera is not None:
        rlc = np.array([r.rotation_local_camera for r in rows], dtype=np.float64).reshape(n, 3, 3)
    if n and rows[0].footprint_given is not None:
        fp = np.array([r.footprint_given for r in rows], dtype=np.float64).reshape(n, 4, 2)
    table = ViewTable(
        image=[r.image for r in rows],
        lat=col("lat"),
        lon=col("lon"),
        depth=col("depth"),
        roll=col("roll"),
        pitch=col("pitch"),
        heading=col("heading"),
        altitude=col("altitude"),
        timestamp=col("timestamp"),
        corner_ranges=corner,
        rotation_local_camera=rlc,
        footprint_lonlat=fp,
    )
    return StoredViews(np.array([r.id for r in rows], dtype=np.int64), table, col("north"), col("east"))


def count_rows(conn: Connection, visit_id: int) -> int:
    return int(conn.execute(text("SELECT count(*) FROM views WHERE visit_id = :v"), {"v": visit_id}).scalar())
