"""Command shaping: anchored position + velocity setpoints fly the commanded velocity."""

from __future__ import annotations

import numpy as np
import pytest

from coaa_offboard.app.setpoints import (
    PX4_MPC_XY_P,
    ShapingParams,
    hold_setpoint,
    stale_rest_point_m,
    velocity_setpoint,
)


@pytest.mark.parametrize("v", [(5.0, 0.0), (0.0, -2.0), (3.0, 4.0), (0.0, 0.0), (8.0, 8.0)])
def test_px4_position_loop_gives_the_commanded_velocity(v: tuple[float, float]) -> None:
    p = np.array([12.0, -3.0])
    sp = velocity_setpoint(p, np.array(v), -5.0, 90.0)
    assert sp.velocity_ned_m_s is not None
    anchor = np.array(sp.position_ned_m[:2])
    v_sp = np.array(sp.velocity_ned_m_s[:2]) + PX4_MPC_XY_P * (anchor - p)
    np.testing.assert_allclose(v_sp, v, atol=1e-12)
    assert sp.position_ned_m[2] == -5.0
    assert sp.velocity_ned_m_s[2] == 0.0
    assert sp.yaw_deg == 90.0
    assert not sp.hold


def test_anchor_lead_is_bounded() -> None:
    params = ShapingParams(lead_s=0.2, lead_max_m=1.0)
    p = np.zeros(2)
    slow = velocity_setpoint(p, np.array([2.0, 0.0]), -3.0, 0.0, params)
    fast = velocity_setpoint(p, np.array([0.0, 12.0]), -3.0, 0.0, params)
    assert slow.position_ned_m[:2] == pytest.approx((0.4, 0.0))
    assert np.hypot(*fast.position_ned_m[:2]) == pytest.approx(1.0)


def test_stale_setpoint_converges_to_a_bounded_point() -> None:
    sp = velocity_setpoint(np.zeros(2), np.array([5.0, 0.0]), -3.0, 0.0)
    # Re-sent forever, v = v_ff + K (p_sp - p) is zero at p_sp + v_ff / K: about 5.3 m ahead.
    rest = sp.position_ned_m[0] + stale_rest_point_m(sp)
    assert rest == pytest.approx(5.0 / PX4_MPC_XY_P, rel=1e-9)
    assert rest < 6.0


def test_hold_is_position_only() -> None:
    sp = hold_setpoint(1.0, 2.0, -3.0, 45.0)
    assert sp.velocity_ned_m_s is None
    assert sp.hold
    assert stale_rest_point_m(sp) == 0.0
    assert sp.as_dict()["position_ned_m"] == [1.0, 2.0, -3.0]
