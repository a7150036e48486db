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


def _mean(x: np.ndarray) -> float | None:
    x = x[np.isfinite(x)]
    return float(x.mean()) if len(x) else None


def coverage(corners_ne: np.ndarray) -> shapely.Geometry:
    """Union of footprints given as (N, 4, 2) metric corners."""
    if len(corners_ne) == 0:
        return shapely.Polygon()
    return shapely.union_all(shapely.make_valid(shapely.polygons(corners_ne)))


def visit_pair_stats(
    query_corners_ne: np.ndarray,
    db_corners_ne: np.ndarray,
    query_altitude: np.ndarray,
    db_altitude: np.ndarray,
    query_width: np.ndarray,
    db_width: np.ndarray,
    link_query_index: np.ndarray,
    link_distance_m: np.ndarray,
    min_iou: float,
) -> VisitPairStats:
    cq, cd = coverage(query_corners_ne), coverage(db_corners_ne)
    q_area = float(cq.area)
    overlap = float(shapely.intersection(cq, cd).area) / q_area if q_area > 0 else None
    valid = len(np.unique(link_query_index))
    n_links = len(link_query_index)
    widths = np.concatenate([query_width, db_width])
    return VisitPairStats(
        db_views=len(db_corners_ne),
        query_views=len(query_corners_ne),
        avg_db_altitude_m=_mean(db_altitude),
        avg_query_altitude_m=_mean(query_altitude),
        query_coverage_overlap=overlap,
        query_coverage_m2=q_area,
        db_coverage_m2=float(cd.area),
        links=n_links,
        valid_queries=valid,
        alq=n_links / valid if valid else None,
        avg_footprint_width_m=_mean(widths),
        avg_query_footprint_width_m=_mean(query_width),
        avg_db_footprint_width_m=_mean(db_width),
        location_distance_p95_m=float(np.percentile(link_distance_m, 95)) if n_links else None,
        min_iou=min_iou,
    )
