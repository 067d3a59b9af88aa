"""The mock's mode transitions against PX4 SITL flying the same command sequences.

Each test flies the mock (``AutopilotCore`` in virtual time) through the sequence that
``sitl/record/record_flight_modes.py`` flew on PX4 SITL (02e73e3b6f, SIH) and compares the
figures both give, computed by the same functions (``_px4_traces``), within the stated
tolerances. The PX4 traces and how they were recorded: tests/data/px4_traces/README.md.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from _px4_traces import (
    SET_MODE_HOLD,
    MockFlight,
    first_time,
    landing,
    load,
    position_setpoint,
    samples,
    steps,
    stop,
    takeoff,
    texts,
)

from coaa_offboard.mock.config import PX4_SIH_ESTIMATOR_ERROR, MockConfig
from coaa_offboard.mock.modes import Px4Mode, rtl_return_alt_m

OFFBOARD_CUSTOM_MODE = Px4Mode.OFFBOARD.custom_mode


def _alt(records: list[dict[str, Any]], name: str = "MIS_TAKEOFF_ALT") -> float:
    return float(next(r["value"] for r in steps(records, "param") if r["param"] == name))


def _home_z(records: list[dict[str, Any]], t_s: float) -> float:
    """The estimate's altitude at the arming at ``t_s`` (a ULog may start there)."""
    rows = samples(records, t_s - 1.0, t_s + 0.3)
    return float(np.mean([r["est"][2] for r in rows]))


# -- take-off ------------------------------------------------------------------------


@pytest.mark.parametrize("trace", ["takeoff_land", "hold_swing", "rtl_6m"])
def test_takeoff_timing_and_low_handover_match_px4(trace: str) -> None:
    """PX4: 8.3-9.6 s to 90 % of 2.5 m, 9.1 s of 5 m; TAKEOFF hands over to HOLD 0.77-0.79 m
    low (NAV_MC_ALT_RAD) 6.1-6.6 s (2.5 m) and 8.6 s (5 m) after the command, and HOLD
    climbs the rest. The mock before: handover 0.3 m low."""
    records = load(trace)
    t_cmd = steps(records, "takeoff")[0]["t"]
    px4 = takeoff(records, t_cmd, _alt(records))
    flight = MockFlight()
    alt = _alt(records)
    mock = takeoff(flight.records, flight.arm_and_takeoff(alt), alt)
    # PX4's own spread: 8.3-9.6 s to 90 % of 2.5 m over three take-offs.
    assert mock.t90_s == pytest.approx(px4.t90_s, abs=1.3)
    assert mock.handover_s == pytest.approx(px4.handover_s, abs=0.8)
    assert mock.handover_alt_m == pytest.approx(px4.handover_alt_m, abs=0.15)
    assert alt - mock.handover_alt_m > 0.6  # the low finish
    assert mock.final_alt_m == pytest.approx(px4.final_alt_m, abs=0.25)
    assert mock.liftoff_s == pytest.approx(px4.liftoff_s, abs=0.8)


def test_takeoff_param7_flies_that_altitude_and_leaves_mis_takeoff_alt() -> None:
    """PX4: COMMAND_LONG 22 with param7 = home AMSL + 4 m climbed to 4 m and MIS_TAKEOFF_ALT
    read 2.5 before and after (rtl_6m.jsonl, rtl_10m.jsonl)."""
    for trace in ("rtl_6m", "rtl_10m"):
        records = load(trace)
        (check,) = steps(records, "takeoff_alt_param")
        assert check["before"] == check["after"] == 2.5
        t7 = steps(records, "takeoff_param7")[0]["t"]
        settled = steps(records, "takeoff_settled")[0]["t"]
        px4_alt = _home_z(records, t7) - samples(records, settled)[0]["est"][2]
        assert px4_alt == pytest.approx(4.0, abs=0.3)

    flight = MockFlight()
    flight.command(400, 1.0)
    home_amsl = flight.core.home.alt_m if flight.core.home is not None else math.nan
    home_z = flight.est()[2]
    nan = math.nan
    flight.command(22, nan, 0.0, 0.0, nan, nan, nan, home_amsl + 4.0)
    assert flight.run_until(lambda f: home_z - f.est()[2] > 3.85 and abs(f.est()[5]) < 0.1, 30.0)
    assert flight.core.params["MIS_TAKEOFF_ALT"] == 2.5
    assert "Takeoff to 4.0 m above home" in [t.text for t in flight.core.statustexts]


