"""Stored footprint links between two visits of a site (the paper, eq. camera_footprint_linking).

``compute_pair_links`` loads both visits' footprints, finds candidates (by default in memory with
an STRtree of exact boxes, :mod:`service.geometry.linking`; ``candidates="gist"`` asks the GiST
index with ``&&``, the index half of ``ST_Intersects``), computes the exact IoU and writes the
pairs above the stored floor with one binary COPY, as blocks of bytes that fill a page
(:mod:`service.db.link_blocks`). Links are stored once per unordered visit pair
(``visit_a < visit_b``) and served in either direction; every statement filters on ``site_id``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass

import numpy as np
from sqlalchemy import Connection, text

from service.db.copy import driver_connection
from service.db.copy_binary import fetch_fixed_width
from service.db.coverage import load_coverage
from service.db.footprints import load_footprints
from service.db.link_blocks import delete_pair_blocks, read_blocks, write_blocks
from service.geometry.linking import FootprintLinks, FootprintSet, candidate_pairs_memory, link_footprints
from service.geometry.pair_statistics import VisitSummary, coverage_overlap, link_summary


def ordered(visit_x: int, visit_y: int) -> tuple[int, int]:
    return (visit_x, visit_y) if visit_x < visit_y else (visit_y, visit_x)


def candidate_pairs_gist(
    conn: Connection, site_id: int, visit_a: int, visit_b: int
) -> tuple[np.ndarray, np.ndarray]:
    """(view_a, view_b) ids of footprints whose bounding boxes overlap, from the GiST index (``&&``).

    ``&&`` is the index half of ``ST_Intersects``; the exact test is left to the IoU kernel
    (IoU > 0 implies intersection). GiST keeps float4 boxes, so it returns about twice the
    candidates of exact boxes; the ids travel back as one bytea of big-endian int8 pairs.
    """
    rows = fetch_fixed_width(
        conn,
        "SELECT a.view_id AS a, b.view_id AS b FROM footprints a JOIN footprints b "
        "ON b.site_id = a.site_id AND b.geom && a.geom WHERE a.site_id = %s AND a.visit_id = %s AND b.visit_id = %s",
        (site_id, visit_a, visit_b),
        [("r.a", "int8"), ("r.b", "int8")],
    )
    return rows["c0"].astype(np.int64), rows["c1"].astype(np.int64)


def compute_pair_links(
    conn: Connection,
    site_id: int,
    visit_x: int,
    visit_y: int,
    min_iou: float,
    *,
    candidates: str = "memory",
    summary_min_iou: float = 0.07,
    footprints_x: FootprintSet | None = None,
) -> int:
    """Recompute and replace the links of a visit pair (caller holds the transaction).

    ``candidates``: ``memory`` (default; an STRtree of exact boxes) or ``gist`` (the GiST index).
    The pair's statistics parts are stored at ``summary_min_iou`` (the default threshold).
    ``footprints_x``: ``visit_x``'s stored footprints, when the caller has already loaded them
    (a linking job links its visit to every other one).
    """
    va, vb = ordered(visit_x, visit_y)
    fx = footprints_x if footprints_x is not None else load_footprints(conn, site_id, visit_x)
    fy = load_footprints(conn, site_id, visit_y)
    fa, fb = (fx, fy) if va == visit_x else (fy, fx)
    if candidates == "gist":
        cand_a, cand_b = candidate_pairs_gist(conn, site_id, va, vb)
        ia, ib = np.searchsorted(fa.view_ids, cand_a), np.searchsorted(fb.view_ids, cand_b)
    else:
        ia, ib = candidate_pairs_memory(fa, fb)
    links = link_footprints(fa, fb, ia, ib, min_iou)
    delete_pair_blocks(conn, site_id, va, vb)
    view_a, view_b = fa.view_ids[links.ia], fb.view_ids[links.ib]
    write_blocks(conn, site_id, va, vb, view_a, view_b, links.iou, links.distance_m)
    conn.execute(
        text(
            "INSERT INTO link_pairs (site_id, visit_a, visit_b, n_links, stored_min_iou, summary) "
            "VALUES (:s, :a, :b, :n, :m, CAST(:j AS jsonb)) "
            "ON CONFLICT (site_id, visit_a, visit_b) DO UPDATE SET n_links = EXCLUDED.n_links, "
            "stored_min_iou = EXCLUDED.stored_min_iou, summary = EXCLUDED.summary, computed_at = now()"
        ),
        {
            "s": site_id,
            "a": va,
            "b": vb,
            "n": len(view_a),
            "m": min_iou,
            "j": json.dumps(pair_summary(conn, site_id, va, vb, links, min_iou, summary_min_iou)),
        },
    )
    return len(view_a)


def pair_summary(
    conn: Connection, site_id: int, va: int, vb: int, links: FootprintLinks, stored_min_iou: float, tau: float
) -> dict | None:  # type: ignore[type-arg]
    """The statistics' link and coverage parts at ``tau`` (the default min_iou), for both directions."""
    cov_a, cov_b = load_coverage(conn, site_id, va), load_coverage(conn, site_id, vb)
    if tau < stored_min_iou or cov_a is None or cov_b is None:
        return None
    keep = links.iou > tau
    overlap = coverage_overlap(cov_a, cov_b)
    return {
        "min_iou": tau,
        "a_as_query": asdict(link_summary(links.ia[keep], links.distance_m[keep])),
        "b_as_query": asdict(link_summary(links.ib[keep], links.distance_m[keep])),
        "coverage": {
            "a_m2": overlap.query_m2,
            "b_m2": overlap.db_m2,
            "intersection_m2": overlap.intersection_m2,
        },
    }


