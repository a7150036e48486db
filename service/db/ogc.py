"""SQL of the OGC API (Features Part 1 and vector tiles): pages of features, counts, extents, tiles.

Every collection of :data:`service.domain.ogc_collections.COLLECTIONS` is a :class:`Source`: a
FROM clause and one SQL expression per property, id, geometry (WGS84) and time. One query builder
serves items, single features and tiles, so a filter means the same everywhere:

- ``bbox`` is ``ST_Intersects`` with the box, on the GiST index of ``footprints.geom`` or of the
  camera-position expression :func:`camera_point` (migration 0005). A link is a line between two
  cameras; it meets the box only if its first camera lies within the box grown by the longest
  stored link, which is what the index selects before the exact test.
- ``datetime`` keeps features whose time (an image time, or a visit's day) meets the interval.
- equality filters compare a property's column; a visit or view filter also pins the site, so
  every query on a growing table (views, footprints, links) names its ``site_id`` partition
  whenever the request narrows to a site, a visit or an image.

``numberMatched`` comes from the planner's row estimate first: up to ``exact_count_limit`` rows
are counted exactly, by the page's own scan (``count(*) OVER ()``) where the selection reads the
driving table alone, by a second query otherwise. Above it the estimate is returned (as tipg
can), so a count never scans a million footprints; a last page still costs nothing to count
(offset + rows returned).
"""

from __future__ import annotations

import json
import math
import re
import threading
from dataclasses import dataclass, field, replace
from typing import Any

from sqlalchemy import Connection, text

from service.db.link_blocks import PLANNER_BLOCK_LINKS, TYPICAL_BLOCK_LINKS
from service.domain.ogc_collections import COLLECTIONS

DEFAULT_EXACT_COUNT_LIMIT = 100_000
LINKS_COUNT_FACTOR = 10  # links are counted exactly while the selected blocks hold ≤ 10 × the limit
MAX_SAFE_ID = 2**53 - 1  # JSON integers beyond this lose precision in JavaScript clients


def camera_point(alias: str) -> str:
    """The camera position as a WGS84 point; exactly the expression of the ``views_camera_spgist`` index."""
    return f"ST_SetSRID(ST_MakePoint({alias}.lon, {alias}.lat), 4326)"


# The bbox grown by the longest link of the site(s) selected (:func:`_where` binds :gx0..:gy1): a
# link with its camera a outside it cannot cross the bbox. The links' camera path selects its
# blocks in it too.
GROWN_BOX = "ST_MakeEnvelope(:gx0, :gy0, :gx1, :gy1, 4326)"


def _iso_time(epoch_sql: str) -> str:
    return (
        f"to_char(to_timestamp({epoch_sql}) AT TIME ZONE 'UTC', "
        """'YYYY-MM-DD"T"HH24:MI:SS.US"Z"')"""
    )


def _day_start(date_sql: str) -> str:
    return f"extract(epoch FROM {date_sql}::timestamp)"


def _day_end(date_sql: str) -> str:  # the last microsecond of the day (intervals are closed)
    return f"(extract(epoch FROM ({date_sql} + 1)::timestamp) - 1e-6)"


@dataclass(frozen=True)
class Source:
    """How one collection reads from the schema."""

    from_sql: str
    id: str
    geom: str
    props: dict[str, str]
    order: str  # the primary key of ``main``: a stable order for paging
    site: str  # the site_id column (partition key) of the growing table, or of the row
    main: str = ""  # the driving table ("footprints f"); its joins in from_sql are 1:1 lookups
    t0: str | None = None  # the feature's time interval, epoch seconds (None: no time)
    t1: str | None = None
    camera_alias: str | None = None  # bbox through the camera-point index of this views alias
    line_from_camera: bool = False  # links: grow the box by the longest link before the index test
    filters: dict[str, str] = field(default_factory=dict)  # non-property filters: SQL with :p
    # FROM clause when a bbox selects through the camera index: the same aliases and columns,
    # driven by the cameras in the box (links: only those cameras' links are unrolled)
    camera_from_sql: str | None = None
    # links: a selection on these columns alone is counted from the blocks (sum of their sizes),
    # and the planner's estimate is scaled by estimate_scale (it assumes 10 rows for an unnest)
    block_columns: frozenset[str] = frozenset()
    estimate_scale: float = 1.0


