"""PX4 flight modes as the mock flies them, and their HEARTBEAT encoding.

Mode encodings follow PX4's ``px4_custom_mode.h`` (see PX4_FACTS.md):
``custom_mode = (sub_mode << 24) | (main_mode << 16)``. Each mode the mock can fly is a
small *flight task* that turns the (estimated) vehicle state into a :class:`Setpoint` for
the shared vehicle model (``coaa_offboard.sim.vehicle``); the dynamics live there.

HOLD, LAND and TAKEOFF fly PX4's jerk-limited trajectory (``coaa_offboard.mock.trajectory``)
from the vehicle's state when the mode starts, towards the point PX4's navigator picks:
HOLD and LAND at the predicted stop point ahead of a moving vehicle (``preproject_stop_point``),
TAKEOFF above the start point, a HOLD after TAKEOFF at the take-off point. Which modes the
commander returns to after disarming is :func:`stored_as_user_intention`.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

from coaa_offboard.mock.trajectory import AutoTrajectory, TrajectoryLimits, braking_distance_m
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


def stored_as_user_intention(mode: Px4Mode) -> bool:
    """Whether the commander keeps ``mode`` as the mode to return to after disarming.

    PX4's ``UserModeIntention::change`` stores every user-selected mode except those that
    prevent arming (LAND, RTL and the other modes with ``mode_req_prevent_arming``) and
    TAKEOFF; the initial value is HOLD. So a vehicle that went OFFBOARD and then LAND sits
    in OFFBOARD after the landing, disarmed.
    """
    return mode not in (Px4Mode.LAND, Px4Mode.RTL, Px4Mode.TAKEOFF)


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
    takeoff_ramp_s
        ``MPC_TKO_RAMP_T``: the take-off trajectory accelerates at ``MPC_TKO_SPEED`` over
        this [s].
    spoolup_s
        ``COM_SPOOLUP_TIME``: motors spin up this long before the take-off trajectory
        starts [s].
    land_speed_m_s
        ``MPC_LAND_SPEED`` [m/s], below ``land_alt2_m``.
    descent_max_m_s
        ``MPC_Z_VEL_MAX_DN`` [m/s], above ``land_alt1_m``.
    land_alt1_m, land_alt2_m
        ``MPC_LAND_ALT1`` / ``_ALT2`` [m]: landing slows down linearly between them.
    land_alt3_m, land_crawl_m_s
        ``MPC_LAND_ALT3`` [m] / ``MPC_LAND_CRWL`` [m/s]: below ALT3 (by the distance
        sensor, which SIH has) PX4 descends at the crawl speed.
    return_alt_m
        ``RTL_RETURN_ALT`` [m above home]: the highest RTL climbs.
    descend_alt_m
        ``RTL_DESCEND_ALT`` [m above home]: RTL descends to this over home before landing.
    cone_angle_deg
        ``RTL_CONE_ANG``: half angle of the cone above home that RTL climbs into [deg].
    rtl_min_dist_m
        ``RTL_MIN_DIST``: beyond this distance from home RTL climbs to ``return_alt_m`` [m].
    cruise_m_s
        ``MPC_XY_CRUISE`` [m/s], horizontal speed of RTL.
    acceptance_radius_m
        ``NAV_ACC_RAD`` [m], horizontal radius where RTL counts as arrived.
    alt_acceptance_m
        ``NAV_MC_ALT_RAD``: altitude error at which a take-off or RTL climb counts as done
        [m]; PX4's TAKEOFF hands over to HOLD this far below the target.
    trajectory
        Limits of the jerk-limited trajectory (``MPC_JERK_AUTO``, ``MPC_ACC_HOR``, ...).
    """

    takeoff_alt_m: float = 2.5
    takeoff_speed_m_s: float = 1.5
    takeoff_ramp_s: float = 3.0
    spoolup_s: float = 1.0
    land_speed_m_s: float = 0.7
    descent_max_m_s: float = 1.5
    land_alt1_m: float = 10.0
    land_alt2_m: float = 5.0
    land_alt3_m: float = 1.0
    land_crawl_m_s: float = 0.3
    return_alt_m: float = 30.0
    descend_alt_m: float = 10.0
    cone_angle_deg: float = 45.0
    rtl_min_dist_m: float = 10.0
    cruise_m_s: float = 5.0
    acceptance_radius_m: float = 2.0
    alt_acceptance_m: float = 0.8
    trajectory: TrajectoryLimits = field(default_factory=TrajectoryLimits)


