"""QGroundControl .plan import and the .plan -> YAML converter."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import pytest

from coaa_offboard.errors import MissionError
from coaa_offboard.mission import convert_main, load_mission
from coaa_offboard.mission.geo import geodetic_to_ned
from coaa_offboard.mission.schema import GeoWaypoint

EXAMPLE = Path(__file__).resolve().parents[2] / "missions" / "estate_route.plan"
HOME = (47.397742, 8.545594)


def plan() -> dict[str, Any]:
    data: dict[str, Any] = json.loads(EXAMPLE.read_text(encoding="utf-8"))
    return copy.deepcopy(data)


def write(tmp_path: Path, data: Any, name: str = "route.plan") -> Path:
    path = tmp_path / name
    path.write_text(json.dumps(data, indent=4), encoding="utf-8")
    return path


def error_of(path: Path) -> str:
    with pytest.raises(MissionError) as info:
        load_mission(path)
    return str(info.value)


def test_example_plan_imports() -> None:
    m = load_mission(EXAMPLE)
    assert m.frame == "geodetic"
    assert m.home is not None and (m.home.lat_deg, m.home.lon_deg, m.home.alt_m) == (*HOME, 488.0)
    assert m.altitude_m == 5.0
    assert m.cruise_speed_m_s == 4.0 and m.v_max_m_s == 5.0
    assert m.end_action == "rtl"
    wps = m.resolved_waypoints()
    assert len(wps) == 3  # takeoff and RTL are not waypoints
    assert [w.hold_s for w in wps] == [3.0, 3.0, 0.0]
    assert [w.acceptance_radius_m for w in wps] == [1.0, 2.0, 1.0]  # 0 -> mission default
    assert (wps[0].north_m, wps[0].east_m) == pytest.approx((22.05, 71.55), abs=0.02)
    assert m.geofence is not None and len(m.geofence) == 4
    fence = m.geofence_ned()
    assert fence is not None and fence[0] == pytest.approx((-4.0, -4.0), abs=0.02)


def test_waypoints_convert_about_the_given_origin() -> None:
    from coaa_offboard.mission import GeoPoint

    m = load_mission(EXAMPLE)
    origin = GeoPoint(lat_deg=47.3978, lon_deg=8.5456)
    wp = m.resolved_waypoints(origin)[0]
    first = m.waypoints[0]
    assert isinstance(first, GeoWaypoint)
    assert (wp.north_m, wp.east_m) == geodetic_to_ned(first.lat_deg, first.lon_deg, 47.3978, 8.5456)


def test_land_with_position_becomes_target(tmp_path: Path) -> None:
    data = plan()
    data["mission"]["items"][-1] = {
        "autoContinue": True,
        "command": 21,
        "frame": 3,
        "params": [0, 0, 0, None, 47.3979, 8.5457, 0],
        "type": "SimpleItem",
    }
    m = load_mission(write(tmp_path, data))
    assert m.end_action == "land"
    assert len(m.waypoints) == 4
    last = m.waypoints[-1]
    assert isinstance(last, GeoWaypoint)
    assert (last.lat_deg, last.lon_deg) == (47.3979, 8.5457)


def test_no_end_item_means_hold(tmp_path: Path) -> None:
    data = plan()
    data["mission"]["items"].pop()
    assert load_mission(write(tmp_path, data)).end_action == "hold"


def test_amsl_frame_is_made_relative(tmp_path: Path) -> None:
    data = plan()
    for item in data["mission"]["items"][:4]:
        item["frame"] = 0
        item["params"][6] = 493.0
    assert load_mission(write(tmp_path, data)).altitude_m == 5.0


def test_unsupported_item_names_its_index(tmp_path: Path) -> None:
    data = plan()
    data["mission"]["items"].insert(
        2,
        {
            "autoContinue": True,
            "command": 178,
            "frame": 2,
            "params": [1, 8, -1, 0, 0, 0, 0],
            "type": "SimpleItem",
        },
    )
    path = write(tmp_path, data)
    assert error_of(path) == (
        f"{path}: mission.items[2].command: unsupported command 178; expected 16 "
        "(NAV_WAYPOINT), 20 (NAV_RETURN_TO_LAUNCH), 21 (NAV_LAND), 22 (NAV_TAKEOFF)"
    )


def test_complex_item_is_rejected(tmp_path: Path) -> None:
    data = plan()
    data["mission"]["items"].insert(1, {"type": "ComplexItem", "complexItemType": "survey"})
    msg = error_of(write(tmp_path, data))
    assert (
        ": mission.items[1]: unsupported item type 'ComplexItem' (survey); expected SimpleItem"
        in msg
    )


def test_item_after_rtl_is_rejected(tmp_path: Path) -> None:
    data = plan()
    data["mission"]["items"].append(copy.deepcopy(data["mission"]["items"][1]))
    msg = error_of(write(tmp_path, data))
    assert ": mission.items[5]: expected nothing after the RTL item mission.items[4]" in msg


def test_different_altitude_is_rejected(tmp_path: Path) -> None:
    data = plan()
    data["mission"]["items"][3]["params"][6] = 12.0
    msg = error_of(write(tmp_path, data))
    assert ": mission.items[3].params[6]: expected the mission altitude 5 m (from " in msg
    assert "got 12 m" in msg


def test_terrain_frame_is_rejected(tmp_path: Path) -> None:
    data = plan()
    data["mission"]["items"][1]["frame"] = 10
    msg = error_of(write(tmp_path, data))
    assert ": mission.items[1].frame: unsupported altitude frame 10; expected 3" in msg


def test_exclusion_polygon_and_circles_import_as_fences(tmp_path: Path) -> None:
    data = plan()
    # A pond east of the route (exclusion polygon, ~N 40..50, E 40..50 about home), a tree
    # disc (exclusion circle) and an inclusion circle round the whole estate.
    pond = [(40.0, 40.0), (50.0, 40.0), (50.0, 50.0), (40.0, 50.0)]
    from coaa_offboard.mission.geo import ned_to_geodetic

    pond_ll = [list(ned_to_geodetic(n, e, *HOME)) for n, e in pond]
    data["geoFence"]["polygons"].append({"inclusion": False, "polygon": pond_ll, "version": 1})
    tree = list(ned_to_geodetic(10.0, 30.0, *HOME))
    whole = list(ned_to_geodetic(45.0, 45.0, *HOME))
    data["geoFence"]["circles"] = [
        {"circle": {"center": tree, "radius": 3.0}, "inclusion": False, "version": 1},
        {"circle": {"center": whole, "radius": 90.0}, "inclusion": True, "version": 1},
    ]
    m = load_mission(write(tmp_path, data))
    assert m.geofence is None and m.fences is not None and len(m.fences) == 4
    fence = m.fence()
    assert fence is not None
    assert len(fence.inclusion_polygons) == 1 and len(fence.exclusion_polygons) == 1
    assert len(fence.exclusion_circles) == 1 and len(fence.inclusion_circles) == 1
    assert fence.exclusion_circles[0].radius_m == 3.0
    assert fence.exclusion_circles[0].center_ne_m == pytest.approx((10.0, 30.0), abs=0.01)
    assert fence.exclusion_polygons[0].vertices_ne_m[2] == pytest.approx((50.0, 50.0), abs=0.01)
    assert not fence.contains(45.0, 45.0)  # in the pond
    assert not fence.contains(10.0, 31.0)  # in the tree disc
    assert fence.contains(20.0, 20.0)
    assert not fence.contains(-3.0, 100.0)  # inside the polygon, outside the big circle


def test_waypoint_in_a_plan_exclusion_circle_names_the_plan_field(tmp_path: Path) -> None:
    data = plan()
    wp = data["mission"]["items"][2]["params"]
    data["geoFence"]["circles"] = [
        {"circle": {"center": [wp[4], wp[5]], "radius": 5.0}, "inclusion": False, "version": 1}
    ]
    path = write(tmp_path, data)
    msg = error_of(path)
    assert msg.startswith(f"{path}: mission.items[2] (waypoints[1]): expected outside fences[1]")
    assert "(exclusion circle), got 5.0 m inside it" in msg


def test_plan_fence_without_inclusion_flag_is_an_error(tmp_path: Path) -> None:
    data = plan()
    del data["geoFence"]["polygons"][0]["inclusion"]
    msg = error_of(write(tmp_path, data))
    assert ": geoFence.polygons[0].inclusion: expected true or false, got None" in msg
    data = plan()
    data["geoFence"]["circles"] = [{"circle": {"center": [47.39], "radius": 3}, "inclusion": True}]
    msg = error_of(write(tmp_path, data))
    assert ": geoFence.circles[0].circle.center: expected [lat, lon]" in msg


def test_waypoint_outside_plan_fence_names_the_item(tmp_path: Path) -> None:
    data = plan()
    data["mission"]["items"][2]["params"][4] = 47.40  # ~250 m north of home
    path = write(tmp_path, data)
    assert error_of(path) == (
        f"{path}: mission.items[2] (waypoints[1]): expected inside the geofence"
    )


def test_speed_too_high_names_hover_speed(tmp_path: Path) -> None:
    data = plan()
    data["mission"]["hoverSpeed"] = 15
    msg = error_of(write(tmp_path, data))
    assert ": mission.hoverSpeed (cruise_speed_m_s): expected at most v_max_m_s (12.0)" in msg


def test_json_syntax_error_has_line(tmp_path: Path) -> None:
    path = tmp_path / "bad.plan"
    path.write_text('{\n  "fileType": "Plan",\n  "version": 1,,\n}\n', encoding="utf-8")
    assert error_of(path).startswith(f"{path}:3:16: JSON syntax error: ")


def test_not_a_plan(tmp_path: Path) -> None:
    path = write(tmp_path, {"fileType": "GeoFence", "version": 1})
    assert error_of(path) == f"{path}: fileType: expected 'Plan', got 'GeoFence'"


def test_convert_to_yaml_round_trips(tmp_path: Path) -> None:
    src = write(tmp_path, plan())
    assert convert_main([str(src)]) == 0
    out = tmp_path / "route.yaml"
    text = out.read_text(encoding="utf-8")
    assert text.startswith("# Converted from route.plan by coaa-fly convert.\nversion: 1\n")
    assert load_mission(out) == load_mission(src)
    # A second run refuses to overwrite, exit code 2.
    assert convert_main([str(src)]) == 2
    assert convert_main([str(src), "--force", "--name", "renamed"]) == 0
    assert load_mission(out).name == "renamed"


def test_convert_to_local_ned(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = write(tmp_path, plan())
    assert convert_main([str(src), "--local-ned", "-o", "-"]) == 0
    yaml_text = capsys.readouterr().out
    out = tmp_path / "local.yaml"
    out.write_text(yaml_text, encoding="utf-8")
    local = load_mission(out)
    geo = load_mission(src)
    assert local.frame == "local_ned" and local.home is None
    for a, b in zip(local.resolved_waypoints(), geo.resolved_waypoints(), strict=True):
        assert (a.north_m, a.east_m) == pytest.approx((b.north_m, b.east_m), abs=1e-3)
        assert (a.hold_s, a.acceptance_radius_m) == (b.hold_s, b.acceptance_radius_m)


def test_convert_bad_plan_exit_code_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = plan()
    data["mission"]["items"][1]["command"] = 999
    assert convert_main([str(write(tmp_path, data))]) == 2
    assert "mission.items[1].command: unsupported command 999" in capsys.readouterr().err
    assert not (tmp_path / "route.yaml").exists()