@dataclass
class PairState:
    n_links: int
    stored_min_iou: float
    computed_at: object  # the links' generation: changes whenever they are recomputed


def pair_state(conn: Connection, site_id: int, visit_x: int, visit_y: int) -> PairState | None:
    va, vb = ordered(visit_x, visit_y)
    row = conn.execute(
        text(
            "SELECT n_links, stored_min_iou, computed_at FROM link_pairs "
            "WHERE site_id = :s AND visit_a = :a AND visit_b = :b"
        ),
        {"s": site_id, "a": va, "b": vb},
    ).first()
    return None if row is None else PairState(int(row.n_links), float(row.stored_min_iou), row.computed_at)


@dataclass
class DirectedLinks:
    """Links of (query visit, database visit) as view ids, IoU and camera distance, sorted by (q, d)."""

    query_view: np.ndarray
    db_view: np.ndarray
    iou: np.ndarray
    distance_m: np.ndarray

    def __len__(self) -> int:
        return len(self.query_view)


def load_links(
    conn: Connection, site_id: int, query_visit: int, db_visit: int, min_iou: float
) -> DirectedLinks:
    va, vb = ordered(query_visit, db_visit)
    stored = read_blocks(conn, "site_id = %s AND visit_a = %s AND visit_b = %s", (site_id, va, vb))
    keep = stored.iou > min_iou
    q, d = (stored.view_a, stored.view_b) if query_visit < db_visit else (stored.view_b, stored.view_a)
    q, d = q[keep], d[keep]
    order = np.lexsort((d, q))  # stored order is (view_a, view_b): already sorted when q is view_a
    return DirectedLinks(q[order], d[order], stored.iou[keep][order], stored.distance_m[keep][order])


def view_names(conn: Connection, site_id: int, visit_id: int) -> tuple[np.ndarray, list[str]]:
    """(sorted view ids, image names) of a visit."""
    pg = driver_connection(conn)
    with pg.cursor() as cur:
        rows = cur.execute(
            "SELECT id, image FROM views WHERE site_id = %s AND visit_id = %s ORDER BY id",
            (site_id, visit_id),
        ).fetchall()
    return np.array([r[0] for r in rows], dtype=np.int64), [r[1] for r in rows]