# -- HOLD while braking ----------------------------------------------------------------


def _fly_stops(flight: MockFlight) -> tuple[Any, Any]:
    """hold_swing's two stops: 5 m/s, position setpoint 0.7 s, HOLD; then -5 m/s, position
    setpoint until at rest, HOLD."""
    flight.arm_and_takeoff(5.0)
    flight.start_offboard()
    flight.fly_velocity(5.0, 0.0, 8.0)
    t_pos, at = flight.position_hold(0.7)
    t_hold = flight.hold()
    flight.run(20.0)
    first = stop(flight.records, t_pos, at, t_hold, 19.0)
    flight.start_offboard()
    flight.fly_velocity(-5.0, 0.0, 8.0)
    t_pos, at = flight.position_hold(10.0, until_rest=True)
    t_hold = flight.hold()
    flight.run(10.0)
    second = stop(flight.records, t_pos, at, t_hold, 9.5)
    return first, second


def _px4_stops() -> tuple[Any, Any]:
    records = load("hold_swing")
    holds = steps(records, "hold")
    out = []
    for i, p in enumerate(steps(records, "position_hold")):
        t_hold = next(h["t"] for h in holds if h["t"] > p["t"])
        out.append(stop(records, p["t"], p["at"], t_hold, 19.0 if i == 0 else 9.5))
    return out[0], out[1]


def test_hold_while_braking_swings_back_as_px4() -> None:
    """PX4, HOLD 0.7 s into a position-setpoint stop from 4.5 m/s (still at 1.1 m/s,
    decelerating at ~5 m/s^2): HOLD's trajectory starts from that acceleration, so the
    vehicle passes its stop, flies 2.4 m back at up to 1.6 m/s and settles 3.1 m past the
    hold point (the stop point ahead of where HOLD began). The mock before stopped in a
    straight line (no flight back)."""
    px4, _ = _px4_stops()
    mock, _ = _fly_stops(MockFlight())
    assert mock.peak_m == pytest.approx(px4.peak_m, abs=0.6)
    assert mock.reversal_m == pytest.approx(px4.reversal_m, abs=1.2)
    assert mock.reversal_m > 1.0
    assert mock.back_speed_m_s == pytest.approx(px4.back_speed_m_s, abs=0.5)
    assert mock.settle_m == pytest.approx(px4.settle_m, abs=0.6)


def test_hold_from_rest_after_a_position_stop_moves_little_as_px4() -> None:
    """PX4, HOLD once the position setpoint has stopped the vehicle (< 0.2 m/s): it still
    moved 0.4 m back and settled where it stopped (3.1 m past the hold point)."""
    _, px4 = _px4_stops()
    _, mock = _fly_stops(MockFlight())
    assert mock.speed_at_hold_m_s < 0.3
    assert mock.reversal_m == pytest.approx(px4.reversal_m, abs=1.0)
    assert mock.settle_m == pytest.approx(px4.settle_m, abs=0.6)
    assert abs(mock.settle_m - mock.peak_m) < 0.8


# -- LAND ------------------------------------------------------------------------------


@pytest.mark.parametrize(("trace", "index"), [("hold_swing", 0), ("rtl_6m", 0), ("rtl_10m", 0)])
def test_land_while_moving_drifts_and_lasts_as_px4(trace: str, index: int) -> None:
    """PX4: LAND at 1.4-2.5 m/s in OFFBOARD brakes along PX4's trajectory to the stop point
    ahead and lands 0.7-3.0 m from where LAND was commanded, 11-14 s to disarm from 2.7-6.4
    m. The mock flies the same speed at the same altitude. The mock before landed where
    LAND came (its land detector 0.5 s) and disarmed into HOLD."""
    records = load(trace)
    land = steps(records, "land")[index]
    px4 = landing(records, land["t"])
    arm_t = [r["t"] for r in steps(records, "arm") if r["t"] < land["t"]][-1]
    px4_alt = _home_z(records, arm_t) - samples(records, land["t"])[0]["est"][2]
    vel = next(r for r in reversed(steps(records, "velocity")) if r["t"] < land["t"])

    flight = MockFlight()
    flight.arm_and_takeoff(round(px4_alt, 1))
    flight.start_offboard()
    flight.fly_velocity(vel["vn"], vel["ve"], 5.0)  # as the recording commanded
    flight.stream(None)  # MAVSDK stops its offboard stream once PX4 leaves OFFBOARD
    t_land = flight.now
    flight.command(21)
    assert flight.run_until(lambda f: not f.core.armed, 40.0)
    mock = landing(flight.records, t_land)
    assert mock.speed_m_s == pytest.approx(px4.speed_m_s, abs=0.4)
    # PX4's own spread at 1.4-1.5 m/s: 0.7 and 1.7 m.
    assert mock.drift_m == pytest.approx(px4.drift_m, abs=1.0)
    assert mock.duration_s == pytest.approx(px4.duration_s, rel=0.2)


