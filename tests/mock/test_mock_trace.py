"""Protocol conformance: replay MAVSDK's side of a recorded PX4 SITL flight into the mock.

The recorded flight (tests/data/mock/px4_flight_trace_excerpt.jsonl, trimmed from
flight_protocol_trace.jsonl): connect, arm, takeoff to 5 m, offboard with velocity
setpoints, setpoints dropped by a relay (offboard-loss failsafe, RTL), offboard stop
(HOLD), land, auto-disarm; then OFFBOARD while disarmed, arming denied, an unknown
command. The same commands, at the same times after boot, go into AutopilotCore; what it
answers must match what PX4 answered.
"""

from __future__ import annotations

import itertools
import math
import re
from typing import Any

import pytest
from _mock_support import Harness, load_trace, sdk_message

from coaa_offboard.mock.config import MockConfig
from coaa_offboard.mock.core import AutopilotCore

# Streams that do not take part in the comparison are switched off to keep this fast.
_QUIET = {
    "GLOBAL_POSITION_INT": 0.0,
    "LOCAL_POSITION_NED": 0.0,
    "ATTITUDE": 0.0,
    "ATTITUDE_QUATERNION": 0.0,
    "POSITION_TARGET_LOCAL_NED": 0.0,
    "GPS_RAW_INT": 0.0,
}

# Texts the mock does not produce: PX4 says this when MAVSDK's heartbeats come back
# after a pause; the mock does not track the ground station's heartbeat.
_NOT_MODELLED = {"GCS connection regained"}


def _texts(records: list[tuple[float, Any]]) -> list[tuple[float, int, str]]:
    """Reassemble chunked STATUSTEXT (same id) into (t, severity, text without the tab)."""
    out: list[tuple[float, int, str]] = []
    last_id = None
    for t, f in records:
        if f["chunk_seq"] > 0 and f["id"] == last_id:
            t0, sev, text = out[-1]
            out[-1] = (t0, sev, text + f["text"])
        else:
            out.append((t, f["severity"], f["text"]))
        last_id = f["id"]
    return [(t, sev, text.rstrip("\t")) for t, sev, text in out]


def _dedupe(seq: list[Any]) -> list[Any]:
    out: list[Any] = []
    for item in seq:
        if not out or out[-1] != item:
            out.append(item)
    return out


def run_replay() -> tuple[dict[str, Any], list[dict[str, Any]], Harness]:
    """Feed the recorded MAVSDK messages into a fresh core, at their times after boot."""
    header, records = load_trace()
    boot_t = header["px4_boot_t"]
    drop_from, drop_to = header["relay_dropped_setpoints"]
    # Ready (system_status 3) came 4.18 s after boot in the recording; the trace's PX4
    # had MIS_TAKEOFF_ALT = 5 from an earlier run.
    config = MockConfig(
        ready_after_s=4.0,
        params={"MIS_TAKEOFF_ALT": 5.0},
        stream_rates_hz=_QUIET,
        onboard=None,
        gcs=None,
    )
    harness = Harness(AutopilotCore(config, t0_s=0.0))
    inputs = [
        r
        for r in records
        if r["dir"] == "sdk->px4"
        and not (r["type"] == "SET_POSITION_TARGET_LOCAL_NED" and drop_from <= r["t"] <= drop_to)
    ]
    for record in inputs:
        harness.run_until(record["t"] - boot_t)
        harness.send(sdk_message(record))
    harness.run_until(records[-1]["t"] - boot_t + 1.5)
    return header, records, harness


@pytest.fixture(scope="module")
def replay() -> tuple[dict[str, Any], list[dict[str, Any]], Harness]:
    return run_replay()


def _px4(records: list[dict[str, Any]], kind: str) -> list[dict[str, Any]]:
    return [r for r in records if r["dir"] == "px4->sdk" and r["type"] == kind]


def test_heartbeat_states_follow_px4(replay: Any) -> None:
    _, records, h = replay
    expected = _dedupe(
        [
            (r["f"]["base_mode"], r["f"]["custom_mode"], r["f"]["system_status"])
            for r in _px4(records, "HEARTBEAT")
        ]
    )
    got = _dedupe(
        [(m.base_mode, m.custom_mode, m.system_status) for _, m in h.of_type("HEARTBEAT")]
    )
    assert got == expected
    hb = h.of_type("HEARTBEAT")[0][1]
    assert (hb.type, hb.autopilot, hb.mavlink_version) == (2, 12, 3)
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1


def test_heartbeat_rate_is_1hz(replay: Any) -> None:
    _, _, h = replay
    times = [t for t, _ in h.of_type("HEARTBEAT")]
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert min(gaps) == pytest.approx(1.0, abs=0.01) and max(gaps) == pytest.approx(1.0, abs=0.01)


def test_command_acks_match_px4(replay: Any) -> None:
    _, records, h = replay
    expected = [(r["f"]["command"], r["f"]["result"]) for r in _px4(records, "COMMAND_ACK")]
    got = [(m.command, m.result) for _, m in h.of_type("COMMAND_ACK")]
    assert got == expected
    ack = h.of_type("COMMAND_ACK")[0][1]
    assert (ack.target_system, ack.target_component) == (245, 190)


def test_statustexts_match_px4(replay: Any) -> None:
    _, records, h = replay
    expected = [
        (sev, text)
        for _, sev, text in _texts([(r["t"], r["f"]) for r in _px4(records, "STATUSTEXT")])
        if text not in _NOT_MODELLED
    ]
    got = [
        (sev, text)
        for _, sev, text in _texts(
            [
                (t, {"severity": m.severity, "text": m.text, "id": m.id, "chunk_seq": m.chunk_seq})
                for t, m in h.of_type("STATUSTEXT")
            ]
        )
    ]
    rtl = re.compile(r"RTL: start return at \d+ m \(30 m above destination\)")
    assert len(got) == len(expected)
    for (gsev, gtext), (esev, etext) in zip(got, expected, strict=True):
        assert gsev == esev
        if etext.startswith("RTL: start return"):
            assert rtl.fullmatch(gtext), gtext
        else:
            assert gtext == etext


