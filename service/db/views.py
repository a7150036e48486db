"""Views of a visit: idempotent bulk upsert and columnar load.

A view's ``source`` (the survey file's own fields, :mod:`service.ingest.source_fields`) is stored as
``json`` text written here; the text of the same values is always the same (key order of the file,
shortest round-trip floats), so the upsert compares it as text and ``-0.0`` stays ``-0.0``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.lib.recfunctions import structured_to_unstructured
from sqlalchemy import Connection, text

from service.db.copy import driver_connection
from service.db.copy_binary import (
    copy_binary,
    fixed_width_row,
    float8_array_column,
    float8_column,
    text_column,
)
from service.db.sites import bump_content_version
from service.domain.views import ViewTable
from service.errors import Conflict
from service.geometry.geodesy import LocalFrame
from service.ingest.source_fields import source_records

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
# Portal identifiers (migration 0010), from ``ViewTable.extra`` when an ingest path gives them.
PORTAL_COLUMNS = ("key", "url", "thumbnail_url", "external_id")
_UPSERTED = (
    *_COLUMNS,
    *PORTAL_COLUMNS,
    "source",
)  # what an upsert writes; ``load_views`` leaves ``source`` out
_COMPARED = (
    *_COLUMNS[1:],
    *PORTAL_COLUMNS,
    "source::text",
)  # json has no equality operator; its text is exact


def _finite(value: Any) -> Any:
    return None if isinstance(value, float) and not math.isfinite(value) else value


def source_json(views: ViewTable) -> list[str | None]:
    """Each view's ``source`` as JSON text (``None`` without one); a non-finite number is ``null``."""
    out: list[str | None] = []
    for record in source_records(views):
        if record is None:
            out.append(None)
            continue
        try:
            out.append(json.dumps(record, ensure_ascii=False, allow_nan=False, separators=(",", ":")))
        except ValueError:  # an infinity in a numeric column the service does not use
            clean = {k: _finite(v) for k, v in record.items()}
            out.append(json.dumps(clean, ensure_ascii=False, separators=(",", ":")))
    return out


@dataclass
class UpsertResult:
    inserted: int
    updated: int
    unchanged: int


