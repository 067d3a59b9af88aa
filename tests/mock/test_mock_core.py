"""AutopilotCore in virtual time: commands, offboard rules, failsafes, faults, streams."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from _mock_support import Harness, command, velocity_setpoint
from pymavlink.dialects.v20 import common as mavlink

from coaa_offboard.mock.config import MockConfig
from coaa_offboard.mock.core import AutopilotCore
from coaa_offboard.mock.modes import LandedState, Px4Mode

NAN = float("nan")
OFFBOARD = (129.0, 6.0, 0.0)
HOLD = (129.0, 4.0, 3.0)


def make(**overrides: Any) -> Harness:
    config = MockConfig(ready_after_s=1.0, onboard=None, gcs=None, **overrides)
    h = Harness(AutopilotCore(config, t0_s=0.0))
    h.run_until(1.2)
    return h


def acks(replies: list[Any]) -> list[tuple[int, int]]:
    return [(m.command, m.result) for m in replies if m.get_type() == "COMMAND_ACK"]


def texts(replies: list[Any]) -> list[str]:
    """STATUSTEXTs with their chunks joined and PX4's trailing tab removed."""
    out: list[str] = []
    for m in replies:
        if m.get_type() != "STATUSTEXT":
            continue
        if m.chunk_seq > 0:
            out[-1] += m.text
        else:
            out.append(m.text)
    return [t.rstrip("\t") for t in out]


def mode(h: Harness) -> Px4Mode:
    """The current mode (a call, so that mypy does not narrow it across commands)."""
    return h.core.mode


def airborne(h: Harness) -> None:
    assert acks(h.send(command(400, 1.0))) == [(400, 0)]
    assert acks(h.send(command(22))) == [(22, 0)]
    assert h.run_until_true(lambda c: c.mode is Px4Mode.HOLD and c.in_air, 20.0)
    h.run_until(h.now + 1.0)


def stream_setpoints(h: Harness, duration_s: float, vn: float, ve: float, vd: float) -> None:
    """Send a velocity setpoint every 50 ms, as MAVSDK's re-send does."""
    end = h.now + duration_s
    while h.now < end:
        h.send(velocity_setpoint(vn, ve, vd))
        h.run_until(h.now + 0.05)


def test_takeoff_climbs_to_mis_takeoff_alt_then_holds() -> None:
    h = make()
    airborne(h)
    h.run_until(h.now + 5.0)
    assert -h.core.state.position_ned_m[2] == pytest.approx(2.5, abs=0.2)
    assert h.core.landed_state is LandedState.IN_AIR
    assert h.core.system_status == 4


def test_param_set_changes_takeoff_altitude() -> None:
    h = make()
    reply = h.send(
        mavlink.MAVLink_param_set_message(
            1, 1, b"MIS_TAKEOFF_ALT", 6.0, mavlink.MAV_PARAM_TYPE_REAL32
        )
    )
    # PX4 answers on the setter's link, then announces the change on every link (both
    # recorded traces show the setter receiving PARAM_VALUE twice).
    assert [(m.param_id, m.param_value) for m in reply] == [("MIS_TAKEOFF_ALT", 6.0)] * 2
    airborne(h)
    h.run_until(h.now + 5.0)
    assert -h.core.state.position_ned_m[2] == pytest.approx(6.0, abs=0.3)


def test_int_params_are_bytewise_both_ways() -> None:
    h = make()
    (value,) = h.send(mavlink.MAVLink_param_request_read_message(1, 1, b"NAV_RCL_ACT", -1))
    assert value.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert value.param_value == pytest.approx(2.802596928649634e-45, rel=1e-6)
    wire_3 = float(np.frombuffer(np.int32(3).tobytes(), dtype=np.float32)[0])
    h.send(mavlink.MAVLink_param_set_message(1, 1, b"NAV_RCL_ACT", wire_3, 6))
    assert h.core.params["NAV_RCL_ACT"] == 3.0


