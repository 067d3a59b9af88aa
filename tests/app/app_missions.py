"""Shared helpers of the app tests."""

from __future__ import annotations

import textwrap

from coaa_offboard.mission import parse_mission_yaml
from coaa_offboard.mission.schema import Mission


def mission_yaml(
    waypoints: str = "  - {north_m: 20.0, east_m: 0.0}",
    *,
    altitude_m: float = 2.5,
    cruise: float = 3.0,
    v_max: float = 4.0,
    end_action: str = "land",
    extra: str = "",
) -> str:
    return (
        textwrap.dedent(
            f"""\
        version: 1
        name: test_flight
        frame: local_ned
        altitude_m: {altitude_m}
        cruise_speed_m_s: {cruise}
        v_max_m_s: {v_max}
        acceptance_radius_m: 1.0
        end_action: {end_action}
        waypoints:
        """
        )
        + waypoints
        + "\n"
        + textwrap.dedent(extra)
    )


def make_mission(**kwargs: object) -> Mission:
    return parse_mission_yaml(mission_yaml(**kwargs), "test.yaml")  # type: ignore[arg-type]