def _links_source() -> Source:
    """The links collection over the ``links`` view (migration 0019), which unrolls the stored
    blocks into a row per link: the one place the OGC API reads link storage.

    Links are stored once per unordered visit pair (``visit_a < visit_b``), in (view_a, view_b)
    order within a pair, so (block, ordinality) is the stable paging order. A view filter also
    names the block bounds (``view_a0``..``view_a1``, ``view_b0``..``view_b1``), which the planner
    applies to the blocks before unrolling them. The feature id packs
    (view_a, view_b) with Szudzik's pairing (a² + a + b if a ≥ b, else b² + a), which is
    invertible (:func:`unpair`) and stays a safe JSON integer while view ids are below 9.4e7.
    """
    line = f"ST_MakeLine({camera_point('a')}, {camera_point('b')})"
    return Source(
        from_sql=(
            "links l JOIN views a ON a.site_id = l.site_id AND a.id = l.view_a "
            "JOIN views b ON b.site_id = l.site_id AND b.id = l.view_b"
        ),
        id=(
            "(CASE WHEN l.view_a >= l.view_b THEN l.view_a * l.view_a + l.view_a + l.view_b "
            "ELSE l.view_b * l.view_b + l.view_a END)"
        ),
        geom=line,
        props={
            "site_id": "l.site_id",
            "visit_a": "l.visit_a",
            "visit_b": "l.visit_b",
            "view_a": "l.view_a",
            "view_b": "l.view_b",
            "image_a": "a.image",
            "image_b": "b.image",
            "iou": "l.iou",
            "distance_m": "l.distance_m",
        },
        order="l.site_id, l.visit_a, l.visit_b, l.block, l.ord",
        main="links l",
        site="l.site_id",
        t0="LEAST(a.timestamp, b.timestamp)",
        t1="GREATEST(a.timestamp, b.timestamp)",
        camera_alias="a",
        line_from_camera=True,
        block_columns=frozenset(
            {"l.site_id", "l.visit_a", "l.visit_b", "l.view_a0", "l.view_a1", "l.view_b0", "l.view_b1"}
        ),
        estimate_scale=TYPICAL_BLOCK_LINKS / PLANNER_BLOCK_LINKS,
        camera_from_sql=(
            # the blocks holding a camera in the grown box (camera index, then the GiST index of
            # view_a ranges), each unrolled once however many of its cameras are in the box
            "(SELECT k.site_id, k.visit_a, k.visit_b, k.block, u.ord, u.view_a, u.view_b, u.iou, "
            "u.distance_m, k.view_a0, k.view_a1, k.view_b0, k.view_b1 FROM (SELECT DISTINCT "
            "kb.site_id, kb.visit_a, kb.visit_b, kb.block FROM views c JOIN link_blocks kb ON "
            "kb.site_id = c.site_id AND int8range(kb.view_a0, kb.view_a1, '[]') @> c.id "
            f"WHERE {camera_point('c')} && {GROWN_BOX}) s "
            "JOIN link_blocks k ON k.site_id = s.site_id AND k.visit_a = s.visit_a "
            "AND k.visit_b = s.visit_b AND k.block = s.block "
            "CROSS JOIN LATERAL link_block_links(k.n, k.views_twkb, k.iou_distance) u) l "
            "JOIN views a ON a.site_id = l.site_id AND a.id = l.view_a "
            "JOIN views b ON b.site_id = l.site_id AND b.id = l.view_b"
        ),
        filters={
            "visit_id": "(l.visit_a = :p OR l.visit_b = :p)",
            "view_id": "(l.view_a = :p OR l.view_b = :p) AND "
            "(l.view_a0 <= :p AND l.view_a1 >= :p OR l.view_b0 <= :p AND l.view_b1 >= :p)",
            "view_a": "l.view_a = :p AND l.view_a0 <= :p AND l.view_a1 >= :p",
            "view_b": "l.view_b = :p AND l.view_b0 <= :p AND l.view_b1 >= :p",
            "min_iou": "l.iou > :p",
        },
    )


