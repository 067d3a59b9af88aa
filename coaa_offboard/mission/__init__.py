"""Mission files: the format (schema), loading YAML and QGroundControl .plan, conversions.

See docs/missions.md.
"""

from coaa_offboard.mission.convert_cli import convert_main
from coaa_offboard.mission.geo import geodetic_to_ned, ned_to_geodetic
from coaa_offboard.mission.loader import load_mission, mission_to_yaml, parse_mission_yaml
from coaa_offboard.mission.qgc_plan import parse_plan
from coaa_offboard.mission.schema import (
    Failsafe,
    GeoPoint,
    Mission,
    PlannerParams,
    ResolvedWaypoint,
    SensorParams,
    SimSpec,
)

__all__ = [
    "Failsafe",
    "GeoPoint",
    "Mission",
    "PlannerParams",
    "ResolvedWaypoint",
    "SensorParams",
    "SimSpec",
    "convert_main",
    "geodetic_to_ned",
    "load_mission",
    "mission_to_yaml",
    "ned_to_geodetic",
    "parse_mission_yaml",
    "parse_plan",
]
