"""A mock PX4 autopilot that MAVSDK flies like PX4 SITL (see docs/mock_px4.md).

``MockAutopilot`` runs the pure state machine ``AutopilotCore`` on UDP loopback links;
the vehicle dynamics come from ``coaa_offboard.sim.vehicle``.
"""

from coaa_offboard.mock.autopilot import MockAutopilot
from coaa_offboard.mock.config import DEFAULT_HOME, LinkConfig, MockConfig
from coaa_offboard.mock.core import AutopilotCore, Outgoing, StatusText
from coaa_offboard.mock.faults import Fault, FaultKind, parse_fault
from coaa_offboard.mock.geo import GeoPoint, geodetic_to_ned, ned_to_geodetic
from coaa_offboard.mock.modes import LandedState, MavState, Px4Mode

__all__ = [
    "DEFAULT_HOME",
    "AutopilotCore",
    "Fault",
    "FaultKind",
    "GeoPoint",
    "LandedState",
    "LinkConfig",
    "MavState",
    "MockAutopilot",
    "MockConfig",
    "Outgoing",
    "Px4Mode",
    "StatusText",
    "geodetic_to_ned",
    "ned_to_geodetic",
    "parse_fault",
]