def test_param_list_sends_every_parameter_with_indices() -> None:
    h = make()
    values = h.send(mavlink.MAVLink_param_request_list_message(1, 1))
    assert len(values) == len(h.core.params) >= 40
    assert sorted(m.param_index for m in values) == list(range(len(values)))
    assert all(m.param_count == len(values) for m in values)
    names = {m.param_id for m in values}
    required = {"MIS_TAKEOFF_ALT", "COM_OF_LOSS_T", "COM_DISARM_LAND", "COM_DISARM_PRFLT"}
    assert required | {"RTL_RETURN_ALT", "MPC_XY_VEL_MAX"} <= names


def test_offboard_refused_when_armed_without_setpoints() -> None:
    h = make()
    h.send(command(400, 1.0))
    reply = h.send(command(176, *OFFBOARD))
    assert acks(reply) == [(176, 0), (176, 1)]
    assert texts(reply) == ["Switching to Offboard is currently not available"]
    assert mode(h) is Px4Mode.HOLD


def test_offboard_accepted_after_one_setpoint_and_flies_velocity() -> None:
    h = make()
    airborne(h)
    h.send(velocity_setpoint(3.0, 0.0, 0.0))
    assert acks(h.send(command(176, *OFFBOARD))) == [(176, 0), (176, 0)]
    assert mode(h) is Px4Mode.OFFBOARD
    stream_setpoints(h, 8.0, 3.0, 0.0, 0.0)
    v = h.core.state.velocity_ned_m_s
    assert v[0] == pytest.approx(3.0, abs=0.4) and abs(v[1]) < 0.05
    assert h.core.state.position_ned_m[0] > 12.0


def test_position_setpoint_holds_target() -> None:
    h = make()
    airborne(h)
    msg = mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, 1, 3576, 10.0, -5.0, -4.0, NAN, NAN, NAN, NAN, NAN, NAN, NAN, NAN
    )
    h.send(msg)
    h.send(command(176, *OFFBOARD))
    for _ in range(300):
        h.send(msg)
        h.run_until(h.now + 0.05)
    assert h.core.state.position_ned_m == pytest.approx([10.0, -5.0, -4.0], abs=0.7)
    echo = h.of_type("POSITION_TARGET_LOCAL_NED")[-1][1]
    assert (echo.x, echo.y, echo.z) == (10.0, -5.0, -4.0)
    assert echo.type_mask & 0b111 == 0 and echo.type_mask & 0b111000 == 0b111000


def test_disarmed_offboard_accepted_then_arming_refused() -> None:
    h = make()
    assert acks(h.send(command(176, 1.0, 6.0, 0.0))) == [(176, 0), (176, 0)]
    h.run_until(h.now + 1.1)
    assert mode(h) is Px4Mode.OFFBOARD and h.core.system_status == 0
    hb = h.of_type("HEARTBEAT")[-1][1]
    assert (hb.base_mode, hb.custom_mode) == (0x11, 393216)
    reply = h.send(command(400, 1.0))
    assert acks(reply) == [(400, 1)]
    assert texts(reply) == ["Arming denied: Resolve system health failures first"]
    stream_setpoints(h, 0.5, 0.0, 0.0, 0.0)
    assert h.core.system_status == 3
    assert acks(h.send(command(400, 1.0))) == [(400, 0)]


