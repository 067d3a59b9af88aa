"""Fakes for the executor, shipped with the package: a virtual clock, a kinematic autopilot
and a scan source, so the state machine can be tested without sockets or real sleeps."""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, replace

import numpy as np

from coaa_offboard.app.autopilot import Mode, Telemetry
from coaa_offboard.app.executor import ScanReading
from coaa_offboard.app.geofence import GeofenceSync, GeofenceUpload
from coaa_offboard.app.setpoints import OffboardSetpoint
from coaa_offboard.core.scan import Scan
from coaa_offboard.core.setpoints import PX4_MPC_XY_P
from coaa_offboard.errors import ArmingDenied, HomeUnavailable, OffboardRejected
from coaa_offboard.mission.schema import PX4_SITL_HOME, VehicleHome
from coaa_offboard.px4_safety import RECOMMENDED_PX4_PARAMS

SITL_HOME = VehicleHome(*PX4_SITL_HOME)
"""PX4 SITL's default home, the fake's (at its local origin)."""


class FakeClock:
    """Virtual time: ``sleep`` advances it at once (and yields ``real_yield_s`` of real time
    so that worker threads, such as the planner's, get to run)."""

    def __init__(self, start_s: float = 1000.0, real_yield_s: float = 0.001) -> None:
        self.t = start_s
        self._real = real_yield_s

    def now(self) -> float:
        return self.t

    async def sleep(self, seconds: float) -> None:
        self.t += max(seconds, 0.0)
        await asyncio.sleep(self._real)


@dataclass
class FakeFaults:
    deny_arming: bool = False
    reject_offboard: bool = False
    link_lost_after_s: float | None = None
    pilot_takes_over_after_s: float | None = None
    takeoff_short_m: float = 0.0
    """TAKEOFF ends this far below the altitude (as PX4's does) and HOLD climbs the rest
    at 0.5 m/s."""
    disarmed_in_offboard: bool = False
    """Start as PX4 does after landing from OFFBOARD: disarmed, in OFFBOARD, refusing to
    arm there ("No offboard signal")."""
    refuse_geofence: bool = False
    """Refuse the geofence upload (PreflightError, as a vehicle NACKing the transfer)."""


