"""Visit-pair statistics: the columns of the seed table site_visit_pair_geometric_statistics.

Pure: takes footprints (metric corners in the site frame) and links, returns numbers.
- query coverage overlap = Area(∪Q ∩ ∪D) / Area(∪Q), coverage = union of footprints;
- ALQ = links / valid queries (a valid query has ≥ 1 link);
- average footprint width over the views of both visits;
- 95th percentile (numpy linear interpolation) of horizontal camera distances of linked pairs.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import shapely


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

    def as_dict(self) -> dict[str, float | int | None]:
        return asdict(self)


def coverage(corners_ne: np.ndarray) -> shapely.Geometry:
    """Union of footprints given as (N, 4, 2) metric corners."""
    if len(corners_ne) == 0:
        return shapely.Polygon()
    return shapely.union_all(shapely.make_valid(shapely.polygons(corners_ne)))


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
    q_area = float(query_coverage.area)
    overlap = float(shapely.intersection(query_coverage, db_coverage).area) / q_area if q_area > 0 else None
    valid = len(np.unique(link_query_index))
    n_links = len(link_query_index)
    n_widths = query.widths + db.widths
    return VisitPairStats(
        db_views=db.views,
        query_views=query.views,
        avg_db_altitude_m=db.avg_altitude_m,
        avg_query_altitude_m=query.avg_altitude_m,
        query_coverage_overlap=overlap,
        query_coverage_m2=q_area,
        db_coverage_m2=float(db_coverage.area),
        links=n_links,
        valid_queries=valid,
        alq=n_links / valid if valid else None,
        avg_footprint_width_m=(query.width_sum_m + db.width_sum_m) / n_widths if n_widths else None,
        avg_query_footprint_width_m=query.avg_width_m,
        avg_db_footprint_width_m=db.avg_width_m,
        location_distance_p95_m=float(np.percentile(link_distance_m, 95)) if n_links else None,
        min_iou=min_iou,
    )
