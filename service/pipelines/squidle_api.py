"""The Squidle+-style read API over our data (``/api``; docs/squidle-protocol.md, "Our /api").

``search`` answers ``GET /api/<resource>`` (Flask-Restless ``q``, ``page``, ``results_per_page``
parsed from the raw query string), ``get_object`` answers ``GET /api/<resource>/<id>``,
``media_link_rows`` the bulk export, ``login_user`` ``GET /api/users/login``.

campaign, deployment, media and pose are one SQL statement each (``service.db.squidle``).
``media_link`` answers the portal's question "where else was this patch of seafloor seen?". Its
rows come from the links' own reads (``service.db.links``), so its filters must name a view or a
visit:

- ``media_id eq M`` (or ``other_media_id eq M``): the links of view M across every visit pair of
  its site (``links_of_view``);
- ``deployment_id eq D`` (or ``other_deployment_id eq D``), optionally with the other side: the
  links of visit D with each other visit of its site (``load_links``).

Those are top-level filters; any other filter, ``order_by``, ``limit``, ``offset`` and paging then
apply to those rows in memory (:mod:`service.squidle.memory`, the same semantics as the SQL).
Without ``order_by`` links come highest IoU first. A key limited to sites sees only their rows.
Every read runs under ``BENTHIC_READ_STATEMENT_TIMEOUT_S`` (``bounded_read``): a search too broad
for the data is cancelled in PostgreSQL and answered 422 with ``NARROW``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Collection, Sequence
from typing import Any

import numpy as np
from sqlalchemy import Connection, Engine, RowMapping

from service.db import api_keys as key_store
from service.db import links as link_store
from service.db import squidle as store
from service.db.engine import bounded_read
from service.domain.api_keys import Principal
from service.domain.ids import parse_key
from service.errors import NotFound, Unauthorized
from service.squidle import shapes
from service.squidle.api_resources import (
    BENTHIC_API_RESOURCES,
    media_link_id,
    parse_media_link_id,
)
from service.squidle.memory import MemoryStore, Record
from service.squidle.query import (
    Condition,
    Op,
    OrderBy,
    Query,
    QueryError,
    envelope,
    page_window,
    parse_list_request,
    single_result,
)

RESOURCES = tuple(BENTHIC_API_RESOURCES)
LINK_PINS = ("media_id", "other_media_id", "deployment_id", "other_deployment_id")
BY_IOU = (OrderBy("iou", descending=True),)
NARROW = (  # what a search cancelled at its statement timeout is told to do
    "narrow it with more filters (deployment_id, media_id, geo_in_bbox) or a smaller results_per_page or limit"
)


def _schema(resource: str) -> Any:
    if resource not in BENTHIC_API_RESOURCES:
        raise NotFound(f"no resource {resource!r}; resources: {', '.join(RESOURCES)}")
    return BENTHIC_API_RESOURCES[resource]


def _sites(site_ids: Collection[int] | None) -> list[int] | None:
    return None if site_ids is None else sorted(site_ids)


def _shape(conn: Connection, resource: str, rows: Sequence[RowMapping]) -> list[dict[str, Any]]:
    if resource == "campaign":
        return [shapes.campaign(r) for r in rows]
    if resource == "deployment":
        return [shapes.deployment(r) for r in rows]
    deps = store.deployment_briefs(conn, [r["deployment_id"] for r in rows])
    shape = shapes.media if resource == "media" else shapes.pose
    return [shape(r, deps.get(r["deployment_id"])) for r in rows]


def search(
    engine: Engine,
    resource: str,
    query_string: str | bytes,
    site_ids: Collection[int] | None,
    timeout_s: float = 0.0,
) -> Any:
    """The envelope of one page, or the one object of a ``single`` search; its statements are
    cancelled after ``timeout_s`` (0: never) with a 422 that says how to narrow the search."""
    request = parse_list_request(query_string, _schema(resource), BENTHIC_API_RESOURCES)
    if resource == "media_link":
        return _link_search(
            engine, request.query, request.page, request.results_per_page, site_ids, timeout_s
        )
    sql = store.restless(_sites(site_ids))
    with bounded_read(engine, timeout_s, NARROW) as conn:
        if request.query.single:
            return single_result(
                _shape(conn, resource, store.fetch_single(conn, sql, resource, request.query))
            )
        rows, window = store.fetch_page(conn, sql, resource, request)
        return envelope(_shape(conn, resource, rows), window)


def get_object(
    engine: Engine, resource: str, object_id: str, site_ids: Collection[int] | None, timeout_s: float = 0.0
) -> dict[str, Any]:
    _schema(resource)
    missing = NotFound(f"No result found: no {resource} with id {object_id!r}")
    if resource == "media_link":
        pair = parse_media_link_id(object_id)
        if pair is None:
            raise missing
        query = Query((Condition("media_id", Op.EQ, pair[0]), Condition("other_media_id", Op.EQ, pair[1])))
        with bounded_read(engine, timeout_s, NARROW) as conn:
            rows = _link_records(conn, query, site_ids)
        if not rows:
            raise missing
        return rows[0]
    key = parse_key(object_id)
    if key is None:
        raise missing
    sql = store.restless(_sites(site_ids))
    with bounded_read(engine, timeout_s, NARROW) as conn:
        row = store.fetch_by_id(conn, sql, resource, key)
        if row is None:
            raise missing
        return _shape(conn, resource, [row])[0]


# ---------------------------------------------------------------------------------- media_link
def _pins(query: Query) -> dict[str, int]:
    """``field eq int`` conditions among the top-level filters, for the fields that locate links."""
    out: dict[str, int] = {}
    for f in query.filters:
        if isinstance(f, Condition) and f.op is Op.EQ and f.field in LINK_PINS and f.other_field is None:
            out.setdefault(f.field, int(f.value))
    return out


def _record(a: int, b: int, va: int, vb: int, iou: float, dist: float, ka: str, kb: str) -> Record:
    return {
        "id": media_link_id(a, b),
        "media_id": a,
        "other_media_id": b,
        "deployment_id": va,
        "other_deployment_id": vb,
        "iou": iou,
        "distance_m": dist,
        "media_key": ka,
        "other_media_key": kb,
    }


def _swap(r: Record) -> Record:
    return _record(
        r["other_media_id"],
        r["media_id"],
        r["other_deployment_id"],
        r["deployment_id"],
        r["iou"],
        r["distance_m"],
        r["other_media_key"],
        r["media_key"],
    )


def _links_of_view(conn: Connection, view_id: int, site_ids: Collection[int] | None) -> list[Record]:
    place = store.view_place(conn, view_id)
    if place is None or (site_ids is not None and place.site_id not in site_ids):
        return []
    links = link_store.links_of_view(conn, place.site_id, place.visit_id, view_id)
    keys = store.media_keys(conn, place.site_id, np.r_[links.other_view, view_id])
    return [
        _record(view_id, int(o), place.visit_id, int(ov), float(iou), float(d), keys[view_id], keys[int(o)])
        for o, ov, iou, d in zip(
            links.other_view, links.other_visit, links.iou, links.distance_m, strict=True
        )
    ]


def _links_of_visit(
    conn: Connection, visit_id: int, partner: int | None, site_ids: Collection[int] | None
) -> list[Record]:
    site = store.visit_site(conn, visit_id)
    if site is None or (site_ids is not None and site not in site_ids):
        return []
    if partner is not None:
        partners = [partner] if partner != visit_id and store.visit_site(conn, partner) == site else []
    else:
        partners = store.other_visits(conn, site, visit_id)
    mine = store.visit_media_keys(conn, site, visit_id)
    out: list[Record] = []
    for p in partners:
        # every stored link: stored links have IoU above the stored floor, which is at least 0
        links = link_store.load_links(conn, site, visit_id, p, 0.0)
        theirs = store.visit_media_keys(conn, site, p)
        out.extend(
            _record(int(q), int(d), visit_id, p, float(iou), float(dist), mine[int(q)], theirs[int(d)])
            for q, d, iou, dist in zip(
                links.query_view, links.db_view, links.iou, links.distance_m, strict=True
            )
        )
    return out


def _link_records(conn: Connection, query: Query, site_ids: Collection[int] | None) -> list[Record]:
    """The media_link rows the query's pins select, filtered and ordered (before limit and paging)."""
    pins = _pins(query)
    if "media_id" in pins:
        rows = _links_of_view(conn, pins["media_id"], site_ids)
    elif "other_media_id" in pins:
        rows = [_swap(r) for r in _links_of_view(conn, pins["other_media_id"], site_ids)]
    elif "deployment_id" in pins:
        rows = _links_of_visit(conn, pins["deployment_id"], pins.get("other_deployment_id"), site_ids)
    elif "other_deployment_id" in pins:
        rows = [_swap(r) for r in _links_of_visit(conn, pins["other_deployment_id"], None, site_ids)]
    else:
        raise QueryError(
            "Unable to construct query: media_link needs a top-level media_id or deployment_id filter",
            {
                "q.filters": 'add {"name": "media_id", "op": "eq", "val": ID} (the links of one media '
                'item) or {"name": "deployment_id", "op": "eq", "val": ID} (of one deployment); '
                "other_media_id and other_deployment_id work the same way"
            },
        )
    memory = MemoryStore(BENTHIC_API_RESOURCES)
    for r in rows:
        memory.add("media_link", r)
    ordered = dataclasses.replace(query, order_by=query.order_by or BY_IOU)
    return memory.ordered("media_link", ordered)


