"""PX4's SIH display link: the simulator's ground-truth pose, PX4's clock, parameters.

PX4 SITL with SIH opens a MAVLink link for a 3D display (``px4-rc.mavlink``: local port
19450+N, remote 19410+N) and streams on it HIL_STATE_QUATERNION at 25 Hz, which PX4 fills
from the *ground-truth* topics the SIH publishes (``vehicle_global_position_groundtruth``,
``vehicle_attitude_groundtruth``), and HIL_ACTUATOR_CONTROLS (stamped with PX4's clock; the
HIL_STATE_QUATERNION's own ``time_usec`` is 0 in this PX4). :class:`SihLink` listens there
with pymavlink: it is the simulated rangefinder's pose source
(:class:`~coaa_offboard.sim.rangefinder_node.PoseSource`; the sensor sees from where the
vehicle truly is, not from where PX4 thinks it is), it tracks PX4's boot time and armed state
(HEARTBEAT), and it reads parameters
(PARAM_REQUEST_READ / PARAM_VALUE, exact float32 values, which PX4's shell prints to four
decimals only).

Frame: the SIH's own local frame, PX4's azimuthal equidistant projection
(:func:`coaa_offboard.mission.geo.geodetic_to_ned`) about ``SIH_LOC_LAT0/LON0``, which is
where the vehicle boots and what ``vehicle_local_position_groundtruth`` in the ULog uses.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from typing import Any

from coaa_offboard.mission.geo import geodetic_to_ned

MAV_PARAM_TYPE_INT32 = 6
MAV_MODE_FLAG_SAFETY_ARMED = 128
SOURCE_SYSTEM = 247  # not PX4's (N+1), not MAVSDK's (245), not the rangefinder node's (246)


def yaw_from_quaternion(w: float, x: float, y: float, z: float) -> float:
    """Heading [rad] of a body-to-NED quaternion (w, x, y, z)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def param_value(value: float, param_type: int) -> float:
    """A PARAM_VALUE's number: PX4 sends INT32 parameters bit-cast into the float field."""
    if param_type == MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<i", struct.pack("<f", value))[0])
    return float(value)


class SihLink:
    """Listens on ``127.0.0.1:port`` for PX4's SIH display link (a thread).

    Parameters
    ----------
    port
        UDP port PX4 sends to (19410 + instance).
    target_system
        PX4's MAVLink system id (instance + 1).
    """

    def __init__(self, port: int, target_system: int) -> None:
        from pymavlink import mavutil

        self._conn: Any = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=SOURCE_SYSTEM
        )
        self.target_system = target_system
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._origin: tuple[float, float, float] | None = None
        self._geo: tuple[float, float, float] | None = None
        self._yaw_rad = 0.0
        self._time_us: int | None = None
        self._time_wall_s = 0.0
        self._armed: bool | None = None
        self._params: dict[str, float] = {}
        self.hil_messages = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sih-link", daemon=True)
        self._thread.start()

    def set_origin(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        """The SIH's origin (``SIH_LOC_LAT0``, ``_LON0``, ``_H0`` as PX4 holds them)."""
        with self._lock:
            self._origin = (lat_deg, lon_deg, alt_m)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self._conn.recv_match(
                    type=["HIL_STATE_QUATERNION", "HIL_ACTUATOR_CONTROLS", "HEARTBEAT",
                          "PARAM_VALUE"],
                    blocking=True, timeout=0.2,
                )  # fmt: skip
            except OSError:
                return
            if msg is None:
                continue
            kind = msg.get_type()
            with self._cond:
                if kind == "HIL_STATE_QUATERNION":
                    q = msg.attitude_quaternion
                    self._geo = (msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
                    self._yaw_rad = yaw_from_quaternion(q[0], q[1], q[2], q[3])
                    self.hil_messages += 1
                elif kind == "HIL_ACTUATOR_CONTROLS":
                    self._time_us = int(msg.time_usec)
                    self._time_wall_s = time.monotonic()
                elif kind == "HEARTBEAT":
                    if msg.get_srcSystem() == self.target_system and msg.get_srcComponent() == 1:
                        self._armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
                elif kind == "PARAM_VALUE":
                    name = msg.param_id
                    if isinstance(name, bytes):
                        name = name.decode(errors="replace")
                    self._params[name.rstrip("\x00")] = param_value(msg.param_value, msg.param_type)
                    self._cond.notify_all()

    # -- PoseSource ----------------------------------------------------------------------
    def pose(self) -> tuple[float, float, float] | None:
        """True (north_m, east_m, yaw_rad) in the SIH's local frame; None before the first
        HIL_STATE_QUATERNION or before :meth:`set_origin`."""
        ned = self.position_ned_m()
        if ned is None:
            return None
        with self._lock:
            return ned[0], ned[1], self._yaw_rad

    def position_ned_m(self) -> tuple[float, float, float] | None:
        """True NED position [m] in the SIH's local frame (down = minus height above the
        origin's altitude, the SIH's ground)."""
        with self._lock:
            geo, origin = self._geo, self._origin
        if geo is None or origin is None:
            return None
        n, e = geodetic_to_ned(geo[0], geo[1], origin[0], origin[1])
        return n, e, origin[2] - geo[2]

    # -- PX4 state -----------------------------------------------------------------------
    def px4_time_s(self) -> float | None:
        """PX4's boot time now [s] (its clock, extrapolated from the last stamped message)."""
        with self._lock:
            if self._time_us is None:
                return None
            return self._time_us * 1e-6 + (time.monotonic() - self._time_wall_s)

    @property
    def armed(self) -> bool | None:
        with self._lock:
            return self._armed

    def read_param(self, name: str, timeout_s: float = 3.0) -> float | None:
        """PX4's value of parameter ``name``; None if PX4 does not answer (no such name)."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            self._params.pop(name, None)
        attempt_s = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() >= attempt_s:
                self._conn.mav.param_request_read_send(self.target_system, 1, name.encode(), -1)
                attempt_s = time.monotonic() + 0.5
            with self._cond:
                self._cond.wait(0.1)
                if name in self._params:
                    return self._params[name]
        return None

    def wait_pose(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.pose() is not None and self.px4_time_s() is not None:
                return True
            time.sleep(0.05)
        return False

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._conn.close()
