"""Helpers for the mock-autopilot tests: the recorded trace, a virtual-time harness."""

from __future__ import annotations

import json
import socket
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from coaa_offboard.mock.core import AutopilotCore

DATA = Path(__file__).resolve().parent.parent / "data" / "mock"
TRACE = DATA / "px4_flight_trace_excerpt.jsonl"

SDK_SYSID, SDK_COMPID = 245, 190


def load_trace() -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The header and records of the trimmed PX4 <-> MAVSDK trace."""
    lines = TRACE.read_text().splitlines()
    header = json.loads(lines[0])["header"]
    return header, [json.loads(line) for line in lines[1:]]


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


class Wire:
    """Round-trips messages through MAVLink 2 bytes, as they would travel on UDP."""

    def __init__(self, sysid: int, compid: int) -> None:
        self._encoder = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._parser = mavlink.MAVLink(None)

    def through(self, msg: Any) -> Any:
        buf = msg.pack(self._encoder)
        self._encoder.seq = (self._encoder.seq + 1) % 256
        parsed = self._parser.parse_buffer(buf)
        assert parsed is not None and len(parsed) == 1, msg
        return parsed[0]


def sdk_message(record: dict[str, Any]) -> Any:
    """The pymavlink message for a recorded sdk->px4 record."""
    f = record["f"]
    kind = record["type"]
    if kind == "COMMAND_LONG":
        return mavlink.MAVLink_command_long_message(
            f["target_system"],
            f["target_component"],
            f["command"],
            f["confirmation"],
            *(_num(f[f"param{i}"]) for i in range(1, 8)),
        )
    if kind == "PARAM_REQUEST_READ":
        return mavlink.MAVLink_param_request_read_message(
            f["target_system"], f["target_component"], f["param_id"].encode(), f["param_index"]
        )
    if kind == "PARAM_SET":
        return mavlink.MAVLink_param_set_message(
            f["target_system"],
            f["target_component"],
            f["param_id"].encode(),
            _num(f["param_value"]),
            f["param_type"],
        )
    if kind == "SET_POSITION_TARGET_LOCAL_NED":
        return velocity_setpoint(
            _num(f["vx"]), _num(f["vy"]), _num(f["vz"]), _num(f["yaw"]), f["type_mask"]
        )
    raise ValueError(kind)


def velocity_setpoint(
    vn: float, ve: float, vd: float, yaw_rad: float = 0.0, type_mask: int = 2503
) -> Any:
    """SET_POSITION_TARGET_LOCAL_NED as MAVSDK's ``set_velocity_ned`` sends it."""
    nan = float("nan")
    return mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, 1, type_mask, nan, nan, nan, vn, ve, vd, nan, nan, nan, yaw_rad, nan
    )


def command(cmd: int, *params: float) -> Any:
    """COMMAND_LONG to 1/1 with the given params, the rest NaN (as MAVSDK sends)."""
    values = list(params) + [float("nan")] * (7 - len(params))
    return mavlink.MAVLink_command_long_message(1, 1, cmd, 0, *values)


def _num(value: Any) -> float:
    return float("nan") if value == "nan" else float(value)


@dataclass
class Harness:
    """Drives an AutopilotCore in virtual time and records what it sends.

    Parameters
    ----------
    core
        The state machine under test; time zero is its boot.
    dt_s
        Step of the virtual clock [s].
    """

    core: AutopilotCore
    dt_s: float = 0.005
    sent: list[tuple[float, Any]] = field(default_factory=list)
    _sdk: Wire = field(default_factory=lambda: Wire(SDK_SYSID, SDK_COMPID))
    _px4: Wire = field(default_factory=lambda: Wire(1, 1))

    @property
    def now(self) -> float:
        return self.core.boot_s

    def send(self, msg: Any) -> list[Any]:
        """Deliver a message now; returns the messages the core answered with."""
        mark = len(self.sent)
        self.core.receive(self._sdk.through(msg), self.core.t_s)
        self._collect()
        return [m for _, m in self.sent[mark:]]

    def run_until(self, t_s: float) -> None:
        while self.now < t_s - 1e-9:
            self.core.step(self.core.t_s + min(self.dt_s, t_s - self.now))
            self._collect()

    def run_until_true(self, predicate: Any, timeout_s: float) -> bool:
        deadline = self.now + timeout_s
        while self.now < deadline:
            if predicate(self.core):
                return True
            self.run_until(self.now + self.dt_s)
        return bool(predicate(self.core))

    def _collect(self) -> None:
        for out in self.core.pop_outgoing():
            self.sent.append((self.now, self._px4.through(out.msg)))

    def of_type(self, name: str, since_s: float = -1.0) -> list[tuple[float, Any]]:
        return [(t, m) for t, m in self.sent if m.get_type() == name and t >= since_s]
