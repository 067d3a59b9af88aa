"""The mock's geofence against PX4 SITL flying out of the same fence.

The mock (``AutopilotCore`` in virtual time) is given the fence through the mission
protocol (MISSION_COUNT / MISSION_REQUEST_INT / MISSION_ITEM_INT / MISSION_ACK, mission
type FENCE) and flown through the legs ``sitl/record/geofence_breach.py`` flew on PX4 SITL
(02e73e3b6f, SIH; tests/data/px4_traces/geofence_breach.jsonl, README there): a 30 m
inclusion square about home, 3 m/s offboard velocity setpoints out of it through three
edges. Both flights' figures come from the same functions.

The check runs every 0.2 s on both, so where the breach is flagged depends on the phase of
the check against the crossing: 0 to 0.53 m at 2.65 m/s, plus PX4's ~12 ms to the mode.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any

import pytest
from _px4_traces import (
    NAV_HOLD,
    NAV_LAND,
    NAV_OFFBOARD,
    MockFlight,
    load,
    position_setpoint,
    samples,
    steps,
    texts,
    velocity_setpoint,
)
from pymavlink.dialects.v20 import common as mavlink

from coaa_offboard.mock.config import MockConfig
from coaa_offboard.mock.geo import ned_to_geodetic
from coaa_offboard.mock.geofence import BREACH_TEXT
from coaa_offboard.mock.mission_protocol import FENCE
from coaa_offboard.mock.modes import Px4Mode

pytestmark = pytest.mark.timeout(300)

HALF_SIDE_M = 15.0
NAV_RTL = 5
CHECK_S = 0.2


@dataclass(frozen=True)
class Breach:
    """One flight out of the fence: ``t_cross`` the first sample past the edge, ``t_hold``
    the first in HOLD [s]; distances past the edge along the flight [m]."""

    t_cross: float
    t_hold: float
    at_hold_m: float
    farthest_m: float
    end_m: float
    texts: list[str]


def breach(
    records: list[dict[str, Any]], t_from: float, axis: int, sign: float, window_s: float
) -> Breach:
    """The breach of the leg flown from ``t_from`` along NED ``axis`` (``sign`` +-1)."""

    def past(r: dict[str, Any]) -> float:
        return float(sign * r["est"][axis] - HALF_SIDE_M)

    rows = samples(records, t_from, t_from + 40.0)
    cross = next(r for r in rows if past(r) > 0.0)
    hold = next(r for r in rows if r["t"] >= cross["t"] and r["nav"] != NAV_OFFBOARD)
    after = [r for r in rows if hold["t"] <= r["t"] <= hold["t"] + window_s]
    said = [t["text"] for t in texts(records) if cross["t"] - 0.5 <= t["t"] <= hold["t"] + 0.5]
    return Breach(
        t_cross=cross["t"],
        t_hold=hold["t"],
        at_hold_m=past(hold),
        farthest_m=max(past(r) for r in after),
        end_m=past(after[-1]),
        texts=said,
    )


def first_nav(records: list[dict[str, Any]], t_from: float, nav: int) -> float:
    return float(next(r["t"] for r in samples(records, t_from) if r["nav"] == nav))


# -- the mock, flown as the recording was ----------------------------------------------


def upload_square(flight: MockFlight, half_side_m: float) -> list[Any]:
    """The inclusion square through the mission protocol, as MAVSDK's geofence plugin sends
    it; the replies (the last is MISSION_ACK)."""
    home = flight.core.config.home
    corners = [(half_side_m, -half_side_m), (half_side_m, half_side_m)]
    corners += [(-half_side_m, half_side_m), (-half_side_m, -half_side_m)]
    replies = flight.h.send(mavlink.MAVLink_mission_count_message(1, 1, len(corners), FENCE))
    for seq, (n, e) in enumerate(corners):
        req = replies[-1]
        assert req.get_type() == "MISSION_REQUEST_INT" and req.seq == seq, req
        assert req.mission_type == FENCE
        p = ned_to_geodetic(home, n, e, 0.0)
        item = mavlink.MAVLink_mission_item_int_message(
            1,
            1,
            seq,
            mavlink.MAV_FRAME_GLOBAL_INT,
            mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
            0,
            0,
            float(len(corners)),
            0.0,
            0.0,
            0.0,
            round(p.lat_deg * 1e7),
            round(p.lon_deg * 1e7),
            0.0,
            FENCE,
        )
        replies = flight.h.send(item)
    return replies


def _not_offboard(f: MockFlight) -> bool:
    return f.core.mode is not Px4Mode.OFFBOARD


def _fly_out(flight: MockFlight, vn: float, ve: float) -> float:
    """Velocity setpoints until the mock leaves OFFBOARD; the time it did."""
    t0 = flight.now
    flight.stream(velocity_setpoint(vn, ve, 0.0))
    flight.step("velocity", vn=vn, ve=ve)
    assert flight.run_until(_not_offboard, 20.0)
    return t0


def _goto(flight: MockFlight, n: float, e: float, d: float) -> None:
    flight.stream(position_setpoint(n, e, d))

    def there(f: MockFlight) -> bool:
        x = f.est()
        return math.hypot(x[0] - n, x[1] - e) < 0.3 and math.hypot(x[3], x[4]) < 0.2

    assert flight.run_until(there, 40.0)


def _set_gf_action(flight: MockFlight, value: int) -> None:
    as_float = struct.unpack("<f", struct.pack("<i", value))[0]  # PX4's bytewise INT32
    flight.h.send(
        mavlink.MAVLink_param_set_message(
            1, 1, b"GF_ACTION", as_float, mavlink.MAV_PARAM_TYPE_INT32
        )
    )
    assert flight.core.params["GF_ACTION"] == value


@dataclass
class MockLegs:
    flight: MockFlight
    ack: Any
    t_leg: list[float]
    offboard_from_outside: bool
    t_offboard_outside: float
    t_stop_stream: float


def fly_mock() -> MockLegs:
    """The recorded legs on the mock (PX4's defaults: GF_ACTION 2, COM_OBL_RC_ACT 0 ->
    NAV_RCL_ACT 2, COM_FAIL_ACT_T 5)."""
    flight = MockFlight()
    ack = upload_square(flight, HALF_SIDE_M)[-1]
    flight.arm_and_takeoff(5.0)
    down = flight.est()[2]
    legs: list[float] = []
    # 1: north, HOLD, the stream kept 10 s.
    flight.start_offboard()
    legs.append(_fly_out(flight, 3.0, 0.0))
    flight.run(10.0)
    flight.stream(None)
    flight.run(1.0)
    # 2: OFFBOARD from outside, back to the centre.
    t_outside = flight.now
    flight.start_offboard()
    from_outside = flight.core.mode is Px4Mode.OFFBOARD
    _goto(flight, 0.0, 0.0, down)
    # 3: east, HOLD, the stream ends with MAVSDK's re-send: 0.8 s after the HOLD on PX4
    # (its offboard loss came 1.85 s after the HOLD, COM_OF_LOSS_T 1 s + 0.04 s later).
    legs.append(_fly_out(flight, 0.0, 3.0))
    flight.run(0.8)
    flight.stream(None)
    t_stop = flight.now
    flight.run(11.0)
    flight.start_offboard()
    _goto(flight, 0.0, 0.0, down)
    # 4: GF_ACTION 5, south, the stream kept 30 s.
    _set_gf_action(flight, 5)
    flight.run(1.0)
    legs.append(_fly_out(flight, -3.0, 0.0))
    flight.run(30.0)
    flight.stream(None)
    flight.run(2.0)
    return MockLegs(flight, ack, legs, from_outside, t_outside, t_stop)


@pytest.fixture(scope="module")
def mock() -> MockLegs:
    return fly_mock()


@pytest.fixture(scope="module")
def px4() -> list[dict[str, Any]]:
    return load("geofence_breach")


def _px4_legs(records: list[dict[str, Any]]) -> list[float]:
    return [s["t"] for s in steps(records, "velocity")]


LEGS = [(0, 0, 1.0, 10.0), (1, 1, 1.0, 1.7), (2, 0, -1.0, 4.9)]
"""(leg, axis, sign, window after HOLD [s]) of the three flights out of the fence."""


# -- tests -----------------------------------------------------------------------------


def test_fence_upload_is_acknowledged_and_stored(mock: MockLegs) -> None:
    assert mock.ack.get_type() == "MISSION_ACK"
    assert mock.ack.type == mavlink.MAV_MISSION_ACCEPTED and mock.ack.mission_type == FENCE
    assert len(mock.flight.core.missions.items[FENCE]) == 4


@pytest.mark.parametrize(("leg", "axis", "sign", "window_s"), LEGS)
def test_breach_is_flagged_and_held_within_one_check_as_px4(
    mock: MockLegs, px4: list[dict[str, Any]], leg: int, axis: int, sign: float, window_s: float
) -> None:
    """PX4: HOLD 0.38-0.69 m past the edge at 2.65 m/s (the breach flagged 0.27-0.55 m past
    it, the mode 12 ms later), farthest 3.0-4.0 m past, with "Geofence: approaching or
    outside geofence" and "Failsafe activated" (GF_ACTION 2) or "... entering Hold for 5
    seconds" (GF_ACTION 5)."""
    p = breach(px4, _px4_legs(px4)[leg], axis, sign, window_s)
    m = breach(mock.flight.records, mock.t_leg[leg], axis, sign, window_s)
    speed_m_s = 2.7
    for b in (p, m):
        assert 0.0 <= b.t_hold - b.t_cross <= CHECK_S + 0.1
        assert -0.05 <= b.at_hold_m <= speed_m_s * (CHECK_S + 0.1)
    assert m.farthest_m == pytest.approx(p.farthest_m, abs=0.8)
    assert m.texts[:2] == p.texts[:2]
    assert m.texts[0] == BREACH_TEXT


