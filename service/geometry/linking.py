"""Linking two visits' footprints (the paper, eq. camera_footprint_linking): L = {(q, d) | IoU > tau}.

Pure: footprints arrive as corner arrays (:class:`FootprintSet`). Candidates are the pairs whose
exact bounding boxes overlap, found with an STRtree (the R-tree idea behind PostGIS' GiST index,
over the two visits' footprints in memory); the IoU of every candidate is exact
(:mod:`service.geometry.polygon_iou`, the numbers GEOS gives) and pairs above the threshold are
kept with the horizontal distance between their camera positions (docs/architecture.md, "Links").
The stored links (``service.db.links``) and a what-if plan's predicted links
(``service.planning``) come from these same functions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from service.geometry.polygon_iou import pair_iou


@dataclass
class FootprintSet:
    """Footprints of one visit as arrays, sorted by view id."""

    view_ids: np.ndarray  # (N,)
    corners_lonlat: np.ndarray  # (N, 4, 2) exterior ring without the closing vertex
    area_m2: np.ndarray
    width_m: np.ndarray
    north: np.ndarray  # camera positions in the site frame
    east: np.ndarray
    altitude: np.ndarray

    def __len__(self) -> int:
        return len(self.view_ids)


def candidate_pairs(corners_a: np.ndarray, corners_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row indices (ia, ib) of the (N, 4, 2) lon/lat footprints whose bounding boxes overlap,
    ordered by ia (the tree holds b's boxes and is queried with a's), so that sorting them by
    (ia, ib) after the IoU meets runs that are already in order."""
    if len(corners_a) == 0 or len(corners_b) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    lo_a, hi_a = corners_a.min(axis=1), corners_a.max(axis=1)
    lo_b, hi_b = corners_b.min(axis=1), corners_b.max(axis=1)
    tree = shapely.STRtree(shapely.box(lo_b[:, 0], lo_b[:, 1], hi_b[:, 0], hi_b[:, 1]))
    ia, ib = tree.query(shapely.box(lo_a[:, 0], lo_a[:, 1], hi_a[:, 0], hi_a[:, 1]))
    return ia.astype(np.int64), ib.astype(np.int64)


@dataclass
class FootprintLinks:
    """Links as row indices into the two footprint sets, sorted by (ia, ib)."""

    ia: np.ndarray
    ib: np.ndarray
    iou: np.ndarray
    distance_m: np.ndarray  # horizontal distance of the two camera positions

    def __len__(self) -> int:
        return len(self.ia)


def links_above(
    corners_a: np.ndarray,
    corners_b: np.ndarray,
    north_east_a: tuple[np.ndarray, np.ndarray],
    north_east_b: tuple[np.ndarray, np.ndarray],
    ia: np.ndarray,
    ib: np.ndarray,
    min_iou: float,
) -> FootprintLinks:
    """IoU of the candidate pairs (ia, ib) and the pairs with IoU > ``min_iou``, with camera distances.

    ``north_east_*`` are the camera positions (north, east) in the site frame, metres.
    """
    iou = pair_iou(corners_a, corners_b, ia, ib)
    keep = iou > min_iou
    ia, ib, iou = ia[keep], ib[keep], iou[keep]
    # (ia, ib) order, as np.lexsort((ib, ia)) gives it: one stable sort of a single key, which is
    # cheap on candidates that arrive ordered by ia (candidate_pairs)
    order = np.argsort(ia * np.int64(max(len(corners_b), 1)) + ib, kind="stable")
    ia, ib, iou = ia[order], ib[order], iou[order]
    (na, ea), (nb, eb) = north_east_a, north_east_b
    dist = np.hypot(np.asarray(na)[ia] - np.asarray(nb)[ib], np.asarray(ea)[ia] - np.asarray(eb)[ib])
    return FootprintLinks(ia, ib, iou, dist)


def link_sets(
    corners_a: np.ndarray,
    corners_b: np.ndarray,
    north_east_a: tuple[np.ndarray, np.ndarray],
    north_east_b: tuple[np.ndarray, np.ndarray],
    min_iou: float,
) -> FootprintLinks:
    """Candidates and thresholded IoU in one call."""
    ia, ib = candidate_pairs(corners_a, corners_b)
    return links_above(corners_a, corners_b, north_east_a, north_east_b, ia, ib, min_iou)


def candidate_pairs_memory(fa: FootprintSet, fb: FootprintSet) -> tuple[np.ndarray, np.ndarray]:
    """Row indices (ia, ib) of the two visits' footprint pairs whose exact bounding boxes overlap."""
    return candidate_pairs(fa.corners_lonlat, fb.corners_lonlat)


def link_footprints(
    fa: FootprintSet, fb: FootprintSet, ia: np.ndarray, ib: np.ndarray, min_iou: float
) -> FootprintLinks:
    """IoU of candidate pairs (row indices) and the pairs above ``min_iou``, with camera distances."""
    return links_above(
        fa.corners_lonlat, fb.corners_lonlat, (fa.north, fa.east), (fb.north, fb.east), ia, ib, min_iou
    )
