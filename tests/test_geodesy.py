"""The local frame's PROJ pipelines: the same numbers as the CRS pair they stand for, in any thread."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from pyproj import Geod, Transformer

from service.geometry.geodesy import LocalFrame

ORIGINS = [
    (-14.5, 145.4),
    (-33.8688197, 151.2092955),
    (47.123456789012345, -179.99),
    (0.0, 0.0),
    (-89.5, 12.25),
]


def _crs_pair(lat0: float, lon0: float) -> tuple[Transformer, Transformer]:
    local = f"+proj=aeqd +lat_0={lat0!r} +lon_0={lon0!r} +datum=WGS84 +units=m +no_defs"
    return (
        Transformer.from_crs("EPSG:4326", local, always_xy=True),
        Transformer.from_crs(local, "EPSG:4326", always_xy=True),
    )


@pytest.mark.parametrize(("lat0", "lon0"), ORIGINS)
def test_pipelines_agree_to_the_bit_with_the_crs_transformers(lat0: float, lon0: float) -> None:
    rng = np.random.default_rng(7)
    north, east = rng.uniform(-5_000, 5_000, (2, 10_000))
    frame = LocalFrame(lat0, lon0)
    fwd, inv = _crs_pair(lat0, lon0)
    lat, lon = frame.to_wgs84(north, east)
    lon_ref, lat_ref = inv.transform(east, north)
    assert np.array_equal(lat, lat_ref) and np.array_equal(lon, lon_ref)
    n2, e2 = frame.to_local(lat, lon)
    e_ref, n_ref = fwd.transform(lon, lat)
    assert np.array_equal(n2, n_ref) and np.array_equal(e2, e_ref)
    assert np.max(np.abs(n2 - north)) < 1e-6 and np.max(np.abs(e2 - east)) < 1e-6


def test_geodesic_distances_from_the_origin_are_kept() -> None:
    """Azimuthal equidistant: a point 100 m from the origin on the ellipsoid, at azimuth 30°, lies
    at (100 cos 30°, 100 sin 30°) = (86.6025…, 50) m north and east (hand-checked)."""
    lat0, lon0 = -14.5, 145.4
    lon, lat, _ = Geod(ellps="WGS84").fwd(lon0, lat0, 30.0, 100.0)
    north, east = LocalFrame(lat0, lon0).to_local(np.array([lat]), np.array([lon]))
    assert north[0] == pytest.approx(100 * np.sqrt(3) / 2, abs=1e-8)
    assert east[0] == pytest.approx(50.0, abs=1e-8)


def test_a_new_thread_gets_the_same_numbers() -> None:
    frame = LocalFrame(*ORIGINS[1])
    north, east = np.linspace(-50, 50, 101), np.linspace(20, -20, 101)
    here = frame.to_wgs84(north, east)
    there: list[tuple[np.ndarray, np.ndarray]] = []
    worker = threading.Thread(target=lambda: there.append(frame.to_wgs84(north, east)))
    worker.start()
    worker.join()
    assert np.array_equal(here[0], there[0][0]) and np.array_equal(here[1], there[0][1])
