"""Unit tests of the shared vehicle model (coaa_offboard.sim.vehicle)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coaa_offboard.sim.vehicle import GRAVITY_M_S2, Setpoint, VehicleModel, VehicleParams


def _fly(model: VehicleModel, sp: Setpoint, duration_s: float, dt_s: float = 0.005) -> np.ndarray:
    """Step ``model`` for ``duration_s``; return the velocities, shape (N, 3)."""
    n = round(duration_s / dt_s)
    return np.array([model.step(sp, dt_s).velocity_ned_m_s for _ in range(n)])


def _hover(**kw: float) -> VehicleModel:
    return VehicleModel(VehicleParams(**kw), initial_position_ned_m=(0.0, 0.0, -5.0))


def test_step_0_to_5_no_overshoot_and_t63_near_px4() -> None:
    v = _fly(_hover(), Setpoint.velocity(5.0, 0.0, 0.0), 8.0)[:, 0]
    t = np.arange(1, len(v) + 1) * 0.005
    t63 = t[np.argmax(v >= 0.63 * 5.0)]
    t10 = t[np.argmax(v >= 0.1 * 5.0)]
    assert v.max() <= 5.0  # no overshoot
    assert np.all(np.diff(v) >= -1e-9)  # monotonic rise
    assert t63 == pytest.approx(1.05, abs=0.1)  # PX4: 1.05 s
    assert t10 == pytest.approx(0.25, abs=0.08)  # PX4: 0.25 s
    assert v[-1] / 5.0 == pytest.approx(0.89, abs=0.03)  # PX4: 89 % at 8 s


def test_step_east_is_the_rotated_north_step() -> None:
    vn = _fly(_hover(), Setpoint.velocity(5.0, 0.0, 0.0), 3.0)
    ve = _fly(_hover(), Setpoint.velocity(0.0, 5.0, 0.0), 3.0)
    np.testing.assert_allclose(ve[:, 1], vn[:, 0], atol=1e-12)
    np.testing.assert_allclose(ve[:, 0], 0.0, atol=1e-12)


def test_tilt_clip_acts_on_the_vector() -> None:
    params = VehicleParams(drag_per_s=0.0)
    model = VehicleModel(params, initial_position_ned_m=(0.0, 0.0, -5.0))
    sp = Setpoint.velocity(12.0, 12.0, 0.0)
    acc = [model.step(sp, 0.005).acceleration_ned_m_s2 for _ in range(600)]
    horiz = np.array([math.hypot(a[0], a[1]) for a in acc])
    a_max = GRAVITY_M_S2 * math.tan(math.radians(params.tilt_max_deg))
    assert horiz.max() <= a_max + 1e-9
    assert horiz.max() > 0.95 * a_max  # the limit is reached, on the vector
    # A diagonal demand gives equal axes (vector clip, not a per-axis clip).
    assert acc[300][0] == pytest.approx(acc[300][1], rel=1e-12)


def test_position_setpoint_converges_without_overshoot_in_speed_limit() -> None:
    model = _hover()
    sp = Setpoint.position(30.0, -20.0, -8.0)
    v = _fly(model, sp, 40.0)
    s = model.state
    np.testing.assert_allclose(s.position_ned_m, [30.0, -20.0, -8.0], atol=0.05)
    assert np.hypot(v[:, 0], v[:, 1]).max() <= 12.0 + 1e-9  # MPC_XY_VEL_MAX
    assert -v[:, 2].max() <= 3.0 + 1e-9 and v[:, 2].max() <= 1.5 + 1e-9


def test_horizontal_speed_override() -> None:
    model = _hover()
    v = _fly(model, Setpoint(position_ned_m=(100.0, 0.0, -5.0), max_horizontal_m_s=5.0), 20.0)
    assert v[:, 0].max() <= 5.0 + 1e-9


def test_nan_axes_are_not_controlled() -> None:
    model = _hover()
    sp = Setpoint(
        position_ned_m=(10.0, math.nan, math.nan), velocity_ned_m_s=(math.nan, 1.0, math.nan)
    )
    _fly(model, sp, 30.0)
    s = model.state
    assert s.position_ned_m[0] == pytest.approx(10.0, abs=0.05)
    assert s.velocity_ned_m_s[1] == pytest.approx(1.0, abs=0.02)
    assert s.velocity_ned_m_s[2] == pytest.approx(0.0, abs=1e-6)


def test_hold_brakes_then_holds_where_it_stopped() -> None:
    model = VehicleModel(
        initial_position_ned_m=(0.0, 0.0, -5.0), initial_velocity_ned_m_s=(4.5, 0.0, 0.0)
    )
    north = [model.step(Setpoint.hold(), 0.005).position_ned_m[0] for _ in range(4000)]
    # PX4: 7.0-7.4 m travelled from 4.5 m/s, holds ~6.7 m past (recorded E4c: 7.26 / 6.49 m).
    assert 6.3 <= max(north) <= 8.0
    assert 5.3 <= north[-1] <= 7.2
    assert abs(model.state.velocity_ned_m_s[0]) < 0.05
    assert model.state.position_ned_m[2] == pytest.approx(-5.0, abs=0.1)


def test_takeoff_ramp_and_ground_contact() -> None:
    model = VehicleModel()
    assert model.state.on_ground and not model.state.armed
    # Disarmed: nothing moves whatever the setpoint.
    _fly(model, Setpoint.velocity(3.0, 0.0, -2.0), 2.0)
    assert model.state.on_ground and np.all(model.state.position_ned_m == 0.0)
    model.set_armed(True)
    sp = Setpoint(position_ned_m=(0.0, 0.0, -5.0), max_climb_m_s=1.5)
    v = _fly(model, sp, 14.0)
    assert -v[:, 2].max() <= 1.5 + 1e-9  # MPC_TKO_SPEED
    assert model.state.position_ned_m[2] == pytest.approx(-5.0, abs=0.1)
    assert not model.state.on_ground
    # 5 m took about 8-9 s in PX4, spool-up included.
    z = []
    m2 = VehicleModel()
    m2.set_armed(True)
    for _ in range(2400):
        z.append(m2.step(sp, 0.005).position_ned_m[2])
    t_90 = (np.argmax(np.array(z) <= -4.5) + 1) * 0.005
    assert 7.5 <= t_90 <= 10.0


def test_landing_stops_at_the_ground() -> None:
    model = VehicleModel(initial_position_ned_m=(2.0, 3.0, -3.0))
    sp = Setpoint(position_ned_m=(2.0, 3.0, math.nan), velocity_ned_m_s=(math.nan, math.nan, 0.7))
    zs = [model.step(sp, 0.005).position_ned_m[2] for _ in range(2000)]
    assert max(zs) <= 0.0
    s = model.state
    assert s.on_ground and s.position_ned_m[2] == 0.0
    np.testing.assert_allclose(s.velocity_ned_m_s, 0.0)
    np.testing.assert_allclose(s.position_ned_m[:2], [2.0, 3.0], atol=0.05)


def test_disarmed_in_the_air_falls_to_the_ground() -> None:
    model = VehicleModel(initial_position_ned_m=(0.0, 0.0, -10.0))
    model.set_armed(False)
    zs = [model.step(Setpoint.hold(), 0.01).position_ned_m[2] for _ in range(1000)]
    assert max(zs) <= 0.0
    assert model.state.on_ground


def test_step_splits_intervals_into_substeps() -> None:
    a = _hover()
    b = _hover()
    sp = Setpoint.velocity(3.0, -1.0, 0.5)
    for _ in range(200):
        a.step(sp, 0.005)
    for _ in range(50):
        b.step(sp, 0.02)
    np.testing.assert_allclose(a.state.position_ned_m, b.state.position_ned_m, atol=1e-9)
    assert a.state.t_s == pytest.approx(1.0) and b.state.t_s == pytest.approx(1.0)


def test_yaw_is_rate_limited_and_wraps() -> None:
    model = VehicleModel(
        initial_position_ned_m=(0.0, 0.0, -5.0), initial_yaw_rad=math.radians(170.0)
    )
    sp = Setpoint.velocity(0.0, 0.0, 0.0, yaw_rad=math.radians(-170.0))
    model.step(sp, 0.1)
    # 45 deg/s for 0.1 s, the short way through +-180 deg.
    assert math.degrees(model.state.yaw_rad) == pytest.approx(174.5, abs=1e-6)
    model.step(sp, 1.0)
    assert math.degrees(model.state.yaw_rad) == pytest.approx(-170.0, abs=1e-6)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
)
def test_determinism_and_state_copies(seed: int) -> None:
    rng = np.random.default_rng(seed)
    plan = [
        (Setpoint.velocity(*rng.uniform(-6, 6, 3)), float(rng.uniform(0.001, 0.05)))
        for _ in range(60)
    ]
    runs = []
    for _ in range(2):
        model = _hover()
        states = [model.step(sp, dt) for sp, dt in plan]
        runs.append(
            np.array([np.concatenate([s.position_ned_m, s.velocity_ned_m_s]) for s in states])
        )
        states[-1].position_ned_m[0] = 1e9  # copies: the model is not affected
        assert model.state.position_ned_m[0] != 1e9
    np.testing.assert_array_equal(runs[0], runs[1])
    assert np.all(runs[0][:, 2] <= 0.0)  # never below ground


def test_invalid_inputs_raise() -> None:
    with pytest.raises(ValueError, match="tilt_max_deg"):
        VehicleParams(tilt_max_deg=95.0)
    with pytest.raises(ValueError, match="position_ned_m"):
        Setpoint(position_ned_m=(1.0, 2.0))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="dt_s"):
        VehicleModel().step(Setpoint.hold(), -1.0)
