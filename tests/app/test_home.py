"""check_home: does a geodetic mission fit the vehicle's home?"""

from __future__ import annotations

import pytest

from coaa_offboard.app.home import MissionPlacement, check_home
from coaa_offboard.errors import HomeMismatch
from coaa_offboard.mission import parse_mission_yaml
from coaa_offboard.mission.geo import ned_to_geodetic
from coaa_offboard.mission.schema import Mission, VehicleHome

HOME = (47.397742, 8.545594)


def _ll(north_m: float, east_m: float) -> str:
    lat, lon = ned_to_geodetic(north_m, east_m, *HOME)
    return f"{{lat_deg: {lat:.9f}, lon_deg: {lon:.9f}}}"


def geodetic_mission(
    *, home_ne_m: tuple[float, float] | None = None, fence: bool = False, extra: str = ""
) -> Mission:
    text = (
        "version: 1\nname: field_a\nframe: geodetic\naltitude_m: 5.0\n"
        f"waypoints:\n  - {_ll(20.0, 0.0)}\n  - {_ll(20.0, 10.0)}\n"
    )
    if home_ne_m is not None:
        text += f"home: {_ll(*home_ne_m)}\n"
    if fence:
        text += "geofence:\n" + "".join(
            f"  - {_ll(n, e)}\n" for n, e in ((-5, -5), (30, -5), (30, 15), (-5, 15))
        )
    return parse_mission_yaml(text + extra, "m.yaml")


def vehicle_home(north_m: float = 0.0, east_m: float = 0.0) -> VehicleHome:
    """The vehicle's home this far from HOME [m] (at its local origin)."""
    return VehicleHome(*ned_to_geodetic(north_m, east_m, *HOME), alt_m=488.0)


def test_no_file_home_accepts_the_vehicle_home() -> None:
    used = check_home(geodetic_mission(), vehicle_home(300.0, 0.0))
    assert used.file_home is None and used.offset_m is None and not used.overridden
    assert used.text() == (
        f"home {used.home.lat_deg:.7f}, {used.home.lon_deg:.7f} "
        "(the vehicle's; the mission file has none)"
    )
    fields = used.event_fields()
    assert fields["source"] == "vehicle" and fields["file_home"] is None
    assert fields["lat_deg"] == used.home.lat_deg


def test_file_home_within_tolerance_is_accepted_and_reported() -> None:
    used = check_home(geodetic_mission(home_ne_m=(0.0, 0.0)), vehicle_home(30.0, 39.0))
    assert used.offset_m == pytest.approx(49.2, abs=0.05)
    assert "49.2 m from the mission file's home" in used.text()
    assert used.event_fields()["offset_m"] == pytest.approx(49.2, abs=0.05)
    assert not used.overridden


def test_file_home_too_far_refuses_naming_both_homes() -> None:
    m = geodetic_mission(home_ne_m=(0.0, 0.0))
    far = vehicle_home(0.0, 120.0)
    with pytest.raises(HomeMismatch) as info:
        check_home(m, far)
    text = str(info.value)
    assert f"planned for home {HOME[0]:.7f}, {HOME[1]:.7f}" in text
    assert f"vehicle's home is {far.lat_deg:.7f}, {far.lon_deg:.7f}, 120 m away" in text
    assert "home_tolerance_m 50" in text and "--ignore-home-mismatch" in text
    assert "Not arming" in text


def test_tolerance_comes_from_the_file_and_the_refusal_can_be_overridden() -> None:
    m = geodetic_mission(home_ne_m=(0.0, 0.0), extra="home_tolerance_m: 150\n")
    assert check_home(m, vehicle_home(0.0, 120.0)).offset_m == pytest.approx(120.0, abs=0.05)
    strict = geodetic_mission(home_ne_m=(0.0, 0.0), extra="home_tolerance_m: 5\n")
    with pytest.raises(HomeMismatch, match="home_tolerance_m 5"):
        check_home(strict, vehicle_home(6.0, 0.0))
    used = check_home(strict, vehicle_home(6.0, 0.0), ignore_mismatch=True)
    assert used.overridden and "mismatch overridden" in used.text()
    assert used.event_fields()["overridden"] is True


def test_route_out_of_range_of_the_vehicle_home_is_refused() -> None:
    with pytest.raises(HomeMismatch, match=r"waypoints\[0\] \(wp0\) is 11980 m from"):
        check_home(geodetic_mission(), vehicle_home(-11_960.0, 0.0))


def test_vehicle_home_outside_the_geofence_is_refused() -> None:
    m = geodetic_mission(fence=True)
    assert check_home(m, vehicle_home(-4.0, 0.0)).home is not None
    with pytest.raises(HomeMismatch, match="outside the geofence"):
        check_home(m, vehicle_home(-6.0, 0.0))
    # Where home sits in the local frame moves fence and home alike: still outside.
    with pytest.raises(HomeMismatch, match="outside the geofence"):
        check_home(m, VehicleHome(*ned_to_geodetic(-6.0, 0.0, *HOME), north_m=7.0))


def test_placement_builds_the_planner_about_the_checked_home() -> None:
    m = geodetic_mission(home_ne_m=(0.0, 0.0))
    homes: list[VehicleHome] = []

    def build(home: VehicleHome) -> object:
        homes.append(home)
        return "planner"

    placement = MissionPlacement(m, build)  # type: ignore[arg-type]
    planner, used = placement.place(vehicle_home(1.0, 0.0))
    assert planner == "planner" and homes == [used.home]
    with pytest.raises(HomeMismatch):
        placement.place(vehicle_home(100.0, 0.0))
    assert len(homes) == 1  # nothing built for a refused home
    local = parse_mission_yaml(
        "version: 1\nname: l\nframe: local_ned\naltitude_m: 5\n"
        "waypoints:\n  - {north_m: 5.0, east_m: 0.0}\n",
        "m.yaml",
    )
    with pytest.raises(ValueError, match="geodetic"):
        MissionPlacement(local, build)  # type: ignore[arg-type]
