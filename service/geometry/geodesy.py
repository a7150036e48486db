"""Local NED frame tied to a WGS84 reference point, with pyproj (docs/architecture.md, "Frames")."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from pyproj import Transformer


def aeqd_step(lat0: float, lon0: float) -> str:
    """The projection of :class:`LocalFrame` as a PROJ step. The origin has 15 significant digits,
    as PROJ writes it into the pipeline it makes from the CRS definition (the frame's numbers have
    always been those of that pipeline)."""
    return f"proj=aeqd lat_0={lat0:.15g} lon_0={lon0:.15g} x_0=0 y_0=0 ellps=WGS84"


@lru_cache(maxsize=64)
def _transformers(lat0: float, lon0: float) -> tuple[Transformer, Transformer]:
    """The WGS84 ↔ local transformers, as the PROJ pipelines that ``Transformer.from_crs`` chooses
    for EPSG:4326 ↔ ``+proj=aeqd +datum=WGS84`` (``tests/test_geodesy.py`` checks they agree to
    the bit). A pyproj transformer makes a copy of itself in every thread that uses it: from a CRS
    pair that copy looks the CRSs up in PROJ's database again (~15 ms per thread and per site, paid
    by every job and request thread), from a pipeline it is parsed in ~0.4 ms."""
    step = aeqd_step(lat0, lon0)
    fwd = Transformer.from_pipeline(
        f"+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad +step +{step.replace(' ', ' +')}"
    )
    inv = Transformer.from_pipeline(
        f"+proj=pipeline +step +inv +{step.replace(' ', ' +')} +step +proj=unitconvert +xy_in=rad +xy_out=deg"
    )
    return fwd, inv


class LocalFrame:
    """Azimuthal equidistant projection centred on (lat0, lon0): local (north, east) in metres.

    Over a ~35 m site its distortion is below 1e-10 relative, so it serves as the NED frame's
    horizontal plane and as the metric frame for areas, widths and distances.
    """

    def __init__(self, lat0: float, lon0: float) -> None:
        self.lat0, self.lon0 = float(lat0), float(lon0)
        self._fwd, self._inv = _transformers(self.lat0, self.lon0)

    def to_local(self, lat: np.ndarray, lon: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """WGS84 degrees → (north, east) metres."""
        east, north = self._fwd.transform(
            np.asarray(lon, dtype=np.float64), np.asarray(lat, dtype=np.float64)
        )
        return np.asarray(north), np.asarray(east)

    def to_wgs84(self, north: np.ndarray, east: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(north, east) metres → (lat, lon) degrees."""
        lon, lat = self._inv.transform(
            np.asarray(east, dtype=np.float64), np.asarray(north, dtype=np.float64)
        )
        return np.asarray(lat), np.asarray(lon)