def landing_speed_m_s(limits: AutoLimits, altitude_m: float) -> float:
    """PX4's landing descent rate at an altitude above ground [m/s]."""
    if altitude_m <= limits.land_alt3_m:
        return limits.land_crawl_m_s
    lo, hi = limits.land_alt2_m, limits.land_alt1_m
    if altitude_m <= lo or hi <= lo:
        return limits.land_speed_m_s if altitude_m <= hi else limits.descent_max_m_s
    if altitude_m >= hi:
        return limits.descent_max_m_s
    frac = (altitude_m - lo) / (hi - lo)
    return limits.land_speed_m_s + frac * (limits.descent_max_m_s - limits.land_speed_m_s)


def rtl_return_alt_m(limits: AutoLimits, distance_m: float, altitude_m: float) -> float:
    """The altitude above home RTL returns at, PX4's ``computeReturnAltitude`` for a
    multicopter with ``RTL_CONE_ANG`` > 0 [m].

    Within ``NAV_ACC_RAD`` of home: twice the distance. Within ``RTL_MIN_DIST``: the height
    of the cone (half angle ``RTL_CONE_ANG``) over the distance, at least twice
    ``NAV_ACC_RAD``. Beyond: ``RTL_RETURN_ALT``. Never below the current altitude, never
    above ``RTL_RETURN_ALT``.

    Parameters
    ----------
    distance_m
        Horizontal distance from home [m].
    altitude_m
        Current altitude above home [m].
    """
    top = limits.return_alt_m
    if limits.cone_angle_deg <= 0.0:
        return max(altitude_m, top)
    if distance_m <= limits.acceptance_radius_m:
        alt = 2.0 * distance_m
    else:
        alt = top
        if distance_m <= limits.rtl_min_dist_m:
            half = math.radians(min(max(limits.cone_angle_deg, 1.0), 89.0))
            alt = min(distance_m / math.tan(half), alt)
        alt = max(alt, 2.0 * limits.acceptance_radius_m)
    return min(max(alt, altitude_m), top)


def _yaw(state: VehicleState) -> float:
    return state.yaw_rad


Vec3 = tuple[float, float, float]


def _p(state: VehicleState) -> Vec3:
    p = state.position_ned_m
    return (float(p[0]), float(p[1]), float(p[2]))


def _v(state: VehicleState) -> Vec3:
    v = state.velocity_ned_m_s
    return (float(v[0]), float(v[1]), float(v[2]))


def stop_point_ne_m(state: VehicleState, limits: AutoLimits) -> tuple[float, float]:
    """Where PX4's navigator puts HOLD's and LAND's point for a moving multicopter: ahead
    along the horizontal velocity by the predicted braking distance [m]."""
    p, v = _p(state), _v(state)
    speed = math.hypot(v[0], v[1])
    tr = limits.trajectory
    dist = braking_distance_m(speed, tr.jerk_m_s3, tr.accel_xy_m_s2, 0.6 * tr.jerk_m_s3)
    if speed < 1e-6:
        return (p[0], p[1])
    return (p[0] + v[0] / speed * dist, p[1] + v[1] / speed * dist)


class _TrajectoryTask:
    """A task that flies PX4's trajectory towards a target, one step per model time."""

    def __init__(self, state: VehicleState, trajectory: AutoTrajectory) -> None:
        self.trajectory = trajectory
        self._t_s = state.t_s
        self._last: Setpoint | None = None

    def _fly(
        self,
        state: VehicleState,
        target_ned_m: Vec3,
        yaw_rad: float,
        velocity_target_down_m_s: float | None = None,
        vertical_limits: tuple[float, float] | None = None,
        pin_z: bool = False,
    ) -> Setpoint:
        dt = state.t_s - self._t_s
        if self._last is not None and dt <= 0.0:
            return self._last  # read again at the same time (a stream): no new step
        self._t_s = state.t_s
        if pin_z:
            self.trajectory.force_z(float(state.position_ned_m[2]))
        pos, vel, acc = self.trajectory.step(
            _p(state), target_ned_m, max(dt, 0.0), velocity_target_down_m_s, vertical_limits
        )
        self._last = Setpoint(
            position_ned_m=pos, velocity_ned_m_s=vel, acceleration_ned_m_s2=acc, yaw_rad=yaw_rad
        )
        return self._last


