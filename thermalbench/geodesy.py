"""WGS84 geodetic coordinates to and from a local East-North-Up frame.

Geodetic <-> ECEF uses pyproj (EPSG:4979 <-> EPSG:4978); ECEF <-> ENU is the exact
rotation at the origin. Heights are ellipsoidal (what NavSatFix ``altitude`` holds).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray


@functools.cache
def _transformers():  # type: ignore[no-untyped-def]
    from pyproj import Transformer

    to_ecef = Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)
    to_geo = Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True)
    return to_ecef, to_geo


@dataclass(frozen=True)
class EnuOrigin:
    """Origin of a local ENU frame: latitude and longitude in degrees, ellipsoidal height in metres."""

    lat_deg: float
    lon_deg: float
    height_m: float

    def rotation_ecef_to_enu(self) -> NDArray[np.float64]:
        """``(3, 3)`` rotation taking ECEF vectors to ENU at this origin."""
        lat, lon = np.radians(self.lat_deg), np.radians(self.lon_deg)
        sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
        return np.array([[-so, co, 0.0], [-sl * co, -sl * so, cl], [cl * co, cl * so, sl]])

    def ecef(self) -> NDArray[np.float64]:
        """``(3,)`` ECEF position of the origin."""
        out: NDArray[np.float64] = geodetic_to_ecef(np.array([[self.lat_deg, self.lon_deg, self.height_m]]))[0]
        return out

    def to_dict(self) -> dict[str, float]:
        return {"lat_deg": self.lat_deg, "lon_deg": self.lon_deg, "height_m": self.height_m}


def geodetic_to_ecef(lla: ArrayLike) -> NDArray[np.float64]:
    """``(N, 3)`` [lat_deg, lon_deg, height_m] to ``(N, 3)`` ECEF metres."""
    lla = np.asarray(lla, dtype=np.float64).reshape(-1, 3)
    to_ecef, _ = _transformers()
    x, y, z = to_ecef.transform(lla[:, 1], lla[:, 0], lla[:, 2])
    return np.stack([x, y, z], -1)


def ecef_to_geodetic(xyz: ArrayLike) -> NDArray[np.float64]:
    """``(N, 3)`` ECEF metres to ``(N, 3)`` [lat_deg, lon_deg, height_m]."""
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    _, to_geo = _transformers()
    lon, lat, h = to_geo.transform(xyz[:, 0], xyz[:, 1], xyz[:, 2])
    return np.stack([lat, lon, h], -1)


def geodetic_to_enu(lla: ArrayLike, origin: EnuOrigin) -> NDArray[np.float64]:
    """``(N, 3)`` [lat_deg, lon_deg, height_m] to ``(N, 3)`` ENU metres about ``origin``."""
    d = geodetic_to_ecef(lla) - origin.ecef()
    out: NDArray[np.float64] = d @ origin.rotation_ecef_to_enu().T
    return out


def enu_to_geodetic(enu: ArrayLike, origin: EnuOrigin) -> NDArray[np.float64]:
    """``(N, 3)`` ENU metres about ``origin`` to ``(N, 3)`` [lat_deg, lon_deg, height_m]."""
    enu = np.asarray(enu, dtype=np.float64).reshape(-1, 3)
    xyz = enu @ origin.rotation_ecef_to_enu() + origin.ecef()
    return ecef_to_geodetic(xyz)
