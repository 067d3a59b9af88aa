"""PX4's jerk-limited trajectory for its automatic modes (HOLD, LAND, TAKEOFF), per axis.

PX4 (``FlightTaskAuto`` with ``PositionSmoothing`` and ``VelocitySmoothing`` in
``src/lib/motion_planning``, PX4 02e73e3b6f) does not hand its automatic modes' targets to
the position controller directly. Each control tick it

1. computes a velocity target pointing from the trajectory's own position to the target
   point, as fast as the remaining distance allows (``computeMaxSpeedFromDistance``:
   ``v^2 = 2 a d`` with a delay of ``2 a / j``), at most ``MPC_XY_CRUISE``;
2. plans, per axis, the time-optimal jerk-limited profile from the trajectory's current
   acceleration and velocity to that velocity target: jerk ``+-j`` for ``T1``, constant
   acceleration (``|a| <= MPC_ACC_HOR``) for ``T2``, jerk ``-+j`` for ``T3``; the axes are
   stretched to the longest axis's duration so that they arrive together;
3. advances the profile by one tick (slowed down while the vehicle lags more than
   ``MPC_XY_ERR_MAX`` behind it) and hands position, velocity and acceleration to the
   position controller as setpoint and feed-forwards.

On entering the mode the trajectory starts from the vehicle's *current* position, velocity
and (estimated) acceleration, not from rest. A vehicle that is braking hard (e.g. at
6 m/s^2 towards a position setpoint in OFFBOARD) when it switches to HOLD starts a profile
whose acceleration can only return towards zero at ``MPC_JERK_AUTO``: the velocity
overshoots through zero and the vehicle flies back before it settles at the loiter point.

This module is an independent implementation of that algorithm from its description
above (the equations of the three-phase profile), not a translation of PX4's code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

_EPS = 1e-6


def max_speed_from_distance(
    jerk_m_s3: float, accel_m_s2: float, distance_m: float, final_speed_m_s: float
) -> float:
    """Largest speed that can still stop (or slow to ``final_speed_m_s``) in ``distance_m``.

    Solves ``v_f^2 = v^2 - 2 a (d - v 2 a / j)`` for ``v`` (a constant deceleration after
    a delay of ``2 a / j``, the time to swing from +a to -a) [m/s].
    """
    b = 4.0 * accel_m_s2 * accel_m_s2 / jerk_m_s3
    c = -2.0 * accel_m_s2 * distance_m - final_speed_m_s * final_speed_m_s
    speed = 0.5 * (-b + math.sqrt(max(b * b - 4.0 * c, 0.0)))
    return max(speed, final_speed_m_s)


def braking_distance_m(
    speed_m_s: float, jerk_m_s3: float, accel_m_s2: float, accel_delay_m_s2: float
) -> float:
    """Distance PX4 predicts for a stop from ``speed_m_s`` [m]: ``v (v / 2a + a_d / j)``.

    PX4's navigator puts the HOLD and LAND point this far ahead along the current velocity
    (``preproject_stop_point``, with ``a_d = 0.6 j``).
    """
    return speed_m_s * (speed_m_s / (2.0 * accel_m_s2) + accel_delay_m_s2 / jerk_m_s3)


class JerkLimitedAxis:
    """One axis of the trajectory: a three-phase jerk-limited velocity profile.

    Parameters
    ----------
    jerk_m_s3, accel_m_s2, speed_m_s
        Jerk, acceleration and velocity limits of the profile [m/s^3, m/s^2, m/s].
    """

    def __init__(self, jerk_m_s3: float, accel_m_s2: float, speed_m_s: float) -> None:
        self.jerk_m_s3 = jerk_m_s3
        self.accel_m_s2 = accel_m_s2
        self.speed_m_s = speed_m_s
        self.a = self.v = self.x = 0.0
        self._init = (0.0, 0.0, 0.0)
        self._t_local = 0.0
        self._durations = (0.0, 0.0, 0.0)
        self._dir = 0
        self._v_target = 0.0

    def reset(self, accel_m_s2: float, velocity_m_s: float, position_m: float) -> None:
        """Start the profile from this state (no plan until the next ``plan``)."""
        self.a, self.v, self.x = accel_m_s2, velocity_m_s, position_m
        self._init = (self.a, self.v, self.x)
        self._t_local = 0.0
        self._durations = (0.0, 0.0, 0.0)
        self._dir = 0

    @property
    def total_s(self) -> float:
        """Duration of the current plan [s]."""
        return sum(self._durations)

    def plan(self, velocity_target_m_s: float) -> None:
        """Plan the fastest profile from the current state to ``velocity_target_m_s``."""
        self._v_target = min(max(velocity_target_m_s, -self.speed_m_s), self.speed_m_s)
        self._init = (self.a, self.v, self.x)
        self._t_local = 0.0
        self._dir = self._direction()
        self._durations = self._min_time_durations()

    def plan_for_duration(self, total_s: float) -> None:
        """Re-plan the same velocity change to last ``total_s`` (axis synchronisation)."""
        j = self._dir * self.jerk_m_s3
        if abs(j) < _EPS:
            self._durations = (0.0, 0.0, 0.0)
            return
        a0, dv = self.a, self._v_target - self.v
        # T1 from T1 + T2 + T3 = total with T3 = a0 / j + T1 and the velocity change dv.
        delta = total_s * total_s * j * j + 2.0 * total_s * a0 * j - a0 * a0 - 4.0 * j * dv
        t1 = 0.0
        if delta >= 0.0:
            root = math.sqrt(delta)
            for cand in (
                (-(j * total_s - a0) + root) / (-2.0 * j),
                (-(j * total_s - a0) - root) / (-2.0 * j),
            ):
                cand = max(cand, 0.0)
                t3 = a0 / j + cand
                if t3 >= 0.0 and cand + t3 <= total_s + 1e-9:
                    t1 = cand
                    break
        t1 = self._saturate_t1(a0, j, t1)
        t3 = max(a0 / j + t1, 0.0)
        t2 = max(total_s - t1 - t3, 0.0)
        self._durations = (t1, t2, t3)

    def advance(self, dt_s: float, time_stretch: float = 1.0) -> None:
        """Move along the plan by ``dt_s`` (times ``time_stretch``) from where it began."""
        self._t_local += dt_s * time_stretch
        remain = self._t_local
        a, v, x = self._init
        j = self._dir * self.jerk_m_s3
        for phase_jerk, phase_s in (
            (j, self._durations[0]),
            (0.0, self._durations[1]),
            (-j, self._durations[2]),
        ):
            t = min(remain, phase_s)
            if t > 0.0:
                a, v, x = _poly(phase_jerk, a, v, x, t)
            remain -= t
            if remain <= 0.0:
                break
        else:
            if remain > 0.0:
                a, v, x = _poly(0.0, 0.0, v, x, remain)
                a = 0.0
        self.a, self.v, self.x = a, v, x

    # -- internals ------------------------------------------------------------------

    def _direction(self) -> int:
        """+1 to start with positive jerk, -1 negative: the sign of the target velocity
        against the velocity reached by ramping the current acceleration to zero."""
        v_at_zero = self.v
        if abs(self.a) > _EPS:
            j = -math.copysign(self.jerk_m_s3, self.a)
            t = -self.a / j
            v_at_zero = self.v + self.a * t + 0.5 * j * t * t
        diff = self._v_target - v_at_zero
        if abs(diff) > 0.0:
            return 1 if diff > 0.0 else -1
        return 0 if self.a == 0.0 else (1 if self.a > 0.0 else -1)

    def _saturate_t1(self, a0: float, j: float, t1: float) -> float:
        a_end = a0 + j * t1
        if a_end > self.accel_m_s2:
            t1 = (self.accel_m_s2 - a0) / j
        elif a_end < -self.accel_m_s2:
            t1 = (-self.accel_m_s2 - a0) / j
        return max(t1, 0.0)

    def _min_time_durations(self) -> tuple[float, float, float]:
        j = self._dir * self.jerk_m_s3
        if abs(j) < _EPS:
            return (0.0, 0.0, 0.0)
        a0, dv = self.a, self._v_target - self.v
        # Without a constant-acceleration phase: a0 T1 + j T1^2 / 2 ... solved for T1 with
        # T3 = a0 / j + T1 (the acceleration returns to zero at the end).
        delta = 2.0 * a0 * a0 + 4.0 * j * dv
        t1 = 0.0
        if delta >= 0.0:
            root = math.sqrt(delta)
            plus, minus = (-a0 + 0.5 * root) / j, (-a0 - 0.5 * root) / j
            if plus >= 0.0 and a0 / j + plus >= 0.0:
                t1 = plus
            elif minus >= 0.0 and a0 / j + minus >= 0.0:
                t1 = minus
        t1 = self._saturate_t1(a0, j, t1)
        t3 = max(a0 / j + t1, 0.0)
        den = a0 + j * t1
        t2 = 0.0
        if abs(den) > _EPS:
            t2 = (
                -0.5 * t1 * t1 * j - t1 * t3 * j - t1 * a0 + 0.5 * t3 * t3 * j - t3 * a0 + dv
            ) / den
        return (t1, max(t2, 0.0), t3)


def _poly(j: float, a: float, v: float, x: float, t: float) -> tuple[float, float, float]:
    t2 = t * t
    return (a + j * t, v + a * t + 0.5 * j * t2, x + v * t + 0.5 * a * t2 + j * t2 * t / 6.0)


@dataclass(frozen=True)
class TrajectoryLimits:
    """Limits of the automatic modes' trajectory (PX4 parameter names).

    Parameters
    ----------
    jerk_m_s3
        ``MPC_JERK_AUTO`` [m/s^3].
    accel_xy_m_s2
        ``MPC_ACC_HOR``, per horizontal axis [m/s^2].
    speed_xy_m_s
        ``MPC_XY_VEL_MAX``, per horizontal axis [m/s].
    cruise_m_s
        ``MPC_XY_CRUISE``: the horizontal speed towards a target [m/s].
    accel_up_m_s2, accel_down_m_s2
        ``MPC_ACC_UP_MAX`` / ``MPC_ACC_DOWN_MAX`` [m/s^2].
    speed_up_m_s, speed_down_m_s
        ``MPC_Z_V_AUTO_UP`` / ``MPC_Z_V_AUTO_DN`` [m/s].
    xy_error_max_m
        ``MPC_XY_ERR_MAX``: a vehicle this far behind the trajectory stops it [m].
    """

    jerk_m_s3: float = 4.0
    accel_xy_m_s2: float = 3.0
    speed_xy_m_s: float = 12.0
    cruise_m_s: float = 5.0
    accel_up_m_s2: float = 4.0
    accel_down_m_s2: float = 3.0
    speed_up_m_s: float = 3.0
    speed_down_m_s: float = 1.5
    xy_error_max_m: float = 2.0


Vec3 = tuple[float, float, float]


class AutoTrajectory:
    """The three-axis trajectory of an automatic mode towards one target point.

    Parameters
    ----------
    limits
        Trajectory limits.
    accel_ned_m_s2, velocity_ned_m_s, position_ned_m
        The vehicle's state when the mode starts: the trajectory's initial state.
    """

    def __init__(
        self,
        limits: TrajectoryLimits,
        accel_ned_m_s2: Vec3,
        velocity_ned_m_s: Vec3,
        position_ned_m: Vec3,
    ) -> None:
        self.limits = limits
        lim = limits
        self.axes = (
            JerkLimitedAxis(lim.jerk_m_s3, lim.accel_xy_m_s2, lim.speed_xy_m_s),
            JerkLimitedAxis(lim.jerk_m_s3, lim.accel_xy_m_s2, lim.speed_xy_m_s),
            JerkLimitedAxis(lim.jerk_m_s3, lim.accel_down_m_s2, lim.speed_down_m_s),
        )
        for axis, a, v, x in zip(
            self.axes, accel_ned_m_s2, velocity_ned_m_s, position_ned_m, strict=True
        ):
            axis.reset(a, v, x)

    @property
    def position_ned_m(self) -> Vec3:
        return (self.axes[0].x, self.axes[1].x, self.axes[2].x)

    @property
    def velocity_ned_m_s(self) -> Vec3:
        return (self.axes[0].v, self.axes[1].v, self.axes[2].v)

    @property
    def accel_ned_m_s2(self) -> Vec3:
        return (self.axes[0].a, self.axes[1].a, self.axes[2].a)

    def force_z(self, position_m: float) -> None:
        """Pin the vertical trajectory's position (PX4 does so during the take-off ramp)."""
        z = self.axes[2]
        z.x = position_m
        a, v, _ = z._init
        z._init = (a, v, position_m)

    def step(
        self,
        vehicle_ned_m: Vec3,
        target_ned_m: Vec3,
        dt_s: float,
        velocity_target_down_m_s: float | None = None,
        vertical_limits: tuple[float, float] | None = None,
    ) -> tuple[Vec3, Vec3, Vec3]:
        """Advance one control tick; returns position, velocity, acceleration setpoints.

        Parameters
        ----------
        vehicle_ned_m
            The vehicle's position (for the time stretch) [m].
        target_ned_m
            Target point; a NaN ``down`` flies ``velocity_target_down_m_s`` instead [m].
        dt_s
            Tick [s].
        velocity_target_down_m_s
            Vertical velocity target when the target has no altitude [m/s].
        vertical_limits
            ``(speed_m_s, accel_m_s2)`` of the vertical axis for this tick, e.g. PX4's
            take-off speed and ramp; None keeps the limits for the direction of travel.
        """
        lim = self.limits
        z_axis = self.axes[2]
        # Vertical limits for the direction the target lies in (PX4: up or down).
        tz = target_ned_m[2]
        going_up = (math.isfinite(tz) and tz < z_axis.x) or (
            not math.isfinite(tz)
            and velocity_target_down_m_s is not None
            and velocity_target_down_m_s < 0.0
        )
        if vertical_limits is not None:
            z_axis.speed_m_s, z_axis.accel_m_s2 = vertical_limits
        elif going_up:
            z_axis.speed_m_s, z_axis.accel_m_s2 = lim.speed_up_m_s, lim.accel_up_m_s2
        else:
            z_axis.speed_m_s, z_axis.accel_m_s2 = lim.speed_down_m_s, lim.accel_down_m_s2

        vsp = self._velocity_target(target_ned_m, velocity_target_down_m_s)

        # Time stretch: a vehicle that lags the trajectory (behind it along its velocity)
        # by more than MPC_XY_ERR_MAX halts it.
        dn = self.axes[0].x - vehicle_ned_m[0]
        de = self.axes[1].x - vehicle_ned_m[1]
        stretch = 1.0
        if dn * self.axes[0].v + de * self.axes[1].v >= 0.0 and lim.xy_error_max_m > 0.0:
            stretch = 1.0 - min(max(math.hypot(dn, de) / lim.xy_error_max_m, 0.0), 1.0)
        for axis in self.axes:
            axis.advance(dt_s, stretch)
        out = (self.position_ned_m, self.velocity_ned_m_s, self.accel_ned_m_s2)
        for axis, v in zip(self.axes, vsp, strict=True):
            axis.plan(v)
        longest = max(axis.total_s for axis in self.axes)
        if longest > _EPS:
            for axis in self.axes:
                if axis.total_s < longest:
                    axis.plan_for_duration(longest)
        return out

    def _velocity_target(self, target_ned_m: Vec3, velocity_target_down_m_s: float | None) -> Vec3:
        lim = self.limits
        px, py, pz = self.position_ned_m
        dn, de = target_ned_m[0] - px, target_ned_m[1] - py
        dist_xy = math.hypot(dn, de)
        xy_speed = min(
            lim.cruise_m_s,
            max_speed_from_distance(lim.jerk_m_s3, lim.accel_xy_m_s2, dist_xy, 0.0),
        )
        z_axis = self.axes[2]
        tz = target_ned_m[2]
        if math.isfinite(tz):
            dz = tz - pz
            z_speed = min(
                z_axis.speed_m_s,
                max_speed_from_distance(z_axis.jerk_m_s3, z_axis.accel_m_s2, abs(dz), 0.0),
            )
            dist = math.sqrt(dist_xy * dist_xy + dz * dz)
            if dist < _EPS:
                return (0.0, 0.0, 0.0)
            speed = math.hypot(xy_speed, z_speed)
            v = [dn / dist * speed, de / dist * speed, dz / dist * speed]
            # Scale the whole vector so that neither the horizontal nor the vertical
            # part exceeds its limit (PX4's clampToXYNorm / clampToZNorm).
            vxy = math.hypot(v[0], v[1])
            if vxy > xy_speed > 0.0 or (vxy > 0.0 and xy_speed == 0.0):
                s = xy_speed / vxy
                v = [c * s for c in v]
            if abs(v[2]) > z_speed:
                s = z_speed / abs(v[2])
                v = [c * s for c in v]
            return (v[0], v[1], v[2])
        vz = velocity_target_down_m_s if velocity_target_down_m_s is not None else 0.0
        if dist_xy < _EPS:
            return (0.0, 0.0, vz)
        return (dn / dist_xy * xy_speed, de / dist_xy * xy_speed, vz)