def test_long_statustext_is_chunked_like_px4(replay: Any) -> None:
    _, records, h = replay
    px4_chunks = [
        (r["f"]["text"], r["f"]["chunk_seq"])
        for r in _px4(records, "STATUSTEXT")
        if r["f"]["text"].startswith("Arming denied") or r["f"]["text"] == "t\t"
    ]
    ours = [
        (m.text, m.chunk_seq)
        for _, m in h.of_type("STATUSTEXT")
        if m.text.startswith("Arming denied") or m.text == "t\t"
    ]
    assert (
        ours
        == px4_chunks
        == [("Arming denied: Resolve system health failures firs", 0), ("t\t", 1)]
    )


def test_sys_status_sensor_bits_match_px4(replay: Any) -> None:
    _, records, h = replay

    def bits(f: Any) -> tuple[int, int, int]:
        return (
            f["onboard_control_sensors_present"],
            f["onboard_control_sensors_enabled"],
            f["onboard_control_sensors_health"],
        )

    expected = _dedupe([bits(r["f"]) for r in _px4(records, "SYS_STATUS")])
    got = _dedupe([bits(m.to_dict()) for _, m in h.of_type("SYS_STATUS")])
    assert got == expected
    assert expected[2] == (0x300402F, 0x301402F, 0x1320C83F)


def test_sys_status_rate_is_5hz(replay: Any) -> None:
    _, _, h = replay
    times = [t for t, _ in h.of_type("SYS_STATUS") if t < 60.0]
    assert (len(times) - 1) / (times[-1] - times[0]) == pytest.approx(5.0, rel=0.02)


def test_ready_about_4_s_after_boot(replay: Any) -> None:
    _, _, h = replay
    first_ready = next(t for t, m in h.of_type("HEARTBEAT") if m.system_status == 3)
    assert 4.0 <= first_ready <= 5.0


def test_landed_states_match_px4(replay: Any) -> None:
    _, records, h = replay
    expected = _dedupe([r["f"]["landed_state"] for r in _px4(records, "EXTENDED_SYS_STATE")])
    got = _dedupe([m.landed_state for _, m in h.of_type("EXTENDED_SYS_STATE")])
    assert got == expected == [1, 3, 2, 4, 1]


def test_param_values_match_px4(replay: Any) -> None:
    _, records, h = replay
    ours = {m.param_id: m for _, m in h.of_type("PARAM_VALUE")}
    checked = 0
    for r in _px4(records, "PARAM_VALUE"):
        f = r["f"]
        if f["param_id"] == "CAL_BARO0_OFF":
            continue  # a calibration PX4 announced on its own; not a mock parameter
        mine = ours[f["param_id"]]
        assert mine.param_type == f["param_type"], f["param_id"]
        assert mine.param_value == pytest.approx(f["param_value"], rel=1e-6, abs=0.0), f["param_id"]
        checked += 1
    assert checked >= 20


def test_autopilot_version_matches_px4(replay: Any) -> None:
    _, records, h = replay
    expected = _px4(records, "AUTOPILOT_VERSION")[0]["f"]
    got = h.of_type("AUTOPILOT_VERSION")[0][1]
    # Every bit PX4 claims, FTP (0x20) included: the mock answers MAVLink FTP, missions,
    # fence and rally points (test_mock_gcs_protocol.py).
    assert got.capabilities == expected["capabilities"]
    for name in ("flight_sw_version", "middleware_sw_version", "os_sw_version", "board_version"):
        assert getattr(got, name) == expected[name]
    assert list(got.flight_custom_version) == expected["flight_custom_version"]


def test_offboard_loss_failsafe_timing_matches_px4(replay: Any) -> None:
    header, records, h = replay
    boot_t = header["px4_boot_t"]
    drop_from = header["relay_dropped_setpoints"][0]
    last_sp = max(
        r["t"]
        for r in records
        if r["type"] == "SET_POSITION_TARGET_LOCAL_NED" and r["t"] < drop_from
    )
    px4_failsafe = next(r["t"] for r in _px4(records, "STATUSTEXT") if "Failsafe" in r["f"]["text"])
    ours = next(
        (t, m) for t, m in h.of_type("STATUSTEXT") if m.text.startswith("Failsafe activated")
    )
    assert ours[1].severity == 2
    assert px4_failsafe - last_sp == pytest.approx(1.04, abs=0.01)
    assert ours[0] - (last_sp - boot_t) == pytest.approx(1.04, abs=0.02)
    # The next heartbeat shows RTL (custom mode 4/5) with system_status 5 (failsafe).
    rtl = next((t, m) for t, m in h.of_type("HEARTBEAT", since_s=ours[0]))
    assert rtl[1].custom_mode == 84148224 and rtl[1].system_status == 5
    assert rtl[0] - ours[0] <= 1.0


def test_home_position_sent_before_arming(replay: Any) -> None:
    _, _, h = replay
    homes = h.of_type("HOME_POSITION")
    first_arm = next(t for t, m in h.of_type("COMMAND_ACK") if m.command == 400)
    assert homes and homes[0][0] < first_arm
    home = homes[0][1]
    assert home.latitude == 473977428 and home.longitude == 85455967
    gaps = [b - a for (a, _), (b, _) in itertools.pairwise(homes)]
    assert any(math.isclose(g, 2.0, abs_tol=0.01) for g in gaps)