SOURCES: dict[str, Source] = {
    "sites": Source(
        from_sql=(
            "sites s LEFT JOIN LATERAL (SELECT ST_ConvexHull(ST_Collect(vc.geom)) AS hull "
            "FROM visit_coverage vc WHERE vc.site_id = s.id) h ON true "
            "LEFT JOIN LATERAL (SELECT count(*) AS n, min(date) AS first, max(date) AS last "
            "FROM visits vi WHERE vi.site_id = s.id) d ON true"
        ),
        id="s.id",
        geom="h.hull",
        props={
            "site_id": "s.id",
            "name": "s.name",
            "description": "s.description",
            "visits": "d.n",
            "first_visit": "to_char(d.first, 'YYYY-MM-DD')",
            "last_visit": "to_char(d.last, 'YYYY-MM-DD')",
        },
        order="s.id",
        main="sites s",
        site="s.id",
        t0=_day_start("d.first"),
        t1=_day_end("d.last"),
    ),
    "visits": Source(
        from_sql="visits vi LEFT JOIN visit_coverage vc ON vc.visit_id = vi.id",
        id="vi.id",
        geom="vc.geom",
        props={
            "site_id": "vi.site_id",
            "visit_id": "vi.id",
            "name": "vi.name",
            "datetime": "to_char(vi.date, 'YYYY-MM-DD')",
            "area_m2": "vc.area_m2",
            "footprints": "vc.footprints",
        },
        order="vi.id",
        main="visits vi",
        site="vi.site_id",
        t0=_day_start("vi.date"),
        t1=_day_end("vi.date"),
    ),
    "footprints": Source(
        from_sql="footprints f JOIN views v ON v.site_id = f.site_id AND v.id = f.view_id",
        id="f.view_id",
        geom="f.geom",
        props={
            "site_id": "f.site_id",
            "visit_id": "f.visit_id",
            "image": "v.image",
            "datetime": _iso_time("v.timestamp"),
            "altitude": "v.altitude",
            "area_m2": "f.area_m2",
            "width_m": "f.width_m",
            "range_source": "f.range_source",
            "key": "NULL::text",  # the views table has no portal key column yet
        },
        order="f.site_id, f.view_id",
        main="footprints f",
        site="f.site_id",
        t0="v.timestamp",
        t1="v.timestamp",
    ),
    "cameras": Source(
        from_sql="views v",
        id="v.id",
        geom=camera_point("v"),
        props={
            "site_id": "v.site_id",
            "visit_id": "v.visit_id",
            "image": "v.image",
            "datetime": _iso_time("v.timestamp"),
            "depth": "v.depth",
            "altitude": "v.altitude",
            "roll": "v.roll",
            "pitch": "v.pitch",
            "heading": "v.heading",
            "key": "NULL::text",
        },
        order="v.site_id, v.id",
        main="views v",
        site="v.site_id",
        t0="v.timestamp",
        t1="v.timestamp",
        camera_alias="v",
    ),
    "links": _links_source(),
}
assert set(SOURCES) == set(COLLECTIONS), "every collection needs its SQL"
for _cid, _src in SOURCES.items():
    _declared = {p.name for p in COLLECTIONS[_cid].properties}
    assert set(_src.props) == _declared, f"{_cid}: SQL properties differ from the catalogue"


def _source(collection: str, by_bbox: bool) -> Source:
    """The collection's SQL for a selection: through the camera index when a bbox selects links."""
    src = SOURCES[collection]
    if by_bbox and src.camera_from_sql is not None:
        return replace(src, from_sql=src.camera_from_sql)
    return src


def unpair(z: int) -> tuple[int, int]:
    """Inverse of Szudzik's pairing: a link's feature id → (view_a, view_b)."""
    s = math.isqrt(z)
    r = z - s * s
    return (r, s) if r < s else (s, r - s)


