"""The SIH display link (coaa_offboard.sitl.sih_link) against a made-up PX4 on loopback."""

from __future__ import annotations

import math
import socket
import struct
import threading
import time
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from coaa_offboard.mission.geo import ned_to_geodetic
from coaa_offboard.sitl.sih_link import SihLink, param_value, yaw_from_quaternion

ORIGIN = (47.397743225097656, 8.545594215393066, 488.0)  # float32 SIH_LOC_* as PX4 holds them


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class FakePx4:
    """Sends what PX4's SIH display link sends, and answers PARAM_REQUEST_READ."""

    def __init__(self, port: int, params: dict[str, tuple[float, int]]) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.02)
        self.dest = ("127.0.0.1", port)
        self.mav = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)
        self.params = params
        self.north_east_m = (12.5, -3.25)
        self.alt_m = 4.0
        self.yaw_rad = math.radians(120.0)
        self.time_us = 7_000_000
        self.requests: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _send(self, msg: Any) -> None:
        self.sock.sendto(msg.pack(self.mav), self.dest)

    def _run(self) -> None:
        while not self._stop.is_set():
            lat, lon = ned_to_geodetic(*self.north_east_m, ORIGIN[0], ORIGIN[1])
            q = (math.cos(self.yaw_rad / 2), 0.0, 0.0, math.sin(self.yaw_rad / 2))
            self._send(mavlink.MAVLink_hil_state_quaternion_message(
                0, q, 0, 0, 0, round(lat * 1e7), round(lon * 1e7),
                round((ORIGIN[2] + self.alt_m) * 1e3), 0, 0, 0, 0, 0, 0, 0, 0,
            ))  # fmt: skip
            self._send(mavlink.MAVLink_hil_actuator_controls_message(
                self.time_us, [0.0] * 16, 0, 0
            ))  # fmt: skip
            self._send(mavlink.MAVLink_heartbeat_message(2, 12, 0x9D, 0, 4, 3))
            self.time_us += 40_000
            try:
                data = self.sock.recv(512)
            except TimeoutError:
                continue
            for msg in self.mav.parse_buffer(data) or []:
                if msg.get_type() == "PARAM_REQUEST_READ":
                    name = msg.param_id
                    self.requests.append(name)
                    if name in self.params:
                        value, kind = self.params[name]
                        if kind == 6:
                            value = struct.unpack("<f", struct.pack("<i", int(value)))[0]
                        self._send(mavlink.MAVLink_param_value_message(
                            name.encode(), value, kind, len(self.params), 0
                        ))  # fmt: skip

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


def test_yaw_and_int_params() -> None:
    half = math.radians(45.0)
    assert yaw_from_quaternion(math.cos(half), 0.0, 0.0, math.sin(half)) == pytest.approx(
        math.pi / 2
    )
    assert yaw_from_quaternion(-1.0, 0.0, 0.0, 0.0) == pytest.approx(0.0)  # PX4 at boot
    bits = struct.unpack("<f", struct.pack("<i", 5))[0]
    assert param_value(bits, 6) == 5.0
    assert param_value(1.5, 9) == 1.5


def test_pose_time_armed_and_params_from_the_link() -> None:
    port = free_udp_port()
    link = SihLink(port, target_system=2)
    px4 = FakePx4(port, {"COM_OBL_RC_ACT": (5, 6), "SIH_LOC_LAT0": (ORIGIN[0], 9)})
    try:
        deadline = time.monotonic() + 5.0
        while link.px4_time_s() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert link.pose() is None  # no origin yet
        link.set_origin(*ORIGIN)
        assert link.wait_pose(5.0)
        pose = link.pose()
        assert pose is not None
        assert pose[0] == pytest.approx(12.5, abs=0.02) and pose[1] == pytest.approx(
            -3.25, abs=0.02
        )
        assert pose[2] == pytest.approx(math.radians(120.0), abs=1e-4)
        ned = link.position_ned_m()
        assert ned is not None and ned[2] == pytest.approx(-4.0, abs=1e-3)
        t = link.px4_time_s()
        assert t is not None and 7.0 <= t < 30.0
        assert link.armed is True
        assert link.read_param("COM_OBL_RC_ACT") == 5.0
        lat0 = link.read_param("SIH_LOC_LAT0")
        assert lat0 is not None and float(struct.unpack("<f", struct.pack("<f", lat0))[0]) == lat0
        assert lat0 == pytest.approx(ORIGIN[0], abs=1e-6)
        assert link.read_param("NO_SUCH_PARAM", timeout_s=0.6) is None
        assert "NO_SUCH_PARAM" in px4.requests
    finally:
        px4.close()
        link.close()
