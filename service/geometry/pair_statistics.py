"""Visit-pair statistics: the columns of the seed table site_visit_pair_geometric_statistics.

Pure: takes footprints (metric corners in the site frame) and links, returns numbers.
- query coverage overlap = Area(∪Q ∩ ∪D) / Area(∪Q), coverage = union of footprints;
- ALQ = links / valid queries (a valid query has ≥ 1 link);
- average footprint width over the views of both visits;
- 95th percentile (numpy linear interpolation) of horizontal camera distances of linked pairs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from service.geometry.quad_union import union_of_convex_quads
from service.geometry.quads import strictly_convex


@dataclass
class VisitPairStats:
    db_views: int
    query_views: int
    avg_db_altitude_m: float | None
    avg_query_altitude_m: float | None
    query_coverage_overlap: float | None
    query_coverage_m2: float
    db_coverage_m2: float
    links: int
    valid_queries: int
    alq: float | None
    avg_footprint_width_m: float | None
    avg_query_footprint_width_m: float | None
    avg_db_footprint_width_m: float | None
    location_distance_p95_m: float | None
    min_iou: float


def coverage(corners_en: np.ndarray) -> shapely.Geometry:
    """Union of footprints given as (N, 4, 2) metric corners, x = east, y = north.

    The strictly convex ones (all but degenerate footprints) go through the edge-piece union of
    :mod:`service.geometry.quad_union`, ~8× faster than GEOS' cascaded union on the simulated
    dataset's visits (``bench/bench_coverage_union.py``); the rest are repaired and joined with
    GEOS, which also takes over when that union declines (docs/architecture.md, "Coverage")."""
    if len(corners_en) == 0:
        return shapely.Polygon()
    convex = strictly_convex(corners_en)  # only the others can be invalid (service/geometry/quads.py)
    others = shapely.make_valid(shapely.polygons(corners_en[~convex]))
    fast = union_of_convex_quads(corners_en[convex]) if convex.any() else None
    if fast is None:
        polys = shapely.polygons(corners_en)
        polys[~convex] = others
        return shapely.union_all(polys)
    return shapely.union_all([fast, *others]) if len(others) else fast


@dataclass
class VisitSummary:
    """Per-visit aggregates the statistics need (from the views and footprints of one visit)."""

    views: int
    avg_altitude_m: float | None
    width_sum_m: float
    widths: int  # footprints with a width

    @property
    def avg_width_m(self) -> float | None:
        return self.width_sum_m / self.widths if self.widths else None


@dataclass
class LinkSummary:
    """The link-derived numbers of one direction of a pair at one min_iou."""

    links: int
    valid_queries: int
    p95_m: float | None


def distinct_count(index: np.ndarray) -> int:
    """How many different integers ``index`` holds: a mark per value when they span little more
    than their count (row indices: O(n), no sort), else ``np.unique``. The same count either way."""
    if len(index) == 0:
        return 0
    lo, hi = int(index.min()), int(index.max())
    if hi - lo > 4 * len(index):
        return len(np.unique(index))
    seen = np.zeros(hi - lo + 1, dtype=bool)
    seen[np.asarray(index) - lo] = True
    return int(np.count_nonzero(seen))


def link_summary(link_query_index: np.ndarray, link_distance_m: np.ndarray) -> LinkSummary:
    n = len(link_query_index)
    return LinkSummary(
        n, distinct_count(link_query_index), float(np.percentile(link_distance_m, 95)) if n else None
    )


@dataclass
class CoverageOverlap:
    query_m2: float
    db_m2: float
    intersection_m2: float


def coverage_overlap(query_coverage: shapely.Geometry, db_coverage: shapely.Geometry) -> CoverageOverlap:
    return CoverageOverlap(
        float(query_coverage.area),
        float(db_coverage.area),
        float(shapely.intersection(query_coverage, db_coverage).area),
    )


def assemble(
    query: VisitSummary, db: VisitSummary, links: LinkSummary, cov: CoverageOverlap, min_iou: float
) -> VisitPairStats:
    n_widths = query.widths + db.widths
    return VisitPairStats(
        db_views=db.views,
        query_views=query.views,
        avg_db_altitude_m=db.avg_altitude_m,
        avg_query_altitude_m=query.avg_altitude_m,
        query_coverage_overlap=cov.intersection_m2 / cov.query_m2 if cov.query_m2 > 0 else None,
        query_coverage_m2=cov.query_m2,
        db_coverage_m2=cov.db_m2,
        links=links.links,
        valid_queries=links.valid_queries,
        alq=links.links / links.valid_queries if links.valid_queries else None,
        avg_footprint_width_m=(query.width_sum_m + db.width_sum_m) / n_widths if n_widths else None,
        avg_query_footprint_width_m=query.avg_width_m,
        avg_db_footprint_width_m=db.avg_width_m,
        location_distance_p95_m=links.p95_m,
        min_iou=min_iou,
    )


def visit_pair_stats(
    query: VisitSummary,
    db: VisitSummary,
    query_coverage: shapely.Geometry,
    db_coverage: shapely.Geometry,
    link_query_index: np.ndarray,
    link_distance_m: np.ndarray,
    min_iou: float,
) -> VisitPairStats:
    """Coverages are metric (site frame); links are the pair's links above ``min_iou``."""
    return assemble(
        query,
        db,
        link_summary(link_query_index, link_distance_m),
        coverage_overlap(query_coverage, db_coverage),
        min_iou,
    )