def pair(a: int, b: int) -> int:
    return a * a + a + b if a >= b else b * b + a


@dataclass(frozen=True)
class FeatureFilter:
    """A request's selection: bbox (lon/lat), time interval (epoch s, None = open) and equalities."""

    bbox: tuple[float, float, float, float] | None = None
    start: float | None = None
    end: float | None = None
    equals: dict[str, Any] = field(default_factory=dict)


@dataclass
class FeaturePage:
    features: list[str]  # GeoJSON Feature objects, serialised
    number_matched: int
    matched_is_estimate: bool
    has_more: bool


class _Where:
    def __init__(self) -> None:
        self.clauses: list[str] = []
        self.params: dict[str, Any] = {}

    def add(self, clause: str, **params: Any) -> None:
        self.clauses.append(clause)
        self.params.update(params)

    def param(self, value: Any) -> str:
        name = f"w{len(self.params)}"
        self.params[name] = value
        return name

    @property
    def sql(self) -> str:
        return " AND ".join(self.clauses) if self.clauses else "true"


def _site_of_visit(conn: Connection, visit_id: int) -> int | None:
    return conn.execute(text("SELECT site_id FROM visits WHERE id = :v"), {"v": visit_id}).scalar()


def _site_visit_of_view(conn: Connection, view_id: int) -> tuple[int, int] | None:
    """(site, visit) of a view id; a primary-key probe per site (sites are few, views are many)."""
    row = conn.execute(
        text("SELECT v.site_id, v.visit_id FROM sites s JOIN views v ON v.site_id = s.id AND v.id = :id"),
        {"id": view_id},
    ).first()
    return None if row is None else (int(row.site_id), int(row.visit_id))


def _max_link_length_m(conn: Connection, site_id: int | None) -> float:
    """The longest stored link's camera distance (m), cached until the site's links change."""
    sig_sql = "SELECT count(*), max(computed_at), sum(n_links) FROM link_pairs"
    where, params = ("", {}) if site_id is None else (" WHERE site_id = :s", {"s": site_id})
    signature = tuple(conn.execute(text(sig_sql + where), params).one())
    key = (str(conn.engine.url), site_id, signature)
    with _cache_lock:
        if key in _link_length_cache:
            return _link_length_cache[key]
    value = conn.execute(text("SELECT max(max_distance_m) FROM link_blocks" + where), params).scalar()
    with _cache_lock:
        _link_length_cache[key] = float(value or 0.0)
    return float(value or 0.0)


_cache_lock = threading.Lock()
_link_length_cache: dict[tuple[Any, ...], float] = {}
_extent_cache: dict[tuple[Any, ...], dict[str, Any]] = {}


def _grow_box(bbox: tuple[float, float, float, float], metres: float) -> tuple[float, float, float, float]:
    """The box grown by ``metres`` on every side, in degrees, with margin (1° latitude ≥ 110,574 m;
    1° longitude ≥ 111,000·cos φ m at the box's most poleward latitude)."""
    d = metres * 1.01 + 1e-3
    dlat = d / 110_574.0
    phi = min(89.0, max(abs(bbox[1]), abs(bbox[3])) + dlat)
    dlon = d / (111_000.0 * math.cos(math.radians(phi)))
    return bbox[0] - dlon, bbox[1] - dlat, bbox[2] + dlon, bbox[3] + dlat