def _link_search(
    engine: Engine,
    query: Query,
    page: int,
    results_per_page: int,
    site_ids: Collection[int] | None,
    timeout_s: float,
) -> Any:
    with bounded_read(engine, timeout_s, NARROW) as conn:
        rows = _link_records(conn, query, site_ids)
    if query.single:
        limited = rows[query.offset :]
        return single_result((limited if query.limit is None else limited[: query.limit])[:2])
    window = page_window(len(rows), query, page, results_per_page)
    return envelope(rows[window.row_offset : window.row_offset + window.row_limit], window)


def media_link_rows(
    engine: Engine, query_string: str | bytes, site_ids: Collection[int] | None, timeout_s: float = 0.0
) -> list[Record]:
    """Every media_link row the query selects (its ``limit`` and ``offset`` apply; no paging)."""
    request = parse_list_request(query_string, BENTHIC_API_RESOURCES["media_link"], BENTHIC_API_RESOURCES)
    with bounded_read(engine, timeout_s, NARROW) as conn:
        rows = _link_records(conn, request.query, site_ids)
    rows = rows[request.query.offset :]
    return rows if request.query.limit is None else rows[: request.query.limit]


# -------------------------------------------------------------------------------------- login
def login_user(engine: Engine, principal: Principal) -> dict[str, Any]:
    """The user of the presented API key, as ``sqapi`` reads it: ``{id, username, first_name, last_name}``."""
    if principal.anonymous or principal.name is None:
        raise Unauthorized("You are not logged in! Send your API key as the X-auth-token header")
    with engine.connect() as conn:
        key_id = key_store.key_id(conn, principal.name)
    return {"id": key_id, "username": principal.name, "first_name": "", "last_name": ""}
