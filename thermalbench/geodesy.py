"""WGS84 geodetic coordinates to and from a local East-North-Up frame.

Geodetic -> ECEF is the closed-form WGS84 formula (what PROJ's ``cart`` conversion computes; checked against
pyproj's EPSG:4979 -> EPSG:4978 in the tests: importing pyproj took 50 ms of every ingestion);
ECEF -> geodetic uses pyproj (EPSG:4978 -> EPSG:4979), an iterative inverse. ECEF <-> ENU is the exact
rotation at the origin. Heights are ellipsoidal (what NavSatFix ``altitude`` holds).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

WGS84_A_M = 6378137.0  # the WGS84 ellipsoid: semi-major axis and flattening
WGS84_F = 1.0 / 298.257223563


@functools.cache
def _to_geodetic():  # type: ignore[no-untyped-def]
    from pyproj import Transformer

    return Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True)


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


def T_enu_enu(dst: EnuOrigin, src: EnuOrigin) -> NDArray[np.float64]:
    """``T_dst_src (4, 4)``: positions and orientations in the local ENU frame about ``src`` into the one about
    ``dst`` (exact: through ECEF)."""
    R_d, R_s = dst.rotation_ecef_to_enu(), src.rotation_ecef_to_enu()
    T = np.eye(4)
    T[:3, :3] = R_d @ R_s.T
    T[:3, 3] = R_d @ (src.ecef() - dst.ecef())
    return T


def geodetic_to_ecef(lla: ArrayLike) -> NDArray[np.float64]:
    """``(N, 3)`` [lat_deg, lon_deg, height_m] to ``(N, 3)`` ECEF metres."""
    lla = np.asarray(lla, dtype=np.float64).reshape(-1, 3)
    lat, lon, h = np.radians(lla[:, 0]), np.radians(lla[:, 1]), lla[:, 2]
    e2 = WGS84_F * (2.0 - WGS84_F)
    sl, cl = np.sin(lat), np.cos(lat)
    n = WGS84_A_M / np.sqrt(1.0 - e2 * sl * sl)  # the prime vertical radius of curvature
    return np.stack([(n + h) * cl * np.cos(lon), (n + h) * cl * np.sin(lon), (n * (1.0 - e2) + h) * sl], -1)


def ecef_to_geodetic(xyz: ArrayLike) -> NDArray[np.float64]:
    """``(N, 3)`` ECEF metres to ``(N, 3)`` [lat_deg, lon_deg, height_m]."""
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    lon, lat, h = _to_geodetic().transform(xyz[:, 0], xyz[:, 1], xyz[:, 2])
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
