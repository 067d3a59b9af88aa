"""The mission file's fences: section, fence_margin_m and fence_action."""

from __future__ import annotations

from pathlib import Path

import pytest

from coaa_offboard.errors import MissionError
from coaa_offboard.mission import load_mission
from coaa_offboard.mission.schema import VehicleHome

GOOD = """\
version: 1
name: test
frame: local_ned
altitude_m: 5.0
waypoints:
  - {north_m: 10.0, east_m: 0.0}
  - {north_m: 20.0, east_m: 10.0}
"""

FENCES = """\
fence_margin_m: 1.5
fence_action: land
fences:
  - name: field
    inclusion: true
    polygon:
      - {north_m: -5.0, east_m: -5.0}
      - {north_m: 30.0, east_m: -5.0}
      - {north_m: 30.0, east_m: 20.0}
      - {north_m: -5.0, east_m: 20.0}
  - {name: pond, inclusion: false, center: {north_m: 15.0, east_m: 15.0}, radius_m: 3.0}
  - inclusion: false
    polygon:
      - {north_m: 0.0, east_m: 5.0}
      - {north_m: 5.0, east_m: 5.0}
      - {north_m: 5.0, east_m: 8.0}
"""


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "m.yaml"
    path.write_text(text, encoding="utf-8")
    return path


def error_of(path: Path) -> str:
    with pytest.raises(MissionError) as info:
        load_mission(path)
    return str(info.value)


def test_fences_load(tmp_path: Path) -> None:
    m = load_mission(write(tmp_path, GOOD + FENCES))
    assert m.fence_action == "land" and m.fence_margin_m == 1.5
    fence = m.fence()
    assert fence is not None and fence.margin_m == 1.5
    assert len(fence.inclusion_polygons) == 1 and len(fence.exclusion_polygons) == 1
    assert fence.exclusion_circles[0].center_ne_m == (15.0, 15.0)
    assert fence.exclusion_circles[0].name == "fences[1] ('pond')"
    assert fence.contains(10.0, 0.0) and not fence.contains(15.0, 14.0)
    assert not fence.contains(3.0, 6.0) and not fence.contains(40.0, 0.0)


def test_defaults_and_the_old_geofence(tmp_path: Path) -> None:
    m = load_mission(write(tmp_path, GOOD))
    assert m.fence() is None and m.fence_action == "hold" and m.fence_margin_m == 2.0
    geofence = (
        "geofence:\n  - {north_m: -5.0, east_m: -5.0}\n  - {north_m: 25.0, east_m: -5.0}\n"
        "  - {north_m: 25.0, east_m: 15.0}\n  - {north_m: -5.0, east_m: 15.0}\n"
    )
    m = load_mission(write(tmp_path, GOOD + geofence))
    fence = m.fence()
    assert fence is not None and len(fence.inclusion_polygons) == 1
    assert fence.inclusion_polygons[0].vertices_ne_m == m.geofence_ned()
    # Both: the geofence is one more inclusion polygon.
    m = load_mission(write(tmp_path, GOOD + geofence + FENCES))
    fence = m.fence()
    assert fence is not None and len(fence.inclusion_polygons) == 2
    assert not fence.contains(28.0, 0.0)  # inside fences[0], outside the geofence


def test_waypoint_in_an_exclusion_names_waypoint_and_fence(tmp_path: Path) -> None:
    text = GOOD.replace("{north_m: 20.0, east_m: 10.0}", "{north_m: 15.0, east_m: 14.0}")
    msg = error_of(write(tmp_path, text + FENCES))
    assert "waypoints[1]: expected outside fences[1] ('pond') (exclusion circle), got 2.0 m " in msg


def test_waypoint_outside_an_inclusion(tmp_path: Path) -> None:
    text = GOOD.replace("{north_m: 20.0, east_m: 10.0}", "{north_m: 20.0, east_m: 25.0}")
    msg = error_of(write(tmp_path, text + FENCES))
    assert (
        "waypoints[1]: expected inside fences[0] ('field') (inclusion polygon), got 5.0 m " in msg
    )