def _where(
    conn: Connection, collection: str, flt: FeatureFilter, feature_id: int | None = None
) -> _Where | None:
    """The WHERE clause of a selection, or None when it provably selects nothing."""
    src = SOURCES[collection]
    w = _Where()
    site: int | None = None
    equals = dict(flt.equals)
    if "site_id" in equals:
        site = int(equals["site_id"])
    # Pin the partition: a visit or an image names its site.
    for name in ("visit_id", "visit_a", "visit_b"):
        if name in equals and collection in ("footprints", "cameras", "links"):
            s = _site_of_visit(conn, int(equals[name]))
            if s is None or (site is not None and s != site):
                return None
            site = s
    if "view_id" in equals or "view_a" in equals or "view_b" in equals:
        for name in ("view_id", "view_a", "view_b"):
            if name in equals:
                sv = _site_visit_of_view(conn, int(equals[name]))
                if sv is None or (site is not None and sv[0] != site):
                    return None
                site = sv[0]
    if feature_id is not None:
        if collection in ("footprints", "cameras"):
            sv = _site_visit_of_view(conn, feature_id)
            if sv is None or (site is not None and sv[0] != site):
                return None
            site = sv[0]
            w.add(f"{src.id} = :fid", fid=feature_id)
        elif collection == "links":
            view_a, view_b = unpair(feature_id)
            sa, sb = _site_visit_of_view(conn, view_a), _site_visit_of_view(conn, view_b)
            if sa is None or sb is None or sa[0] != sb[0] or (site is not None and sa[0] != site):
                return None
            site = sa[0]
            w.add(
                "l.visit_a = :fva AND l.visit_b = :fvb AND l.view_a = :fa AND l.view_b = :fb "
                "AND l.view_a0 <= :fa AND l.view_a1 >= :fa",
                fva=sa[1],
                fvb=sb[1],
                fa=view_a,
                fb=view_b,
            )
        else:
            w.add(f"{src.id} = :fid", fid=feature_id)
    if site is not None:
        w.add(f"{src.site} = :site", site=site)
    for name, value in equals.items():
        if name == "site_id":
            continue
        p = w.param(value)
        if name in src.filters:
            w.add(src.filters[name].replace(":p", f":{p}"))
        else:
            w.add(f"{src.props[name]} = :{p}")
    if flt.bbox is not None:
        x0, y0, x1, y1 = flt.bbox
        env = "ST_MakeEnvelope(:bx0, :by0, :bx1, :by1, 4326)"
        w.params.update(bx0=x0, by0=y0, bx1=x1, by1=y1)
        if src.line_from_camera:
            gx0, gy0, gx1, gy1 = _grow_box(flt.bbox, _max_link_length_m(conn, site))
            w.add(
                f"{camera_point(src.camera_alias or 'a')} && {GROWN_BOX}",
                gx0=gx0,
                gy0=gy0,
                gx1=gx1,
                gy1=gy1,
            )
        w.add(f"ST_Intersects({src.geom}, {env})")
    if src.t0 is not None:
        if flt.start is not None:
            w.add(f"{src.t1} >= :t_start", t_start=flt.start)
        if flt.end is not None:
            w.add(f"{src.t0} <= :t_end", t_end=flt.end)
    return w


def _main_only(src: Source, w: _Where) -> bool:
    """Whether the selection reads only the driving table (so the 1:1 joins can wait)."""
    alias = src.main.split()[-1]
    return set(re.findall(r"\b([a-z_]\w*)\.", w.sql)) <= {alias}


def _page_sql(src: Source, w: _Where, counted: bool = False) -> str:
    """The items query. When the selection reads only the driving table, the page's keys are found
    there first (an index scan that skips ``offset`` rows without joining or rendering them) and
    only the page's rows are joined and rendered as GeoJSON.

    ``counted`` (only for such a selection, see :func:`_counts_with_page`) adds a second column,
    the number of matching rows (``count(*) OVER ()``), from the same scan as the page. The
    matching keys are then selected behind an ``OFFSET 0`` fence, in no order, so the planner
    takes its cheapest way to all of them (a bitmap of the GiST index for a bbox) instead of
    walking the primary key in page order: every matching row is read for the count anyway."""
    if not _main_only(src, w) or src.main == src.from_sql:
        return (
            f"SELECT {_feature_json_sql(src)} FROM {src.from_sql} WHERE {w.sql} "
            f"ORDER BY {src.order} LIMIT :limit OFFSET :offset"
        )
    keys = [k.strip() for k in src.order.split(",")]
    names = [f"k{i}" for i in range(len(keys))]
    inner = ", ".join(f"{k} AS {n}" for k, n in zip(keys, names, strict=True))
    on = " AND ".join(f"{k} = page.{n}" for k, n in zip(keys, names, strict=True))
    if counted:
        selected = (
            f"SELECT {', '.join(names)}, count(*) OVER () AS matched "
            f"FROM (SELECT {inner} FROM {src.main} WHERE {w.sql} OFFSET 0) hits "
            f"ORDER BY {', '.join(names)} LIMIT :limit OFFSET :offset"
        )
    else:
        selected = (
            f"SELECT {inner} FROM {src.main} WHERE {w.sql} ORDER BY {src.order} LIMIT :limit OFFSET :offset"
        )
    return (  # LEFT JOIN: a row whose lookups fail still counts for the page (its feature is NULL)
        f"SELECT CASE WHEN {keys[-1]} IS NULL THEN NULL ELSE {_feature_json_sql(src)} END"
        f"{', page.matched' if counted else ''} "
        f"FROM ({selected}) page LEFT JOIN ({src.from_sql}) ON {on} "
        f"ORDER BY {', '.join(f'page.{n}' for n in names)}"
    )


