"""Command shaping: anchored position + velocity setpoints (core.setpoints.AnchorShaper)."""

from __future__ import annotations

import numpy as np
import pytest

from coaa_offboard.app.setpoints import hold_setpoint, stale_rest_point_m
from coaa_offboard.core.setpoints import PX4_MPC_XY_P, AnchorShaper, stale_rest_distance_m
from coaa_offboard.sim.vehicle import Setpoint, VehicleModel


def test_anchor_moves_with_the_command_and_is_bounded() -> None:
    shaper = AnchorShaper(1.0)
    p = np.array([12.0, -3.0])
    a1 = shaper.update(p, np.array([2.0, 0.0]), False, 0.05)
    assert a1 == pytest.approx([12.1, -3.0])
    for _ in range(100):  # the vehicle does not follow: the lead stops at 1 m
        a = shaper.update(p, np.array([0.0, 12.0]), False, 0.05)
    assert np.hypot(*(a - p)) == pytest.approx(1.0)


def test_hold_freezes_the_anchor_and_reset_restarts_it() -> None:
    shaper = AnchorShaper(1.0)
    shaper.update(np.zeros(2), np.array([5.0, 0.0]), False, 0.05)
    held = shaper.update(np.array([0.3, 0.1]), np.zeros(2), True, 0.05)
    assert held == pytest.approx([0.3, 0.1])
    assert shaper.update(np.array([0.6, 0.1]), np.zeros(2), True, 0.05) == pytest.approx(held)
    shaper.reset()
    assert shaper.update(np.array([2.0, 2.0]), np.zeros(2), False, 0.05) == pytest.approx([2, 2])


def test_stale_setpoint_rest_point_is_bounded() -> None:
    shaper = AnchorShaper(1.0)
    p = np.zeros(2)
    v = np.array([5.0, 0.0])
    for _ in range(50):
        anchor = shaper.update(p, v, False, 0.05)
    rest = stale_rest_distance_m(anchor, v, p)
    assert rest == pytest.approx(1.0 + 5.0 / PX4_MPC_XY_P)
    assert rest < 6.5


def test_anchored_setpoints_track_a_turn_better_than_bare_velocity() -> None:
    """On the PX4 vehicle model, a 90 degree turn at 4 m/s: with the anchor the vehicle
    settles on a line and flies the commanded speed; with bare velocity setpoints PX4's slow
    creep keeps it drifting across and short of the speed (PX4_FACTS.md)."""
    dt = 0.05

    def fly(anchored: bool) -> tuple[float, float]:
        model = VehicleModel(initial_position_ned_m=(0.0, 0.0, -5.0), armed=True)
        shaper = AnchorShaper(1.0)
        north_at = {}
        for k in range(300):
            v = np.array([4.0, 0.0]) if k < 100 else np.array([0.0, 4.0])
            pos = model.state.position_ned_m[:2]
            if anchored:
                a = shaper.update(pos, v, False, dt)
                sp = Setpoint.position(a[0], a[1], -5.0, feedforward_ned_m_s=(v[0], v[1], 0.0))
            else:
                sp = Setpoint(
                    position_ned_m=(np.nan, np.nan, -5.0), velocity_ned_m_s=(v[0], v[1], np.nan)
                )
            model.step(sp, dt)
            north_at[k] = float(model.state.position_ned_m[0])
        drift = abs(north_at[299] - north_at[160])  # across the east-going leg
        return drift, float(model.state.velocity_ned_m_s[1])

    (drift_a, speed_a), (drift_b, speed_b) = fly(True), fly(False)
    assert drift_a < 0.3 and abs(speed_a - 4.0) < 0.2
    assert drift_b > 1.0 and speed_b < 3.8


def test_hold_is_position_only() -> None:
    sp = hold_setpoint(1.0, 2.0, -3.0, 45.0)
    assert sp.velocity_ned_m_s is None
    assert sp.hold
    assert stale_rest_point_m(sp) == 0.0
    assert sp.as_dict()["position_ned_m"] == [1.0, 2.0, -3.0]
