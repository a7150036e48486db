"""SQL of the Squidle+-style API at ``/api``: our tables as Flask-Restless resources.

:func:`restless` maps campaign = ``sites``, deployment = ``visits``, media and pose = ``views``
(one pose per view, with the view's id) onto :class:`~service.db.restless.RestlessSQL`, so any
filter of :mod:`service.squidle.query` becomes one statement. Portal identifiers are served where
they were given; otherwise a media ``key`` is the view's image name and a deployment ``key`` the
visit's name.

These are reads across sites (docs/scaling.md, "Reads across sites"): a search that names no
deployment or campaign looks at every site's views. Each is one page (``LIMIT``) plus a count;
a ``deployment_id`` filter uses ``views_visit_idx``, ``geo_in_bbox`` the ``views_camera_spgist``
index (the expression is the OGC API's :func:`~service.db.ogc.camera_point`), a media id
``views_id_idx``. A key limited to sites sees only those (``site_ids``).

Links are not read here: ``media_link`` goes through :mod:`service.db.links`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy import (
    Connection,
    DateTime,
    Float,
    FromClause,
    Integer,
    RowMapping,
    Select,
    cast,
    column,
    func,
    select,
    table,
    text,
    true,
)
from sqlalchemy.dialects.postgresql import JSONB

from service.db.restless import GeoGeometry, ResourceMap, RestlessSQL
from service.squidle.api_resources import BENTHIC_API_RESOURCES
from service.squidle.query import ListRequest, PageWindow, Query, page_window

# Lightweight table clauses of the columns these reads use (the schema is service/db/models.py).
_sites = table(
    "sites",
    column("id", Integer),
    column("name"),
    column("description"),
    column("created_at", DateTime(timezone=True)),
)
_visits = table(
    "visits",
    column("id", Integer),
    column("site_id", Integer),
    column("name"),
    column("date"),
    column("created_at", DateTime(timezone=True)),
    column("key"),
    column("platform"),
    column("campaign_key"),
    column("campaign_name"),
    column("external_id"),
)
_views = table(
    "views",
    column("site_id", Integer),
    column("id", Integer),
    column("visit_id", Integer),
    column("image"),
    column("timestamp", Float),
    column("lat", Float),
    column("lon", Float),
    column("depth", Float),
    column("roll", Float),
    column("pitch", Float),
    column("heading", Float),
    column("altitude", Float),
    column("key"),
    column("url"),
    column("thumbnail_url"),
    column("external_id"),
)


def _restrict(stmt: Select[Any], site_col: Any, site_ids: Sequence[int] | None) -> Select[Any]:
    return stmt if site_ids is None else stmt.where(site_col.in_(list(site_ids)))


def _campaigns(site_ids: Sequence[int] | None) -> FromClause:
    s = _sites
    stmt = select(
        s.c.id,
        s.c.id.label("site_id"),
        s.c.name.label("key"),
        s.c.name,
        s.c.description,
        s.c.created_at,
    )
    return _restrict(stmt, s.c.id, site_ids).subquery("campaign")


def _deployments(site_ids: Sequence[int] | None) -> FromClause:
    v = _visits
    counted = _views.alias("counted")
    media_count = (
        select(func.count())
        .select_from(counted)
        .where(counted.c.site_id == v.c.site_id, counted.c.visit_id == v.c.id)
        .scalar_subquery()
    )
    site_name = select(_sites.c.name).where(_sites.c.id == v.c.site_id).scalar_subquery()
    stmt = select(
        v.c.id,
        v.c.site_id,
        func.coalesce(v.c.key, v.c.name).label("key"),
        v.c.name,
        v.c.site_id.label("campaign_id"),
        func.timezone("UTC", cast(v.c.date, DateTime)).label("timestamp"),
        v.c.created_at,
        true().label("is_valid"),
        media_count.label("media_count"),
        v.c.external_id,
        v.c.platform,
        site_name.label("site_name"),
    )
    return _restrict(stmt, v.c.site_id, site_ids).subquery("deployment")


def _view_time(v: FromClause) -> Any:
    return func.to_timestamp(v.c.timestamp)


def _camera_point(v: FromClause) -> Any:
    """Exactly the expression of the ``views_camera_spgist`` index (service.db.ogc.camera_point)."""
    return func.ST_SetSRID(func.ST_MakePoint(v.c.lon, v.c.lat), 4326)


def _media(site_ids: Sequence[int] | None) -> FromClause:
    v = _views
    stmt = select(
        v.c.id,
        v.c.site_id,
        func.coalesce(v.c.key, v.c.image).label("key"),
        v.c.url.label("path_best"),
        v.c.thumbnail_url.label("path_best_thm"),
        _view_time(v).label("timestamp_start"),
        v.c.visit_id.label("deployment_id"),
        true().label("is_valid"),
        v.c.external_id,
        _camera_point(v).label("geom"),
        *(
            v.c[c]
            for c in ("image", "timestamp", "lat", "lon", "depth", "altitude", "roll", "pitch", "heading")
        ),
    )
    return _restrict(stmt, v.c.site_id, site_ids).subquery("media")


def _poses(site_ids: Sequence[int] | None) -> FromClause:
    v = _views
    stmt = select(
        v.c.id,
        v.c.site_id,
        v.c.id.label("media_id"),
        v.c.lat,
        v.c.lon,
        v.c.depth.label("dep"),
        v.c.altitude.label("alt"),
        _view_time(v).label("timestamp"),
        cast(
            func.json_build_object("roll", v.c.roll, "pitch", v.c.pitch, "heading", v.c.heading), JSONB
        ).label("data"),
        _camera_point(v).label("geom"),
        func.coalesce(v.c.key, v.c.image).label("media_key"),
        v.c.thumbnail_url.label("media_thumbnail"),
        v.c.visit_id.label("deployment_id"),
    )
    return _restrict(stmt, v.c.site_id, site_ids).subquery("pose")


def restless(site_ids: Sequence[int] | None = None) -> RestlessSQL:
    """The SQL resources of ``/api``; with ``site_ids``, only the rows of those sites."""
    geom = {"geom": GeoGeometry("geom")}
    return RestlessSQL(
        BENTHIC_API_RESOURCES,
        [
            ResourceMap(BENTHIC_API_RESOURCES["campaign"], _campaigns(site_ids)),
            ResourceMap(BENTHIC_API_RESOURCES["deployment"], _deployments(site_ids)),
            ResourceMap(BENTHIC_API_RESOURCES["media"], _media(site_ids), geom),
            ResourceMap(BENTHIC_API_RESOURCES["pose"], _poses(site_ids), geom),
        ],
    )


def object_columns(sql: RestlessSQL, resource: str) -> list[Any]:
    """The columns a page of ``resource`` reads (every column but the geometry)."""
    return [c for c in sql.map(resource).selectable.c if c.name != "geom"]


# ---------------------------------------------------------------------------------- lookups
@dataclass(frozen=True)
class DeploymentBrief:
    """What a media object nests of its deployment and campaign."""

    id: int
    key: str
    name: str
    campaign_id: int
    campaign_key: str
    campaign_name: str


def deployment_briefs(conn: Connection, visit_ids: Sequence[int]) -> dict[int, DeploymentBrief]:
    """Visit id → its deployment and campaign (``visits`` and ``sites`` are small tables)."""
    if not visit_ids:
        return {}
    rows = conn.execute(
        text(
            "SELECT v.id, coalesce(v.key, v.name) AS key, v.name, s.id AS campaign_id, s.name AS campaign_name "
            "FROM visits v JOIN sites s ON s.id = v.site_id WHERE v.id = ANY(:ids)"
        ),
        {"ids": sorted(set(visit_ids))},
    ).all()
    return {
        r.id: DeploymentBrief(r.id, r.key, r.name, r.campaign_id, r.campaign_name, r.campaign_name)
        for r in rows
    }


@dataclass(frozen=True)
class ViewPlace:
    site_id: int
    visit_id: int


def view_place(conn: Connection, view_id: int) -> ViewPlace | None:
    """The site and visit of a view found by its id alone (``views_id_idx``; a read across sites)."""
    row = conn.execute(text("SELECT site_id, visit_id FROM views WHERE id = :id"), {"id": view_id}).first()
    return None if row is None else ViewPlace(row.site_id, row.visit_id)


def visit_site(conn: Connection, visit_id: int) -> int | None:
    return conn.execute(text("SELECT site_id FROM visits WHERE id = :v"), {"v": visit_id}).scalar()


def other_visits(conn: Connection, site_id: int, visit_id: int) -> list[int]:
    rows = conn.execute(
        text("SELECT id FROM visits WHERE site_id = :s AND id <> :v ORDER BY id"),
        {"s": site_id, "v": visit_id},
    ).scalars()
    return list(rows)


def media_keys(conn: Connection, site_id: int, view_ids: np.ndarray) -> dict[int, str]:
    """View id → its media key (the portal key, else the image name), for views of one site."""
    if len(view_ids) == 0:
        return {}
    rows = conn.execute(
        text("SELECT id, coalesce(key, image) AS key FROM views WHERE site_id = :s AND id = ANY(:ids)"),
        {"s": site_id, "ids": np.unique(view_ids).tolist()},
    ).all()
    return {r.id: r.key for r in rows}


def visit_media_keys(conn: Connection, site_id: int, visit_id: int) -> dict[int, str]:
    """Every view of a visit: id → media key."""
    rows = conn.execute(
        text("SELECT id, coalesce(key, image) AS key FROM views WHERE site_id = :s AND visit_id = :v"),
        {"s": site_id, "v": visit_id},
    ).all()
    return {r.id: r.key for r in rows}


def fetch_by_id(conn: Connection, sql: RestlessSQL, resource: str, object_id: int) -> RowMapping | None:
    m = sql.map(resource)
    sel = m.selectable
    stmt = select(*object_columns(sql, resource)).select_from(sel).where(sel.c.id == object_id)
    return conn.execute(stmt).mappings().first()


# ------------------------------------------------------------------------ pages (sent from here)
# The statements are built by RestlessSQL and sent from this module, the documented cross-site
# reader (tests/sql_recorder.py CROSS_SITE_MODULES), rather than by RestlessSQL's own helpers.
def fetch_page(
    conn: Connection, sql: RestlessSQL, resource: str, request: ListRequest
) -> tuple[list[RowMapping], PageWindow]:
    """One page of a search and its window (num_results, total_pages, ...): a count and a page."""
    m = sql.map(resource)
    count = select(func.count()).select_from(m.selectable).where(sql.where(resource, request.query.where))
    window = page_window(
        int(conn.execute(count).scalar_one()), request.query, request.page, request.results_per_page
    )
    if window.row_limit == 0:
        return [], window
    stmt = sql.select_rows(resource, request.query, object_columns(sql, resource))
    return list(conn.execute(stmt.offset(window.row_offset).limit(window.row_limit)).mappings()), window


def fetch_single(conn: Connection, sql: RestlessSQL, resource: str, query: Query) -> list[RowMapping]:
    """At most two rows of a ``single`` search (enough to tell none, one and several apart)."""
    stmt = sql.select_rows(resource, query, object_columns(sql, resource)).offset(query.offset)
    return list(conn.execute(stmt.limit(2 if query.limit is None else min(2, query.limit))).mappings())
