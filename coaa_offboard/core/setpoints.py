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
