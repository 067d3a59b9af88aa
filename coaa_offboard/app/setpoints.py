"""Command shaping: from the planner's horizontal velocity to a setpoint that is safe when stale.

MAVSDK re-sends the last offboard setpoint at 20 Hz by itself, so whatever the application
sent last keeps flying the vehicle if the application freezes (PX4_FACTS.md, "A stale
setpoint": a bare 5 m/s velocity setpoint flew 45.6 m in 10 s). Every command is therefore a
position + velocity setpoint whose position is anchored a bounded distance ahead of the
vehicle. PX4's position loop turns it into

    v_sp = v_ff + K_p (p_sp - p)          (MPC_XY_P = 0.95)

With ``p_sp = p + lead`` and ``v_ff = v_cmd - K_p lead`` the vehicle flies exactly the
commanded ``v_cmd`` while fresh commands arrive; re-sent stale, the same setpoint makes the
vehicle converge on a fixed point ``p_sp + v_ff / K_p`` (about 1.05 s of travel ahead)
instead of flying away. The watchdog (:mod:`.watchdog`) then replaces it within
~150 ms with a position hold, which stops the vehicle in PX4's shortest distance.

Holds are plain position setpoints (a zero velocity setpoint drifts, PX4_FACTS.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Vec = NDArray[np.float64]

PX4_MPC_XY_P = 0.95
"""PX4's horizontal position gain ``MPC_XY_P`` [1/s]."""


@dataclass(frozen=True)
class OffboardSetpoint:
    """One offboard command in local NED.

    Parameters
    ----------
    position_ned_m
        Position setpoint [m].
    velocity_ned_m_s
        Feed-forward velocity [m/s]; None sends a position-only setpoint.
    yaw_deg
        Heading setpoint [deg].
    hold
        True for a position hold (for logs and the progress line).
    """

    position_ned_m: tuple[float, float, float]
    velocity_ned_m_s: tuple[float, float, float] | None
    yaw_deg: float
    hold: bool = False

    def as_dict(self) -> dict[str, object]:
        return {
            "position_ned_m": [round(v, 3) for v in self.position_ned_m],
            "velocity_ned_m_s": None
            if self.velocity_ned_m_s is None
            else [round(v, 3) for v in self.velocity_ned_m_s],
            "yaw_deg": round(self.yaw_deg, 2),
            "hold": self.hold,
        }


@dataclass(frozen=True)
class ShapingParams:
    """How velocity commands become anchored setpoints.

    Parameters
    ----------
    lead_s
        The anchor sits ``lead_s`` of travel ahead of the vehicle [s].
    lead_max_m
        ... but never further than this [m].
    position_gain_per_s
        The autopilot's position gain (PX4 ``MPC_XY_P``) [1/s], to cancel the anchor's pull.
    """

    lead_s: float = 0.2
    lead_max_m: float = 1.0
    position_gain_per_s: float = PX4_MPC_XY_P

    def __post_init__(self) -> None:
        if not (self.lead_s >= 0.0 and self.lead_max_m >= 0.0 and self.position_gain_per_s > 0):
            raise ValueError(f"invalid ShapingParams {self}")


def hold_setpoint(north_m: float, east_m: float, down_m: float, yaw_deg: float) -> OffboardSetpoint:
    """A position hold at ``(north_m, east_m, down_m)`` with no feed-forward."""
    return OffboardSetpoint((north_m, east_m, down_m), None, yaw_deg, hold=True)


def velocity_setpoint(
    position_ne_m: Vec,
    velocity_cmd_ne_m_s: Vec,
    down_m: float,
    yaw_deg: float,
    params: ShapingParams = ShapingParams(),
) -> OffboardSetpoint:
    """The anchored position + velocity setpoint flying ``velocity_cmd_ne_m_s`` [m/s].

    Parameters
    ----------
    position_ne_m
        Vehicle's estimated horizontal position [m].
    velocity_cmd_ne_m_s
        Planner's horizontal velocity command [m/s].
    down_m
        Altitude setpoint as NED down [m] (negative above the take-off point).
    yaw_deg
        Heading setpoint [deg].
    """
    v = np.asarray(velocity_cmd_ne_m_s, dtype=np.float64)
    p = np.asarray(position_ne_m, dtype=np.float64)
    lead = v * params.lead_s
    norm = float(np.hypot(lead[0], lead[1]))
    if norm > params.lead_max_m:
        lead = lead * (params.lead_max_m / norm)
    anchor = p + lead
    ff = v - params.position_gain_per_s * lead
    return OffboardSetpoint(
        (float(anchor[0]), float(anchor[1]), down_m),
        (float(ff[0]), float(ff[1]), 0.0),
        yaw_deg,
    )


def stale_rest_point_m(setpoint: OffboardSetpoint, gain_per_s: float = PX4_MPC_XY_P) -> float:
    """How far beyond its anchor a re-sent stale setpoint drives the vehicle [m]
    (the fixed point of ``v_sp = v_ff + K_p (p_sp - p)``), for docs and tests."""
    if setpoint.velocity_ned_m_s is None:
        return 0.0
    vn, ve, _ = setpoint.velocity_ned_m_s
    return math.hypot(vn, ve) / gain_per_s
