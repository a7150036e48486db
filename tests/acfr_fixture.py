"""Synthetic ACFR ``STEREO_POSE_FILE VERSION 2`` files, as seabed_slam writes them for AUV Sirius.

A lawnmower survey over a gently sloping seafloor: north and south legs joined by short eastward
crossings, one stereo pair per ``frame_interval_s``. Rig angles follow the service's reading of
the format (``p_ned = Rz(ez) Ry(ey) Rx(ex) p_stereo + t``) for a down-looking rig whose image top
points forward: ``ez = heading + 90°``, ``ex = mount_tilt_ex`` and ``ey = 0``, each with small noise.
Latitude/longitude are the inverse of the local transverse Mercator (central meridian at the
origin longitude, latitude of origin at the origin latitude, WGS84), so they agree with X/Y
unless ``latlon_error_m`` moves some rows on purpose.
"""

from __future__ import annotations

from collections.abc import Mapping
from datetime import UTC, datetime

import numpy as np
from pyproj import Transformer

FIXTURE_ORIGIN: tuple[float, float] = (-32.0873, 115.5488)  # lat, lon (a Rottnest-like shelf site)

HEADER = """\
% STEREO_POSE_FILE VERSION 2
%
% Produced by seabed_slam
%
% SLAM statistics:
%    Number of augmented poses: {n_rows}
%    State vector size        : {state_size}
% Loop closure statistics:
%    Number of hypotheses   : 0
%    Number of loop closures: {closures}
%
% One line per stereo pair: the pose of the stereo rig (the left camera) in the local
% navigation frame when the pair was taken.
%
% X and Y come from a local transverse Mercator projection on the WGS84 ellipsoid with the
% central meridian at the origin; latitude and longitude are given as well.
%
% Columns:
%  1) pose id   2) timestamp [s]   3) latitude [deg]   4) longitude [deg]
%  5) X north [m]   6) Y east [m]   7) Z depth [m]
%  8) X-axis Euler angle [rad]   9) Y-axis Euler angle [rad]   10) Z-axis Euler angle [rad]
% 11) left image   12) right image   13) vehicle altitude [m]
% 14) approx. bounding image radius [m]   15) likely trajectory cross-over (1/0)
%
% The Euler angles give the orientation of the stereo rig, not the vehicle attitude: rotations
% in XYZ order that align the North, East, Down axes with the stereo frame (z along the
% principal ray, x to the image right, y to the image bottom).
%
"""


def _image_stem(stamp: float) -> str:
    t = datetime.fromtimestamp(stamp, tz=UTC)
    return f"PR_{t:%Y%m%d_%H%M%S}_{t.microsecond // 1000:03d}"


def lawnmower_track(
    n_rows: int, *, leg_length_m: float = 25.0, line_spacing_m: float = 1.0, step_m: float = 0.5
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(north, east, heading_rad) of ``n_rows`` poses ``step_m`` apart along a lawnmower path."""
    s = np.arange(n_rows, dtype=np.float64) * step_m
    cycle = 2.0 * (leg_length_m + line_spacing_m)
    k, u = np.divmod(s, cycle)
    a, b, c = leg_length_m, leg_length_m + line_spacing_m, 2 * leg_length_m + line_spacing_m
    north = np.select([u < a, u < b, u < c], [u, a, a - (u - b)], 0.0)
    east = k * 2 * line_spacing_m + np.select(
        [u < a, u < b, u < c], [0.0, u - a, line_spacing_m], line_spacing_m + (u - c)
    )
    heading = np.select([u < a, u < b, u < c], [0.0, np.pi / 2, np.pi], np.pi / 2)
    return north, east, heading


def make_stereo_pose_file(
    n_rows: int,
    origin: tuple[float, float] = FIXTURE_ORIGIN,
    seed: int = 0,
    *,
    altitude_m: float = 2.0,
    altitude_noise_m: float = 0.05,
    seafloor_depth_m: float = 30.0,
    mount_tilt_ex: float = 0.0,
    angle_noise_rad: float = 0.005,
    leg_length_m: float = 25.0,
    line_spacing_m: float = 1.0,
    speed_m_s: float = 0.5,
    frame_interval_s: float = 1.0,
    start_time: float = 1244852344.25,
    latlon_error_m: Mapping[int, float] | None = None,
    separator: str = " \t",
) -> str:
    """A realistic stereo pose file with ``n_rows`` poses around ``origin`` = (lat, lon).

    ``latlon_error_m`` maps a 0-based row index to a northward shift (m) applied to that row's
    latitude only, to make lat/lon disagree with X/Y there. ``separator`` joins the fields
    (seabed_slam writes a space and a tab).
    """
    rng = np.random.default_rng(seed)
    lat0, lon0 = origin
    north, east, heading = lawnmower_track(
        n_rows, leg_length_m=leg_length_m, line_spacing_m=line_spacing_m, step_m=speed_m_s * frame_interval_s
    )
    north = north + rng.normal(0.0, 0.02, n_rows)
    east = east + rng.normal(0.0, 0.02, n_rows)
    seafloor = seafloor_depth_m + 0.02 * north + 0.3 * np.sin(east / 5.0)
    altitude = altitude_m + rng.normal(0.0, altitude_noise_m, n_rows)
    depth = seafloor - altitude
    ex = mount_tilt_ex + rng.normal(0.0, angle_noise_rad, n_rows)
    ey = rng.normal(0.0, angle_noise_rad, n_rows)
    ez = np.angle(np.exp(1j * (heading + np.pi / 2 + rng.normal(0.0, angle_noise_rad, n_rows))))
    stamps = start_time + frame_interval_s * np.arange(n_rows) + rng.uniform(0.0, 0.004, n_rows)

    proj = f"+proj=tmerc +lat_0={lat0!r} +lon_0={lon0!r} +k=1 +x_0=0 +y_0=0 +datum=WGS84 +units=m +no_defs"
    inverse = Transformer.from_crs(proj, "EPSG:4326", always_xy=True)
    shift = np.zeros(n_rows)
    for row, metres in (latlon_error_m or {}).items():
        shift[row] = metres
    lon, lat = inverse.transform(east, north + shift)
    radius = altitude * 0.62
    crossover = (rng.random(n_rows) < 0.1).astype(int)

    lines = [
        HEADER.format(n_rows=n_rows, state_size=12 * n_rows, closures=n_rows // 4),
        f"ORIGIN_LATITUDE  {lat0:.16f}\n",
        f"ORIGIN_LONGITUDE {lon0:.16f}\n",
    ]
    sep = separator
    for i in range(n_rows):
        stem = _image_stem(float(stamps[i]))
        fields = (
            f"{i + 1}",
            f"{stamps[i]:.16f}",
            f"{lat[i]:.16f}",
            f"{lon[i]:.16f}",
            f"{north[i]:.16f}",
            f"{east[i]:.16f}",
            f"{depth[i]:.16f}",
            f"{ex[i]:.16f}",
            f"{ey[i]:.16f}",
            f"{ez[i]:.16f}",
            f"{stem}_LC16.png",
            f"{stem}_RM16.png",
            f"{altitude[i]:.16f}",
            f"{radius[i]:.16f}",
            f"{crossover[i]}",
        )
        lines.append(sep.join(fields) + "\n")
    return "".join(lines)


def data_line_numbers(text: str) -> list[int]:
    """1-based line numbers of the pose rows of a stereo pose file (for asserting error lines)."""
    out = []
    for number, line in enumerate(text.split("\n"), start=1):
        stripped = line.strip()
        if stripped and not stripped.startswith("%") and not stripped.upper().startswith("ORIGIN_"):
            out.append(number)
    return out
