"""Planner parameters, with the COAA* paper's Table 1 as defaults (see docs/algorithm.md)."""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np


class ObstacleMode(enum.Enum):
    """How "the two closest obstacles" of Eqs. 2-11 are read (paper preface, point 9)."""

    CELLS = "cells"
    """The two closest occupied cells, wherever they are (often neighbours on one wall)."""
    DISTINCT = "distinct"
    """The closest cell of each of the two closest distinct obstacles (connected components)."""


class SpeedLimit(enum.Enum):
    """Which obstacle distance the speed sigmoid (Eq. 10) reads."""

    CLOSEST = "closest"
    """The paper's: D_1, the closest obstacle in any direction. A corridor 5 m wide caps the
    speed at 1.9 m/s even when it is clear for 50 m ahead."""
    AHEAD = "ahead"
    """The distance an obstacle is ahead of the commanded heading, ``d / cos(angle)`` over
    every known obstacle within braking range (``avoidance.ahead_distance``): a wall alongside
    slows the vehicle much less than one across its way. Lateral safety is kept by the
    push-back (Eq. 8) and the braking envelope, which caps any approach at any angle."""
    CORRIDOR = "corridor"
    """How far the vehicle can fly along the heading before its disc, the A* inflation
    wide, meets a known obstacle (``avoidance.corridor_distance``): only what lies in its
    way slows it; a wall alongside, however close, does not."""


class PushBack(enum.Enum):
    """Which obstacles push the vehicle back inside D_prox (Eqs. 8-9)."""

    CLOSEST = "closest"
    """The paper's: away from the closest obstacle alone, with lambda = D_prox / D_1. In a
    passage narrower than 2 D_prox the closest obstacle swaps sides and the vehicle zigzags."""
    BALANCED = "balanced"
    """The same lambda, along the weighted mean of the away directions of every known
    obstacle cell inside D_prox (weights D_prox/d - 1): the walls of a passage cancel at its
    middle and the push grows continuously off it (``avoidance.balanced_away``)."""


class Trigger(enum.Enum):
    """When COAA* runs A* (the paper's future work, preface point 12)."""

    PAPER = "paper"
    """Only when the moving-average speed says the vehicle is stuck (Eqs. 14-16)."""
    IMPROVED = "improved"
    """Also when progress towards the target stalls, and stop following an A* path the map
    has since proven blocked: see docs/algorithm.md, "Better triggering"."""


