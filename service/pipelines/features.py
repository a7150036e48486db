"""The OGC API - Features collections (sites, visits, footprints, cameras, links) and their tiles.

The catalogue is ``service.domain.ogc_collections``; the SQL (GiST-assisted, with the planner's
estimate for large counts) is ``service.db.ogc``; ``service.api.ogc`` renders the documents.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from sqlalchemy import Connection, Engine
from sqlalchemy.exc import OperationalError

from service.db import ogc as store
from service.db.engine import set_local_timeout
from service.db.ogc import FeatureFilter, FeaturePage
from service.errors import TooExpensive

QUERY_CANCELED = "57014"


@contextmanager
def _bounded_read(engine: Engine, timeout_s: float) -> Iterator[Connection]:
    """A read-only transaction whose statements are cancelled after ``timeout_s`` (0: never), so
    a request too broad for the data does not keep working in PostgreSQL after its client left."""
    try:
        with engine.begin() as conn:
            set_local_timeout(conn, "statement_timeout", timeout_s)
            yield conn
    except OperationalError as exc:
        if getattr(exc.orig, "sqlstate", None) != QUERY_CANCELED:
            raise
        raise TooExpensive(
            f"the request ran longer than {timeout_s:g} s and was cancelled; narrow it with bbox, "
            "site_id, visit_id or a smaller limit",
        ) from None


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
    with _bounded_read(engine, timeout_s) as conn:
        return store.feature_page(conn, collection, flt, limit, offset, exact_count_limit)


def feature_by_id(engine: Engine, collection: str, feature_id: int, timeout_s: float = 0.0) -> str | None:
    with _bounded_read(engine, timeout_s) as conn:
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
    with _bounded_read(engine, timeout_s) as conn:
        return store.vector_tile(conn, collection, z, x, y, flt, limit)