def test_hold_flies_back_to_the_breach_point_as_px4(
    mock: MockLegs, px4: list[dict[str, Any]]
) -> None:
    """PX4, GF_ACTION 2: the navigator holds where it flagged the breach, so the vehicle
    brakes 3.3 m past the edge and flies back to 0.8 m past it within 10 s (an ordinary
    HOLD stays at its stop point, as leg 4's does)."""
    p = breach(px4, _px4_legs(px4)[0], 0, 1.0, 10.0)
    m = breach(mock.flight.records, mock.t_leg[0], 0, 1.0, 10.0)
    assert p.farthest_m - p.end_m > 2.0
    assert m.farthest_m - m.end_m > 2.0
    assert m.end_m == pytest.approx(p.end_m, abs=0.6)
    land = breach(mock.flight.records, mock.t_leg[2], 0, -1.0, 4.9)
    assert land.farthest_m - land.end_m < 0.5


def test_offboard_again_from_outside_is_accepted_and_not_breached_again(
    mock: MockLegs, px4: list[dict[str, Any]]
) -> None:
    """PX4 accepted OFFBOARD 17 m north (outside) and flew back in: no new failsafe while
    outside (the failsafe ended with the mode change, the flag stays up until inside)."""
    assert mock.offboard_from_outside
    for records, t_leg1, t_leg2 in (
        (px4, steps(px4, "offboard_start")[1]["t"], _px4_legs(px4)[1]),
        (mock.flight.records, mock.t_offboard_outside, mock.t_leg[1]),
    ):
        t_leg1 += 0.1  # the mode switch
        rows = samples(records, t_leg1, t_leg2)
        assert rows[0]["est"][0] > HALF_SIDE_M  # started outside
        assert {r["nav"] for r in rows} <= {NAV_OFFBOARD}
        said = [t["text"] for t in texts(records) if t_leg1 <= t["t"] <= t_leg2]
        assert "Failsafe activated" not in said