@dataclass(frozen=True)
class PlannerParams:
    """Everything the COAA* planner needs, in SI units.

    Parameters
    ----------
    r_obs_m
        Observation radius R_OBS: obstacles farther than this are ignored [m] (Table 1).
    d_prox_m
        Proximity allowance D_prox: push-back starts inside it (Eq. 8), speed is V_max/2 at it
        (Eq. 10) [m] (Table 1).
    v_max_m_s
        Maximum speed V_max [m/s] (Table 1).
    sigmoid_k_per_m
        Steepness k of the speed sigmoid, Eq. 10 [1/m].
    filter_tau_s
        Time constant K of the first-order velocity filter, Eq. 12 [s].
    accel_limit_m_s2
        Optional limit on the change of the filtered command [m/s^2]; None for the pure Eq. 12.
    stuck_window_s
        Length t_f of the moving-average speed window, Eqs. 14-16 [s].
    stuck_speed_m_s
        The vehicle is stuck when the windowed mean speed is below this [m/s].
    rate_hz
        Control-loop rate f [Hz]; the filter is discretised at it and N = f * t_f (Eq. 14).
    danger_weight, danger_radius_m
        The A* "danger" cost: a step into a cell at distance d from the nearest obstacle costs
        (1 + weight * max(0, 1 - d/radius)^2) times its length (docs/algorithm.md).
    sam_tolerance_m
        Split-and-merge tolerance: the RMS distance of a segment's path points to it (Eq. 1) [m].
    acceptance_radius_m
        A waypoint is reached within this distance [m].
    arrival_speed_gain_per_s
        Speed towards a waypoint that must be reached is at most this times the distance to it,
        so the vehicle arrives instead of overshooting [1/s]; 0 disables it.
    pass_speed_m_s
        Speed towards a waypoint flown through is at most this plus the arrival gain times
        the distance to it [m/s].
    obstacle_mode
        Reading of "the two closest obstacles" (see ObstacleMode).
    trigger
        When A* is run (see Trigger).
    speed_limit
        Which obstacle distance Eq. 10 reads (see SpeedLimit).
    push_back
        Which obstacles push back inside D_prox (see PushBack).
    replan_cooldown_s
        Minimum time between two stuck-triggered A* runs [s].
    continuous_rate_hz
        Replan rate of the continuous-A* baseline [Hz] (the paper used 2 Hz).
    brake_accel_m_s2, brake_latency_s
        Braking the vehicle can count on, and its reaction time: the part of a command that
        closes on one of the two closest obstacles is capped so it could still stop short of
        it (``avoidance.limit_approach``; 0 disables) [m/s^2, s]. PX4's HOLD brakes at about
        2.7 m/s^2, and its velocity loop reacts in about 0.5 s (PX4_FACTS.md).
    brake_overdrive
        How much harder than the braking curve the command brakes while the vehicle's own
        approach speed is above the curve: the cap is lowered by this times the excess
        (``avoidance.limit_approach``; 0 trusts the vehicle to follow the command) [-].
    corner_lookahead_s
        An A* path's corner is cut once the vehicle is this many seconds of flight from it,
        if the line to the next path point is clear by the A* inflation; 0 aims at each
        corner until within the path acceptance radius [s].
    state_lead_s
        The state a tick reads is this old, and its command reaches the vehicle this much
        later, together: the planner steers from the position carried this far ahead on the
        measured velocity (the map is still built where the scans were taken) [s].
    brake_in_band
        Brake only for the obstacles the vehicle would meet going straight along its command
        or its velocity, within the A* inflation of either line (``limit_approach``'s
        ``band_m``); False brakes for every cell as if it were a wall square to the line to
        it, which slows a flight past a wall alongside.
    """

    r_obs_m: float = 10.0
    d_prox_m: float = 3.0
    v_max_m_s: float = 5.0
    sigmoid_k_per_m: float = 1.0
    filter_tau_s: float = 0.2
    accel_limit_m_s2: float | None = None
    stuck_window_s: float = 2.0
    stuck_speed_m_s: float = 0.5
    rate_hz: float = 20.0
    danger_weight: float = 4.0
    danger_radius_m: float = 3.0
    sam_tolerance_m: float = 0.5
    acceptance_radius_m: float = 1.0
    arrival_speed_gain_per_s: float = 0.8
    pass_speed_m_s: float = 2.0
    obstacle_mode: ObstacleMode = ObstacleMode.CELLS
    trigger: Trigger = Trigger.IMPROVED
    speed_limit: SpeedLimit = SpeedLimit.CORRIDOR
    push_back: PushBack = PushBack.BALANCED
    replan_cooldown_s: float = 2.0
    continuous_rate_hz: float = 2.0
    brake_accel_m_s2: float = 2.5
    brake_latency_s: float = 0.5
    brake_overdrive: float = 1.0
    brake_in_band: bool = True
    corner_lookahead_s: float = 0.8
    state_lead_s: float = 0.0

    def __post_init__(self) -> None:
        positive = {
            "r_obs_m": self.r_obs_m,
            "d_prox_m": self.d_prox_m,
            "v_max_m_s": self.v_max_m_s,
            "sigmoid_k_per_m": self.sigmoid_k_per_m,
            "stuck_window_s": self.stuck_window_s,
            "rate_hz": self.rate_hz,
            "danger_radius_m": self.danger_radius_m,
            "sam_tolerance_m": self.sam_tolerance_m,
            "acceptance_radius_m": self.acceptance_radius_m,
            "continuous_rate_hz": self.continuous_rate_hz,
        }
        for name, value in positive.items():
            if not (np.isfinite(value) and value > 0.0):
                raise ValueError(f"PlannerParams.{name} must be positive and finite, got {value}")
        non_negative = {
            "filter_tau_s": self.filter_tau_s,
            "stuck_speed_m_s": self.stuck_speed_m_s,
            "danger_weight": self.danger_weight,
            "arrival_speed_gain_per_s": self.arrival_speed_gain_per_s,
            "pass_speed_m_s": self.pass_speed_m_s,
            "replan_cooldown_s": self.replan_cooldown_s,
            "brake_accel_m_s2": self.brake_accel_m_s2,
            "brake_latency_s": self.brake_latency_s,
            "brake_overdrive": self.brake_overdrive,
            "corner_lookahead_s": self.corner_lookahead_s,
            "state_lead_s": self.state_lead_s,
        }
        for name, value in non_negative.items():
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"PlannerParams.{name} must be >= 0 and finite, got {value}")
        if self.accel_limit_m_s2 is not None and not self.accel_limit_m_s2 > 0.0:
            raise ValueError(
                f"PlannerParams.accel_limit_m_s2 must be > 0, got {self.accel_limit_m_s2}"
            )
        if self.d_prox_m >= self.r_obs_m:
            raise ValueError("PlannerParams.d_prox_m must be smaller than r_obs_m")

    @property
    def dt_s(self) -> float:
        """Control period 1/f [s]."""
        return 1.0 / self.rate_hz

    @property
    def stuck_window_samples(self) -> int:
        """N = f * t_f (Eq. 14), at least 1."""
        return max(1, round(self.rate_hz * self.stuck_window_s))
