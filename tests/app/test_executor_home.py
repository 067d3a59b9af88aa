"""A geodetic mission is placed about the vehicle's home before arming (fake autopilot)."""

from __future__ import annotations

import asyncio
from typing import Any

import numpy as np
import pytest

from coaa_offboard.app.executor import (
    Executor,
    ExecutorConfig,
    FlightResult,
    NullRecorder,
    State,
    make_mission_planner,
)
from coaa_offboard.app.fakes import FakeAutopilot, FakeClock, FakeScans
from coaa_offboard.app.home import MissionPlacement
from coaa_offboard.app.protocols import PlannerLike
from coaa_offboard.core.planner import VehicleState2D
from coaa_offboard.mission import parse_mission_yaml
from coaa_offboard.mission.geo import ned_to_geodetic
from coaa_offboard.mission.schema import Mission, VehicleHome

HOME = (47.397742, 8.545594)
"""Where the mission was planned (PX4 SITL's home)."""


def _ll(north_m: float, east_m: float) -> str:
    lat, lon = ned_to_geodetic(north_m, east_m, *HOME)
    return f"{{lat_deg: {lat:.9f}, lon_deg: {lon:.9f}}}"


def geodetic_mission(extra: str = "") -> Mission:
    """Two waypoints 15 m N and 15 m N 10 m E of HOME, as lat/lon."""
    return parse_mission_yaml(
        "version: 1\nname: geo\nframe: geodetic\naltitude_m: 2.5\ncruise_speed_m_s: 3.0\n"
        "v_max_m_s: 4.0\nend_action: land\n"
        f"waypoints:\n  - {_ll(15.0, 0.0)}\n  - {_ll(15.0, 10.0)}\n" + extra,
        "geo.yaml",
    )


class ListRecorder(NullRecorder):
    def __init__(self) -> None:
        self.events: list[tuple[str, dict[str, Any]]] = []

    def event(self, now_s: float, name: str, **fields: Any) -> None:
        self.events.append((name, fields))


@pytest.fixture(autouse=True, scope="module")
def _warm_planner() -> None:
    """Compile the planner's numba kernels before virtual time starts running."""
    from coaa_offboard.app.fakes import empty_scan

    planner = make_mission_planner(geodetic_mission(), 20.0, origin=VehicleHome(*HOME))
    planner.step(VehicleState2D(np.zeros(2), np.zeros(2), 0.0), empty_scan(), 0.0)


def fly(
    mission: Mission, home: VehicleHome | None, *, ignore_mismatch: bool = False
) -> tuple[FlightResult, FakeAutopilot, Executor, ListRecorder]:
    clock = FakeClock()
    ap = FakeAutopilot(clock, home=home)
    recorder = ListRecorder()
    built: list[VehicleHome] = []

    def build(origin: VehicleHome) -> PlannerLike:
        built.append(origin)
        return make_mission_planner(mission, 20.0, origin=origin)

    stand_in = make_mission_planner(mission, 20.0, origin=mission.planning_origin)
    cfg = ExecutorConfig(
        altitude_m=mission.altitude_m,
        planner_deadline_s=5.0,
        planner_stall_abort_s=10.0,
        follow_timeout_s=60.0,
        health_timeout_s=30.0,
    )
    ex = Executor(
        ap,
        stand_in,
        FakeScans(clock),
        cfg,
        clock=clock,
        recorder=recorder,
        watchdog=False,
        placement=MissionPlacement(mission, build, ignore_mismatch=ignore_mismatch),
    )
    result = asyncio.run(asyncio.wait_for(ex.run(), 60.0))
    if ex.home_used is not None:
        assert built == [ex.home_used.home]
    return result, ap, ex, recorder


def test_waypoints_are_converted_about_the_vehicle_home_before_arming() -> None:
    # The vehicle's home is 20 m east of the planned point and 2 m north of its local
    # origin: the lat/lon waypoints are flown where they are on the ground.
    lat, lon = ned_to_geodetic(0.0, 20.0, *HOME)
    home = VehicleHome(lat, lon, alt_m=490.0, north_m=2.0, east_m=0.0)
    result, ap, ex, rec = fly(geodetic_mission(), home)
    assert result.ok, result.message
    assert ap.calls[:4] == ["connect", "wait_healthy", "home_position", "arm"]
    want = [(15.0 + 2.0, 0.0 - 20.0), (15.0 + 2.0, 10.0 - 20.0)]
    got = [(w.north_m, w.east_m) for w in ex.planner.mission]
    assert got == [pytest.approx(p, abs=0.01) for p in want]
    assert np.hypot(ap.p[0] - want[1][0], ap.p[1] - want[1][1]) < 1.5
    # Logged once, before arming, with the home used.
    names = [name for name, _ in rec.events]
    assert names.count("home") == 1
    fields = dict(rec.events)["home"]
    assert fields["source"] == "vehicle" and fields["file_home"] is None
    assert (fields["lat_deg"], fields["lon_deg"], fields["alt_m"]) == (lat, lon, 490.0)
    assert fields["local_ne_m"] == [2.0, 0.0]
    assert (
        ex.progress.home == f"home {lat:.7f}, {lon:.7f} (the vehicle's; the mission file has none)"
    )


def test_no_home_from_the_vehicle_fails_preflight_and_arms_nothing() -> None:
    result, ap, ex, rec = fly(geodetic_mission(), None)
    assert not result.ok
    assert result.exit_reason == "home_unavailable"
    assert result.final_state is State.ABORT
    assert "no home position within 30 s" in result.message
    assert "(in PREFLIGHT)" in result.message
    assert "arm" not in ap.calls and not ap.armed and ap.setpoints == []
    assert ex.home_used is None and "home" not in [name for name, _ in rec.events]


def test_file_home_far_from_the_vehicle_home_is_refused_unless_overridden() -> None:
    mission = geodetic_mission(f"home: {_ll(0.0, 0.0)}\n")
    far = VehicleHome(*ned_to_geodetic(-80.0, 0.0, *HOME))
    result, ap, _, _ = fly(mission, far)
    assert result.exit_reason == "home_mismatch"
    assert f"planned for home {HOME[0]:.7f}, {HOME[1]:.7f}" in result.message
    assert f"vehicle's home is {far.lat_deg:.7f}, {far.lon_deg:.7f}, 80 m away" in result.message
    assert "arm" not in ap.calls and not ap.armed and ap.setpoints == []

    result, ap, ex, rec = fly(mission, far, ignore_mismatch=True)
    assert result.ok, result.message
    assert ex.home_used is not None and ex.home_used.overridden
    assert dict(rec.events)["home"]["offset_m"] == pytest.approx(80.0, abs=0.05)
    # About the vehicle's home, 80 m south: the first waypoint is 95 m north of it.
    assert ex.planner.mission[0].north_m == pytest.approx(95.0, abs=0.01)


def test_file_home_close_to_the_vehicle_home_flies() -> None:
    mission = geodetic_mission(f"home: {_ll(0.0, 0.0)}\n")
    near = VehicleHome(*ned_to_geodetic(3.0, 4.0, *HOME))
    result, _, ex, _ = fly(mission, near)
    assert result.ok, result.message
    assert ex.home_used is not None and ex.home_used.offset_m == pytest.approx(5.0, abs=0.01)
    assert "5.0 m from the mission file's home" in ex.progress.home