def test_no_stream_after_the_geofence_hold_ends_in_the_offboard_loss_action(
    mock: MockLegs, px4: list[dict[str, Any]]
) -> None:
    """PX4 (COM_OBL_RC_ACT 0, no RC -> NAV_RCL_ACT 2): the geofence HOLD keeps OFFBOARD as
    the user's mode, so the stream's end is an offboard loss: RTL 1.85 s after the HOLD
    (the stream ended ~0.8 s after it), climbing to the return altitude."""
    p = breach(px4, _px4_legs(px4)[1], 1, 1.0, 1.7)
    p_rtl = first_nav(px4, p.t_hold, NAV_RTL)
    m = breach(mock.flight.records, mock.t_leg[1], 1, 1.0, 1.7)
    m_rtl = first_nav(mock.flight.records, m.t_hold, NAV_RTL)
    assert p_rtl - p.t_hold == pytest.approx(1.85, abs=0.1)
    # The mock: COM_OF_LOSS_T + 0.04 s after its last setpoint, as its offboard loss.
    assert m_rtl - mock.t_stop_stream == pytest.approx(1.05, abs=0.06)
    assert m_rtl - m.t_hold == pytest.approx(p_rtl - p.t_hold, abs=0.2)
    for records, t in ((px4, p_rtl), (mock.flight.records, m_rtl)):
        rows = samples(records, t, t + 10.0)
        assert rows[0]["est"][2] - rows[-1]["est"][2] > 15.0  # climbing to RTL_RETURN_ALT