class FakeAutopilot:
    """A point mass following PX4's position loop ``v_sp = v_ff + 0.95 (p_sp - p)``, clipped
    at ``max_speed_m_s``, through a first-order velocity lag of ``velocity_lag_s`` (PX4's
    velocity loop), advanced lazily on every ``telemetry()`` call. ``home`` is what
    it reports as its home (None: never any); ``params`` the PX4 parameters it reports (the
    recommended failsafe set; missing names read as None)."""

    def __init__(
        self,
        clock: FakeClock,
        faults: FakeFaults | None = None,
        max_speed_m_s: float = 12.0,
        home: VehicleHome | None = SITL_HOME,
        velocity_lag_s: float = 0.2,
    ) -> None:
        self.clock = clock
        self.faults = faults or FakeFaults()
        self.max_speed_m_s = max_speed_m_s
        self.velocity_lag_s = velocity_lag_s
        self.home = home
        self.p = np.zeros(3)
        self.v = np.zeros(3)
        self.mode = Mode.HOLD
        self.armed = False
        self.setpoint: OffboardSetpoint | None = None
        self.setpoints: list[tuple[float, OffboardSetpoint]] = []
        self.takeoff_alt_m = 2.5
        self.calls: list[str] = []
        self.texts: list[str] = []
        self.emergency_holds = 0
        self.geofence = GeofenceUpload()
        """The geofence the vehicle holds (the last upload; empty after a clear)."""
        self.geofence_uploads: list[GeofenceUpload] = []
        self._t = clock.now()
        self._offboard_t: float | None = None
        self.params: dict[str, float] = {
            "COM_OF_LOSS_T": 1.0,
            "COM_RC_IN_MODE": 1,
            "GF_PREDICT": 0,
            "COM_LOW_BAT_ACT": 0,
            **RECOMMENDED_PX4_PARAMS,
        }
        if self.faults.disarmed_in_offboard:
            self.mode = Mode.OFFBOARD

    # -- model -----------------------------------------------------------------------
    def _advance(self) -> None:
        now = self.clock.now()
        dt = now - self._t
        self._t = now
        if dt <= 0:
            return
        f = self.faults
        if (
            f.pilot_takes_over_after_s is not None
            and self._offboard_t is not None
            and now - self._offboard_t > f.pilot_takes_over_after_s
            and self.mode is Mode.OFFBOARD
        ):
            self.mode = Mode.POSCTL
        sp = self.setpoint
        if self.mode is Mode.OFFBOARD and sp is not None:
            target = np.array(sp.position_ned_m)
            ff = np.zeros(3) if sp.velocity_ned_m_s is None else np.array(sp.velocity_ned_m_s)
            v = ff + PX4_MPC_XY_P * (target - self.p)
            speed = float(np.hypot(v[0], v[1]))
            if speed > self.max_speed_m_s:
                v[:2] *= self.max_speed_m_s / speed
            lag = 1.0 if self.velocity_lag_s <= 0 else 1.0 - math.exp(-dt / self.velocity_lag_s)
            self.v = self.v + (v - self.v) * lag
        elif self.mode is Mode.LAND:
            self.v = np.array([0.0, 0.0, 1.0])
        elif self.mode is Mode.HOLD and self.armed and self.p[2] > -self.takeoff_alt_m + 0.01:
            self.v = np.array([0.0, 0.0, -0.5])  # the rest of the climb, in HOLD
        else:
            self.v = np.zeros(3)
        self.p = self.p + self.v * dt
        if self.p[2] >= 0.0 and self.mode is Mode.LAND:
            self.p[2] = 0.0
            self.armed = False
            self.mode = Mode.HOLD

    # -- Autopilot -------------------------------------------------------------------
    async def connect(self, url: str, timeout_s: float) -> None:
        self.calls.append("connect")

    async def run_telemetry(self) -> None:
        await asyncio.Event().wait()

    def telemetry(self) -> Telemetry:
        self._advance()
        now = self.clock.now()
        lost = (
            self.faults.link_lost_after_s is not None
            and self._offboard_t is not None
            and now - self._offboard_t > self.faults.link_lost_after_s
        )
        updated = now - 5.0 if lost else now
        return Telemetry(
            position_ned_m=(float(self.p[0]), float(self.p[1]), float(self.p[2])),
            velocity_ned_m_s=(float(self.v[0]), float(self.v[1]), float(self.v[2])),
            yaw_deg=0.0,
            mode=self.mode,
            armed=self.armed,
            in_air=self.p[2] < -0.1,
            landed=self.p[2] >= -0.1,
            updated_s=updated,
        )

    async def wait_healthy(self, timeout_s: float) -> None:
        self.calls.append("wait_healthy")

    async def home_position(self, timeout_s: float) -> VehicleHome:
        self.calls.append("home_position")
        if self.home is None:
            await self.clock.sleep(timeout_s)
            raise HomeUnavailable(f"the vehicle reported no home position within {timeout_s:.0f} s")
        return self.home

    async def set_takeoff_altitude(self, altitude_m: float) -> None:
        self.takeoff_alt_m = altitude_m

    async def get_param(self, name: str) -> float | None:
        return self.params.get(name)

    async def arming_problems(self) -> list[str]:
        return ["No offboard signal"] if self.mode is Mode.OFFBOARD and not self.armed else []

    async def arm(self) -> None:
        self.calls.append("arm")
        if self.faults.deny_arming:
            self.texts.append("Arming denied: Resolve system health failures first")
            raise ArmingDenied("arming denied: COMMAND_DENIED")
        if self.mode is Mode.OFFBOARD and self.setpoint is None:
            self.texts.append("Arming denied: No offboard signal")
            raise ArmingDenied("arming denied: COMMAND_DENIED")
        self.armed = True

    async def takeoff(self) -> None:
        self.calls.append("takeoff")
        self._advance()
        self.p[2] = -(self.takeoff_alt_m - self.faults.takeoff_short_m)
        self.mode = Mode.HOLD

    async def send_setpoint(self, setpoint: OffboardSetpoint) -> None:
        self.send_setpoint_nowait(setpoint)

    def send_setpoint_nowait(self, setpoint: OffboardSetpoint) -> None:
        self._advance()
        self.setpoint = setpoint
        self.setpoints.append((self.clock.now(), setpoint))

    async def start_offboard(self) -> None:
        self.calls.append("start_offboard")
        if self.setpoint is None:
            raise OffboardRejected("offboard rejected: NO_SETPOINT_SET")
        if self.faults.reject_offboard:
            self.texts.append("Switching to Offboard is currently not available")
            return  # PX4's first ACK says ACCEPTED; the refusal follows
        self._advance()
        self.mode = Mode.OFFBOARD
        self._offboard_t = self.clock.now()

    async def hold(self) -> None:
        self.calls.append("hold")
        self._advance()
        self.mode = Mode.HOLD

    async def land(self) -> None:
        self.calls.append("land")
        self._advance()
        self.mode = Mode.LAND

    async def return_to_launch(self) -> None:
        self.calls.append("rtl")
        self._advance()
        self.mode = Mode.LAND

    def emergency_hold(self, setpoint: OffboardSetpoint | None = None) -> None:
        """Counted; ``setpoint`` (when given) becomes what the vehicle flies, as MAVSDK's
        re-send of it would make it (no time is advanced: this runs on the watchdog
        thread)."""
        self.emergency_holds += 1
        if setpoint is not None:
            self.setpoint = setpoint

    def statustexts_since(self, index: int) -> list[str]:
        return self.texts[index:]

    async def upload_geofence(self, fence: GeofenceUpload) -> GeofenceSync:
        """Recorded in ``geofence_uploads`` (a clear as an empty fence); ``geofence`` is
        then what the vehicle holds."""
        from coaa_offboard.errors import PreflightError

        self.calls.append("clear_geofence" if fence.empty else "upload_geofence")
        if self.faults.refuse_geofence:
            raise PreflightError("the vehicle refused uploading the geofence: ERROR")
        self.geofence_uploads.append(fence)
        self.geofence = fence
        return GeofenceSync("cleared" if fence.empty else "uploaded", fence.item_count, True)

    async def clear_geofence(self) -> GeofenceSync:
        return await self.upload_geofence(GeofenceUpload())

    async def close(self) -> None:
        self.calls.append("close")


def empty_scan(n_beams: int = 36, range_max_m: float = 10.0) -> Scan:
    """A scan with no return in any direction."""
    return Scan(
        timestamp_s=0.0,
        angle_min_rad=-math.pi,
        angle_increment_rad=2 * math.pi / n_beams,
        range_min_m=0.1,
        range_max_m=range_max_m,
        ranges_m=np.full(n_beams, np.inf),
    )


class FakeScans:
    """Always-fresh empty scans, until ``silent_from_s`` (clock time) if set."""

    def __init__(self, clock: FakeClock, silent_from_s: float | None = None) -> None:
        self.clock = clock
        self.silent_from_s = silent_from_s
        self._last: ScanReading | None = None
        self._seq = 0

    def latest(self) -> ScanReading | None:
        now = self.clock.now()
        if self.silent_from_s is not None and now >= self.silent_from_s:
            return self._last
        self._seq += 1
        self._last = ScanReading(empty_scan(), self._seq, now)
        return self._last

    def silence(self) -> None:
        self.silent_from_s = self.clock.now()


def copy_with(tel: Telemetry, **changes: object) -> Telemetry:
    return replace(tel, **changes)  # type: ignore[arg-type]