def test_take_off_point_must_be_allowed(tmp_path: Path) -> None:
    text = FENCES.replace("{north_m: 0.0, east_m: 5.0}", "{north_m: -3.0, east_m: -3.0}")
    text = text.replace("{north_m: 5.0, east_m: 5.0}", "{north_m: 3.0, east_m: -3.0}")
    msg = error_of(write(tmp_path, GOOD + text))
    assert (
        "fences[2]: expected the take-off point (north 0, east 0) outside this exclusion polygon"
        in msg
    )


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        ("radius_m: 3.0", "fences[1].radius_m: expected greater than 0"),
        ("{north_m: 5.0, east_m: 8.0}", "fences[2].polygon: expected a simple polygon"),
        ("{north_m: 30.0, east_m: 20.0}", "fences[0].polygon[2]: expected within 10000 m"),
        ("fence_action: land", "fence_action: expected 'hold', 'return' or 'land'"),
        ("fence_margin_m: 1.5", "fence_margin_m: expected greater than or equal to 0"),
        ("center: {north_m: 15.0, east_m: 15.0}", "fences[1].center: expected north_m and east_m"),
        ("- inclusion: false\n", "fences[2].vertices: unknown field"),
    ],
)
def test_bad_fences_are_named(tmp_path: Path, edit: str, expected: str) -> None:
    bad = {
        "radius_m: 3.0": "radius_m: 0.0",
        "{north_m: 5.0, east_m: 8.0}": "{north_m: 5.0, east_m: 8.0}\n      - {north_m: 0.0, "
        "east_m: 8.0}\n      - {north_m: 5.0, east_m: 5.0}",
        "{north_m: 30.0, east_m: 20.0}": "{north_m: 30.0, east_m: 20000.0}",
        "fence_action: land": "fence_action: rtl",
        "fence_margin_m: 1.5": "fence_margin_m: -1.0",
        "center: {north_m: 15.0, east_m: 15.0}": "center: {lat_deg: 47.0, lon_deg: 8.0}",
        "- inclusion: false\n": "- inclusion: false\n    vertices: []\n",
    }[edit]
    text = FENCES.replace(edit, bad, 1)
    msg = error_of(write(tmp_path, GOOD + text))
    assert expected in msg, msg


def test_geodetic_fences_convert_about_the_vehicle_home(tmp_path: Path) -> None:
    text = """\
version: 1
name: geo
frame: geodetic
altitude_m: 5.0
home: {lat_deg: 47.397742, lon_deg: 8.545594}
waypoints:
  - {lat_deg: 47.3979, lon_deg: 8.5457}
fences:
  - inclusion: false
    center: {lat_deg: 47.3978, lon_deg: 8.5470}
    radius_m: 10.0
"""
    m = load_mission(write(tmp_path, text))
    about_home = m.fence()
    assert about_home is not None
    moved = VehicleHome(47.397742, 8.545594, north_m=5.0, east_m=-3.0)
    about_vehicle = m.fence(moved)
    assert about_vehicle is not None
    (n0, e0), (n1, e1) = (
        about_home.exclusion_circles[0].center_ne_m,
        about_vehicle.exclusion_circles[0].center_ne_m,
    )
    assert (n1 - n0, e1 - e0) == pytest.approx((5.0, -3.0))
    assert about_vehicle.exclusion_circles[0].radius_m == 10.0


def test_vehicle_home_inside_an_exclusion_is_refused(tmp_path: Path) -> None:
    from coaa_offboard.app.home import check_home
    from coaa_offboard.errors import HomeMismatch

    text = """\
version: 1
name: geo
frame: geodetic
altitude_m: 5.0
waypoints:
  - {lat_deg: 47.3979, lon_deg: 8.5457}
fences:
  - {name: shed, inclusion: false, center: {lat_deg: 47.3976, lon_deg: 8.5450}, radius_m: 8.0}
"""
    m = load_mission(write(tmp_path, text))
    check_home(m, VehicleHome(47.397742, 8.545594))  # 55 m from the shed: fine
    with pytest.raises(HomeMismatch, match=r"is inside fences\[0\] \('shed'\)"):
        check_home(m, VehicleHome(47.39761, 8.54501))
