"""The mock's geofence: PX4's shape test on stored fence items, and each GF_ACTION (the
figures flown on PX4 SITL are in test_mock_geofence_px4.py)."""

from __future__ import annotations

import struct

import pytest
from _px4_traces import MockFlight, velocity_setpoint
from pymavlink.dialects.v20 import common as mavlink

from coaa_offboard.mock.geo import GeoPoint, ned_to_geodetic
from coaa_offboard.mock.geofence import BREACH_TEXT, check_position, fence_shapes, inside_fence
from coaa_offboard.mock.mission_protocol import FENCE, StoredItem
from coaa_offboard.mock.modes import Px4Mode

pytestmark = pytest.mark.timeout(120)

ORIGIN = GeoPoint(47.3977428, 8.5455967, 488.0)
C = mavlink


def _item(cmd: int, n: float, e: float, p1: float) -> StoredItem:
    p = ned_to_geodetic(ORIGIN, n, e, 0.0)
    return StoredItem(cmd, True, False, (p1, 0.0, 0.0, 0.0), p.lat_deg, p.lon_deg, 0.0, 0)


def _square(cmd: int, half: float, n0: float = 0.0, e0: float = 0.0) -> list[StoredItem]:
    corners = [(half, -half), (half, half), (-half, half), (-half, -half)]
    return [_item(cmd, n0 + n, e0 + e, 4.0) for n, e in corners]


def _at(n: float, e: float) -> tuple[float, float]:
    p = ned_to_geodetic(ORIGIN, n, e, 0.0)
    return p.lat_deg, p.lon_deg


def test_every_shape_must_pass_as_in_px4() -> None:
    """Inside every inclusion (polygon and circle) and outside every exclusion."""
    items = (
        _square(C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 20.0)
        + _square(C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, 2.0, 10.0, 10.0)
        + [_item(C.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 0.0, 0.0, 18.0)]
        + [_item(C.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, -10.0, -10.0, 3.0)]
    )
    shapes = fence_shapes(items)
    assert [(s.inclusion, s.circle) for s in shapes] == [
        (True, False),
        (False, False),
        (True, True),
        (False, True),
    ]
    assert inside_fence(shapes, *_at(0.0, 0.0))
    assert not inside_fence(shapes, *_at(10.0, 10.0))  # in the exclusion square
    assert not inside_fence(shapes, *_at(-10.0, -11.0))  # in the exclusion circle
    assert not inside_fence(shapes, *_at(0.0, 19.0))  # in the square, out of the circle
    assert not inside_fence(shapes, *_at(21.0, 0.0))
    assert inside_fence([], *_at(1000.0, 0.0))  # no fence: everywhere


def test_max_distance_and_altitude_from_home() -> None:
    far = ned_to_geodetic(ORIGIN, 30.0, 40.0, -5.0)
    b = check_position([], far, ORIGIN, 49.0, 0.0)
    assert b.max_distance and not b.custom_fence and not b.max_altitude
    assert not check_position([], far, ORIGIN, 51.0, 0.0).any
    assert check_position([], far, ORIGIN, 0.0, 4.0).max_altitude
    assert b.texts() == ["Geofence: exceeding maximum distance to Home"]


def _set_int(flight: MockFlight, name: str, value: int) -> None:
    as_float = struct.unpack("<f", struct.pack("<i", value))[0]
    flight.h.send(
        C.MAVLink_param_set_message(1, 1, name.encode(), as_float, C.MAV_PARAM_TYPE_INT32)
    )
    assert flight.core.params[name] == value


def _fly_out(gf_action: int) -> MockFlight:
    """A 10 m inclusion square stored, take-off, north at 3 m/s until 8 m past the edge or
    the mode changes."""
    flight = MockFlight()
    flight.core.missions.items[FENCE] = _square(C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 5.0)
    flight.core.missions.crc[FENCE] = 1
    _set_int(flight, "GF_ACTION", gf_action)
    flight.arm_and_takeoff(3.0)
    flight.start_offboard()
    flight.stream(velocity_setpoint(3.0, 0.0, 0.0))
    flight.run_until(lambda f: f.core.mode is not Px4Mode.OFFBOARD or f.est()[0] > 13.0, 10.0)
    return flight


def _texts(flight: MockFlight) -> list[str]:
    return [t.text for t in flight.core.statustexts]


def test_gf_action_none_does_not_check() -> None:
    flight = _fly_out(0)
    assert flight.core.mode is Px4Mode.OFFBOARD and flight.est()[0] > 13.0
    assert not flight.core.geofence_breached() and BREACH_TEXT not in _texts(flight)


def test_gf_action_warning_only_says_so() -> None:
    flight = _fly_out(1)
    assert flight.core.mode is Px4Mode.OFFBOARD and flight.core.geofence_breached()
    assert _texts(flight).count(BREACH_TEXT) == 1 and "Failsafe activated" not in _texts(flight)


def test_gf_action_return_holds_then_returns() -> None:
    flight = _fly_out(3)
    assert flight.core.mode is Px4Mode.HOLD
    t_hold = flight.now
    assert flight.run_until(lambda f: f.core.mode is Px4Mode.RTL, 6.0)
    assert flight.now - t_hold == pytest.approx(5.0, abs=0.15)
    assert "Failsafe activated: entering Hold for 5 seconds" in _texts(flight)


def test_gf_action_terminate_stops_the_motors() -> None:
    flight = _fly_out(4)
    assert not flight.core.armed
    said = _texts(flight)
    i = said.index(BREACH_TEXT)
    assert said[i : i + 2] == [BREACH_TEXT, "Failsafe activated"]


def test_a_user_mode_change_ends_the_failsafe_and_outside_it_does_not_trigger_again() -> None:
    """GF_ACTION 5: HOLD for COM_FAIL_ACT_T, then LAND - unless the user picks a mode; the
    vehicle is still outside and nothing triggers until it has been inside again."""
    flight = _fly_out(5)
    assert flight.core.mode is Px4Mode.HOLD
    flight.run(1.0)
    flight.command(176, 129.0, 4.0, 3.0)  # DO_SET_MODE HOLD by the user
    flight.run(8.0)
    assert flight.core.mode is Px4Mode.HOLD and flight.core.armed
    assert flight.core.geofence_breached()
    assert _texts(flight).count(BREACH_TEXT) == 1


def test_arming_is_refused_outside_the_fence() -> None:
    flight = MockFlight()
    far = _square(C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 5.0, 100.0, 0.0)
    flight.core.missions.items[FENCE] = far
    flight.core.missions.crc[FENCE] = 2
    flight.run(0.5)
    flight.command(400, 1.0)
    assert not flight.core.armed
    assert "Arming denied: Resolve system health failures first" in _texts(flight)