def test_land_at_rest_lasts_as_px4() -> None:
    """PX4: LAND from HOLD at 2.5 m: 11.5 s to disarm (touchdown after ~5 s, "Landing
    detected" 2-3 s later, disarm COM_DISARM_LAND = 2 s after that)."""
    records = load("takeoff_land")
    px4 = landing(records, steps(records, "land")[0]["t"])
    flight = MockFlight()
    flight.arm_and_takeoff(2.5)
    t_land = flight.now
    flight.command(21)
    assert flight.run_until(lambda f: not f.core.armed, 40.0)
    mock = landing(flight.records, t_land)
    assert mock.duration_s == pytest.approx(px4.duration_s, rel=0.2)
    assert mock.drift_m < 0.3


# -- the user intention after disarm ----------------------------------------------------


def test_disarm_after_land_from_offboard_stays_in_offboard_and_refuses_to_arm() -> None:
    """PX4: after LAND from OFFBOARD the heartbeat shows OFFBOARD, disarmed (base_mode
    0x11), MAV_STATE 0; an arm command is refused with PX4's result and text; DO_SET_MODE
    HOLD (accepted while disarmed) makes the next arm succeed. The mock before went HOLD."""
    records = load("hold_swing")
    t_disarm = steps(records, "disarmed")[-1]["t"]
    hb = next(r for r in records if r["k"] == "hb" and r["t"] > t_disarm - 1.0)
    assert (hb["custom_mode"], hb["base_mode"], hb["status"]) == (OFFBOARD_CUSTOM_MODE, 0x11, 0)
    t_refused = next(r["t"] for r in steps(records, "arm") if r["ok"] is False)
    px4_ack = next(
        r for r in records if r["k"] == "ack" and r["cmd"] == 400 and r["t"] >= t_refused - 0.05
    )
    px4_text = next(t for t in texts(records) if t["t"] >= t_refused - 0.05)
    assert px4_ack["res"] == 1

    flight = MockFlight()
    flight.arm_and_takeoff(2.5)
    flight.start_offboard()
    flight.fly_velocity(2.0, 0.0, 2.0)
    flight.stream(None)
    flight.command(21)
    assert flight.run_until(lambda f: not f.core.armed, 40.0)
    flight.run(3.0)
    beats = flight.h.of_type("HEARTBEAT", since_s=flight.now - 1.5)
    assert beats
    last = beats[-1][1]
    assert (last.custom_mode, last.base_mode, last.system_status) == (
        hb["custom_mode"],
        hb["base_mode"],
        hb["status"],
    )
    replies = flight.command(400, 1.0)
    acks = [m.result for m in replies if m.get_type() == "COMMAND_ACK"]
    assert acks == [px4_ack["res"]]
    assert flight.core.statustexts[-1].text == px4_text["text"]
    assert flight.core.statustexts[-1].severity == px4_text["sev"]
    assert not flight.core.armed
    flight.command(176, *SET_MODE_HOLD)
    assert flight.core.mode is Px4Mode.HOLD
    assert [m.result for m in flight.command(400, 1.0) if m.get_type() == "COMMAND_ACK"] == [0]


def test_disarm_after_rtl_from_hold_returns_to_hold() -> None:
    """PX4: RTL commanded from HOLD disarms into HOLD (RTL is never the user intention)."""
    records = load("rtl_6m")
    assert steps(records, "mode_after_rtl")[0]["mode"] == "3"  # MAVSDK FlightMode.HOLD
    flight = MockFlight()
    flight.arm_and_takeoff(2.5)
    flight.command(20)
    assert flight.run_until(lambda f: not f.core.armed, 60.0)
    assert flight.core.mode is Px4Mode.HOLD