def test_gf_action_land_holds_com_fail_act_t_then_lands_and_returns_to_offboard(
    mock: MockLegs, px4: list[dict[str, Any]]
) -> None:
    """PX4, GF_ACTION 5: "Failsafe activated: entering Hold for 5 seconds", HOLD, LAND
    5.00 s later with "Failsafe activated"; disarmed by landing, back in OFFBOARD."""
    out = []
    for records, t_leg in ((px4, _px4_legs(px4)[2]), (mock.flight.records, mock.t_leg[2])):
        b = breach(records, t_leg, 0, -1.0, 4.9)
        assert first_nav(records, b.t_hold, NAV_HOLD) == b.t_hold
        t_land = first_nav(records, b.t_hold, NAV_LAND)
        said = [t["text"] for t in texts(records) if b.t_hold - 0.5 <= t["t"] <= t_land + 0.5]
        disarm = next(r for r in samples(records, t_land) if r["arm"] == 1)
        out.append((t_land - b.t_hold, said, disarm["nav"]))
    (p_delay, p_said, p_nav), (m_delay, m_said, m_nav) = out
    assert p_delay == pytest.approx(5.0, abs=0.1)
    assert m_delay == pytest.approx(p_delay, abs=0.1)
    assert (
        m_said
        == p_said
        == [
            BREACH_TEXT,
            "Failsafe activated: entering Hold for 5 seconds",
            "Failsafe activated",
        ]
    )
    assert m_nav == p_nav == NAV_OFFBOARD


def test_with_the_recommended_failsafes_the_geofence_hold_outlasts_the_app() -> None:
    """PX4 with the app's failsafe set (COM_OBL_RC_ACT 5 Hold, geofence_recommended.jsonl):
    HOLD at the breach, the stream gone 1.19 s later (as if the app died), and PX4 stays in
    HOLD with no new failsafe, back at the breach point (0.3-0.5 m past the edge) 15 s on."""
    records = load("geofence_recommended")
    (t_leg,) = [s["t"] for s in steps(records, "velocity")]
    p = breach(records, t_leg, 0, 1.0, 14.5)

    config = MockConfig(
        ready_after_s=2.0,
        onboard=None,
        gcs=None,
        params={"COM_OBL_RC_ACT": 5, "NAV_RCL_ACT": 1, "NAV_DLL_ACT": 3},
    )
    flight = MockFlight(config)
    upload_square(flight, HALF_SIDE_M)
    flight.arm_and_takeoff(5.0)
    flight.start_offboard()
    t_mock = _fly_out(flight, 3.0, 0.0)
    flight.run(0.15)  # PX4's loss came 1.19 s after the HOLD: MAVSDK stopped ~0.15 s after it
    flight.stream(None)
    flight.run(15.0)
    m = breach(flight.records, t_mock, 0, 1.0, 14.5)

    for b, recs in ((p, records), (m, flight.records)):
        rows = samples(recs, b.t_hold, b.t_hold + 14.5)
        assert {r["nav"] for r in rows} == {NAV_HOLD}
        said = [t["text"] for t in texts(recs) if b.t_hold - 0.5 <= t["t"] <= b.t_hold + 14.5]
        assert said.count("Failsafe activated") == 1
        assert b.farthest_m - b.end_m > 2.0  # flew back towards the breach point
    assert m.end_m == pytest.approx(p.end_m, abs=0.6)
    assert m.farthest_m == pytest.approx(p.farthest_m, abs=0.8)
