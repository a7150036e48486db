"""Image seafloor footprints (the paper, "Image Footprint and Overlap Estimation").

For every view: the four image corners are inverse-projected with a per-corner range along the
optical axis (the paper, eq. inverse_projective_mapping), moved to the local NED frame, then to WGS84,
and the height is dropped (the paper, eq. image_footprint_local and its 2D conversion). Corner range in
order of preference: given corner ranges (e.g. from range maps), else a flat seafloor at
``depth + altitude`` met by each corner ray. Vectorised over all views of a visit.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import shapely

from service.domain.views import ViewInputError, ViewTable
from service.errors import shown_number
from service.geometry.camera_model import (
    Camera,
    Extrinsics,
    camera_poses,
    flat_seafloor_ranges,
    inverse_project,
    rotation_local_from_vehicle,
)
from service.geometry.geodesy import LocalFrame
from service.geometry.quads import strictly_convex


@dataclass
class FootprintBatch:
    """Footprints of N views. ``corners_*`` follow image order TL, TR, BR, BL."""

    corners_local: np.ndarray  # (N, 4, 3) north, east, down in metres
    corners_lonlat: np.ndarray  # (N, 4, 2) lon, lat in degrees
    corner_ranges: np.ndarray  # (N, 4) ranges actually used
    range_source: np.ndarray  # (N,) "ranges" | "flat"
    camera_local: np.ndarray  # (N, 3) camera centres in the local frame
    area_m2: np.ndarray  # (N,)
    width_m: np.ndarray  # (N,) mean length of the top and bottom edges (image x extent)

    def polygons(self) -> np.ndarray:
        """Shapely polygons in WGS84 (x = lon, y = lat), counter-clockwise exterior rings."""
        return lonlat_polygons(self.corners_lonlat)


def lonlat_polygons(corners_lonlat: np.ndarray) -> np.ndarray:
    """(N, 4, 2) corner arrays → shapely polygons with counter-clockwise rings (RFC 7946)."""
    corners = np.asarray(corners_lonlat, dtype=np.float64)
    ccw = np.where(signed_area(corners) < 0, 1, 0).astype(bool)
    ordered = np.where(ccw[:, None, None], corners[:, ::-1, :], corners)
    return shapely.polygons(ordered)


def signed_area(corners: np.ndarray) -> np.ndarray:
    """Shoelace signed area of (N, V, 2) rings (positive counter-clockwise), origin-shifted for precision."""
    c = corners - corners[:, :1, :]
    x, y = c[..., 0], c[..., 1]
    return 0.5 * np.sum(x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y, axis=1)


def polygon_metrics(corners_ne: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Metric area and width of (N, 4, 2) north/east corner rings (TL, TR, BR, BL)."""
    area = np.abs(signed_area(corners_ne))
    top = np.linalg.norm(corners_ne[:, 1] - corners_ne[:, 0], axis=1)
    bottom = np.linalg.norm(corners_ne[:, 2] - corners_ne[:, 3], axis=1)
    return area, 0.5 * (top + bottom)


