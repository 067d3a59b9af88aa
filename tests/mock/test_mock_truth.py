"""``MockVehicle`` is the shared ``VehicleModel``: stepped side by side with random
setpoints, arming and braking, the two agree to 1e-9 (they run the same code, so exactly)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coaa_offboard.mock.truth import MockVehicle
from coaa_offboard.sim.vehicle import Setpoint, VehicleModel, VehicleState


def _random_setpoint(rng: np.random.Generator) -> Setpoint:
    kind = rng.integers(0, 5)
    if kind == 0:
        return Setpoint.hold(yaw_rad=float(rng.uniform(-4, 4)) if rng.random() < 0.5 else None)

    def axis(scale: float) -> float:
        return math.nan if rng.random() < 0.2 else float(rng.uniform(-scale, scale))

    pos = (axis(30.0), axis(30.0), -abs(axis(8.0)) if rng.random() < 0.9 else 1.0)
    vel = (axis(14.0), axis(14.0), axis(3.0))
    return Setpoint(
        position_ned_m=pos if kind in (1, 3) else None,
        velocity_ned_m_s=vel if kind in (2, 3) else None,
        yaw_rad=float(rng.uniform(-4, 4)) if kind != 4 else math.nan,
        max_climb_m_s=float(rng.uniform(0.5, 3)) if rng.random() < 0.3 else None,
        max_descent_m_s=float(rng.uniform(0.5, 2)) if rng.random() < 0.3 else None,
        max_horizontal_m_s=float(rng.uniform(1, 12)) if rng.random() < 0.3 else None,
    )


def _assert_same(ref: VehicleState, mock: MockVehicle) -> None:
    got = mock.state
    assert got.t_s == pytest.approx(ref.t_s, abs=1e-9)
    for name in ("position_ned_m", "velocity_ned_m_s", "acceleration_ned_m_s2"):
        np.testing.assert_allclose(getattr(got, name), getattr(ref, name), rtol=0, atol=1e-9)
        np.testing.assert_allclose(getattr(mock, name), getattr(ref, name), rtol=0, atol=1e-9)
    assert mock.yaw_rad == pytest.approx(ref.yaw_rad, abs=1e-9)
    assert got.yaw_rad == pytest.approx(ref.yaw_rad, abs=1e-9)
    assert (got.on_ground, got.armed) == (ref.on_ground, ref.armed)
    assert (mock.on_ground, mock.armed) == (ref.on_ground, ref.armed)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("start_down_m", [0.0, -5.0])
def test_mock_vehicle_agrees_with_the_shared_model(seed: int, start_down_m: float) -> None:
    rng = np.random.default_rng(seed)
    kwargs = {"initial_position_ned_m": (1.0, -2.0, start_down_m), "initial_yaw_rad": 0.3}
    if start_down_m < 0.0:
        kwargs["initial_velocity_ned_m_s"] = (2.0, -1.0, 0.0)
    ref = VehicleModel(**kwargs)  # type: ignore[arg-type]
    mock = MockVehicle(**kwargs)  # type: ignore[arg-type]
    _assert_same(ref.state, mock)
    ref.set_armed(True)
    mock.set_armed(True)
    setpoint = Setpoint.position(0.0, 0.0, -6.0)  # take off (or climb)
    seen_ground: set[bool] = set()
    for k in range(4000):
        if k == 3300:
            setpoint = Setpoint.velocity(0.5, 0.0, 1.0)  # down to the ground
        elif 1000 <= k < 3300:
            if rng.random() < 0.01:
                setpoint = _random_setpoint(rng)
            if ref.armed and rng.random() < 0.002:  # a vehicle in the air falls
                ref.set_armed(False)
                mock.set_armed(False)
            elif not ref.armed and rng.random() < 0.05:
                ref.set_armed(True)
                mock.set_armed(True)
        # Mostly the mock's 5 ms sub-step, sometimes shorter, longer or none.
        dt = float(rng.choice([0.005, 0.005, 0.005, 0.0023, 0.012, 0.05, 0.0]))
        ref_state = ref.step(setpoint, dt)
        mock.advance(setpoint, dt)
        _assert_same(ref_state, mock)
        seen_ground.add(ref_state.on_ground)
    assert seen_ground == {True, False}  # in the air and on the ground, both exercised


def test_advance_returns_nothing_and_state_stays_available() -> None:
    mock = MockVehicle(initial_position_ned_m=(0.0, 0.0, -3.0))
    assert mock.advance(Setpoint.velocity(1.0, 0.0, 0.0), 0.5) is None  # type: ignore[func-returns-value]
    state = mock.state
    assert isinstance(state, VehicleState)
    assert state.t_s == pytest.approx(0.5)
    assert state.velocity_ned_m_s[0] > 0.0
    assert mock.step(Setpoint.velocity(1.0, 0.0, 0.0), 0.05).t_s == pytest.approx(0.55)
