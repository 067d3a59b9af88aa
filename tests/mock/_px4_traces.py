"""PX4 SITL traces of mode transitions (tests/data/px4_traces/) and the same flights on
the mock, with the figures the conformance tests compare.

A trace is a list of records as ``sitl/record/record_flight_modes.py`` writes them:
``{"k": "s", "t", "est": [x, y, z, vx, vy, vz, ...], "tru": [...], "nav", "arm"}`` samples
and ``step`` / ``text`` / ``ack`` / ``hb`` events, ``t`` in seconds of PX4's boot time.
:class:`MockFlight` records the mock's flights in the same form, so each figure is
computed by one function for both.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from _mock_support import Harness, command
from pymavlink.dialects.v20 import common as mavlink

from coaa_offboard.mock.config import MockConfig
from coaa_offboard.mock.core import AutopilotCore
from coaa_offboard.mock.modes import Px4Mode

TRACES = Path(__file__).resolve().parent.parent / "data" / "px4_traces"

NAV = {
    Px4Mode.HOLD: 4,
    Px4Mode.OFFBOARD: 14,
    Px4Mode.TAKEOFF: 17,
    Px4Mode.LAND: 18,
    Px4Mode.RTL: 5,
    Px4Mode.POSCTL: 2,
}
NAV_HOLD, NAV_OFFBOARD, NAV_TAKEOFF, NAV_LAND = 4, 14, 17, 18
SET_MODE_OFFBOARD = (129.0, 6.0, 0.0)
SET_MODE_HOLD = (129.0, 4.0, 3.0)


def load(name: str) -> list[dict[str, Any]]:
    """The records of ``tests/data/px4_traces/NAME.jsonl`` (without the header)."""
    lines = (TRACES / f"{name}.jsonl").read_text().splitlines()
    return [json.loads(line) for line in lines[1:]]


def samples(
    records: list[dict[str, Any]], t0: float = -math.inf, t1: float = math.inf
) -> list[dict[str, Any]]:
    return [r for r in records if r["k"] == "s" and t0 <= r["t"] <= t1]


def steps(records: list[dict[str, Any]], name: str) -> list[dict[str, Any]]:
    return [r for r in records if r["k"] == "step" and r["name"] == name]


def texts(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """STATUSTEXT records, PX4's 50-character chunks joined."""
    out: list[dict[str, Any]] = []
    for r in records:
        if r["k"] != "text":
            continue
        if out and r["t"] - out[-1]["t"] < 0.01 and len(out[-1]["text"]) % 50 == 0:
            out[-1] = {**out[-1], "text": out[-1]["text"] + r["text"]}
        else:
            out.append(r)
    return out


def first_time(rows: list[dict[str, Any]], pred: Any) -> float | None:
    for r in rows:
        if pred(r):
            return float(r["t"])
    return None


# -- figures -------------------------------------------------------------------------


@dataclass(frozen=True)
class Takeoff:
    """A take-off: times from the command [s], altitudes above home by the estimate [m]."""

    liftoff_s: float  # the truth 0.1 m above where it stood
    t90_s: float  # the estimate at 90 % of the take-off altitude
    handover_s: float  # TAKEOFF -> HOLD
    handover_alt_m: float
    final_alt_m: float  # 4 s after the handover
    drift_m: float  # horizontal truth displacement, the command to 4 s after the handover


def takeoff(records: list[dict[str, Any]], t_cmd: float, alt_m: float) -> Takeoff:
    # On the ground until at least 1 s after the command; a ULog may start at the arming.
    before = samples(records, t_cmd - 1.0, t_cmd + 0.3)
    home_z = sum(r["est"][2] for r in before) / len(before)
    ground = before[-1]["tru"]
    after = samples(records, t_cmd)
    lift = first_time(after, lambda r: r["tru"][2] < ground[2] - 0.1)
    t90 = first_time(after, lambda r: home_z - r["est"][2] >= 0.9 * alt_m)
    hand = first_time(after, lambda r: r["nav"] != NAV_TAKEOFF and r["t"] > t_cmd + 0.5)
    assert lift is not None and t90 is not None and hand is not None
    at_hand = samples(records, hand)[0]
    end = samples(records, hand + 4.0)[0]
    return Takeoff(
        liftoff_s=lift - t_cmd,
        t90_s=t90 - t_cmd,
        handover_s=hand - t_cmd,
        handover_alt_m=home_z - at_hand["est"][2],
        final_alt_m=home_z - end["est"][2],
        drift_m=math.hypot(end["tru"][0] - ground[0], end["tru"][1] - ground[1]),
    )