def upsert_views(
    conn: Connection, site_id: int, visit_id: int, views: ViewTable, frame: LocalFrame
) -> UpsertResult:
    """Insert new views and update changed ones, keyed by (visit, image); one COPY, one statement.
    The caller holds the visit's lock (``lock_visit``) or has just created the visit, so a visit
    without views stays so until the INSERT.

    The COPY is encoded column-wise in binary (:mod:`service.db.copy_binary`): NaN timestamps and
    altitudes are NULL, corner ranges keep NULL elements for unknown corners (NULL when none is
    known), rig rotations and given footprints are stored as they are. ``source`` is the views'
    source fields as JSON (NULL for a view without any: a JSON upload's views replace a file's
    fields with none); a view whose source fields changed counts as updated.
    """
    north, east = frame.to_local(views.lat, views.lon)
    n = len(views)
    ts = views.timestamp if views.timestamp is not None else np.full(n, np.nan)
    columns = [
        text_column(views.image),
        float8_column(ts),
        *(
            float8_column(getattr(views, c), nan_is_null=False)
            for c in ("lat", "lon", "depth", "roll", "pitch", "heading")
        ),
        float8_column(views.altitude),
        float8_array_column(views.corner_ranges, n, nan_elements_null=True, null_when_all_missing=True),
        float8_array_column(
            views.rotation_local_camera, n, nan_elements_null=False, null_when_all_missing=False
        ),
        float8_array_column(views.footprint_lonlat, n, nan_elements_null=False, null_when_all_missing=False),
        float8_column(north, nan_is_null=False),
        float8_column(east, nan_is_null=False),
        *(text_column(_portal_values(views, name)) for name in PORTAL_COLUMNS),
        text_column(source_json(views)),  # json's binary form is its text
    ]

    conn.execute(
        text(
            "CREATE TEMP TABLE IF NOT EXISTS incoming_view_rows (image text, timestamp float8, lat float8, "
            "lon float8, depth float8, roll float8, pitch float8, heading float8, altitude float8, "
            "corner_ranges float8[], rotation_local_camera float8[], footprint_given float8[], north float8, "
            "east float8, key text, url text, thumbnail_url text, external_id text, source json) "
            "ON COMMIT DELETE ROWS"
        )
    )
    conn.execute(text("TRUNCATE incoming_view_rows"))  # an earlier upsert in this transaction left rows
    copy_binary(conn, "incoming_view_rows", _UPSERTED, columns)
    _refuse_taken_keys(conn, site_id, visit_id)
    cols = ", ".join(_UPSERTED)
    first = conn.execute(
        text("SELECT NOT EXISTS (SELECT 1 FROM views WHERE site_id = :s AND visit_id = :v)"),
        {"s": site_id, "v": visit_id},
    ).scalar_one()
    if first:  # a visit's first views: a plain INSERT (ON CONFLICT's speculative insert costs ~30 % more)
        conn.execute(
            text(
                f"INSERT INTO views (site_id, visit_id, {cols}) SELECT :s, :v, {cols} FROM incoming_view_rows"
            ),
            {"s": site_id, "v": visit_id},
        )
        bump_content_version(conn, visit_id)
        return UpsertResult(n, 0, 0)
    excluded = ", ".join(f"EXCLUDED.{c}" for c in _UPSERTED[1:])
    current = ", ".join(f"views.{c}" for c in _COMPARED)
    incoming = ", ".join(f"EXCLUDED.{c}" for c in _COMPARED)
    result = conn.execute(
        text(
            f"INSERT INTO views (site_id, visit_id, {cols}) SELECT :s, :v, {cols} FROM incoming_view_rows "
            f"ON CONFLICT (site_id, visit_id, image) DO UPDATE SET ({', '.join(_UPSERTED[1:])}) = ({excluded}) "
            f"WHERE ({current}) IS DISTINCT FROM ({incoming}) "
            "RETURNING (xmax = 0) AS inserted"
        ),
        {"s": site_id, "v": visit_id},
    ).all()
    inserted = sum(1 for r in result if r.inserted)
    updated = len(result) - inserted
    if result:
        bump_content_version(conn, visit_id)
    return UpsertResult(inserted, updated, n - len(result))


def _portal_values(views: ViewTable, name: str) -> list[str | None]:
    column = views.extra.get(name)
    if column is None:
        return [None] * len(views)
    return [None if v is None or v == "" else str(v) for v in column]


def _refuse_taken_keys(conn: Connection, site_id: int, visit_id: int) -> None:
    """A portal key names one view of a visit: refuse incoming views whose key another image holds."""
    row = conn.execute(
        text(
            "SELECT i.image, i.key, v.image AS holder FROM incoming_view_rows i JOIN views v ON v.site_id = :s "
            "AND v.visit_id = :v AND v.key = i.key AND v.image <> i.image LIMIT 1"
        ),
        {"s": site_id, "v": visit_id},
    ).first()
    if row is not None:
        raise Conflict(
            f"key {row.key!r} of view {row.image!r} already names view {row.holder!r} of visit {visit_id}",
            field="key",
            image=row.image,
        )


@dataclass
class StoredViews:
    ids: np.ndarray
    table: ViewTable
    north: np.ndarray
    east: np.ndarray