def _counts_with_page(src: Source, w: _Where) -> bool:
    """Whether the items query can carry the exact count: a selection on the driving table alone,
    of a collection not counted from link blocks."""
    return not src.block_columns and _main_only(src, w) and src.main != src.from_sql


def _feature_json_sql(src: Source) -> str:
    props = ", ".join(f"'{name}', {expr}" for name, expr in src.props.items())
    return (
        f"json_build_object('type', 'Feature', 'id', {src.id}, "
        f"'geometry', ST_AsGeoJSON({src.geom}, 15)::json, "
        f"'properties', json_build_object({props}))::text"
    )


def feature_page(
    conn: Connection,
    collection: str,
    flt: FeatureFilter,
    limit: int,
    offset: int,
    exact_count_limit: int = DEFAULT_EXACT_COUNT_LIMIT,
) -> FeaturePage:
    """One page of features in the collection's stable order, with numberMatched (see the module).

    Where the planner expects at most ``exact_count_limit`` matches of a selection on the driving
    table (see :func:`_counts_with_page`), the page and its exact count come from one scan
    (``count(*) OVER ()``). A second scan for the count cost as much as the page again, and without
    it the page's plan no longer depends on whether the planner guessed that a bbox holds many
    features: a 10 m box of a site is as fast with 50 sites in the tables as with one
    (bench/bench_archive.py)."""
    src = _source(collection, flt.bbox is not None)
    w = _where(conn, collection, flt)
    if w is None:
        return FeaturePage([], 0, False, False)
    params = {**w.params, "limit": limit + 1, "offset": offset}
    guess = _planner_rows(conn, src, w) if _counts_with_page(src, w) else None
    counted = guess is not None and guess <= exact_count_limit
    rows = conn.execute(text(_page_sql(src, w, counted)), params).all()
    raw = [r[0] for r in rows]
    has_more = len(raw) > limit
    features = [f for f in raw[:limit] if f is not None]
    if counted and rows:
        return FeaturePage(features, int(rows[0][1]), False, has_more)
    if not has_more and (features or offset == 0):
        return FeaturePage(features, offset + len(features), False, False)
    matched, estimated = count_matched(conn, collection, flt, exact_count_limit, where=w, planner_rows=guess)
    floor = offset + len(features) + (1 if has_more else 0)
    return FeaturePage(features, max(matched, floor) if estimated else matched, estimated, has_more)


def _selection_body(src: Source, w: _Where) -> str:
    """FROM and WHERE of the rows a selection counts (the driving table alone when it suffices)."""
    return f"FROM {src.main if _main_only(src, w) else src.from_sql} WHERE {w.sql}"


def _planner_rows(conn: Connection, src: Source, w: _Where) -> int:
    """The planner's estimate of the selection's rows, scaled by the source's ``estimate_scale``."""
    plan = conn.execute(text(f"EXPLAIN (FORMAT JSON) SELECT 1 {_selection_body(src, w)}"), w.params).scalar()
    plan = json.loads(plan) if isinstance(plan, str) else plan
    return int(plan[0]["Plan"]["Plan Rows"] * src.estimate_scale)