@dataclass(frozen=True)
class Stop:
    """A stop: along the direction of travel, from the position-hold point [m]."""

    speed_at_hold_m_s: float  # when HOLD was commanded
    peak_m: float  # furthest past the hold point
    reversal_m: float  # largest flight back after a peak
    back_speed_m_s: float  # fastest flight back
    settle_m: float  # where it rests, 15 s after HOLD (mean of the last second)
    height_change_m: float  # estimate's altitude change, HOLD to 15 s after


def stop(
    records: list[dict[str, Any]],
    t_pos_hold: float,
    at_ned_m: list[float],
    t_hold: float,
    window_s: float = 15.0,
) -> Stop:
    rows = samples(records, t_pos_hold - 0.3, t_hold + window_s)
    v0 = rows[0]["est"][3:5]
    speed = math.hypot(*v0)
    u = (v0[0] / speed, v0[1] / speed)

    def along(r: dict[str, Any]) -> float:
        e = r["est"]
        return (e[0] - at_ned_m[0]) * u[0] + (e[1] - at_ned_m[1]) * u[1]

    def vel(r: dict[str, Any]) -> float:
        e = r["est"]
        return e[3] * u[0] + e[4] * u[1]

    xs = [along(r) for r in rows]
    peak_i = max(range(len(xs)), key=lambda i: xs[i])
    reversal, hi = 0.0, -math.inf
    for x in xs:
        hi = max(hi, x)
        reversal = max(reversal, hi - x)
    hold_rows = [r for r in rows if r["t"] >= t_hold]
    tail = [along(r) for r in rows if r["t"] >= t_hold + window_s - 1.0]
    return Stop(
        speed_at_hold_m_s=math.hypot(*hold_rows[0]["est"][3:5]),
        peak_m=xs[peak_i],
        reversal_m=reversal,
        back_speed_m_s=max(0.0, -min(vel(r) for r in hold_rows)),
        settle_m=sum(tail) / len(tail),
        height_change_m=hold_rows[0]["est"][2] - hold_rows[-1]["est"][2],
    )


@dataclass(frozen=True)
class Landing:
    """A LAND: speed when commanded [m/s], horizontal drift [m], LAND to disarm [s]."""

    speed_m_s: float
    drift_m: float
    duration_s: float
    alt_m: float


def landing(records: list[dict[str, Any]], t_land: float) -> Landing:
    rows = samples(records, t_land)
    start = rows[0]
    disarm = first_time(rows, lambda r: r["arm"] != 2)
    assert disarm is not None
    end = samples(records, disarm - 0.3, disarm)[-1]
    ground = min(r["tru"][2] for r in samples(records, disarm - 0.5, disarm))
    return Landing(
        speed_m_s=math.hypot(*start["est"][3:5]),
        drift_m=math.hypot(end["est"][0] - start["est"][0], end["est"][1] - start["est"][1]),
        duration_s=disarm - t_land,
        alt_m=ground - start["tru"][2],
    )


# -- the mock, flown as the recordings were --------------------------------------------