# -- RTL -------------------------------------------------------------------------------


@pytest.mark.parametrize("trace", ["rtl_6m", "rtl_10m"])
def test_rtl_return_altitude_follows_the_cone_as_px4(trace: str) -> None:
    """PX4 (RTL_RETURN_ALT 30, RTL_CONE_ANG 45, RTL_MIN_DIST 10): from 6.5 m away it
    returned at 7 m above home, from 10.2 m at 31 m ("RTL: start return at ... (N m above
    destination)"). The mock before climbed to 30 m for both."""
    records = load(trace)
    t_arm = steps(records, "arm")[0]["t"]
    home = np.mean([r["est"][:3] for r in samples(records, t_arm - 1.0, t_arm)], axis=0)
    t_rtl = steps(records, "rtl")[0]["t"]
    start = samples(records, t_rtl)[0]["est"]
    dist = math.hypot(start[0] - home[0], start[1] - home[1])
    alt = home[2] - start[2]
    px4_text = next(t["text"] for t in texts(records) if t["text"].startswith("RTL: start"))
    px4_above = int(px4_text.split("(")[1].split(" m above")[0])
    px4_peak = home[2] - min(r["est"][2] for r in samples(records, t_rtl, t_rtl + 30.0))

    flight = MockFlight()
    flight.arm_and_takeoff(round(alt, 1))
    flight.start_offboard()
    flight.stream(position_setpoint(dist, 0.0, flight.est()[2]))
    flight.run(10.0)
    flight.stream(None)
    flight.command(176, *SET_MODE_HOLD)
    flight.run(2.0)
    t0 = flight.now
    flight.command(20)
    text = next(t.text for t in flight.core.statustexts if t.text.startswith("RTL: start"))
    above = int(text.split("(")[1].split(" m above")[0])
    assert above == pytest.approx(px4_above, abs=1)
    flight.run(25.0)
    mock_peak = -min(r["est"][2] for r in samples(flight.records, t0))
    assert mock_peak == pytest.approx(px4_peak, abs=1.5)


def test_rtl_return_altitude_rule() -> None:
    """PX4's computeReturnAltitude for a multicopter (RTL_CONE_ANG 45, NAV_ACC_RAD 2,
    RTL_MIN_DIST 10, RTL_RETURN_ALT 30)."""
    from coaa_offboard.mock.modes import AutoLimits

    lim = AutoLimits()
    assert rtl_return_alt_m(lim, 1.0, 0.5) == pytest.approx(2.0)  # within NAV_ACC_RAD: 2 d
    assert rtl_return_alt_m(lim, 3.0, 1.0) == pytest.approx(4.0)  # at least 2 NAV_ACC_RAD
    assert rtl_return_alt_m(lim, 6.5, 2.5) == pytest.approx(6.5)  # the cone
    assert rtl_return_alt_m(lim, 6.5, 9.0) == pytest.approx(9.0)  # never descends
    assert rtl_return_alt_m(lim, 10.2, 4.0) == pytest.approx(30.0)  # beyond RTL_MIN_DIST
    assert rtl_return_alt_m(lim, 50.0, 40.0) == pytest.approx(30.0)  # capped


# -- the estimate ----------------------------------------------------------------------


def _error_stats(records: list[dict[str, Any]]) -> dict[str, float]:
    rows = [r for r in samples(records) if r["arm"] == 2 and r["tru"][2] < -0.3]
    d = np.array([np.array(r["est"][:6]) - np.array(r["tru"][:6]) for r in rows])
    h = np.hypot(d[:, 0], d[:, 1])
    return {
        "v_std": float(np.mean([d[:, 3].std(), d[:, 4].std()])),
        "h_mean": float(h.mean()),
        "h_p95": float(np.percentile(h, 95)),
        "h_max": float(h.max()),
        "z_abs_p95": float(np.percentile(np.abs(d[:, 2]), 95)),
    }