_COLUMN = re.compile(r"\b[a-z_]\w*\.\w+")  # alias.column references of a clause


def count_matched(
    conn: Connection,
    collection: str,
    flt: FeatureFilter,
    exact_count_limit: int = DEFAULT_EXACT_COUNT_LIMIT,
    where: _Where | None = None,
    planner_rows: int | None = None,
) -> tuple[int, bool]:
    """(number of matching features, whether it is the planner's estimate). ``planner_rows``: the
    selection's estimate when the caller has it already (:func:`_planner_rows`)."""
    src = _source(collection, flt.bbox is not None)
    w = where or _where(conn, collection, flt)
    if w is None:
        return 0, False
    body = _selection_body(src, w)
    bound: int | None = None
    if src.block_columns:
        # The blocks selected by the block-level clauses hold at most sum(n) features; with no
        # other clause that is the exact count, found without unrolling a block.
        on_blocks = [c for c in w.clauses if set(_COLUMN.findall(c)) <= src.block_columns]
        where_blocks = " AND ".join(on_blocks) or "true"
        sql = f"SELECT coalesce(sum(l.n), 0) FROM link_blocks l WHERE {where_blocks}"
        bound = int(conn.execute(text(sql), w.params).scalar() or 0)
        if len(on_blocks) == len(w.clauses):
            return bound, False
    # links: counting unrolls at most ``bound`` links, cheap up to ten times the feature limit,
    # while the planner's guess for a filtered unnest is poor
    if bound is None or bound > LINKS_COUNT_FACTOR * exact_count_limit:
        estimate = _planner_rows(conn, src, w) if planner_rows is None else planner_rows
        if bound is not None:
            estimate = min(estimate, bound)
        if estimate > exact_count_limit:
            return estimate, True
    return int(conn.execute(text(f"SELECT count(*) {body}"), w.params).scalar() or 0), False


def feature_by_id(
    conn: Connection, collection: str, feature_id: int, flt: FeatureFilter | None = None
) -> str | None:
    """One feature (GeoJSON text) by its id, or None."""
    if feature_id < 0 or feature_id > MAX_SAFE_ID:
        return None
    src = _source(collection, flt is not None and flt.bbox is not None)
    w = _where(conn, collection, flt or FeatureFilter(), feature_id=feature_id)
    if w is None:
        return None
    return conn.execute(
        text(f"SELECT {_feature_json_sql(src)} FROM {src.from_sql} WHERE {w.sql} LIMIT 1"), w.params
    ).scalar()


def _table_signature(conn: Connection) -> tuple[Any, ...]:
    """Changes whenever rows of the tables behind the extents change (cumulative statistics)."""
    rows = conn.execute(
        text(
            "SELECT relname, n_tup_ins + n_tup_upd + n_tup_del FROM pg_stat_user_tables "
            "WHERE relname IN ('sites', 'visits', 'views', 'visit_coverage') ORDER BY relname"
        )
    ).all()
    return tuple((r[0], int(r[1])) for r in rows)


def extents(conn: Connection) -> dict[str, dict[str, Any]]:
    """Per collection: ``bbox`` [minlon, minlat, maxlon, maxlat] or None, ``interval`` [start, end]
    as ISO strings or None. Footprints, visits and sites are bounded by the visits' coverage (the
    union of the footprints); cameras and links by the camera positions. Cached until the tables
    change."""
    key = (str(conn.engine.url), _table_signature(conn))
    with _cache_lock:
        if key in _extent_cache:
            return _extent_cache[key]
    cov = conn.execute(
        text(
            "SELECT ST_XMin(e), ST_YMin(e), ST_XMax(e), ST_YMax(e) FROM "
            "(SELECT ST_Extent(geom)::geometry AS e FROM visit_coverage) x WHERE e IS NOT NULL"
        )
    ).first()
    cam = conn.execute(
        text(
            "SELECT min(lon), min(lat), max(lon), max(lat), "
            f"{_iso_time('min(timestamp)')}, {_iso_time('max(timestamp)')} FROM views"
        )
    ).first()
    days = conn.execute(
        text("SELECT to_char(min(date), 'YYYY-MM-DD'), to_char(max(date) , 'YYYY-MM-DD') FROM visits")
    ).first()
    cov_box = None if cov is None else [float(v) for v in cov]
    cam_box = None if cam is None or cam[0] is None else [float(v) for v in cam[:4]]
    image_interval = None if cam is None or cam[4] is None else [cam[4], cam[5]]
    day_interval = (
        None if days is None or days[0] is None else [f"{days[0]}T00:00:00Z", f"{days[1]}T23:59:59.999999Z"]
    )
    out = {
        "sites": {"bbox": cov_box, "interval": day_interval},
        "visits": {"bbox": cov_box, "interval": day_interval},
        "footprints": {"bbox": cov_box, "interval": image_interval},
        "cameras": {"bbox": cam_box, "interval": image_interval},
        "links": {"bbox": cam_box, "interval": image_interval},
    }
    with _cache_lock:
        if len(_extent_cache) > 64:
            _extent_cache.clear()
        _extent_cache[key] = out
    return out