@dataclass
class MockFlight:
    """The mock in virtual time, recorded like the PX4 traces (20 Hz samples, events)."""

    config: MockConfig = field(
        default_factory=lambda: MockConfig(ready_after_s=2.0, onboard=None, gcs=None)
    )
    records: list[dict[str, Any]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.h = Harness(AutopilotCore(self.config, t0_s=0.0))
        self._next_sample = 0.0
        self._setpoint: Any = None
        self._setpoint_next = math.inf
        self.run(self.config.ready_after_s + 1.0)

    @property
    def core(self) -> AutopilotCore:
        return self.h.core

    @property
    def now(self) -> float:
        return self.h.now

    def est(self) -> list[float]:
        """The estimate as LOCAL_POSITION_NED would carry it (without its noise)."""
        s = self.core.state
        b = self.core.estimate_error_ned_m
        bv = self.core.estimate_velocity_error_ned_m_s
        return [float(s.position_ned_m[i]) + b[i] for i in range(3)] + [
            float(s.velocity_ned_m_s[i]) + bv[i] for i in range(3)
        ]

    def run(self, seconds: float) -> None:
        end = self.now + seconds
        while self.now < end - 1e-9:
            if self.now >= self._next_sample - 1e-9:
                self._sample()
                self._next_sample += 0.05
            if self._setpoint is not None and self.now >= self._setpoint_next - 1e-9:
                self._deliver(self._setpoint)
                self._setpoint_next += 0.05
            self.h.run_until(min(end, self._next_sample, self._setpoint_next))
            self._collect_texts()

    def run_until(self, pred: Any, timeout_s: float) -> bool:
        end = self.now + timeout_s
        while self.now < end:
            if pred(self):
                self.run(0.1)  # record a sample of the new state
                return True
            self.run(0.05)
        return bool(pred(self))

    def _sample(self) -> None:
        s = self.core.state
        self.records.append(
            {
                "k": "s",
                "t": round(self.now, 3),
                "est": self.est(),
                "tru": [float(c) for c in s.position_ned_m]
                + [float(c) for c in s.velocity_ned_m_s],
                "nav": NAV[self.core.mode],
                "arm": 2 if self.core.armed else 1,
            }
        )

    def _collect_texts(self) -> None:
        seen = getattr(self, "_texts_seen", 0)
        for st in self.core.statustexts[seen:]:
            self.records.append({"k": "text", "t": st.t_s, "sev": st.severity, "text": st.text})
        self._texts_seen = len(self.core.statustexts)

    def _deliver(self, msg: Any) -> list[Any]:
        replies = self.h.send(msg)
        for m in replies:
            if m.get_type() == "COMMAND_ACK":
                self.records.append(
                    {"k": "ack", "t": round(self.now, 3), "cmd": m.command, "res": m.result}
                )
        self._collect_texts()
        return replies

    def step(self, name: str, **fields: Any) -> None:
        self.records.append({"k": "step", "name": name, "t": round(self.now, 3), **fields})

    def command(self, cmd: int, *params: float) -> list[Any]:
        return self._deliver(command(cmd, *params))

    def stream(self, msg: Any | None) -> None:
        """Re-send ``msg`` every 50 ms from now (MAVSDK's offboard re-send); None stops."""
        self._setpoint = msg
        if msg is not None:
            self._deliver(msg)
            self._setpoint_next = self.now + 0.05
        else:
            self._setpoint_next = math.inf

    # -- the recorded sequences -----------------------------------------------------

    def arm_and_takeoff(self, alt_m: float) -> float:
        """Set MIS_TAKEOFF_ALT, arm, take off, wait as the recording did; the command time."""
        self.h.send(
            mavlink.MAVLink_param_set_message(
                1, 1, b"MIS_TAKEOFF_ALT", alt_m, mavlink.MAV_PARAM_TYPE_REAL32
            )
        )
        self.command(400, 1.0)
        self.step("arm")
        t_cmd = self.now
        self.command(22)
        self.step("takeoff")
        home_z = self.est()[2]

        def settled(f: MockFlight) -> bool:
            e = f.est()
            return home_z - e[2] > alt_m - 0.15 and abs(e[5]) < 0.1

        assert self.run_until(settled, 40.0)
        self.run(3.0)
        return t_cmd

    def start_offboard(self) -> None:
        e = self.est()
        self.stream(position_setpoint(e[0], e[1], e[2]))
        self.run(0.05)
        self.command(176, *SET_MODE_OFFBOARD)

    def fly_velocity(self, vn: float, ve: float, seconds: float) -> None:
        self.stream(velocity_setpoint(vn, ve, 0.0))
        self.run(seconds)

    def position_hold(self, seconds: float, until_rest: bool = False) -> tuple[float, list[float]]:
        e = self.est()
        t = self.now
        self.step("position_hold", at=e[:3])
        self.stream(position_setpoint(e[0], e[1], e[2]))
        end = self.now + seconds
        while self.now < end:
            self.run(0.05)
            if until_rest:
                v = self.est()
                if math.hypot(v[3], v[4]) < 0.2:
                    break
        return t, e[:3]

    def hold(self) -> float:
        self.stream(None)
        self.command(176, *SET_MODE_HOLD)
        self.step("hold")
        return self.now


def velocity_setpoint(vn: float, ve: float, vd: float) -> Any:
    nan = float("nan")
    return mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, 1, 2503, nan, nan, nan, vn, ve, vd, nan, nan, nan, 0.0, nan
    )


def position_setpoint(n: float, e: float, d: float) -> Any:
    """SET_POSITION_TARGET_LOCAL_NED as MAVSDK's ``set_position_ned`` sends it."""
    nan = float("nan")
    return mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, 1, 2552, n, e, d, nan, nan, nan, nan, nan, nan, 0.0, nan
    )