def new_trajectory(state: VehicleState, limits: AutoLimits, accel_ned_m_s2: Vec3) -> AutoTrajectory:
    """PX4's trajectory as a flight task starts it: from the current state."""
    return AutoTrajectory(limits.trajectory, accel_ned_m_s2, _v(state), _p(state))


class HoldTask(_TrajectoryTask):
    """HOLD / POSCTL with centred sticks.

    In the air: PX4's trajectory from the vehicle's state when HOLD starts (including its
    acceleration, so a vehicle braking hard swings through and back) to the predicted stop
    point, or to ``hold_ned_m``. On the ground: stay.

    Parameters
    ----------
    state
        The vehicle's (estimated) state when HOLD starts.
    limits
        The automatic modes' parameters.
    accel_ned_m_s2
        The vehicle's estimated acceleration when HOLD starts [m/s^2].
    hold_ned_m
        The point to hold (e.g. the take-off point); None: the stop point.
    trajectory
        A trajectory to continue (TAKEOFF hands its own over); None starts one.
    """

    def __init__(
        self,
        state: VehicleState,
        limits: AutoLimits | None = None,
        accel_ned_m_s2: Vec3 = (0.0, 0.0, 0.0),
        hold_ned_m: Vec3 | None = None,
        trajectory: AutoTrajectory | None = None,
    ) -> None:
        limits = limits or AutoLimits()
        if hold_ned_m is None:
            n, e = stop_point_ne_m(state, limits)
            hold_ned_m = (n, e, float(state.position_ned_m[2]))
        self.hold_ned_m = hold_ned_m
        self.yaw_rad = _yaw(state)
        self._on_ground = state.on_ground
        super().__init__(state, trajectory or new_trajectory(state, limits, accel_ned_m_s2))

    def setpoint(self, state: VehicleState, limits: AutoLimits) -> Setpoint:
        if self._on_ground and state.on_ground:
            n, e, d = self.hold_ned_m
            return Setpoint.position(n, e, d, yaw_rad=self.yaw_rad)
        self._on_ground = False
        return self._fly(state, self.hold_ned_m, self.yaw_rad)


class TakeoffTask(_TrajectoryTask):
    """TAKEOFF: spool up, then PX4's take-off trajectory to ``MIS_TAKEOFF_ALT`` above home.

    The vertical trajectory starts at PX4's on-ground state (0.7 m/s down, as
    ``FlightTaskAuto::reActivate``), is held for ``COM_SPOOLUP_TIME``, then accelerates at
    ``MPC_TKO_SPEED / MPC_TKO_RAMP_T`` up to ``MPC_TKO_SPEED`` with its position pinned to
    the vehicle's (PX4 pins it below ``MPC_LAND_ALT1``). :meth:`done` once within
    ``NAV_MC_ALT_RAD`` of the target: HOLD then climbs the rest on the same trajectory.

    Parameters
    ----------
    state
        The vehicle's (estimated) state at the command.
    limits
        The automatic modes' parameters.
    home_down_m
        Home's NED down coordinate [m].
    takeoff_alt_m
        Altitude above home [m]; None: ``MIS_TAKEOFF_ALT``.
    """

    def __init__(
        self,
        state: VehicleState,
        limits: AutoLimits,
        home_down_m: float = 0.0,
        takeoff_alt_m: float | None = None,
    ) -> None:
        p = _p(state)
        alt = limits.takeoff_alt_m if takeoff_alt_m is None else takeoff_alt_m
        self.target_ned_m = (p[0], p[1], min(home_down_m - alt, p[2]))
        self.yaw_rad = _yaw(state)
        self._start_s = state.t_s
        self._from_ground = state.on_ground
        down_m_s = 0.7 if state.on_ground else float(state.velocity_ned_m_s[2])
        trajectory = AutoTrajectory(limits.trajectory, (0.0, 0.0, 0.0), (0.0, 0.0, down_m_s), p)
        super().__init__(state, trajectory)

    def setpoint(self, state: VehicleState, limits: AutoLimits) -> Setpoint:
        if self._from_ground and state.t_s - self._start_s < limits.spoolup_s:
            n, e, _ = self.target_ned_m
            self._t_s = state.t_s
            return Setpoint(position_ned_m=(n, e, _NAN), velocity_ned_m_s=(_NAN, _NAN, 0.7))
        low = -float(state.position_ned_m[2]) < limits.land_alt1_m
        accel = limits.takeoff_speed_m_s / max(limits.takeoff_ramp_s, 1e-3)
        vertical = (limits.takeoff_speed_m_s, min(accel, limits.trajectory.accel_up_m_s2))
        return self._fly(
            state,
            self.target_ned_m,
            self.yaw_rad,
            vertical_limits=vertical if low else None,
            pin_z=low,
        )

    def done(self, state: VehicleState, limits: AutoLimits) -> bool:
        return float(state.position_ned_m[2]) <= self.target_ned_m[2] + limits.alt_acceptance_m