def test_offboard_loss_failsafe_returns_home_and_lands() -> None:
    h = make()
    airborne(h)
    h.send(velocity_setpoint(5.0, 0.0, 0.0))
    h.send(command(176, *OFFBOARD))
    stream_setpoints(h, 6.0, 5.0, 0.0, 0.0)
    last_sp = h.now - 0.05
    start = len(h.sent)
    assert h.run_until_true(lambda c: c.mode is Px4Mode.RTL, 2.0)
    t_fail, msg = next((t, m) for t, m in h.sent[start:] if m.get_type() == "STATUSTEXT")
    assert msg.text == "Failsafe activated\t" and msg.severity == 2
    assert t_fail - last_sp == pytest.approx(1.04, abs=0.02)
    assert h.core.failsafe_active and h.core.system_status == 5
    far_north = h.core.state.position_ned_m[0]
    assert far_north > 15.0
    assert h.run_until_true(lambda c: -c.state.position_ned_m[2] > 29.0, 20.0)
    assert h.run_until_true(lambda c: c.landed_state is LandedState.LANDING, 30.0)
    assert np.hypot(*h.core.state.position_ned_m[:2]) < 2.5
    assert h.run_until_true(lambda c: not c.armed, 60.0)
    assert np.hypot(*h.core.state.position_ned_m[:2]) < 2.5
    # The failsafe never changed the commander's user intention (OFFBOARD): PX4 returns
    # to it at disarm, where the pre-arm check fails without setpoints (MAV_STATE 0).
    assert mode(h) is Px4Mode.OFFBOARD and h.core.system_status == 0


def test_offboard_stop_after_failsafe_switches_rtl_to_hold() -> None:
    h = make()
    airborne(h)
    h.send(velocity_setpoint(0.0, 0.0, 0.0))
    h.send(command(176, *OFFBOARD))
    h.run_until(h.now + 1.5)
    assert mode(h) is Px4Mode.RTL
    assert acks(h.send(command(176, *HOLD))) == [(176, 0), (176, 0)]
    assert mode(h) is Px4Mode.HOLD and h.core.system_status == 4


def test_auto_disarm_10_s_after_arming_without_takeoff() -> None:
    h = make()
    h.send(command(400, 1.0))
    armed_at = h.now
    assert h.run_until_true(lambda c: not c.armed, 12.0)
    assert h.now - armed_at == pytest.approx(10.0, abs=0.05)
    assert h.core.statustexts[-1].text == "Disarmed by auto preflight disarming"


def test_auto_disarm_2_s_after_landing() -> None:
    h = make()
    airborne(h)
    assert acks(h.send(command(21))) == [(21, 0)]
    assert h.core.landed_state is LandedState.LANDING
    assert h.run_until_true(lambda c: not c.in_air, 30.0)
    landed_at = h.now
    assert h.run_until_true(lambda c: not c.armed, 5.0)
    assert h.now - landed_at == pytest.approx(2.0, abs=0.05)
    assert [s.text for s in h.core.statustexts[-2:]] == ["Landing detected", "Disarmed by landing"]


def test_disarm_in_air_is_refused() -> None:
    h = make()
    airborne(h)
    assert acks(h.send(command(400, 0.0))) == [(400, 1)]
    assert h.core.armed


def test_unknown_command_is_unsupported_and_command_int_works() -> None:
    h = make()
    assert acks(h.send(command(31010, 0.0))) == [(31010, 3)]
    cmd_int = mavlink.MAVLink_command_int_message(1, 1, 0, 176, 0, 0, 1.0, 4.0, 6.0, 0.0, 0, 0, 0.0)
    assert acks(h.send(cmd_int)) == [(176, 0), (176, 0)]
    assert mode(h) is Px4Mode.LAND


def test_commands_for_other_systems_are_ignored() -> None:
    h = make()
    other = mavlink.MAVLink_command_long_message(7, 1, 400, 0, 1.0, *([NAN] * 6))
    assert h.send(other) == []
    assert not h.core.armed


def test_request_message_and_message_interval() -> None:
    h = make()
    # PX4 sends the requested message before its ACK, and DENIED for an unknown one
    # (tests/data/px4_traces/gcs_protocol.jsonl; test_mock_gcs_protocol.py replays it).
    reply = h.send(command(512, 242.0))
    assert [m.get_type() for m in reply] == ["HOME_POSITION", "COMMAND_ACK"]
    reply = h.send(command(512, 148.0))
    assert [m.get_type() for m in reply] == ["AUTOPILOT_VERSION", "COMMAND_ACK"]
    assert acks(h.send(command(512, 9999.0))) == [(512, 2)]
    assert acks(h.send(command(511, 245.0, 1_000_000.0))) == [(511, 0)]
    start = h.now
    h.run_until(start + 4.0)
    assert len(h.of_type("EXTENDED_SYS_STATE", since_s=start + 0.01)) == 4
    assert len(h.of_type("SYS_STATUS", since_s=start + 0.01)) == 20


