"""Multirotor vehicle model: PX4's position/velocity controller on a point mass.

One implementation shared by the offline simulator and the mock PX4 autopilot. Pure: no
clock, no I/O; time is passed in and a run is deterministic.

Model (see /work/shared/PX4_FACTS.md, "Horizontal velocity response", and
docs of PX4 ``mc_pos_control``):

* Position loop (per setpoint axis): ``v_sp = v_ff + K_p (p_sp - p)``, horizontal part
  clipped as a vector at ``MPC_XY_VEL_MAX``, vertical at ``MPC_Z_VEL_MAX_UP`` / ``_DN``.
* Velocity loop: ``a_cmd = P e + I int(e) - D lpf_5Hz(dv/dt)`` with ``e = v_sp - v``
  (``MPC_XY_VEL_P_ACC``, ``_I_ACC``, ``_D_ACC``). The horizontal part is clipped as a
  vector at ``g tan(MPC_TILTMAX_AIR)`` with tracking anti-windup (gain ``2 / P``, as PX4).
* Actuation: ``a_cmd`` is delayed by a dead time and passed through a first-order lag
  (attitude loop + motors), giving the thrust acceleration ``a_thr`` net of hover thrust.
* Plant: ``dv/dt = a_thr - k_drag v`` (SIH's linear drag ``SIH_KDV``), ``dp/dt = v``.
* HOLD (``Setpoint.hold()``): a jerk- and acceleration-limited braking reference
  (``MPC_JERK_AUTO``-, ``MPC_ACC_HOR``-like) from the velocity at the switch, tracked with
  position + velocity + acceleration feed-forward, then a position hold where it stopped.
* Ground: the ground is ``z = 0`` (NED, down positive); the vehicle cannot go below it.
  On the ground horizontal motion stops and the integrators are reset (PX4 resets them
  while landed). A climb request from the ground lifts off after a spool-up delay and
  ramps the climb-rate limit (``MPC_TKO_RAMP_T``-like). Disarmed, thrust is off.

Axes with a NaN (or absent) position and velocity are "not controlled", as bits set in a
MAVLink type mask; the model flies them at zero velocity.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
Vec3 = tuple[float, float, float]

GRAVITY_M_S2 = 9.80665
_NAN = float("nan")


@dataclass(frozen=True)
class VehicleParams:
    """Parameters of the vehicle model, named after the PX4 parameters they mirror.

    Parameters
    ----------
    xy_vel_p_acc, xy_vel_i_acc, xy_vel_d_acc
        Horizontal velocity loop gains ``MPC_XY_VEL_P_ACC`` [1/s], ``_I_ACC`` [1/s^2],
        ``_D_ACC`` [-]. Defaults 2.0 / 0.38 / 0.48 are effective values fitted to the
        recorded SIH step responses (PX4's parameters are 1.8 / 0.4 / 0.2; with them the
        model's knee is sharper, t63 0.91 s instead of PX4's 1.05 s).
    accel_lpf_hz
        Cut-off of the low-pass on the measured acceleration used by the D term
        (``MPC_VELD_LP``) [Hz].
    tilt_max_deg
        ``MPC_TILTMAX_AIR``; horizontal acceleration is clipped at ``g tan(tilt)`` [deg].
    xy_p
        ``MPC_XY_P``, horizontal position gain [1/s].
    xy_vel_max_m_s
        ``MPC_XY_VEL_MAX``, horizontal velocity setpoint limit [m/s].
    z_p
        ``MPC_Z_P``-like vertical position gain [1/s]; 0.8 fits the recorded take-off (PX4's
        default 1.0 shaped by its jerk-limited auto trajectory).
    z_vel_p_acc, z_vel_i_acc, z_vel_d_acc
        ``MPC_Z_VEL_P_ACC`` [1/s], ``_I_ACC`` [1/s^2], ``_D_ACC`` [-].
    z_vel_max_up_m_s, z_vel_max_dn_m_s
        ``MPC_Z_VEL_MAX_UP`` / ``_DN``, climb and descent rate limits [m/s].
    z_acc_max_m_s2
        Limit on the commanded vertical acceleration, either way [m/s^2].
    actuator_delay_s
        Dead time between the commanded and the produced acceleration [s].
    thrust_lag_s
        Time constant of the first-order lag after the dead time [s] (fitted: 0.215).
    drag_per_s
        Linear drag ``SIH_KDV`` divided by mass [1/s] (fitted: 1.05, SIH's is 1.0); near 0
        for a real airframe.
    takeoff_speed_m_s
        ``MPC_TKO_SPEED``, climb rate of a take-off [m/s] (used by the mock's TAKEOFF).
    land_speed_m_s
        ``MPC_LAND_SPEED``, descent rate of a landing [m/s] (used by the mock's LAND).
    takeoff_spool_s
        Time on the ground between a climb request and thrust building up (spool-up plus
        the invisible part of PX4's take-off ramp) [s]; 3.9 fitted to the recorded
        take-off (lift-off 4.3 s after the command).
    takeoff_ramp_s
        ``MPC_TKO_RAMP_T``-like ramp of the climb-rate limit after the spool-up [s]; 2.6
        fitted to the recorded take-off.
    hold_acc_m_s2
        ``MPC_ACC_HOR``-like peak deceleration of the HOLD braking reference [m/s^2];
        2.5 fitted to the recorded HOLD from 4.5 m/s (E4c).
    hold_jerk_m_s3
        ``MPC_JERK_AUTO``-like jerk of the HOLD braking reference [m/s^3]; 3.0 fitted to E4c.
    yaw_rate_max_deg_s
        ``MPC_YAWRAUTO_MAX``, yaw rate limit [deg/s].
    radius_m
        Radius of the vehicle for collision checks by others [m].
    """

    xy_vel_p_acc: float = 2.0
    xy_vel_i_acc: float = 0.38
    xy_vel_d_acc: float = 0.48
    accel_lpf_hz: float = 5.0
    tilt_max_deg: float = 45.0
    xy_p: float = 0.95
    xy_vel_max_m_s: float = 12.0
    z_p: float = 0.8
    z_vel_p_acc: float = 4.0
    z_vel_i_acc: float = 2.0
    z_vel_d_acc: float = 0.0
    z_vel_max_up_m_s: float = 3.0
    z_vel_max_dn_m_s: float = 1.5
    z_acc_max_m_s2: float = GRAVITY_M_S2
    actuator_delay_s: float = 0.12
    thrust_lag_s: float = 0.215
    drag_per_s: float = 1.05
    takeoff_speed_m_s: float = 1.5
    land_speed_m_s: float = 0.7
    takeoff_spool_s: float = 3.9
    takeoff_ramp_s: float = 2.6
    hold_acc_m_s2: float = 2.5
    hold_jerk_m_s3: float = 3.0
    yaw_rate_max_deg_s: float = 45.0
    radius_m: float = 0.4

    def __post_init__(self) -> None:
        positive = {
            "accel_lpf_hz": self.accel_lpf_hz,
            "xy_vel_max_m_s": self.xy_vel_max_m_s,
            "z_vel_max_up_m_s": self.z_vel_max_up_m_s,
            "z_vel_max_dn_m_s": self.z_vel_max_dn_m_s,
            "z_acc_max_m_s2": self.z_acc_max_m_s2,
            "thrust_lag_s": self.thrust_lag_s,
            "hold_acc_m_s2": self.hold_acc_m_s2,
            "hold_jerk_m_s3": self.hold_jerk_m_s3,
            "yaw_rate_max_deg_s": self.yaw_rate_max_deg_s,
        }
        for name, value in positive.items():
            if not (value > 0.0 and math.isfinite(value)):
                raise ValueError(f"VehicleParams.{name} must be positive, got {value}")
        non_negative = {
            "xy_vel_p_acc": self.xy_vel_p_acc,
            "xy_vel_i_acc": self.xy_vel_i_acc,
            "xy_vel_d_acc": self.xy_vel_d_acc,
            "xy_p": self.xy_p,
            "z_p": self.z_p,
            "z_vel_p_acc": self.z_vel_p_acc,
            "z_vel_i_acc": self.z_vel_i_acc,
            "z_vel_d_acc": self.z_vel_d_acc,
            "actuator_delay_s": self.actuator_delay_s,
            "drag_per_s": self.drag_per_s,
            "takeoff_speed_m_s": self.takeoff_speed_m_s,
            "land_speed_m_s": self.land_speed_m_s,
            "takeoff_spool_s": self.takeoff_spool_s,
            "takeoff_ramp_s": self.takeoff_ramp_s,
            "radius_m": self.radius_m,
        }
        for name, value in non_negative.items():
            if not (value >= 0.0 and math.isfinite(value)):
                raise ValueError(f"VehicleParams.{name} must be >= 0 and finite, got {value}")
        if not 0.0 < self.tilt_max_deg < 90.0:
            raise ValueError(
                f"VehicleParams.tilt_max_deg must be in (0, 90), got {self.tilt_max_deg}"
            )

    @property
    def xy_acc_max_m_s2(self) -> float:
        """Horizontal acceleration limit ``g tan(MPC_TILTMAX_AIR)`` [m/s^2]."""
        return GRAVITY_M_S2 * math.tan(math.radians(self.tilt_max_deg))


def _vec3(value: Vec3 | None, name: str) -> Vec3 | None:
    if value is None:
        return None
    if len(value) != 3:
        raise ValueError(f"Setpoint.{name} must have 3 components, got {len(value)}")
    return (float(value[0]), float(value[1]), float(value[2]))


@dataclass(frozen=True)
class Setpoint:
    """What the autopilot's position controller is asked to follow.

    Parameters
    ----------
    position_ned_m
        Position setpoint, NED [m]; NaN components are not controlled.
    velocity_ned_m_s
        Velocity setpoint, NED [m/s]. With a position on the same axis it is the
        feed-forward; NaN components are not controlled.
    yaw_rad
        Yaw setpoint [rad], None or NaN to keep the current yaw.
    brake
        HOLD: brake from the current velocity, then hold where stopped (horizontally) and
        at the altitude where braking started. Position and velocity are ignored.
    max_climb_m_s, max_descent_m_s
        Override the vertical rate limits [m/s] (e.g. take-off and landing speeds).
    max_horizontal_m_s
        Override the horizontal velocity setpoint limit [m/s] (e.g. RTL cruise speed).
    acceleration_ned_m_s2
        Acceleration feed-forward, NED [m/s^2], added to the velocity loop's output (PX4's
        trajectory setpoint of its automatic modes); NaN components or None: none.
    """

    position_ned_m: Vec3 | None = None
    velocity_ned_m_s: Vec3 | None = None
    yaw_rad: float | None = None
    brake: bool = False
    max_climb_m_s: float | None = None
    max_descent_m_s: float | None = None
    max_horizontal_m_s: float | None = None
    acceleration_ned_m_s2: Vec3 | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "position_ned_m", _vec3(self.position_ned_m, "position_ned_m"))
        object.__setattr__(
            self, "velocity_ned_m_s", _vec3(self.velocity_ned_m_s, "velocity_ned_m_s")
        )
        object.__setattr__(
            self,
            "acceleration_ned_m_s2",
            _vec3(self.acceleration_ned_m_s2, "acceleration_ned_m_s2"),
        )
        for name in ("max_climb_m_s", "max_descent_m_s", "max_horizontal_m_s"):
            value = getattr(self, name)
            if value is not None and not value >= 0.0:
                raise ValueError(f"Setpoint.{name} must be >= 0, got {value}")

    @classmethod
    def velocity(
        cls, north_m_s: float, east_m_s: float, down_m_s: float, yaw_rad: float | None = None
    ) -> Setpoint:
        """A bare velocity setpoint (MAVSDK ``set_velocity_ned``)."""
        return cls(velocity_ned_m_s=(north_m_s, east_m_s, down_m_s), yaw_rad=yaw_rad)

    @classmethod
    def position(
        cls,
        north_m: float,
        east_m: float,
        down_m: float,
        yaw_rad: float | None = None,
        feedforward_ned_m_s: Vec3 | None = None,
    ) -> Setpoint:
        """A position setpoint, optionally with a velocity feed-forward."""
        return cls(
            position_ned_m=(north_m, east_m, down_m),
            velocity_ned_m_s=feedforward_ned_m_s,
            yaw_rad=yaw_rad,
        )

    @classmethod
    def hold(cls, yaw_rad: float | None = None) -> Setpoint:
        """PX4 HOLD (loiter): brake, then hold position."""
        return cls(brake=True, yaw_rad=yaw_rad)


@dataclass(frozen=True)
class VehicleState:
    """The vehicle's true state.

    Parameters
    ----------
    t_s
        Model time [s].
    position_ned_m, velocity_ned_m_s, acceleration_ned_m_s2
        NED position [m], velocity [m/s], acceleration [m/s^2] (each shape (3,), copies).
    yaw_rad
        Heading, from north towards east, in (-pi, pi] [rad].
    on_ground
        True while resting on the ground (z = 0).
    armed
        True while motors are armed.
    """

    t_s: float
    position_ned_m: FloatArray
    velocity_ned_m_s: FloatArray
    acceleration_ned_m_s2: FloatArray
    yaw_rad: float
    on_ground: bool
    armed: bool


def _wrap_pi(angle_rad: float) -> float:
    wrapped = math.remainder(angle_rad, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def _finite(value: float | None) -> bool:
    return value is not None and math.isfinite(value)


class VehicleModel:
    """A multirotor under PX4's position controller, stepped with time passed in.

    Parameters
    ----------
    params
        Model parameters.
    initial_position_ned_m
        Start position, NED [m]; ``z >= 0`` starts on the ground.
    initial_yaw_rad
        Start heading [rad].
    initial_velocity_ned_m_s
        Start velocity, NED [m/s] (in the air only). The controller starts in steady state
        for it: integrators, thrust and the delay line already balance the drag.
    physics_dt_s
        Largest integration sub-step [s]; ``step`` divides its interval evenly.
    t0_s
        Model time at the start [s].
    armed
        Whether the motors start armed (e.g. a simulation that starts in the air).
    """

    def __init__(
        self,
        params: VehicleParams | None = None,
        initial_position_ned_m: Vec3 = (0.0, 0.0, 0.0),
        initial_yaw_rad: float = 0.0,
        initial_velocity_ned_m_s: Vec3 = (0.0, 0.0, 0.0),
        physics_dt_s: float = 0.005,
        t0_s: float = 0.0,
        armed: bool | None = None,
    ) -> None:
        if not (physics_dt_s > 0.0 and math.isfinite(physics_dt_s)):
            raise ValueError(f"physics_dt_s must be positive, got {physics_dt_s}")
        self.params = params if params is not None else VehicleParams()
        self.physics_dt_s = physics_dt_s
        self._t = float(t0_s)
        n, e, d = (float(c) for c in initial_position_ned_m)
        self._p = [n, e, min(d, 0.0)]
        self._v = [float(c) for c in initial_velocity_ned_m_s]
        self._a = [0.0, 0.0, 0.0]
        self._yaw = _wrap_pi(float(initial_yaw_rad))
        self._on_ground = self._p[2] >= 0.0
        self._armed = (not self._on_ground) if armed is None else armed
        # Thrust acceleration net of hover (output of the lag) and the delay line.
        self._thr = [0.0, 0.0, 0.0]
        self._delay: deque[tuple[float, float, float, float]] = deque()
        # A vehicle that starts in the air has finished its take-off ramp.
        p = self.params
        self._climb_request_s = 0.0 if self._on_ground else p.takeoff_spool_s + p.takeoff_ramp_s
        self.reset_controller()
        if self._on_ground or not self._armed:
            self._v = [0.0, 0.0, 0.0]
        else:
            balance = [p.drag_per_s * v for v in self._v]
            self._int = list(balance)
            self._thr = list(balance)
            self._delay.append((self._t - p.actuator_delay_s, balance[0], balance[1], balance[2]))

    # -- public ---------------------------------------------------------------------

    @property
    def state(self) -> VehicleState:
        """The current state (arrays are copies)."""
        return VehicleState(
            t_s=self._t,
            position_ned_m=np.array(self._p, dtype=np.float64),
            velocity_ned_m_s=np.array(self._v, dtype=np.float64),
            acceleration_ned_m_s2=np.array(self._a, dtype=np.float64),
            yaw_rad=self._yaw,
            on_ground=self._on_ground,
            armed=self._armed,
        )

    @property
    def t_s(self) -> float:
        """Model time [s]."""
        return self._t

    @property
    def armed(self) -> bool:
        return self._armed

    @property
    def on_ground(self) -> bool:
        return self._on_ground

    def set_armed(self, armed: bool) -> None:
        """Arm or disarm the motors; disarmed, thrust is off (a vehicle in the air falls)."""
        if armed == self._armed:
            return
        self._armed = armed
        if self._on_ground:
            self._climb_request_s = 0.0
        if not armed:
            self.reset_controller()

    def reset_controller(self) -> None:
        """Forget controller memory: integrators, D-term filter, HOLD reference."""
        self._int = [0.0, 0.0, 0.0]
        self._acc_lpf = [0.0, 0.0, 0.0]
        self._brake_active = False
        self._brake_ref_p = [0.0, 0.0]
        self._brake_dir = [0.0, 0.0]
        self._brake_speed = 0.0
        self._brake_decel = 0.0
        self._brake_z = 0.0

    def step(self, setpoint: Setpoint, dt_s: float) -> VehicleState:
        """Advance the model by ``dt_s`` following ``setpoint``; returns the new state."""
        if not (dt_s >= 0.0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be >= 0 and finite, got {dt_s}")
        if dt_s == 0.0:
            return self.state
        n_sub = max(1, math.ceil(dt_s / self.physics_dt_s - 1e-9))
        h = dt_s / n_sub
        if setpoint.brake and not self._brake_active:
            self._start_brake()
        elif not setpoint.brake:
            self._brake_active = False
        for _ in range(n_sub):
            self._substep(setpoint, h)
        return self.state

    # -- internals ------------------------------------------------------------------

    def _start_brake(self) -> None:
        vn, ve = self._v[0], self._v[1]
        speed = math.hypot(vn, ve)
        self._brake_active = True
        self._brake_ref_p = [self._p[0], self._p[1]]
        self._brake_speed = speed
        self._brake_dir = [vn / speed, ve / speed] if speed > 1e-9 else [0.0, 0.0]
        self._brake_decel = 0.0
        self._brake_z = self._p[2]

    def _advance_brake(self, h: float) -> None:
        """Jerk-limited deceleration of the braking reference to zero speed."""
        pr = self.params
        s, a = self._brake_speed, self._brake_decel
        if s <= 0.0:
            self._brake_speed, self._brake_decel = 0.0, 0.0
            return
        # Start easing the deceleration off when the remaining speed equals what a
        # jerk-limited ramp-down of the current deceleration removes.
        if s <= a * a / (2.0 * pr.hold_jerk_m_s3) + 1e-12:
            a = max(a - pr.hold_jerk_m_s3 * h, 0.0)
        else:
            a = min(a + pr.hold_jerk_m_s3 * h, pr.hold_acc_m_s2)
        a = max(a, 1e-3)  # guarantees termination of the ramp-down
        s_new = max(s - a * h, 0.0)
        mean = 0.5 * (s + s_new)
        self._brake_ref_p[0] += self._brake_dir[0] * mean * h
        self._brake_ref_p[1] += self._brake_dir[1] * mean * h
        self._brake_speed = s_new
        self._brake_decel = a if s_new > 0.0 else 0.0

    def _velocity_setpoint(self, sp: Setpoint) -> tuple[list[float], list[float]]:
        """Velocity setpoint and acceleration feed-forward from the position loop [m/s]."""
        pr = self.params
        ff_acc = [0.0, 0.0, 0.0]
        vsp = [0.0, 0.0, 0.0]
        if self._brake_active:
            for i in range(2):
                ref_v = self._brake_dir[i] * self._brake_speed
                vsp[i] = ref_v + pr.xy_p * (self._brake_ref_p[i] - self._p[i])
                ff_acc[i] = -self._brake_dir[i] * self._brake_decel
            vsp[2] = pr.z_p * (self._brake_z - self._p[2])
        else:
            pos = sp.position_ned_m or (_NAN, _NAN, _NAN)
            vel = sp.velocity_ned_m_s or (_NAN, _NAN, _NAN)
            gains = (pr.xy_p, pr.xy_p, pr.z_p)
            for i in range(3):
                ff = vel[i] if math.isfinite(vel[i]) else 0.0
                if math.isfinite(pos[i]):
                    vsp[i] = ff + gains[i] * (pos[i] - self._p[i])
                else:
                    vsp[i] = ff
            if sp.acceleration_ned_m_s2 is not None:
                for i, acc_ff in enumerate(sp.acceleration_ned_m_s2):
                    if math.isfinite(acc_ff):
                        ff_acc[i] = acc_ff
        vxy_max = pr.xy_vel_max_m_s
        if sp.max_horizontal_m_s is not None and not self._brake_active:
            vxy_max = min(vxy_max, sp.max_horizontal_m_s)
        speed = math.hypot(vsp[0], vsp[1])
        if speed > vxy_max:
            vsp[0] *= vxy_max / speed
            vsp[1] *= vxy_max / speed
        climb = pr.z_vel_max_up_m_s if sp.max_climb_m_s is None else sp.max_climb_m_s
        descent = pr.z_vel_max_dn_m_s if sp.max_descent_m_s is None else sp.max_descent_m_s
        climb *= self._takeoff_ramp_factor()
        vsp[2] = min(max(vsp[2], -climb), descent)
        return vsp, ff_acc

    def _takeoff_ramp_factor(self) -> float:
        pr = self.params
        if pr.takeoff_ramp_s <= 0.0:
            return 1.0 if self._climb_request_s >= pr.takeoff_spool_s else 0.0
        x = (self._climb_request_s - pr.takeoff_spool_s) / pr.takeoff_ramp_s
        return min(max(x, 0.0), 1.0)

    def _substep(self, sp: Setpoint, h: float) -> None:
        pr = self.params
        if self._brake_active:
            self._advance_brake(h)

        # Take-off bookkeeping: time spent asking to climb since the vehicle was last
        # resting on the ground.
        wants_climb = self._armed and self._wants_climb(sp)
        if self._on_ground:
            self._climb_request_s = self._climb_request_s + h if wants_climb else 0.0
        elif self._climb_request_s < pr.takeoff_spool_s + pr.takeoff_ramp_s:
            self._climb_request_s += h

        vsp, ff_acc = self._velocity_setpoint(sp)

        # Velocity loop (PX4 PositionControl::_velocityControl).
        acc = [0.0, 0.0, 0.0]
        err = [vsp[i] - self._v[i] for i in range(3)]
        acc[0] = (
            pr.xy_vel_p_acc * err[0] + self._int[0] - pr.xy_vel_d_acc * self._acc_lpf[0] + ff_acc[0]
        )
        acc[1] = (
            pr.xy_vel_p_acc * err[1] + self._int[1] - pr.xy_vel_d_acc * self._acc_lpf[1] + ff_acc[1]
        )
        acc[2] = (
            pr.z_vel_p_acc * err[2] + self._int[2] - pr.z_vel_d_acc * self._acc_lpf[2] + ff_acc[2]
        )
        acc_z = min(max(acc[2], -pr.z_acc_max_m_s2), pr.z_acc_max_m_s2)
        a_max = pr.xy_acc_max_m_s2
        norm = math.hypot(acc[0], acc[1])
        scale = a_max / norm if norm > a_max else 1.0
        acc_xy = [acc[0] * scale, acc[1] * scale]
        # Tracking anti-windup: while saturated, integrate a reduced error.
        arw = 2.0 / pr.xy_vel_p_acc if pr.xy_vel_p_acc > 0.0 else 0.0
        for i in range(2):
            e_aw = err[i] - arw * (acc[i] - acc_xy[i]) if scale < 1.0 else err[i]
            self._int[i] += pr.xy_vel_i_acc * e_aw * h
        if acc_z == acc[2]:
            self._int[2] += pr.z_vel_i_acc * err[2] * h

        # Dead time, then first-order lag.
        cmd = (acc_xy[0], acc_xy[1], acc_z) if self._armed else (0.0, 0.0, 0.0)
        delayed = self._delayed(cmd)
        alpha = 1.0 - math.exp(-h / pr.thrust_lag_s)
        for i in range(3):
            self._thr[i] += alpha * (delayed[i] - self._thr[i])

        # Plant: thrust (net of hover when armed) minus drag; gravity when disarmed.
        gravity = 0.0 if self._armed else GRAVITY_M_S2
        v_old = list(self._v)
        for i in range(3):
            a_i = self._thr[i] - pr.drag_per_s * self._v[i] + (gravity if i == 2 else 0.0)
            self._v[i] += a_i * h
            self._p[i] += self._v[i] * h

        self._ground_contact()
        self._a = [(self._v[i] - v_old[i]) / h for i in range(3)]
        beta = 1.0 - math.exp(-2.0 * math.pi * pr.accel_lpf_hz * h)
        for i in range(3):
            self._acc_lpf[i] += beta * (self._a[i] - self._acc_lpf[i])
        if self._on_ground:
            self._int = [0.0, 0.0, 0.0]
            self._acc_lpf = [0.0, 0.0, 0.0]

        self._yaw_step(sp, h)
        self._t += h

    def _wants_climb(self, sp: Setpoint) -> bool:
        if sp.brake:
            return False
        pos_z = sp.position_ned_m[2] if sp.position_ned_m is not None else _NAN
        vel_z = sp.velocity_ned_m_s[2] if sp.velocity_ned_m_s is not None else _NAN
        if math.isfinite(pos_z):
            return pos_z < self._p[2] - 0.05 or (math.isfinite(vel_z) and vel_z < 0.0)
        return math.isfinite(vel_z) and vel_z < 0.0

    def _delayed(self, cmd: tuple[float, float, float]) -> tuple[float, float, float]:
        delay = self.params.actuator_delay_s
        self._delay.append((self._t, cmd[0], cmd[1], cmd[2]))
        t_out = self._t - delay + 1e-9
        while len(self._delay) > 1 and self._delay[1][0] <= t_out:
            self._delay.popleft()
        first = self._delay[0]
        if first[0] > t_out:
            return (0.0, 0.0, 0.0)
        return (first[1], first[2], first[3])

    def _ground_contact(self) -> None:
        if self._p[2] < 0.0:
            self._on_ground = False
            return
        self._p[2] = 0.0
        if self._armed and self._thr[2] < 0.0 and self._v[2] < 0.0:
            self._on_ground = False  # lifting off
            return
        # Resting: the ground carries the weight and stops any sliding.
        self._on_ground = True
        self._v = [0.0, 0.0, 0.0]
        self._thr[0] = 0.0
        self._thr[1] = 0.0

    def _yaw_step(self, sp: Setpoint, h: float) -> None:
        if not (_finite(sp.yaw_rad) and self._armed and not self._on_ground):
            return
        assert sp.yaw_rad is not None
        err = _wrap_pi(sp.yaw_rad - self._yaw)
        max_step = math.radians(self.params.yaw_rate_max_deg_s) * h
        self._yaw = _wrap_pi(self._yaw + min(max(err, -max_step), max_step))