def tile_bounds_lonlat(z: int, x: int, y: int) -> tuple[float, float, float, float]:
    """The WGS84 bounds of a WebMercatorQuad tile (the inverse spherical Mercator of its corners)."""
    n = 2.0**z

    def lat(yy: float) -> float:
        return math.degrees(math.atan(math.sinh(math.pi * (1.0 - 2.0 * yy / n))))

    return x / n * 360.0 - 180.0, lat(y + 1), (x + 1) / n * 360.0 - 180.0, lat(y)


TILE_EXTENT = 4096
TILE_BUFFER = 64


def vector_tile(
    conn: Connection, collection: str, z: int, x: int, y: int, flt: FeatureFilter, limit: int
) -> bytes:
    """A Mapbox vector tile (ST_AsMVT) with one layer named after the collection; b"" when empty.

    Features are selected on the tile grown by the tile buffer (so clipped outlines meet across
    tile edges) with the same filters as the items, in the items' order, at most ``limit``.
    """
    src = _source(collection, by_bbox=True)  # a tile selects by its bounds
    x0, y0, x1, y1 = tile_bounds_lonlat(z, x, y)
    grow_x, grow_y = (x1 - x0) * TILE_BUFFER / TILE_EXTENT, (y1 - y0) * TILE_BUFFER / TILE_EXTENT
    box = (
        max(-180.0, x0 - grow_x),
        max(-85.06, y0 - grow_y),
        min(180.0, x1 + grow_x),
        min(85.06, y1 + grow_y),
    )
    w = _where(conn, collection, FeatureFilter(box, flt.start, flt.end, flt.equals))
    if w is None:
        return b""
    props = ", ".join(f"{expr} AS {name}" for name, expr in src.props.items())
    sql = (
        "SELECT ST_AsMVT(t.*, :layer, :extent, 'geom', 'id') FROM ("
        f"SELECT ST_AsMVTGeom(ST_Transform({src.geom}, 3857), ST_TileEnvelope(:z, :x, :y), "
        f":extent, :buffer, true) AS geom, {src.id} AS id, {props} "
        f"FROM {src.from_sql} WHERE {w.sql} ORDER BY {src.order} LIMIT :limit) t WHERE t.geom IS NOT NULL"
    )
    data = conn.execute(
        text(sql),
        {
            **w.params,
            "layer": collection,
            "extent": TILE_EXTENT,
            "buffer": TILE_BUFFER,
            "z": z,
            "x": x,
            "y": y,
            "limit": limit,
        },
    ).scalar()
    return bytes(data) if data else b""


def page_plan(
    conn: Connection, collection: str, flt: FeatureFilter, limit: int = 100, offset: int = 0
) -> str:
    """EXPLAIN of the items query (for checking index use)."""
    src = _source(collection, flt.bbox is not None)
    w = _where(conn, collection, flt)
    if w is None:
        return ""
    rows = conn.execute(
        text("EXPLAIN " + _page_sql(src, w)), {**w.params, "limit": limit + 1, "offset": offset}
    ).scalars()
    return "\n".join(rows)
