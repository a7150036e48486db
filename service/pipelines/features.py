"""The OGC API - Features collections (sites, visits, footprints, cameras, links) and their tiles.

The catalogue is ``service.domain.ogc_collections``; the SQL (GiST-assisted, with the planner's
estimate for large counts) is ``service.db.ogc``; ``service.api.ogc`` renders the documents.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import Engine

from service.db import ogc as store
from service.db.engine import bounded_read
from service.db.ogc import FeatureFilter, FeaturePage

OGC_NARROW = "narrow it with bbox, site_id, visit_id or a smaller limit"


def extents(engine: Engine) -> dict[str, Any]:
    with engine.connect() as conn:
        return store.extents(conn)


def feature_page(
    engine: Engine,
    collection: str,
    flt: FeatureFilter,
    limit: int,
    offset: int,
    exact_count_limit: int,
    timeout_s: float = 0.0,
) -> FeaturePage:
    with bounded_read(engine, timeout_s, OGC_NARROW) as conn:
        return store.feature_page(conn, collection, flt, limit, offset, exact_count_limit)


def feature_by_id(engine: Engine, collection: str, feature_id: int, timeout_s: float = 0.0) -> str | None:
    with bounded_read(engine, timeout_s, OGC_NARROW) as conn:
        return store.feature_by_id(conn, collection, feature_id)


def vector_tile(
    engine: Engine,
    collection: str,
    z: int,
    x: int,
    y: int,
    flt: FeatureFilter,
    limit: int,
    timeout_s: float = 0.0,
) -> bytes:
    with bounded_read(engine, timeout_s, OGC_NARROW) as conn:
        return store.vector_tile(conn, collection, z, x, y, flt, limit)
