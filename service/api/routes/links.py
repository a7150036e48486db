"""Footprint links and visit-pair statistics for any visit pair of a site."""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Iterator
from typing import Annotated

import numpy as np
import shapely
from fastapi import APIRouter, Query, Request
from fastapi.responses import StreamingResponse
from sqlalchemy import Connection, Engine, text

from service.api.dependencies import EngineDep, MinIou, wants_csv
from service.api.errors import ApiError
from service.api.schemas import LinksOut, StatsOut
from service.db import links as link_store
from service.db.coverage import load_coverage
from service.db.footprints import load_footprints
from service.db.sites import get_visit, site_frame
from service.geometry.geodesy import LocalFrame
from service.visit_pair_stats import VisitSummary, coverage, visit_pair_stats

router = APIRouter(prefix="/v1", tags=["links"])


def check_pair(conn: Connection, query_visit_id: int, db_visit_id: int) -> int:
    """Both visits exist, differ and share a site; returns the site id."""
    q, d = get_visit(conn, query_visit_id), get_visit(conn, db_visit_id)
    if q.id == d.id:
        raise ApiError(422, "query and database visit must differ")
    if q.site_id != d.site_id:
        raise ApiError(422, f"visits {q.id} and {d.id} belong to different sites ({q.site_id}, {d.site_id})")
    return q.site_id


def _stream(engine: Engine, site_id: int, q: int, d: int, min_iou: float, as_csv: bool) -> Iterator[bytes]:
    with engine.connect() as conn:
        if as_csv:
            yield b"query_image,db_image,iou,distance_m\n"
            for rows in link_store.stream_link_rows(conn, site_id, q, d, min_iou):
                buf = io.StringIO()
                w = csv.writer(buf, lineterminator="\n")
                w.writerows((a, b, repr(iou), repr(dist)) for a, b, iou, dist in rows)
                yield buf.getvalue().encode()
            return
        yield f'{{"query_visit_id":{q},"db_visit_id":{d},"min_iou":{min_iou!r},"links":['.encode()
        count = 0
        for rows in link_store.stream_link_rows(conn, site_id, q, d, min_iou):
            parts = [
                '{"query_image":'
                + json.dumps(a)
                + ',"db_image":'
                + json.dumps(b)
                + f',"iou":{iou!r},"distance_m":{dist!r}}}'
                for a, b, iou, dist in rows
            ]
            yield (("," if count else "") + ",".join(parts)).encode()
            count += len(rows)
        yield f'],"count":{count}}}'.encode()


@router.get(
    "/visit-pairs/{query_visit_id}/{db_visit_id}/links",
    response_model=LinksOut,
    responses={200: {"content": {"text/csv": {}}}},
)
def get_links(
    query_visit_id: int,
    db_visit_id: int,
    request: Request,
    engine: EngineDep,
    min_iou: MinIou,
    format: Annotated[
        str | None, Query(description="json (default) or csv; or send Accept: text/csv")
    ] = None,
) -> StreamingResponse:
    """Links (q, d) with footprint IoU > min_iou (seed eq. camera_footprint_linking), streamed."""
    as_csv = wants_csv(request, format)
    with engine.connect() as conn:
        site_id = check_pair(conn, query_visit_id, db_visit_id)
    media = "text/csv" if as_csv else "application/json"
    headers = (
        {"Content-Disposition": f'attachment; filename="links_{query_visit_id}_{db_visit_id}.csv"'}
        if as_csv
        else {}
    )
    return StreamingResponse(
        _stream(engine, site_id, query_visit_id, db_visit_id, min_iou, as_csv),
        media_type=media,
        headers=headers,
    )


def visit_summary(conn: Connection, visit_id: int) -> VisitSummary:
    row = conn.execute(
        text(
            "SELECT (SELECT count(*) FROM views WHERE visit_id = :v) AS views, "
            "(SELECT avg(altitude) FROM views WHERE visit_id = :v) AS alt, "
            "(SELECT coalesce(sum(width_m), 0) FROM footprints WHERE visit_id = :v) AS wsum, "
            "(SELECT count(*) FROM footprints WHERE visit_id = :v) AS n"
        ),
        {"v": visit_id},
    ).one()
    return VisitSummary(
        int(row.views), None if row.alt is None else float(row.alt), float(row.wsum), int(row.n)
    )


def visit_coverage(conn: Connection, visit_id: int, frame: LocalFrame | None) -> shapely.Geometry:
    """The stored coverage; computed from the footprints when the job has not stored one."""
    stored = load_coverage(conn, visit_id)
    if stored is not None:
        return stored
    fp = load_footprints(conn, visit_id)
    if frame is None or len(fp) == 0:
        return shapely.Polygon()
    n, e = frame.to_local(fp.corners_lonlat[..., 1].ravel(), fp.corners_lonlat[..., 0].ravel())
    return coverage(np.stack([e.reshape(-1, 4), n.reshape(-1, 4)], axis=-1))


def pair_stats(conn: Connection, query_visit_id: int, db_visit_id: int, min_iou: float) -> StatsOut:
    site_id = check_pair(conn, query_visit_id, db_visit_id)
    frame = site_frame(conn, site_id)
    links = link_store.load_links(conn, site_id, query_visit_id, db_visit_id, min_iou)
    stats = visit_pair_stats(
        visit_summary(conn, query_visit_id),
        visit_summary(conn, db_visit_id),
        visit_coverage(conn, query_visit_id, frame),
        visit_coverage(conn, db_visit_id, frame),
        links.query_view,
        links.distance_m,
        min_iou,
    )
    return StatsOut(query_visit_id=query_visit_id, db_visit_id=db_visit_id, **stats.as_dict())


@router.get("/visit-pairs/{query_visit_id}/{db_visit_id}/stats", response_model=StatsOut)
def get_stats(query_visit_id: int, db_visit_id: int, engine: EngineDep, min_iou: MinIou) -> StatsOut:
    """The paper's visit-pair statistics (seed table site_visit_pair_geometric_statistics)."""
    with engine.connect() as conn:
        return pair_stats(conn, query_visit_id, db_visit_id, min_iou)
