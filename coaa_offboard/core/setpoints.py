"""Command shaping: from the planner's velocity to a position + velocity setpoint.

PX4 follows a position + velocity setpoint with ``v_sp = v_ff + MPC_XY_P (p_sp - p)``
(PX4_FACTS.md). A bare velocity setpoint is followed by PX4's velocity loop alone, which on
the measured vehicle reaches 72 % of a step in ~0.5 s and creeps in the rest over ~8 s: the
vehicle lags the planner's command by metres in a turn. The :class:`AnchorShaper` instead moves
a reference point (the anchor) with the commanded velocity and sends it with the command as
feed-forward: the position term then corrects the tracking error, so the vehicle follows the
commanded path. The anchor is never allowed more than ``max_lead_m`` ahead of the vehicle, so
the correction is bounded and a stale setpoint re-sent by MAVSDK drives the vehicle to a fixed
point at most ``max_lead_m + |v| / MPC_XY_P`` ahead (about 6.3 m at 5 m/s), never away; the
app's watchdog replaces it with a position hold long before (docs/flight.md). A hold freezes
the anchor where the vehicle was when the hold began.

Pure and stateful: one call per control tick, time step passed in. The offline simulator
and ``coaa-fly`` use this same class, so the simulator flies what the app flies.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Vec = NDArray[np.float64]

PX4_MPC_XY_P = 0.95
"""PX4's horizontal position gain ``MPC_XY_P`` [1/s]."""


class AnchorShaper:
    """The anchor of position + velocity setpoints (see the module docstring).

    Parameters
    ----------
    max_lead_m
        Largest distance of the anchor ahead of the vehicle [m].
    """

    def __init__(self, max_lead_m: float = 1.0) -> None:
        if not max_lead_m >= 0.0:
            raise ValueError(f"max_lead_m must be >= 0, got {max_lead_m}")
        self.max_lead_m = max_lead_m
        self._anchor: Vec | None = None
        self._holding = False

    def reset(self) -> None:
        """Forget the anchor: the next update starts it at the vehicle."""
        self._anchor = None
        self._holding = False

    def update(self, position_ne_m: Vec, velocity_ne_m_s: Vec, hold: bool, dt_s: float) -> Vec:
        """The anchor for this tick [m].

        Parameters
        ----------
        position_ne_m
            Vehicle position (north, east) [m].
        velocity_ne_m_s
            Commanded velocity; send it as the feed-forward with the anchor [m/s].
        hold
            True to hold: the anchor stays where the vehicle was when the hold began.
        dt_s
            Time since the last update [s].
        """
        p = np.asarray(position_ne_m, dtype=np.float64)
        if self._anchor is None or (hold and not self._holding):
            self._anchor = p.copy()
        self._holding = hold
        if not hold:
            self._anchor = self._anchor + np.asarray(velocity_ne_m_s, dtype=np.float64) * dt_s
            lead = self._anchor - p
            dist = float(np.hypot(lead[0], lead[1]))
            if dist > self.max_lead_m:
                self._anchor = p + lead * (self.max_lead_m / dist)
        return self._anchor.copy()


def stale_rest_distance_m(
    anchor_ne_m: Vec, feedforward_ne_m_s: Vec, position_ne_m: Vec, gain_per_s: float = PX4_MPC_XY_P
) -> float:
    """How far from ``position_ne_m`` a re-sent stale setpoint brings the vehicle to rest:
    the fixed point ``anchor + v_ff / K_p`` of PX4's position loop [m]."""
    rest = np.asarray(anchor_ne_m) + np.asarray(feedforward_ne_m_s) / gain_per_s
    return float(np.hypot(*(rest - np.asarray(position_ne_m))))


class BrakeShaper:
    """Brake to rest at a point chosen ahead, without swinging back.

    A position hold where the vehicle is (PX4's fastest stop) makes PX4 overshoot and
    return: at 5 m/s SIH's vehicle runs 2.5-3 m past the point and flies back, because PX4's
    velocity integrator still pushes against the drag it balanced in cruise, and only the
    return trip unwinds it. This shaper picks the rest point where a fast stop ends anyway,
    ``lead_s`` times the velocity ahead, and closes a loop of its own around PX4's velocity
    loop: ``v_ref = K_p (p_rest - p)``, commanded ``v_cmd = v_ref + K_v (v_ref - v)``. When
    the vehicle is faster than ``v_ref`` the command drops below it (negative at first), which
    brakes harder and unwinds PX4's integrator on the way instead of after the stop. On the
    fitted SIH vehicle model from 5 m/s: 2.9 m to the furthest point, 0.4 m back, at rest in
    0.75 s (a hold at the vehicle: 3.2 m, then 3 m back).

    The command is sent as the rest point with the feed-forward that makes PX4's
    ``v_sp = v_ff + MPC_XY_P (p_sp - p)`` equal ``v_cmd``; re-sent stale it brings the vehicle
    to rest at most ``|v_cmd| / MPC_XY_P`` from where it was, and ``|v_cmd|`` is clipped at the
    speed the stop began with.

    Parameters
    ----------
    position_ne_m, velocity_ne_m_s
        The vehicle's position [m] and velocity [m/s] when the stop begins.
    lead_s
        Rest point = position + ``lead_s`` x velocity [s].
    gain_per_s
        ``K_p`` [1/s].
    velocity_gain
        ``K_v`` [-].
    px4_xy_p
        PX4's ``MPC_XY_P`` [1/s], to turn the command into a setpoint.
    """

    def __init__(
        self,
        position_ne_m: Vec,
        velocity_ne_m_s: Vec,
        *,
        lead_s: float = 0.5,
        gain_per_s: float = 1.0,
        velocity_gain: float = 2.0,
        px4_xy_p: float = PX4_MPC_XY_P,
    ) -> None:
        p = np.asarray(position_ne_m, dtype=np.float64)
        v = np.asarray(velocity_ne_m_s, dtype=np.float64)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
            raise ValueError(f"BrakeShaper needs a finite state, got p={p}, v={v}")
        self.rest_ne_m = p + lead_s * v
        self.gain_per_s = gain_per_s
        self.velocity_gain = velocity_gain
        self.px4_xy_p = px4_xy_p
        self.max_speed_m_s = max(float(np.hypot(v[0], v[1])), 1.0)

    def command(self, position_ne_m: Vec, velocity_ne_m_s: Vec) -> Vec:
        """The velocity PX4 is to fly now, ``v_cmd`` [m/s]."""
        p = np.asarray(position_ne_m, dtype=np.float64)
        v = np.asarray(velocity_ne_m_s, dtype=np.float64)
        v_ref = self.gain_per_s * (self.rest_ne_m - p)
        cmd = v_ref + self.velocity_gain * (v_ref - v)
        speed = float(np.hypot(cmd[0], cmd[1]))
        if speed > self.max_speed_m_s:
            cmd = cmd * (self.max_speed_m_s / speed)
        return cmd

    def setpoint(self, position_ne_m: Vec, velocity_ne_m_s: Vec) -> tuple[Vec, Vec]:
        """(position, feed-forward) to send: the rest point and the feed-forward with which
        PX4's position loop asks for :meth:`command` [m], [m/s]."""
        cmd = self.command(position_ne_m, velocity_ne_m_s)
        p = np.asarray(position_ne_m, dtype=np.float64)
        ff = cmd - self.px4_xy_p * (self.rest_ne_m - p)
        return self.rest_ne_m.copy(), ff