def compute_footprints(
    views: ViewTable, camera: Camera, extrinsics: Extrinsics, frame: LocalFrame
) -> FootprintBatch:
    """Footprints for every view; raises :class:`ViewInputError` naming the first degenerate view."""
    n = len(views)
    north, east = frame.to_local(views.lat, views.lon)
    vehicle = np.stack([north, east, np.asarray(views.depth, dtype=np.float64)], axis=1)
    if views.rotation_local_camera is not None:
        r_lc, origin = views.rotation_local_camera, vehicle  # rig pose replaces attitude + extrinsics
    else:
        r_lv = rotation_local_from_vehicle(views.roll, views.pitch, views.heading)
        r_lc, origin = camera_poses(r_lv, vehicle, extrinsics)
    rays = camera.rays(camera.corner_pixels())

    ranges = np.full((n, 4), np.nan)
    if views.corner_ranges is not None:
        ranges = np.asarray(views.corner_ranges, dtype=np.float64).copy()
    given = np.isfinite(ranges).all(axis=1)
    source = np.where(given, "ranges", "flat")
    if not given.all():
        seafloor = vehicle[:, 2] + np.asarray(views.altitude, dtype=np.float64)
        flat = flat_seafloor_ranges(rays, r_lc, origin, seafloor)
        ranges = np.where(given[:, None], ranges, flat)
        bad = ~np.isfinite(ranges).all(axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ViewInputError(
                "a corner ray does not reach the flat seafloor at depth + altitude "
                "(camera looks at or above the horizon)",
                field="altitude",
                **views.where(i),
            )

    points = inverse_project(rays, ranges, r_lc, origin)
    lat, lon = frame.to_wgs84(points[..., 0].ravel(), points[..., 1].ravel())
    corners_lonlat = np.stack([lon.reshape(n, 4), lat.reshape(n, 4)], axis=-1)
    area, width = polygon_metrics(points[..., :2])
    batch = FootprintBatch(points, corners_lonlat, ranges, source, origin, area, width)
    check_footprints(batch.corners_lonlat, views)
    check_footprint_extent(batch, views)
    return batch


def footprints_from_lonlat(views: ViewTable, frame: LocalFrame) -> FootprintBatch:
    """Footprints given directly as WGS84 corners (e.g. IMOS AUV-viewer CSV)."""
    assert views.footprint_lonlat is not None
    corners = np.asarray(views.footprint_lonlat, dtype=np.float64)
    n = len(views)
    north, east = frame.to_local(corners[..., 1].ravel(), corners[..., 0].ravel())
    ne = np.stack([north.reshape(n, 4), east.reshape(n, 4)], axis=-1)
    cam_n, cam_e = frame.to_local(views.lat, views.lon)
    camera_local = np.stack([cam_n, cam_e, np.asarray(views.depth, dtype=np.float64)], axis=1)
    local = np.concatenate([ne, np.repeat(camera_local[:, None, 2:3], 4, axis=1)], axis=-1)
    area, width = polygon_metrics(ne)
    batch = FootprintBatch(
        local, corners, np.full((n, 4), np.nan), np.full(n, "given"), camera_local, area, width
    )
    check_footprints(corners, views)
    check_footprint_extent(batch, views)
    return batch


def check_footprints(corners_lonlat: np.ndarray, views: ViewTable) -> None:
    """Refuse non-finite, self-intersecting or zero-area footprints, naming the view."""
    finite = np.isfinite(corners_lonlat).all(axis=(1, 2))
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        raise ViewInputError("footprint corners are not finite", field="footprint", **views.where(i))
    valid = strictly_convex(corners_lonlat)  # valid beyond doubt; GEOS checks only the rest
    rest = np.flatnonzero(~valid)
    if rest.size:
        polys = shapely.polygons(corners_lonlat[rest])
        valid[rest] = shapely.is_valid(polys) & (np.abs(signed_area(corners_lonlat[rest])) > 0)
    if not valid.all():
        i = int(np.flatnonzero(~valid)[0])
        reason = shapely.is_valid_reason(shapely.polygons(corners_lonlat[i]))
        raise ViewInputError(
            f"footprint is degenerate ({reason}); check attitude, extrinsics and corner_ranges",
            field="corner_ranges",
            **views.where(i),
        )


MAX_CORNER_DISTANCE_FACTOR = 100.0
_CORNER_NAMES = ("TL", "TR", "BR", "BL")


def check_footprint_extent(batch: FootprintBatch, views: ViewTable) -> None:
    """Refuse absurd footprints, naming the view: a corner farther from the camera than 100 × the
    altitude (or, without an altitude, than 100 × the largest corner range), or an area or width
    that is not a finite positive number (a corner 11,000 km away overflows them)."""
    n = len(views)
    for name, values in (("area_m2", batch.area_m2), ("width_m", batch.width_m)):
        bad = ~np.isfinite(values) | (values <= 0)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ViewInputError(
                f"footprint {name} is not a finite positive number; check altitude and corner_ranges",
                field="corner_ranges",
                **views.where(i),
            )
    offset = batch.corners_local - batch.camera_local[:, None, :]
    if np.all(batch.range_source == "given"):
        offset = offset[..., :2]  # given corners have no height: horizontal distance
    distance = np.linalg.norm(offset, axis=2)  # (N, 4)
    altitude = np.asarray(views.altitude, dtype=np.float64)
    ranges = np.asarray(batch.corner_ranges, dtype=np.float64)
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows of given footprints
        largest = np.nanmax(np.where(np.isfinite(ranges), ranges, np.nan), axis=1) if n else np.empty(0)
    scale = np.where(np.isfinite(altitude), altitude, largest)
    limit = MAX_CORNER_DISTANCE_FACTOR * np.where(np.isfinite(scale), scale, np.inf)
    far = distance > limit[:, None]
    if far.any():
        i = int(np.flatnonzero(far.any(axis=1))[0])
        k = int(np.flatnonzero(far[i])[0])
        basis = "altitude" if np.isfinite(altitude[i]) else "largest corner range"
        raise ViewInputError(
            f"footprint corner {_CORNER_NAMES[k]} is {shown_number(round(float(distance[i, k]), 3))} m from "
            f"the camera, farther than {MAX_CORNER_DISTANCE_FACTOR:g} × the {basis} "
            f"({shown_number(float(scale[i]))} m); check attitude, altitude and corner_ranges",
            field="corner_ranges",
            **views.where(i),
        )


def footprints_for_views(
    views: ViewTable, camera: Camera, extrinsics: Extrinsics, frame: LocalFrame
) -> FootprintBatch:
    """Footprints for a mixed table: given corners where the source has them, else the camera model.

    Rows with a rig rotation (``rotation_local_camera`` finite) use it; the others use attitude
    and extrinsics.
    """
    n = len(views)
    given = np.zeros(n, dtype=bool)
    if views.footprint_lonlat is not None:
        given = np.isfinite(views.footprint_lonlat).all(axis=(1, 2))
    rig = np.zeros(n, dtype=bool)
    if views.rotation_local_camera is not None:
        rig = np.isfinite(views.rotation_local_camera).all(axis=(1, 2)) & ~given
    groups: list[tuple[np.ndarray, FootprintBatch]] = []
    for mask, kind in ((given, "given"), (rig, "rig"), (~given & ~rig, "attitude")):
        if not mask.any():
            continue
        idx = np.flatnonzero(mask)
        part = views.take(idx)
        part.source_line = None if views.source_line is None else views.source_line[idx]
        if kind == "given":
            batch = footprints_from_lonlat(part, frame)
        else:
            if kind == "attitude":
                part.rotation_local_camera = None
            try:
                batch = compute_footprints(part, camera, extrinsics, frame)
            except ViewInputError as e:  # report the index in the caller's table
                if e.index is not None:
                    e.index = int(idx[e.index])
                raise
        groups.append((idx, batch))
    if len(groups) == 1:
        return groups[0][1]
    return _merge(n, groups)


def _merge(n: int, groups: list[tuple[np.ndarray, FootprintBatch]]) -> FootprintBatch:
    fields = (
        "corners_local",
        "corners_lonlat",
        "corner_ranges",
        "range_source",
        "camera_local",
        "area_m2",
        "width_m",
    )
    out = {}
    for name in fields:
        first = getattr(groups[0][1], name)
        arr = np.empty((n, *first.shape[1:]), dtype=first.dtype if name != "range_source" else object)
        for idx, batch in groups:
            arr[idx] = getattr(batch, name)
        out[name] = arr
    return FootprintBatch(**out)
