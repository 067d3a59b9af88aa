"""Offboard setpoints as ``coaa-fly`` sends them, and their shaping parameters.

Every command is a position + velocity setpoint: the anchor of
:class:`coaa_offboard.core.setpoints.AnchorShaper` (the one implementation the offline
simulator flies too) with the planner's velocity as feed-forward. MAVSDK re-sends the last
setpoint at 20 Hz by itself (PX4_FACTS.md, "A stale setpoint": a bare 5 m/s velocity setpoint
flew 45.6 m in 10 s); re-sent stale, an anchored setpoint drives the vehicle to a fixed point
at most ``lead_max_m + |v| / MPC_XY_P`` ahead instead of flying on, and the watchdog
(:mod:`.watchdog`) replaces it within ~150 ms with a position hold, which stops the vehicle
in PX4's shortest distance.

Holds are plain position setpoints (a zero velocity setpoint drifts, PX4_FACTS.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coaa_offboard.core.setpoints import PX4_MPC_XY_P, stale_rest_distance_m

Vec = NDArray[np.float64]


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
    lead_max_m
        The anchor is never further than this ahead of the vehicle [m].
    """

    lead_max_m: float = 1.0

    def __post_init__(self) -> None:
        if not self.lead_max_m >= 0.0:
            raise ValueError(f"invalid ShapingParams {self}")


def hold_setpoint(north_m: float, east_m: float, down_m: float, yaw_deg: float) -> OffboardSetpoint:
    """A position hold at ``(north_m, east_m, down_m)`` with no feed-forward."""
    return OffboardSetpoint((north_m, east_m, down_m), None, yaw_deg, hold=True)


def stale_rest_point_m(setpoint: OffboardSetpoint, gain_per_s: float = PX4_MPC_XY_P) -> float:
    """How far beyond its anchor a re-sent stale setpoint drives the vehicle [m]
    (the fixed point of ``v_sp = v_ff + K_p (p_sp - p)``), for docs and tests."""
    if setpoint.velocity_ned_m_s is None:
        return 0.0
    anchor = np.array(setpoint.position_ned_m[:2])
    return stale_rest_distance_m(
        anchor, np.array(setpoint.velocity_ned_m_s[:2]), anchor, gain_per_s
    )