def test_ping_requests_are_answered() -> None:
    h = make()
    (reply,) = h.send(mavlink.MAVLink_ping_message(123456, 42, 0, 0))
    assert (reply.time_usec, reply.seq, reply.target_system, reply.target_component) == (
        123456,
        42,
        245,
        190,
    )


def test_telemetry_streams_and_contents() -> None:
    h = make(initial_yaw_deg=90.0)
    start = h.now
    h.run_until(start + 2.0)
    rates = {
        name: len(h.of_type(name, since_s=start + 1e-6)) / 2.0
        for name in ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "ATTITUDE", "HEARTBEAT")
    }
    assert rates == {
        "GLOBAL_POSITION_INT": 50.0,
        "LOCAL_POSITION_NED": 30.0,
        "ATTITUDE": 50.0,
        "HEARTBEAT": 1.0,
    }
    gpi = h.of_type("GLOBAL_POSITION_INT")[-1][1]
    assert (gpi.lat, gpi.lon, gpi.alt, gpi.relative_alt, gpi.hdg) == (
        473977428,
        85455967,
        488000,
        0,
        9000,
    )
    battery = h.of_type("BATTERY_STATUS")[-1][1]
    assert battery.battery_remaining == 100 and battery.voltages[0] == 16200


def wake_on_stream_ticks(core: AutopilotCore, duration_s: float) -> list[tuple[float, Any]]:
    """Step the core only when ``next_stream_s`` says, as the mock's thread does with no
    datagram coming; returns (time, message) of what it sent."""
    sent: list[tuple[float, Any]] = []
    end = core.t_s + duration_s
    while (t := core.next_stream_s()) <= end:
        assert t >= core.t_s - 1e-12  # never a wake-up in the past
        core.step(t)
        sent += [(t, out.msg) for out in core.pop_outgoing()]
    return sent


@pytest.mark.parametrize(("attitude_hz", "tick_s"), [(50.0, 0.02), (100.0, 0.01), (10.0, 0.02)])
def test_streams_leave_on_ticks_and_keep_their_rates(attitude_hz: float, tick_s: float) -> None:
    """Like PX4's MAVLink main loop, the streams go out on shared ticks (the fastest stream's
    period, at most 20 ms, counted from boot): never before they are due, at most a tick
    late, and each at its own average rate."""
    config = MockConfig(
        ready_after_s=1.0,
        onboard=None,
        gcs=None,
        stream_rates_hz={**MockConfig().stream_rates_hz, "ATTITUDE": attitude_hz},
    )
    core = AutopilotCore(config, t0_s=100.0)
    assert core.stream_tick_s() == pytest.approx(tick_s)
    wake_on_stream_ticks(core, 1.5)
    start = core.t_s
    sent = wake_on_stream_ticks(core, 4.0)
    wakes = sorted({t for t, _ in sent})
    assert len(wakes) == pytest.approx(4.0 / tick_s, abs=1)
    ticks = [(t - 100.0) / tick_s for t in wakes]
    assert max(abs(k - round(k)) for k in ticks) < 1e-6
    counts = {
        name: sum(1 for _, m in sent if m.get_type() == name)
        for name in ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "ATTITUDE", "SYS_STATUS")
    }
    assert counts == pytest.approx(
        {
            "GLOBAL_POSITION_INT": 200,
            "LOCAL_POSITION_NED": 120,
            "ATTITUDE": 4 * attitude_hz,
            "SYS_STATUS": 20,
        },
        abs=1,
    )
    lpn = [t for t, m in sent if m.get_type() == "LOCAL_POSITION_NED"]
    gaps = np.diff(lpn)
    assert gaps.min() >= tick_s - 1e-9 and gaps.max() <= 1 / 30 + tick_s + 1e-9
    assert lpn[0] >= start


