"""Geodetic <-> NED conversion and polygon helpers."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from coaa_offboard.mission.geo import (
    EARTH_RADIUS_M,
    geodetic_to_ned,
    ned_to_geodetic,
    point_in_polygon,
    polygon_area_m2,
    polygon_self_intersection,
)

ONE_DEG_M = EARTH_RADIUS_M * math.pi / 180.0  # 111 194.93 m on PX4's sphere


def test_known_values() -> None:
    assert pytest.approx(111_194.93, abs=0.01) == ONE_DEG_M
    # 0.001 deg of latitude north of home, anywhere: 111.195 m north, 0 east.
    n, e = geodetic_to_ned(47.398742, 8.545594, 47.397742, 8.545594)
    assert n == pytest.approx(111.19493, abs=1e-4) and e == pytest.approx(0.0, abs=1e-9)
    # 0.001 deg of longitude at the equator: 111.195 m east.
    n, e = geodetic_to_ned(0.0, 0.001, 0.0, 0.0)
    assert n == pytest.approx(0.0, abs=1e-9) and e == pytest.approx(111.19493, abs=1e-4)
    # At 60 deg N a degree of longitude is half as long (cos 60 = 0.5); 1e-7 relative bow.
    n, e = geodetic_to_ned(60.0, 0.001, 60.0, 0.0)
    assert e == pytest.approx(55.59746, abs=1e-4)
    assert n == pytest.approx(4.2e-4, abs=1e-4)  # the parallel curves away from the tangent


def test_home_maps_to_origin() -> None:
    assert geodetic_to_ned(47.397742, 8.545594, 47.397742, 8.545594) == (0.0, 0.0)
    assert ned_to_geodetic(0.0, 0.0, 47.397742, 8.545594) == (47.397742, 8.545594)


def test_range_from_home_is_great_circle_distance() -> None:
    lat0, lon0, lat1, lon1 = 47.397742, 8.545594, 47.40, 8.56
    n, e = geodetic_to_ned(lat1, lon1, lat0, lon0)
    p0, p1 = math.radians(lat0), math.radians(lat1)
    dl = math.radians(lon1 - lon0)
    hav = math.sin((p1 - p0) / 2) ** 2 + math.cos(p0) * math.cos(p1) * math.sin(dl / 2) ** 2
    d = 2 * EARTH_RADIUS_M * math.asin(math.sqrt(hav))
    assert math.hypot(n, e) == pytest.approx(d, rel=1e-9)


@given(
    lat0=st.floats(-80.0, 80.0),
    lon0=st.floats(-179.0, 179.0),
    north=st.floats(-5000.0, 5000.0),
    east=st.floats(-5000.0, 5000.0),
)
def test_round_trip(lat0: float, lon0: float, north: float, east: float) -> None:
    lat, lon = ned_to_geodetic(north, east, lat0, lon0)
    n, e = geodetic_to_ned(lat, lon, lat0, lon0)
    assert n == pytest.approx(north, abs=1e-6) and e == pytest.approx(east, abs=1e-6)


@given(lat0=st.floats(-70.0, 70.0), d_lat=st.floats(-0.01, 0.01), d_lon=st.floats(-0.01, 0.01))
def test_close_to_flat_earth_at_mission_scale(lat0: float, d_lat: float, d_lon: float) -> None:
    """Within ~1 km the equirectangular (flat-earth) approximation differs from the projection
    by about d^2 * (1 + |tan lat|) / R: ~10 cm at 1 km and 45 deg (docs/missions.md)."""
    n, e = geodetic_to_ned(lat0 + d_lat, 10.0 + d_lon, lat0, 10.0)
    flat_n = math.radians(d_lat) * EARTH_RADIUS_M
    flat_e = math.radians(d_lon) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
    d = math.hypot(flat_n, flat_e)
    tol = 1.5 * d * d * (1.0 + abs(math.tan(math.radians(lat0)))) / EARTH_RADIUS_M + 1e-6
    assert abs(n - flat_n) < tol and abs(e - flat_e) < tol
    assert tol < 1.5  # at most ~1.5 km from home, |lat| <= 70: about a metre


def test_longitude_wraps_across_the_antimeridian() -> None:
    n, e = geodetic_to_ned(0.0, -179.9995, 0.0, 179.9995)
    assert e == pytest.approx(111.19493, abs=1e-3) and n == pytest.approx(0.0, abs=1e-6)
    _lat, lon = ned_to_geodetic(0.0, 111.19493, 0.0, 179.9995)
    assert lon == pytest.approx(-179.9995, abs=1e-7)


SQUARE = [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)]


def test_point_in_polygon() -> None:
    assert point_in_polygon((5.0, 5.0), SQUARE)
    assert point_in_polygon((0.0, 5.0), SQUARE)  # on an edge
    assert point_in_polygon((10.0, 10.0), SQUARE)  # on a vertex
    assert not point_in_polygon((10.001, 5.0), SQUARE)
    assert not point_in_polygon((-1.0, -1.0), SQUARE)
    notch = [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (5.0, 5.0), (0.0, 10.0)]  # concave
    assert not point_in_polygon((5.0, 8.0), notch)
    assert point_in_polygon((5.0, 2.0), notch)


def test_polygon_checks() -> None:
    assert polygon_area_m2(SQUARE) == 100.0
    assert polygon_self_intersection(SQUARE) is None
    assert polygon_self_intersection([(0.0, 0.0), (10.0, 10.0), (10.0, 0.0), (0.0, 10.0)]) == (0, 2)