_LOADED_FLOATS = ("timestamp", "lat", "lon", "depth", "roll", "pitch", "heading", "altitude", "north", "east")
_LOADED_ARRAYS = (("corner_ranges", 4), ("rotation_local_camera", 9), ("footprint_given", 8))
_LOAD_ROW, _LOAD_DTYPE = fixed_width_row(
    [
        ("id", "id", "int8"),
        *((c, f"coalesce({c}, 'NaN'::float8)", "float8") for c in _LOADED_FLOATS),
        *(
            column
            for col, k in _LOADED_ARRAYS
            for column in (
                (f"{col}_n", f"coalesce(cardinality({col}), -1)", "int4"),  # -1: NULL
                *((f"{col}_{i}", f"coalesce({col}[{i}], 'NaN'::float8)", "float8") for i in range(1, k + 1)),
            )
        ),
    ]
)
_LOAD_SQL = (
    f"SELECT (SELECT string_agg({_LOAD_ROW}, ''::bytea ORDER BY id) FROM views "
    "WHERE site_id = %s AND visit_id = %s), "
    "(SELECT array_agg(image ORDER BY id) FROM views WHERE site_id = %s AND visit_id = %s)"
)


def _array_column(rows: np.ndarray, name: str, k: int) -> np.ndarray | None:
    """(n, k) float array of a ``float8[]`` column; NULL rows and elements → NaN; ``None`` if all NULL."""
    sizes = rows[f"{name}_n"]
    present = sizes >= 0
    if not present.any():
        return None
    if not np.all(sizes[present] == k):
        raise ValueError(f"a stored {name} does not have {k} elements")
    out = structured_to_unstructured(
        rows[[f"{name}_{i}" for i in range(1, k + 1)]], dtype=np.float64, copy=True
    )
    out[~present] = np.nan
    return out


def load_views(conn: Connection, site_id: int, visit_id: int) -> StoredViews:
    """All views of a visit, ordered by id, as columns (NULL → NaN).

    Rig rotations and given footprints are (n, 3, 3) and (n, 4, 2) arrays when any view has them
    (NaN rows for the others), ``None`` when no view has them. One statement (one snapshot): the
    numbers as one bytea of fixed-width rows, the image names as one array; 2-3× faster than a
    tuple per row.
    """
    pg = driver_connection(conn)
    with pg.cursor(binary=True) as cur:
        cur.execute(_LOAD_SQL, (site_id, visit_id, site_id, visit_id))
        blob, images = cur.fetchone()  # type: ignore[misc]
    rows = np.frombuffer(blob or b"", dtype=_LOAD_DTYPE)
    images = list(images or [])
    n = len(rows)
    if len(images) != n:
        raise ValueError("a stored view has no image name")

    def col(name: str) -> np.ndarray:
        return rows[name].astype(np.float64)

    corner = _array_column(rows, "corner_ranges", 4)
    rlc = _array_column(rows, "rotation_local_camera", 9)
    fp = _array_column(rows, "footprint_given", 8)
    table = ViewTable(
        image=images,
        lat=col("lat"),
        lon=col("lon"),
        depth=col("depth"),
        roll=col("roll"),
        pitch=col("pitch"),
        heading=col("heading"),
        altitude=col("altitude"),
        timestamp=col("timestamp"),
        corner_ranges=corner if corner is not None else np.full((n, 4), np.nan),
        rotation_local_camera=None if rlc is None else rlc.reshape(n, 3, 3),
        footprint_lonlat=None if fp is None else fp.reshape(n, 4, 2),
    )
    return StoredViews(rows["id"].astype(np.int64), table, col("north"), col("east"))


# What a client reads back of a view: the ingested fields, the portal identifiers, its footprint's
# derived values and the survey file's own fields (``source``, an object or null).
READ_BACK = (*_COLUMNS[:10], *PORTAL_COLUMNS, "range_source", "area_m2", "width_m", "source")


def read_back_views(conn: Connection, site_id: int, visit_id: int) -> list[dict[str, object]]:
    """The stored views of a visit, in ingest order, as :data:`READ_BACK` dictionaries."""
    view_cols = ", ".join(f"v.{c}" for c in (*_COLUMNS[:10], *PORTAL_COLUMNS))
    rows = conn.execute(
        text(
            f"SELECT {view_cols}, f.range_source, f.area_m2, f.width_m, v.source FROM views v "
            "LEFT JOIN footprints f ON f.site_id = v.site_id AND f.view_id = v.id "
            "WHERE v.site_id = :s AND v.visit_id = :v ORDER BY v.id"
        ),
        {"s": site_id, "v": visit_id},
    ).all()
    return [dict(zip(READ_BACK, r, strict=True)) for r in rows]


