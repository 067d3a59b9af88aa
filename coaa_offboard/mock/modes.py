"""PX4 flight modes as the mock flies them, and their HEARTBEAT encoding.

Mode encodings follow PX4's ``px4_custom_mode.h`` (see PX4_FACTS.md):
``custom_mode = (sub_mode << 24) | (main_mode << 16)``. Each mode the mock can fly is a
small *flight task* that turns the true vehicle state into a :class:`Setpoint` for the
shared vehicle model (``coaa_offboard.sim.vehicle``); the dynamics live there.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from coaa_offboard.sim.vehicle import Setpoint, VehicleState

_NAN = float("nan")

# MAV_MODE_FLAG bits used by PX4.
MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MODE_FLAG_STABILIZE_ENABLED = 16
MODE_FLAG_GUIDED_ENABLED = 8
MODE_FLAG_AUTO_ENABLED = 4
MODE_FLAG_SAFETY_ARMED = 128


class Px4Mode(enum.Enum):
    """PX4 main/sub modes the mock knows, valued ``(main_mode, sub_mode)``."""

    POSCTL = (3, 0)
    READY = (4, 1)
    TAKEOFF = (4, 2)
    HOLD = (4, 3)
    MISSION = (4, 4)
    RTL = (4, 5)
    LAND = (4, 6)
    OFFBOARD = (6, 0)

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT ``custom_mode`` of this mode."""
        main, sub = self.value
        return (sub << 24) | (main << 16)

    @classmethod
    def from_main_sub(cls, main_mode: int, sub_mode: int) -> Px4Mode | None:
        """The mode for DO_SET_MODE's param2/param3, or None if unknown."""
        if main_mode == 4 and sub_mode == 0:
            return None  # AUTO without a sub mode: PX4 picks MISSION; not flown by the mock
        for mode in cls:
            if mode.value == (main_mode, sub_mode):
                return mode
        return None

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> Px4Mode | None:
        """The mode for a HEARTBEAT ``custom_mode``, or None if unknown."""
        return cls.from_main_sub((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


def base_mode(mode: Px4Mode, armed: bool) -> int:
    """HEARTBEAT ``base_mode`` as PX4 fills it (0x1d / 0x9d / 0x11 / 0x91 ...)."""
    flags = MODE_FLAG_CUSTOM_MODE_ENABLED
    if mode is Px4Mode.OFFBOARD:
        flags |= MODE_FLAG_STABILIZE_ENABLED
    elif mode is Px4Mode.POSCTL:
        flags |= MODE_FLAG_STABILIZE_ENABLED | 64  # MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    else:
        flags |= MODE_FLAG_STABILIZE_ENABLED | MODE_FLAG_GUIDED_ENABLED | MODE_FLAG_AUTO_ENABLED
    if armed:
        flags |= MODE_FLAG_SAFETY_ARMED
    return flags


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE as PX4 reports it in EXTENDED_SYS_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class MavState(enum.IntEnum):
    """MAV_STATE values PX4 puts in HEARTBEAT ``system_status``."""

    UNINIT = 0
    STANDBY = 3
    ACTIVE = 4
    CRITICAL = 5


@dataclass(frozen=True)
class AutoLimits:
    """Parameters of PX4's automatic modes used by the flight tasks (PX4 names).

    Parameters
    ----------
    takeoff_alt_m
        ``MIS_TAKEOFF_ALT`` [m above home].
    takeoff_speed_m_s
        ``MPC_TKO_SPEED`` [m/s].
    land_speed_m_s
        ``MPC_LAND_SPEED`` [m/s], below ``land_alt2_m``.
    descent_max_m_s
        ``MPC_Z_VEL_MAX_DN`` [m/s], above ``land_alt1_m``.
    land_alt1_m, land_alt2_m
        ``MPC_LAND_ALT1`` / ``_ALT2`` [m]: landing slows down linearly between them.
    return_alt_m
        ``RTL_RETURN_ALT`` [m above home].
    cruise_m_s
        ``MPC_XY_CRUISE`` [m/s], horizontal speed of RTL.
    acceptance_radius_m
        ``NAV_ACC_RAD`` [m], horizontal radius where RTL counts as arrived.
    alt_acceptance_m
        Altitude error at which a take-off or RTL climb counts as done [m].
    """

    takeoff_alt_m: float = 2.5
    takeoff_speed_m_s: float = 1.5
    land_speed_m_s: float = 0.7
    descent_max_m_s: float = 1.5
    land_alt1_m: float = 10.0
    land_alt2_m: float = 5.0
    return_alt_m: float = 30.0
    cruise_m_s: float = 5.0
    acceptance_radius_m: float = 2.0
    alt_acceptance_m: float = 0.3


def landing_speed_m_s(limits: AutoLimits, altitude_m: float) -> float:
    """PX4's landing descent rate at an altitude above ground [m/s]."""
    lo, hi = limits.land_alt2_m, limits.land_alt1_m
    if altitude_m <= lo or hi <= lo:
        return limits.land_speed_m_s if altitude_m <= hi else limits.descent_max_m_s
    if altitude_m >= hi:
        return limits.descent_max_m_s
    frac = (altitude_m - lo) / (hi - lo)
    return limits.land_speed_m_s + frac * (limits.descent_max_m_s - limits.land_speed_m_s)


def _yaw(state: VehicleState) -> float:
    return state.yaw_rad


class HoldTask:
    """HOLD / POSCTL with centred sticks: brake, then hold (or hold a given point)."""

    def __init__(self, state: VehicleState, hold_ned_m: tuple[float, float, float] | None = None):
        self.hold_ned_m = hold_ned_m
        self.yaw_rad = _yaw(state)

    def setpoint(self, state: VehicleState, limits: AutoLimits) -> Setpoint:
        if self.hold_ned_m is not None:
            n, e, d = self.hold_ned_m
            return Setpoint.position(n, e, d, yaw_rad=self.yaw_rad)
        return Setpoint.hold(yaw_rad=self.yaw_rad)


class TakeoffTask:
    """TAKEOFF: climb at ``MPC_TKO_SPEED`` above the start point to ``MIS_TAKEOFF_ALT``."""

    def __init__(self, state: VehicleState, limits: AutoLimits):
        p = state.position_ned_m
        self.target_ned_m = (float(p[0]), float(p[1]), -limits.takeoff_alt_m)
        self.yaw_rad = _yaw(state)

    def setpoint(self, state: VehicleState, limits: AutoLimits) -> Setpoint:
        n, e, d = self.target_ned_m
        return Setpoint(
            position_ned_m=(n, e, d),
            yaw_rad=self.yaw_rad,
            max_climb_m_s=limits.takeoff_speed_m_s,
        )

    def done(self, state: VehicleState, limits: AutoLimits) -> bool:
        return float(state.position_ned_m[2]) <= self.target_ned_m[2] + limits.alt_acceptance_m


class LandTask:
    """LAND: hold the horizontal position and descend at PX4's landing speed profile."""

    def __init__(self, state: VehicleState, at_ne_m: tuple[float, float] | None = None):
        p = state.position_ned_m
        self.at_ne_m = at_ne_m if at_ne_m is not None else (float(p[0]), float(p[1]))
        self.yaw_rad = _yaw(state)

    def setpoint(self, state: VehicleState, limits: AutoLimits) -> Setpoint:
        altitude_m = -float(state.position_ned_m[2])
        speed = landing_speed_m_s(limits, altitude_m)
        return Setpoint(
            position_ned_m=(self.at_ne_m[0], self.at_ne_m[1], _NAN),
            velocity_ned_m_s=(_NAN, _NAN, speed),
            yaw_rad=self.yaw_rad,
            max_descent_m_s=speed,
        )


class RtlPhase(enum.Enum):
    CLIMB = "climb"
    RETURN = "return"
    LAND = "land"


class RtlTask:
    """RTL: climb to ``RTL_RETURN_ALT`` (or stay higher), fly home at cruise speed, land."""

    def __init__(self, state: VehicleState, limits: AutoLimits, home_ned_m: tuple[float, ...]):
        p = state.position_ned_m
        self.home_ne_m = (float(home_ned_m[0]), float(home_ned_m[1]))
        self.return_down_m = min(float(p[2]), float(home_ned_m[2]) - limits.return_alt_m)
        self.start_ne_m = (float(p[0]), float(p[1]))
        self.phase = RtlPhase.CLIMB
        self.yaw_rad = _yaw(state)
        self._land: LandTask | None = None

    @property
    def landing(self) -> bool:
        return self.phase is RtlPhase.LAND

    def setpoint(self, state: VehicleState, limits: AutoLimits) -> Setpoint:
        p = state.position_ned_m
        if self.phase is RtlPhase.CLIMB and float(p[2]) <= self.return_down_m + 0.5:
            self.phase = RtlPhase.RETURN
        if self.phase is RtlPhase.RETURN:
            dist = math.hypot(self.home_ne_m[0] - float(p[0]), self.home_ne_m[1] - float(p[1]))
            if dist <= limits.acceptance_radius_m:
                self.phase = RtlPhase.LAND
                self._land = LandTask(state, self.home_ne_m)
        if self.phase is RtlPhase.CLIMB:
            n, e = self.start_ne_m
            return Setpoint.position(n, e, self.return_down_m, yaw_rad=self.yaw_rad)
        if self.phase is RtlPhase.RETURN:
            n, e = self.home_ne_m
            return Setpoint(
                position_ned_m=(n, e, self.return_down_m),
                max_horizontal_m_s=limits.cruise_m_s,
            )
        assert self._land is not None
        return self._land.setpoint(state, limits)
