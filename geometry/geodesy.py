"""WGS84 <-> local ENU at the structure's reference point, through pyproj (exact topocentric)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from pyproj import Transformer


@lru_cache(maxsize=16)
def _topocentric(lat: float, lon: float, alt_m: float) -> Transformer:
    # Geodetic (deg) -> geocentric -> topocentric ENU: PROJ's exact conversion, no flat-earth approximation.
    return Transformer.from_pipeline(
        "+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad "
        "+step +proj=cart +ellps=WGS84 "
        f"+step +proj=topocentric +ellps=WGS84 +lat_0={lat!r} +lon_0={lon!r} +h_0={alt_m!r}"
    )


def enu_to_wgs84(reference: dict[str, float], enu: np.ndarray) -> np.ndarray:
    """ENU metres (..., 3) at ``reference`` {lat, lon, alt_m} to (lat, lon, ellipsoidal alt) (..., 3)."""
    points = np.asarray(enu, dtype=float).reshape(-1, 3)
    transformer = _topocentric(float(reference["lat"]), float(reference["lon"]), float(reference["alt_m"]))
    lon, lat, alt = transformer.transform(points[:, 0], points[:, 1], points[:, 2], direction="INVERSE")
    return np.stack([lat, lon, alt], axis=-1).reshape(np.shape(enu))


def wgs84_to_enu(reference: dict[str, float], lat_lon_alt: np.ndarray) -> np.ndarray:
    """(lat, lon, ellipsoidal alt) (..., 3) to ENU metres at ``reference``."""
    points = np.asarray(lat_lon_alt, dtype=float).reshape(-1, 3)
    transformer = _topocentric(float(reference["lat"]), float(reference["lon"]), float(reference["alt_m"]))
    east, north, up = transformer.transform(points[:, 1], points[:, 0], points[:, 2])
    return np.stack([east, north, up], axis=-1).reshape(np.shape(lat_lon_alt))