def test_attitude_follows_acceleration() -> None:
    h = make()
    airborne(h)
    h.send(velocity_setpoint(5.0, 0.0, 0.0))
    h.send(command(176, *OFFBOARD))
    stream_setpoints(h, 0.6, 5.0, 0.0, 0.0)
    att = h.of_type("ATTITUDE")[-1][1]
    assert att.pitch < -math.radians(10)  # nose down to accelerate north
    assert abs(att.roll) < math.radians(1)
    stream_setpoints(h, 0.6, 5.0, 5.0, 0.0)
    assert h.of_type("ATTITUDE")[-1][1].roll > math.radians(10)  # right wing down: east


def test_fault_arming_denied() -> None:
    h = make()
    h.core.arming_denied = True
    reply = h.send(command(400, 1.0))
    assert acks(reply) == [(400, 1)]
    assert texts(reply) == ["Arming denied: Resolve system health failures first"]
    assert not h.core.armed
    h.core.arming_denied = False
    assert acks(h.send(command(400, 1.0))) == [(400, 0)]


def test_fault_offboard_rejected_acks_accepted_then_rejected() -> None:
    h = make()
    airborne(h)
    h.core.offboard_rejected = True
    h.send(velocity_setpoint(0.0, 0.0, 0.0))
    assert acks(h.send(command(176, *OFFBOARD))) == [(176, 0), (176, 1)]
    assert mode(h) is Px4Mode.HOLD


def test_fault_position_lost_in_air_lands_and_hides_position() -> None:
    h = make()
    airborne(h)
    h.core.set_position_lost(True)
    assert mode(h) is Px4Mode.LAND and h.core.failsafe_active
    since = h.now
    h.run_until(since + 1.0)
    assert h.of_type("GLOBAL_POSITION_INT", since_s=since + 1e-6) == []
    assert h.of_type("LOCAL_POSITION_NED", since_s=since + 1e-6) == []
    status = h.of_type("SYS_STATUS")[-1][1]
    assert status.onboard_control_sensors_health & 0x20 == 0
    assert acks(h.send(command(176, *HOLD))) == [(176, 0), (176, 1)]
    h.core.set_position_lost(False)
    h.run_until(h.now + 0.3)
    assert h.of_type("SYS_STATUS")[-1][1].onboard_control_sensors_health & 0x20


def test_fault_pilot_override_switches_to_posctl() -> None:
    h = make()
    airborne(h)
    h.send(velocity_setpoint(2.0, 0.0, 0.0))
    h.send(command(176, *OFFBOARD))
    stream_setpoints(h, 2.0, 2.0, 0.0, 0.0)
    h.core.pilot_override(Px4Mode.POSCTL)
    h.run_until(h.now + 1.01)
    hb = h.of_type("HEARTBEAT")[-1][1]
    assert (hb.custom_mode, hb.base_mode) == (196608, 0xD1)
    stream_setpoints(h, 4.0, 2.0, 0.0, 0.0)  # setpoints no longer steer the vehicle
    assert np.linalg.norm(h.core.state.velocity_ned_m_s) < 0.2


def test_fault_low_battery_warns_then_lands() -> None:
    h = make()
    airborne(h)
    h.core.set_battery_remaining(0.14)
    assert h.core.statustexts[-1].text == "Low battery level! Return advised"
    assert mode(h) is Px4Mode.HOLD
    h.core.set_battery_remaining(0.04)
    assert mode(h) is Px4Mode.LAND and h.core.failsafe_active
    h.run_until(h.now + 0.5)
    assert h.of_type("SYS_STATUS")[-1][1].battery_remaining == 4