def pair_states(conn: Connection, site_id: int) -> dict[tuple[int, int], PairState]:
    """The stored links' state of every linked visit pair of a site, keyed by (visit_a, visit_b)."""
    rows = conn.execute(
        text(
            "SELECT visit_a, visit_b, n_links, stored_min_iou, computed_at FROM link_pairs WHERE site_id = :s"
        ),
        {"s": site_id},
    ).all()
    return {
        (r.visit_a, r.visit_b): PairState(int(r.n_links), float(r.stored_min_iou), r.computed_at)
        for r in rows
    }


def stored_summary(conn: Connection, site_id: int, visit_x: int, visit_y: int) -> dict | None:  # type: ignore[type-arg]
    """The pair's statistics parts stored by the linking job (see :func:`pair_summary`), if any."""
    va, vb = ordered(visit_x, visit_y)
    return conn.execute(
        text("SELECT summary FROM link_pairs WHERE site_id = :s AND visit_a = :a AND visit_b = :b"),
        {"s": site_id, "a": va, "b": vb},
    ).scalar()


def visit_summary(conn: Connection, site_id: int, visit_id: int) -> VisitSummary:
    """View count, average altitude and footprint widths of one visit: as stored by its linking job
    (so they match its footprints and links), or from the views when no job has run yet."""
    row = conn.execute(
        text(
            "SELECT views, altitude_sum, altitudes, width_sum, footprints FROM visit_coverage "
            "WHERE site_id = :s AND visit_id = :v AND views IS NOT NULL"
        ),
        {"s": site_id, "v": visit_id},
    ).first()
    if row is not None:
        alt = row.altitude_sum / row.altitudes if row.altitudes else None
        return VisitSummary(int(row.views), alt, float(row.width_sum), int(row.footprints))
    row = conn.execute(
        text(
            "SELECT (SELECT count(*) FROM views WHERE site_id = :s AND visit_id = :v) AS views, "
            "(SELECT avg(altitude) FROM views WHERE site_id = :s AND visit_id = :v) AS alt, "
            "(SELECT coalesce(sum(width_m), 0) FROM footprints WHERE site_id = :s AND visit_id = :v) AS wsum, "
            "(SELECT count(*) FROM footprints WHERE site_id = :s AND visit_id = :v) AS n"
        ),
        {"s": site_id, "v": visit_id},
    ).one()
    return VisitSummary(
        int(row.views), None if row.alt is None else float(row.alt), float(row.wsum), int(row.n)
    )


@dataclass
class ViewLinks:
    """The stored links of one view to views of every other visit of its site, highest IoU first
    (ties: the other view's id)."""

    other_view: np.ndarray
    other_visit: np.ndarray
    iou: np.ndarray
    distance_m: np.ndarray

    def __len__(self) -> int:
        return len(self.other_view)


def links_of_view(conn: Connection, site_id: int, visit_id: int, view_id: int) -> ViewLinks:
    """Every stored link of view ``view_id`` (of visit ``visit_id``) across all visit pairs of its
    site, sorted by IoU descending: "where else was this patch of seafloor seen?". Only the blocks
    whose view bounds hold the view are read."""
    stored = read_blocks(
        conn,
        "site_id = %s AND ((visit_a = %s AND view_a0 <= %s AND view_a1 >= %s) "
        "OR (visit_b = %s AND view_b0 <= %s AND view_b1 >= %s))",
        (site_id, visit_id, view_id, view_id, visit_id, view_id, view_id),
    )
    as_a = (stored.visit_a == visit_id) & (stored.view_a == view_id)
    as_b = (stored.visit_b == visit_id) & (stored.view_b == view_id)
    mine = stored.select(as_a | as_b)
    a_side = mine.visit_a == visit_id
    other_view = np.where(a_side, mine.view_b, mine.view_a)
    other_visit = np.where(a_side, mine.visit_b, mine.visit_a)
    order = np.lexsort((other_view, -mine.iou))
    return ViewLinks(other_view[order], other_visit[order], mine.iou[order], mine.distance_m[order])
