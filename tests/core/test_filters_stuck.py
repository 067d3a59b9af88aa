"""Dynamics constraining (Eq. 12) and stuck detection (Eqs. 14-16)."""

from __future__ import annotations

import numpy as np
import pytest

from coaa_offboard.core.filters import AccelLimitedFilter, FirstOrderFilter, make_filter
from coaa_offboard.core.params import PlannerParams
from coaa_offboard.core.stuck import StuckDetector


def test_first_order_step_response_is_analytic() -> None:
    tau, dt = 0.4, 0.05
    f = FirstOrderFilter(tau)
    out = np.array([f.step(np.array([5.0, -2.0]), dt) for _ in range(100)])
    t = dt * np.arange(1, 101)
    expected = 1.0 - np.exp(-t / tau)
    np.testing.assert_allclose(out[:, 0], 5.0 * expected, rtol=1e-12)
    np.testing.assert_allclose(out[:, 1], -2.0 * expected, rtol=1e-12)


def test_zero_tau_passes_through() -> None:
    f = FirstOrderFilter(0.0)
    assert np.array_equal(f.step(np.array([1.0, 2.0]), 0.05), [1.0, 2.0])


def test_accel_limit_bounds_the_change_per_tick() -> None:
    f = AccelLimitedFilter(FirstOrderFilter(0.0), accel_m_s2=2.0)
    f.reset(np.zeros(2))
    outs = [f.step(np.array([3.0, 4.0]), 0.05) for _ in range(60)]
    steps = np.diff(np.vstack([np.zeros(2), *outs]), axis=0)
    assert np.all(np.linalg.norm(steps, axis=1) <= 2.0 * 0.05 + 1e-12)
    np.testing.assert_allclose(outs[-1], [3.0, 4.0])
    assert isinstance(make_filter(0.3, 2.0), AccelLimitedFilter)
    assert isinstance(make_filter(0.3, None), FirstOrderFilter)


def test_window_size_is_f_times_tf() -> None:
    p = PlannerParams(rate_hz=20.0, stuck_window_s=2.0)
    assert p.stuck_window_samples == 40


def test_stuck_rises_within_tf_of_stopping_and_not_while_moving() -> None:
    f, t_f, threshold = 20.0, 2.0, 0.5
    det = StuckDetector(round(f * t_f), threshold)
    moving = [det.update(3.0 + 0.5 * np.sin(k)) for k in range(200)]
    assert not any(moving)
    stop_tick = None
    for k in range(200):
        if det.update(0.0):
            stop_tick = k + 1
            break
    assert stop_tick is not None
    assert stop_tick / f <= t_f
    # Exactly when the mean drops below the threshold: 3 m/s * (N - k)/N < 0.5.
    assert det.mean_speed_m_s < threshold


def test_stuck_needs_a_full_window() -> None:
    det = StuckDetector(10, 0.5)
    assert not any(det.update(0.0) for _ in range(9))
    assert det.update(0.0)
    det.reset()
    assert not det.stuck
    assert np.isnan(det.mean_speed_m_s)


def test_bad_params_are_rejected() -> None:
    with pytest.raises(ValueError, match="v_max_m_s"):
        PlannerParams(v_max_m_s=-1.0)
    with pytest.raises(ValueError, match="d_prox_m"):
        PlannerParams(d_prox_m=12.0)
    with pytest.raises(ValueError):
        StuckDetector(0, 0.5)


def test_net_velocity_window_sees_a_limit_cycle_that_mean_speed_misses() -> None:
    """Swinging back and forth at 3 m/s: |V| stays high (Eq. 16 says moving), the mean
    velocity vector is zero (the improved trigger says stuck)."""
    from coaa_offboard.core.stuck import NetVelocityDetector

    speed = StuckDetector(40, 0.5)
    net = NetVelocityDetector(40, 0.5)
    for k in range(80):
        v = np.array([3.0 if (k // 10) % 2 == 0 else -3.0, 0.0])
        speed.update(float(np.hypot(*v)))
        net.update(v)
    assert not speed.stuck and net.stuck
    assert net.net_speed_m_s == pytest.approx(0.0)
    net.reset()
    for _ in range(40):
        net.update(np.array([1.0, 1.0]))
    assert not net.stuck and net.net_speed_m_s == pytest.approx(np.sqrt(2.0))