def test_estimate_error_statistics_match_px4() -> None:
    """PX4 (EKF2 on SIH), in the air, estimate minus SIH truth over the four recorded
    flights: horizontal mean 0.28-0.38 m, 95th percentile 0.47-0.63 m, max 0.48-0.69 m;
    vertical |error| 95th percentile 0.39-0.95 m; horizontal velocity error std 0.1-0.25
    m/s. The mock with its default estimator error
    over four seeds lands in the same ranges (widened by the stated margins); its truth is
    the true state, the messages carry the estimate."""
    traces = [load(t) for t in ("takeoff_land", "hold_swing", "rtl_6m", "rtl_10m")]
    px4 = [_error_stats(records) for records in traces]
    # On the ground at arming PX4's altitude estimate read 0.06-0.65 m above the truth.
    px4_z_at_arm = [
        rows[-1]["est"][2] - rows[-1]["tru"][2]
        for records in traces
        for a in steps(records, "arm")
        if (rows := samples(records, a["t"] - 1.0, a["t"] + 0.3)) and rows[-1]["tru"][2] < 0.05
    ]
    assert len(px4_z_at_arm) >= 6 and max(px4_z_at_arm) < 0.0
    mock = []
    z_at_arm: list[float] = []
    for seed in range(4):
        config = MockConfig(
            ready_after_s=2.0,
            onboard=None,
            gcs=None,
            seed=seed,
            estimator_error=PX4_SIH_ESTIMATOR_ERROR,
        )
        flight = MockFlight(config)
        z_at_arm.append(flight.core.estimate_error_ned_m[2])
        flight.arm_and_takeoff(5.0)
        flight.start_offboard()
        flight.fly_velocity(3.0, 0.0, 10.0)
        flight.position_hold(20.0)
        flight.fly_velocity(-3.0, 0.0, 10.0)
        flight.position_hold(20.0)
        mock.append(_error_stats(flight.records))
    for key, margin in (("h_mean", 0.1), ("h_p95", 0.15), ("z_abs_p95", 0.3), ("v_std", 0.05)):
        lo = min(s[key] for s in px4) - margin
        hi = max(s[key] for s in px4) + margin
        values = [s[key] for s in mock]
        assert lo <= float(np.mean(values)) <= hi, (key, values, lo, hi)
    assert max(s["h_max"] for s in mock) < max(s["h_max"] for s in px4) + 0.4
    assert min(px4_z_at_arm) - 0.15 <= float(np.mean(z_at_arm)) <= max(px4_z_at_arm) + 0.15


def test_estimate_error_is_seeded_and_off_by_default() -> None:
    """Same seed, same error; no estimator_error: the estimate is the truth."""

    def error_after(config: MockConfig) -> tuple[float, float, float]:
        flight = MockFlight(config)
        flight.run(10.0)
        return flight.core.estimate_error_ned_m

    base: dict[str, Any] = {"ready_after_s": 2.0, "onboard": None, "gcs": None}
    a = error_after(MockConfig(**base, seed=3, estimator_error=PX4_SIH_ESTIMATOR_ERROR))
    b = error_after(MockConfig(**base, seed=3, estimator_error=PX4_SIH_ESTIMATOR_ERROR))
    c = error_after(MockConfig(**base, seed=4, estimator_error=PX4_SIH_ESTIMATOR_ERROR))
    assert a == b and a != c and max(abs(x) for x in a) > 0.0
    assert error_after(MockConfig(**base)) == (0.0, 0.0, 0.0)


def test_messages_carry_the_estimate_while_the_truth_is_held() -> None:
    """With the error on, LOCAL_POSITION_NED differs from the truth by the error, and a
    position hold holds the *estimate* (so the truth wanders by the error, as on PX4)."""
    config = MockConfig(
        ready_after_s=2.0,
        onboard=None,
        gcs=None,
        seed=1,
        estimator_error=PX4_SIH_ESTIMATOR_ERROR,
    )
    flight = MockFlight(config)
    flight.arm_and_takeoff(5.0)
    mark = flight.now
    flight.run(20.0)
    msgs = flight.h.of_type("LOCAL_POSITION_NED", since_s=mark)
    assert len(msgs) > 100
    _, last = msgs[-1]
    truth = flight.core.state.position_ned_m
    err = flight.core.estimate_error_ned_m
    assert (last.x - truth[0], last.y - truth[1]) == pytest.approx((err[0], err[1]), abs=0.12)
    rows = samples(flight.records, mark)
    est_spread = np.ptp([r["est"][0] for r in rows])
    tru_spread = np.ptp([r["tru"][0] for r in rows])
    assert est_spread < tru_spread
    assert first_time(rows, lambda r: True) is not None
