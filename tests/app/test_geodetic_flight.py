"""A geodetic mission without home, flown through real MAVSDK against the mock PX4: the
waypoints are converted about the home the mock reports (HOME_POSITION)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from simflight import fly_sim, open_world

from coaa_offboard.mission import parse_mission_yaml
from coaa_offboard.mission.geo import ned_to_geodetic
from coaa_offboard.mission.schema import PX4_SITL_HOME, Mission

SITL = PX4_SITL_HOME[:2]
"""The mock's home (no sim section: PX4 SITL's default)."""


def _ll(north_m: float, east_m: float) -> str:
    lat, lon = ned_to_geodetic(north_m, east_m, *SITL)
    return f"{{lat_deg: {lat:.9f}, lon_deg: {lon:.9f}}}"


def geodetic_mission(extra: str = "") -> Mission:
    return parse_mission_yaml(
        "version: 1\nname: geo_flight\nframe: geodetic\naltitude_m: 2.5\n"
        "cruise_speed_m_s: 3.0\nv_max_m_s: 4.0\nend_action: land\n"
        f"waypoints:\n  - {_ll(12.0, 2.0)}\n  - {_ll(20.0, 0.0)}\n" + extra,
        "geo.yaml",
    )


def _events(log_dir: Path, name: str) -> list[dict[str, object]]:
    out = []
    for line in (log_dir / "flight.jsonl").read_text().splitlines():
        rec = json.loads(line)
        if rec.get("type") == "event" and rec.get("name") == name:
            out.append(rec)
    return out


def test_mission_without_home_flies_about_the_mock_home(tmp_path: Path) -> None:
    out, truth, stack, ex = fly_sim(geodetic_mission(), tmp_path, world=open_world(40.0, 20.0))
    assert out.result.ok, out.result.message
    assert (out.result.waypoints_reached, out.result.waypoints_total) == (2, 2)
    # The home came from the mock over MAVLink, and the route is at the lat/lon given.
    assert stack.mock is not None and stack.mock.home is not None
    assert ex.home_used is not None
    used = ex.home_used.home  # HOME_POSITION carries 1e-7 degrees
    assert np.allclose(
        (used.lat_deg, used.lon_deg),
        (stack.mock.home.lat_deg, stack.mock.home.lon_deg),
        atol=1.5e-7,
    )
    # Home's local position is the estimate where the home was set: off the local origin by
    # the estimate's error (the mock carries PX4 SITL's; EKF2's origin sat 0.15-0.31 m off).
    assert np.hypot(used.north_m, used.east_m) < 1.0
    end = np.asarray(truth.p[-1])
    assert np.hypot(end[0] - 20.0, end[1]) < 1.5
    (event,) = _events(tmp_path, "home")
    assert event["source"] == "vehicle" and event["file_home"] is None
    assert out.summary["home"]["text"].startswith("home 47.39774")


def test_mission_planned_for_another_field_is_refused_before_arming(tmp_path: Path) -> None:
    far = ned_to_geodetic(0.0, 300.0, *SITL)  # the mission's home, 300 m east of the mock's
    mission = geodetic_mission(
        f"home: {{lat_deg: {far[0]:.9f}, lon_deg: {far[1]:.9f}}}\n"
        "sim:\n  world: {type: factory_floor}\n"  # (replaced by fly_sim's open world)
        f"  home: {{lat_deg: {SITL[0]}, lon_deg: {SITL[1]}, alt_m: 488.0}}\n"
    )
    out, truth, stack, ex = fly_sim(mission, tmp_path, world=open_world(40.0, 20.0))
    assert out.result.exit_reason == "home_mismatch" and out.exit_code == 1
    assert "300 m away" in out.result.message and "--ignore-home-mismatch" in out.result.message
    assert stack.mock is not None and not stack.mock.armed
    assert max(-p[2] for p in truth.p) < 0.05  # never left the ground
    assert ex.home_used is None
