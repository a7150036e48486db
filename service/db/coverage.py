"""Visit coverage (union of footprints), stored by the footprint job, read by the statistics."""

from __future__ import annotations

import numpy as np
import shapely
from sqlalchemy import Connection, text

from service.geometry.geodesy import LocalFrame
from service.geometry.pair_statistics import coverage


def replace_coverage(
    conn: Connection,
    site_id: int,
    visit_id: int,
    corners_en: np.ndarray,
    frame: LocalFrame,
    altitude: np.ndarray,
    width_m: np.ndarray,
) -> float:
    """Union of the visit's footprints ((N, 4, 2) east/north corners, metres) and the visit's summary (view
    count, altitude and width sums) as of these footprints; stores them, returns the area (m²)."""
    local = coverage(corners_en)  # x = east, y = north

    def to_wgs84(xy: np.ndarray) -> np.ndarray:
        lat, lon = frame.to_wgs84(xy[:, 1], xy[:, 0])
        return np.stack([lon, lat], axis=1)

    geo = shapely.transform(local, to_wgs84)
    if geo.geom_type == "Polygon":
        geo = shapely.MultiPolygon([geo])
    conn.execute(
        text("DELETE FROM visit_coverage WHERE site_id = :s AND visit_id = :v"), {"s": site_id, "v": visit_id}
    )
    conn.execute(
        text(
            "INSERT INTO visit_coverage (site_id, visit_id, geom, local_wkb, area_m2, footprints, views, "
            "altitude_sum, altitudes, width_sum) VALUES (:s, :v, ST_GeomFromWKB(:g, 4326), :w, :a, :n, :n, "
            ":alt_sum, :alt_n, :width_sum)"
        ),
        {
            "s": site_id,
            "v": visit_id,
            "g": shapely.to_wkb(geo),
            "w": shapely.to_wkb(local),
            "a": float(local.area),
            "n": len(corners_en),
            "alt_sum": float(np.nansum(altitude)),
            "alt_n": int(np.isfinite(altitude).sum()),
            "width_sum": float(np.nansum(width_m)),
        },
    )
    return float(local.area)


def load_coverage(conn: Connection, site_id: int, visit_id: int) -> shapely.Geometry | None:
    """The stored site-frame coverage (x = east, y = north, metres), or None when not computed."""
    wkb = conn.execute(
        text("SELECT local_wkb FROM visit_coverage WHERE site_id = :s AND visit_id = :v"),
        {"s": site_id, "v": visit_id},
    ).scalar()
    return None if wkb is None else shapely.from_wkb(bytes(wkb))


def coverage_feature(conn: Connection, site_id: int, visit_id: int) -> dict[str, object] | None:
    row = conn.execute(
        text(
            "SELECT ST_AsGeoJSON(geom, 15) AS g, area_m2, footprints, computed_at FROM visit_coverage "
            "WHERE site_id = :s AND visit_id = :v"
        ),
        {"s": site_id, "v": visit_id},
    ).first()
    if row is None:
        return None
    import json

    return {
        "type": "Feature",
        "geometry": json.loads(row.g),
        "properties": {
            "visit_id": visit_id,
            "area_m2": row.area_m2,
            "footprints": row.footprints,
            "computed_at": row.computed_at.isoformat(),
        },
    }


def site_coverages(conn: Connection, site_id: int) -> list[tuple[int, shapely.Geometry]]:
    """(visit id, site-frame coverage) of every visit of the site with stored footprints, by visit id."""
    rows = conn.execute(
        text("SELECT visit_id, local_wkb FROM visit_coverage WHERE site_id = :s ORDER BY visit_id"),
        {"s": site_id},
    ).all()
    return [(int(r.visit_id), shapely.from_wkb(bytes(r.local_wkb))) for r in rows]
