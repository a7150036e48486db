"""Stored footprints: replace a visit's footprints in one COPY; load them as corner arrays."""

from __future__ import annotations

import numpy as np
import shapely
from sqlalchemy import Connection, text

from service.db.copy_binary import (
    QUAD_WKB_HEADER,
    bytes_column,
    copy_binary,
    fetch_fixed_width,
    float8_array_column,
    float8_column,
    int_column,
    text_column,
)
from service.geometry.footprints import FootprintBatch
from service.geometry.linking import FootprintSet


def replace_footprints(
    conn: Connection, site_id: int, visit_id: int, view_ids: np.ndarray, batch: FootprintBatch
) -> int:
    """Delete the visit's footprints and write the new batch with one binary COPY (caller holds the
    transaction). Geometries travel as EWKB (SRID 4326), which PostGIS' binary input accepts."""
    n = len(view_ids)
    wkb = shapely.to_wkb(shapely.set_srid(batch.polygons(), 4326), include_srid=True)
    conn.execute(
        text("DELETE FROM footprints WHERE site_id = :s AND visit_id = :v"), {"s": site_id, "v": visit_id}
    )
    ranges = np.asarray(batch.corner_ranges, dtype=np.float64)
    columns = [
        int_column(site_id, n, "int4"),
        int_column(np.asarray(view_ids, dtype=np.int64), n, "int8"),
        int_column(visit_id, n, "int4"),
        bytes_column(list(wkb)),
        float8_column(batch.area_m2, nan_is_null=False),
        float8_column(batch.width_m, nan_is_null=False),
        text_column([str(x) for x in batch.range_source]),
        float8_array_column(
            np.where(np.isfinite(ranges).all(axis=1)[:, None], ranges, np.nan),
            n,
            nan_elements_null=True,
            null_when_all_missing=True,
        ),
    ]
    return copy_binary(
        conn,
        "footprints",
        ("site_id", "view_id", "visit_id", "geom", "area_m2", "width_m", "range_source", "corner_ranges"),
        columns,
    )


def load_footprints(conn: Connection, site_id: int, visit_id: int) -> FootprintSet:
    """A visit's footprints as arrays, sorted by view id, with their cameras' site-frame positions.

    Two single-table reads (each one bytea of fixed-width rows), matched by view id in numpy. A
    join of the two tables was planned as a nested loop with a join filter when a site's rows were
    newer than the tables' statistics (the planner expected one row a side): 30 s for a
    10,000-view visit in the million-view bench, against milliseconds.
    """
    rows = fetch_fixed_width(
        conn,
        "SELECT f.view_id, f.area_m2, f.width_m, ST_AsBinary(f.geom, 'NDR') AS wkb FROM footprints f "
        "WHERE f.site_id = %s AND f.visit_id = %s ORDER BY f.view_id",
        (site_id, visit_id),
        [
            ("r.view_id", "int8"),
            ("r.area_m2", "float8"),
            ("r.width_m", "float8"),
            # a quadrilateral's WKB is 77 bytes; any other is padded or cut to 77, and refused below
            ("substring(r.wkb || decode(repeat('00', 77), 'hex') from 1 for 77)", "quad_wkb"),
        ],
    )
    cams = fetch_fixed_width(
        conn,
        "SELECT v.id, v.north, v.east, coalesce(v.altitude, 'NaN'::float8) AS altitude FROM views v "
        "WHERE v.site_id = %s AND v.visit_id = %s ORDER BY v.id",
        (site_id, visit_id),
        [("r.id", "int8"), ("r.north", "float8"), ("r.east", "float8"), ("r.altitude", "float8")],
    )
    wkb = np.frombuffer(rows["c3"].tobytes(), dtype=np.uint8).reshape(-1, 77)
    if len(rows) and not (wkb[:, :13] == np.frombuffer(QUAD_WKB_HEADER, dtype=np.uint8)).all():
        raise ValueError("stored footprints must be quadrilaterals")
    view_ids = rows["c0"].astype(np.int64)
    cam_ids = cams["c0"].astype(np.int64)
    at = np.minimum(np.searchsorted(cam_ids, view_ids), max(len(cam_ids) - 1, 0))
    if len(view_ids) and (len(cam_ids) == 0 or not np.array_equal(cam_ids[at], view_ids)):
        raise ValueError("a stored footprint has no view of its visit")
    corners = np.ascontiguousarray(wkb[:, 13:77]).view("<f8").reshape(-1, 4, 2).astype(np.float64)
    f = lambda arr: arr.astype(np.float64)  # noqa: E731
    return FootprintSet(
        view_ids,
        corners,
        f(rows["c1"]),
        f(rows["c2"]),
        f(cams["c1"][at]),
        f(cams["c2"][at]),
        f(cams["c3"][at]),
    )


def footprint_feature_rows(
    conn: Connection, site_id: int, visit_id: int, bbox: tuple[float, float, float, float] | None = None
) -> list:  # type: ignore[type-arg]
    """Footprint rows for GeoJSON, optionally only those intersecting a lon/lat box (GiST-assisted)."""
    where = "f.site_id = :s AND f.visit_id = :v"
    params: dict[str, object] = {"s": site_id, "v": visit_id}
    if bbox is not None:
        where += " AND ST_Intersects(f.geom, ST_MakeEnvelope(:x0, :y0, :x1, :y1, 4326))"
        params.update(x0=bbox[0], y0=bbox[1], x1=bbox[2], y1=bbox[3])
    return list(
        conn.execute(
            text(
                "SELECT v.image, v.altitude, f.area_m2, f.width_m, f.range_source, ST_AsGeoJSON(f.geom, 15) AS geojson "
                f"FROM footprints f JOIN views v ON v.site_id = f.site_id AND v.id = f.view_id WHERE {where} "
                "ORDER BY v.id"
            ),
            params,
        ).all()
    )