def view_keys(conn: Connection, site_id: int, visit_id: int) -> set[str]:
    """The portal keys of a visit's views (views without a key count by image name)."""
    rows = conn.execute(
        text("SELECT coalesce(key, image) FROM views WHERE site_id = :s AND visit_id = :v"),
        {"s": site_id, "v": visit_id},
    ).scalars()
    return set(rows)


def load_view_sources(conn: Connection, site_id: int, visit_id: int) -> list[dict[str, Any] | None]:
    """Each view's ``source`` object (``None`` without one), ordered by id like :func:`load_views`."""
    rows = conn.execute(
        text("SELECT source FROM views WHERE site_id = :s AND visit_id = :v ORDER BY id"),
        {"s": site_id, "v": visit_id},
    ).all()
    return [r.source for r in rows]


def count_views(conn: Connection, site_id: int, visit_id: int) -> int:
    return int(
        conn.execute(
            text("SELECT count(*) FROM views WHERE site_id = :s AND visit_id = :v"),
            {"s": site_id, "v": visit_id},
        ).scalar_one()
    )


@dataclass
class ViewDetails:
    """Name and camera position of chosen views, in the order asked for (NaN altitude when unknown)."""

    ids: np.ndarray
    image: list[str]
    lat: np.ndarray
    lon: np.ndarray
    altitude: np.ndarray
    north: np.ndarray
    east: np.ndarray


def view_details(conn: Connection, site_id: int, view_ids: np.ndarray) -> ViewDetails:
    """The views ``view_ids`` of a site (every id must exist), in that order; one statement."""
    ids = np.asarray(view_ids, dtype=np.int64)
    rows = conn.execute(
        text(
            "SELECT id, image, lat, lon, altitude, north, east FROM views WHERE site_id = :s AND id = ANY(:ids)"
        ),
        {"s": site_id, "ids": ids.tolist()},
    ).all()
    found = {r.id: r for r in rows}
    ordered = [found[int(i)] for i in ids]
    f = lambda name: np.array([getattr(r, name) for r in ordered], dtype=np.float64)  # noqa: E731
    return ViewDetails(
        ids, [r.image for r in ordered], f("lat"), f("lon"), f("altitude"), f("north"), f("east")
    )


def camera_lonlat(conn: Connection, site_id: int, visit_id: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(sorted view ids, lon, lat) of a visit's camera positions."""
    rows = conn.execute(
        text("SELECT id, lon, lat FROM views WHERE site_id = :s AND visit_id = :v ORDER BY id"),
        {"s": site_id, "v": visit_id},
    ).all()
    arr = np.array([(r.lon, r.lat) for r in rows], dtype=np.float64).reshape(-1, 2)
    return np.array([r.id for r in rows], dtype=np.int64), arr[:, 0], arr[:, 1]


@dataclass
class ViewIndex:
    """Id, image name, camera position and time of every view of a visit, in view-id order (the
    order ``GET /v1/visits/{id}/views`` lists them); NaN where unknown."""

    ids: np.ndarray
    image: list[str]
    lat: np.ndarray
    lon: np.ndarray
    timestamp: np.ndarray


def view_index(conn: Connection, site_id: int, visit_id: int) -> ViewIndex:
    rows = conn.execute(
        text(
            "SELECT id, image, lat, lon, timestamp FROM views WHERE site_id = :s AND visit_id = :v ORDER BY id"
        ),
        {"s": site_id, "v": visit_id},
    ).all()
    f = lambda i: np.array([r[i] for r in rows], dtype=np.float64)  # noqa: E731  None → NaN
    return ViewIndex(np.array([r[0] for r in rows], dtype=np.int64), [r[1] for r in rows], f(2), f(3), f(4))
