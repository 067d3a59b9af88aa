"""Geodetic <-> local NED conversion and small planar-geometry helpers for missions.

Projection
----------
Latitude/longitude are mapped to north/east metres about a home point with the azimuthal
equidistant projection on a sphere of radius ``EARTH_RADIUS_M`` = 6 371 000 m (Snyder 1987,
*Map Projections - A Working Manual*, USGS PP 1395, ch. 25). This is the projection PX4 uses
for its own local frame (its ``MapProjection`` class, same radius), so a waypoint converted
here lands where PX4's position estimate puts that lat/lon: what matters for flying is
agreement with the autopilot, not with a survey.

Error
-----
Against the WGS84 ellipsoid (the frame of GPS) a sphere misjudges distances by at most about
0.5 % (the meridian radius ranges 6 335-6 400 km), i.e. up to 0.5 m per 100 m; PX4 carries the
same error, so it cancels between mission and vehicle. The projection itself is exact for
range and bearing from home; other distances are stretched by well under 1e-6 at mission
scales (< 10 km). Heights are ignored (a 2D projection at the mission altitude).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

EARTH_RADIUS_M = 6_371_000.0
"""Radius of the spherical Earth model [m], the value PX4 uses."""

Point2 = tuple[float, float]


def geodetic_to_ned(
    lat_deg: float, lon_deg: float, home_lat_deg: float, home_lon_deg: float
) -> Point2:
    """North/east offset [m] of a lat/lon [deg] from a home lat/lon [deg].

    Azimuthal equidistant projection on a sphere of ``EARTH_RADIUS_M`` about home.
    """
    lat = math.radians(lat_deg)
    lat0 = math.radians(home_lat_deg)
    d_lon = math.radians(lon_deg - home_lon_deg)
    sin_lat, cos_lat = math.sin(lat), math.cos(lat)
    sin_lat0, cos_lat0 = math.sin(lat0), math.cos(lat0)
    cos_c = sin_lat0 * sin_lat + cos_lat0 * cos_lat * math.cos(d_lon)
    c = math.acos(max(-1.0, min(1.0, cos_c)))  # angular distance from home [rad]
    # k = c / sin(c) rescales the orthographic offsets to true range; -> 1 as c -> 0.
    k = c / math.sin(c) if c > 1e-12 else 1.0
    north_m = k * (cos_lat0 * sin_lat - sin_lat0 * cos_lat * math.cos(d_lon)) * EARTH_RADIUS_M
    east_m = k * cos_lat * math.sin(d_lon) * EARTH_RADIUS_M
    return north_m, east_m


def ned_to_geodetic(
    north_m: float, east_m: float, home_lat_deg: float, home_lon_deg: float
) -> Point2:
    """Latitude/longitude [deg] of a north/east offset [m] from home; inverse of
    :func:`geodetic_to_ned`."""
    lat0 = math.radians(home_lat_deg)
    lon0 = math.radians(home_lon_deg)
    rho = math.hypot(north_m, east_m)
    if rho < 1e-9:
        return home_lat_deg, home_lon_deg
    c = rho / EARTH_RADIUS_M
    sin_c, cos_c = math.sin(c), math.cos(c)
    sin_lat0, cos_lat0 = math.sin(lat0), math.cos(lat0)
    lat = math.asin(max(-1.0, min(1.0, cos_c * sin_lat0 + north_m * sin_c * cos_lat0 / rho)))
    lon = lon0 + math.atan2(east_m * sin_c, rho * cos_lat0 * cos_c - north_m * sin_lat0 * sin_c)
    lon_deg = (math.degrees(lon) + 180.0) % 360.0 - 180.0
    return math.degrees(lat), lon_deg


def _on_segment(p: Point2, a: Point2, b: Point2, tol: float) -> bool:
    """True if p lies on segment ab within ``tol`` [m]."""
    ax, ay = b[0] - a[0], b[1] - a[1]
    px, py = p[0] - a[0], p[1] - a[1]
    seg2 = ax * ax + ay * ay
    if seg2 == 0.0:
        return math.hypot(px, py) <= tol
    t = max(0.0, min(1.0, (px * ax + py * ay) / seg2))
    return math.hypot(px - t * ax, py - t * ay) <= tol


def point_in_polygon(point: Point2, polygon: Sequence[Point2], tol_m: float = 1e-6) -> bool:
    """True if ``point`` is inside ``polygon`` or on its boundary (within ``tol_m``).

    Even-odd ray casting; the polygon is a sequence of vertices, implicitly closed.
    """
    n = len(polygon)
    for k in range(n):
        if _on_segment(point, polygon[k], polygon[(k + 1) % n], tol_m):
            return True
    x, y = point
    inside = False
    for k in range(n):
        x1, y1 = polygon[k]
        x2, y2 = polygon[(k + 1) % n]
        if (y1 > y) != (y2 > y):
            x_cross = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
            if x < x_cross:
                inside = not inside
    return inside


def _orient(a: Point2, b: Point2, c: Point2) -> float:
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


def _segments_cross(a: Point2, b: Point2, c: Point2, d: Point2) -> bool:
    """True if closed segments ab and cd touch or cross."""
    o1, o2 = _orient(a, b, c), _orient(a, b, d)
    o3, o4 = _orient(c, d, a), _orient(c, d, b)
    if ((o1 > 0) != (o2 > 0)) and ((o3 > 0) != (o4 > 0)) and 0 not in (o1, o2, o3, o4):
        return True
    return (
        (o1 == 0 and _on_segment(c, a, b, 0.0))
        or (o2 == 0 and _on_segment(d, a, b, 0.0))
        or (o3 == 0 and _on_segment(a, c, d, 0.0))
        or (o4 == 0 and _on_segment(b, c, d, 0.0))
    )


def polygon_self_intersection(polygon: Sequence[Point2]) -> tuple[int, int] | None:
    """Indices ``(k, m)`` of two non-adjacent edges that touch or cross, or None if the polygon
    is simple. Edge ``k`` joins vertex ``k`` to vertex ``k + 1`` (mod n)."""
    n = len(polygon)
    for k in range(n):
        a, b = polygon[k], polygon[(k + 1) % n]
        for m in range(k + 1, n):
            if m == k + 1 or (k == 0 and m == n - 1):
                continue  # adjacent edges share a vertex by construction
            if _segments_cross(a, b, polygon[m], polygon[(m + 1) % n]):
                return k, m
    return None


def polygon_area_m2(polygon: Sequence[Point2]) -> float:
    """Unsigned area of a polygon [m^2] (shoelace formula)."""
    s = 0.0
    n = len(polygon)
    for k in range(n):
        x1, y1 = polygon[k]
        x2, y2 = polygon[(k + 1) % n]
        s += x1 * y2 - x2 * y1
    return abs(s) / 2.0
