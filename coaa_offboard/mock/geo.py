"""Flat-earth conversion between a local NED frame and WGS-84 latitude/longitude/altitude.

Good to centimetres over the few kilometres a mock flight covers: the local frame is the
tangent plane at the origin, with the meridian and prime-vertical radii of curvature of
the WGS-84 ellipsoid at the origin's latitude (the equirectangular approximation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3


@dataclass(frozen=True)
class GeoPoint:
    """A geodetic position.

    Parameters
    ----------
    lat_deg, lon_deg
        Latitude and longitude [deg].
    alt_m
        Altitude above mean sea level [m].
    """

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        if not -90.0 < self.lat_deg < 90.0:
            raise ValueError(f"lat_deg must be in (-90, 90), got {self.lat_deg}")
        if not -180.0 <= self.lon_deg <= 180.0:
            raise ValueError(f"lon_deg must be in [-180, 180], got {self.lon_deg}")
        if not math.isfinite(self.alt_m):
            raise ValueError(f"alt_m must be finite, got {self.alt_m}")


def _radii_m(lat_deg: float) -> tuple[float, float]:
    """Meridian and parallel radii [m] at a latitude."""
    s = math.sin(math.radians(lat_deg))
    w = math.sqrt(1.0 - WGS84_E2 * s * s)
    meridian = WGS84_A_M * (1.0 - WGS84_E2) / (w * w * w)
    prime_vertical = WGS84_A_M / w
    return meridian, prime_vertical * math.cos(math.radians(lat_deg))


def ned_to_geodetic(origin: GeoPoint, north_m: float, east_m: float, down_m: float) -> GeoPoint:
    """The geodetic position of a point given in the NED frame at ``origin``."""
    meridian_m, parallel_m = _radii_m(origin.lat_deg)
    lat = origin.lat_deg + math.degrees(north_m / meridian_m)
    lon = origin.lon_deg + math.degrees(east_m / parallel_m)
    if not -180.0 <= lon <= 180.0:
        lon = (lon + 180.0) % 360.0 - 180.0
    return GeoPoint(lat, lon, origin.alt_m - down_m)


def geodetic_to_ned(origin: GeoPoint, point: GeoPoint) -> tuple[float, float, float]:
    """The NED coordinates [m] of ``point`` in the frame at ``origin``."""
    meridian_m, parallel_m = _radii_m(origin.lat_deg)
    dlon = point.lon_deg - origin.lon_deg
    if not -180.0 <= dlon <= 180.0:
        dlon = (dlon + 180.0) % 360.0 - 180.0
    north = math.radians(point.lat_deg - origin.lat_deg) * meridian_m
    east = math.radians(dlon) * parallel_m
    return north, east, origin.alt_m - point.alt_m