class LandTask(_TrajectoryTask):
    """LAND: PX4's trajectory to the predicted stop point (a vehicle that is still moving
    brakes, and drifts on past the point where LAND was commanded), descending at PX4's
    landing speed profile.

    Parameters
    ----------
    state
        The vehicle's (estimated) state at the command.
    limits
        The automatic modes' parameters.
    accel_ned_m_s2
        The vehicle's estimated acceleration [m/s^2].
    at_ne_m
        Land here instead of at the stop point (RTL over home).
    ground_down_m
        The down coordinate of the ground below, for the landing speed profile [m].
    """

    def __init__(
        self,
        state: VehicleState,
        limits: AutoLimits | None = None,
        accel_ned_m_s2: Vec3 = (0.0, 0.0, 0.0),
        at_ne_m: tuple[float, float] | None = None,
        ground_down_m: float = 0.0,
    ) -> None:
        limits = limits or AutoLimits()
        self.at_ne_m = at_ne_m if at_ne_m is not None else stop_point_ne_m(state, limits)
        self.ground_down_m = ground_down_m
        self.yaw_rad = _yaw(state)
        super().__init__(state, new_trajectory(state, limits, accel_ned_m_s2))

    def setpoint(self, state: VehicleState, limits: AutoLimits) -> Setpoint:
        altitude_m = self.ground_down_m - float(state.position_ned_m[2])
        speed = landing_speed_m_s(limits, altitude_m)
        target = (self.at_ne_m[0], self.at_ne_m[1], _NAN)
        return self._fly(state, target, self.yaw_rad, velocity_target_down_m_s=speed)


class RtlPhase(enum.Enum):
    CLIMB = "climb"
    RETURN = "return"
    DESCEND = "descend"
    LAND = "land"


class RtlTask:
    """RTL: climb to the return altitude (:func:`rtl_return_alt_m`), fly home at cruise
    speed, descend to ``RTL_DESCEND_ALT`` if higher, land.

    Parameters
    ----------
    state
        The vehicle's (estimated) state at the command.
    limits
        The automatic modes' parameters.
    home_ned_m
        Home [m].
    """

    def __init__(self, state: VehicleState, limits: AutoLimits, home_ned_m: tuple[float, ...]):
        p = state.position_ned_m
        self.home_ne_m = (float(home_ned_m[0]), float(home_ned_m[1]))
        self.home_down_m = float(home_ned_m[2])
        dist = math.hypot(float(p[0]) - self.home_ne_m[0], float(p[1]) - self.home_ne_m[1])
        altitude = self.home_down_m - float(p[2])
        self.return_alt_m = rtl_return_alt_m(limits, dist, altitude)
        self.return_down_m = self.home_down_m - self.return_alt_m
        self.descend_down_m = self.home_down_m - min(limits.descend_alt_m, self.return_alt_m)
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
                self.phase = RtlPhase.DESCEND
        if self.phase is RtlPhase.DESCEND and float(p[2]) >= self.descend_down_m - 0.5:
            self.phase = RtlPhase.LAND
            self._land = LandTask(
                state, limits, at_ne_m=self.home_ne_m, ground_down_m=self.home_down_m
            )
        if self.phase is RtlPhase.CLIMB:
            n, e = self.start_ne_m
            return Setpoint.position(n, e, self.return_down_m, yaw_rad=self.yaw_rad)
        if self.phase is RtlPhase.RETURN:
            n, e = self.home_ne_m
            return Setpoint(
                position_ned_m=(n, e, self.return_down_m),
                max_horizontal_m_s=limits.cruise_m_s,
            )
        if self.phase is RtlPhase.DESCEND:
            n, e = self.home_ne_m
            return Setpoint.position(n, e, self.descend_down_m)
        assert self._land is not None
        return self._land.setpoint(state, limits)
