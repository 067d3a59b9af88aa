"""coaa-sitl's ground-truth analysis: on made-up tracks, and on a real (trimmed) PX4 SITL ULog."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.sim.clearance import ClearanceTally
from coaa_offboard.sim.world import World
from coaa_offboard.sim.worlds import build_world
from coaa_offboard.sitl.ulog_truth import (
    ARMED,
    NAV_HOLD,
    NAV_LAND,
    NAV_OFFBOARD,
    NAV_TAKEOFF,
    Track,
    armed_intervals,
    flight_truth,
    load_track,
    stop_report,
)

DATA = Path(__file__).resolve().parents[1] / "data" / "sitl"


def post_world() -> World:
    """40 x 40 m from (-20, -20), one 1 m square post at north 10-11, east 0-1."""
    spec = GridSpec(-20.0, -20.0, 0.5, 80, 80)
    blocked = np.zeros(spec.shape, dtype=bool)
    blocked[60:62, 40:42] = True
    return World("post", spec, blocked, (0.0, 0.0), (15.0, 0.0))


def made_up_flight(dt_s: float = 0.02) -> Track:
    """Arm at 1 s; climb 2-6 s to 5 m; OFFBOARD at 6 s, north at 2 m/s past the post
    (0.3 m west of its west face); LAND at 16 s, down in 4 s drifting 0.2 m east;
    disarm at 21 s."""
    t = np.arange(0.0, 22.0, dt_s)
    n = np.where(t < 6.0, 0.0, np.minimum(t - 6.0, 10.0) * 2.0)
    e = np.full_like(t, -0.3)
    e = np.where(t > 16.0, -0.3 + 0.2 * np.clip((t - 16.0) / 4.0, 0.0, 1.0), e)
    alt = np.clip((t - 2.0) / 4.0, 0.0, 1.0) * 5.0
    alt = np.where(t > 16.0, 5.0 * np.clip(1.0 - (t - 16.0) / 4.0, 0.0, 1.0), alt)
    ned = np.column_stack([n, e, -alt])
    vel = np.gradient(ned, dt_s, axis=0)
    status_t = np.array([0.0, 1.0, 1.0, 6.0, 16.0, 21.0])
    nav = np.array([NAV_HOLD, NAV_HOLD, NAV_TAKEOFF, NAV_OFFBOARD, NAV_LAND, NAV_LAND])
    arming = np.array([1, ARMED, ARMED, ARMED, ARMED, 1])
    return Track(
        t, ned, vel, t, ned + np.array([0.1, 0.0, 0.0]), status_t, nav, arming,
        truth_ref=(47.0, 8.0, 400.0), est_ref=(47.0 + 1e-5, 8.0, 400.0),
    )  # fmt: skip


def test_truth_matches_the_tally_and_times_the_phases() -> None:
    track = made_up_flight()
    world = post_world()
    out = flight_truth(track, world, (0.0, 0.0), 0.4, 5.0)
    # The path runs 0.3 m west of the post's west face (east 0): clearance 0.3, one contact.
    assert out["collisions"] == 1
    assert out["min_clearance_m"] == pytest.approx(0.3, abs=1e-6)
    tally = ClearanceTally(world, (0.0, 0.0), 0.4)
    for n, e, d in track.ned_m:
        tally.add(n, e, -d)
    assert out["truth_samples"] == tally.truth.samples
    assert out["collisions"] == tally.truth.collisions
    (iv,) = out["truth"]["intervals"]
    assert iv["armed_s"] == 20.0
    assert iv["takeoff_s"] == 5.0  # arm (1 s) to OFFBOARD (6 s)
    assert iv["takeoff_altitude_m"] == pytest.approx(5.0, abs=0.01)
    assert iv["climb_90_s"] == pytest.approx(4.6, abs=0.03)  # 4.5 m at 5.6 s
    assert iv["landing_s"] == 5.0
    assert iv["landing_drift_m"] == pytest.approx(0.188, abs=0.01)  # 0.3 m above ground
    assert iv["offboard_altitude_m"] == [5.0, 5.0]
    est = out["truth"]["estimator"]
    assert est["error_p50_m"] == pytest.approx(0.1, abs=1e-6)
    assert est["origin_offset_ne_m"][0] == pytest.approx(1.112, abs=0.002)  # 1e-5 deg north


def test_an_unfinished_interval_and_no_airborne_samples() -> None:
    t = np.arange(0.0, 5.0, 0.02)
    ned = np.zeros((t.size, 3))
    status = np.array([0.0, 2.0])
    nav, arming = np.array([NAV_HOLD, NAV_HOLD]), np.array([1, ARMED])
    track = Track(t, ned, ned.copy(), status_t_s=status, nav_state=nav, arming_state=arming)
    assert armed_intervals(track) == [(2.0, None)]
    out = flight_truth(track, post_world(), (0.0, 0.0), 0.4, 5.0)
    assert out["collisions"] == 0 and out["truth_samples"] == 0
    assert out["min_clearance_m"] is None
    (iv,) = out["truth"]["intervals"]
    assert iv["armed_s"] is None and iv["takeoff_s"] is None and iv["landing_s"] is None


def swing_track(swing_m: float, sink_m: float) -> Track:
    """North at 5 m/s, a signal at 10 s; braking to rest 2.5 m on; then ``swing_m`` back
    over 3 s and ``sink_m`` of height lost; at rest from 16 s."""
    dt = 0.02
    t = np.arange(0.0, 30.0, dt)
    s = np.where(t < 10.0, 5.0 * t, 50.0 + 2.5 * (1.0 - np.exp(-2.0 * np.maximum(t - 10.0, 0.0))))
    back = swing_m * np.clip((t - 13.0) / 3.0, 0.0, 1.0)
    alt = 5.0 - sink_m * np.clip((t - 13.0) / 3.0, 0.0, 1.0)
    ned = np.column_stack([s - back, np.zeros_like(t), -alt])
    vel = np.gradient(ned, dt, axis=0)
    return Track(t, ned, vel, status_t_s=np.array([0.0]), nav_state=np.array([NAV_OFFBOARD]),
                 arming_state=np.array([ARMED]))  # fmt: skip


def test_stop_report_measures_overshoot_reversal_and_height_loss() -> None:
    good = stop_report(swing_track(0.0, 0.0), 10.0)
    assert good["speed_m_s"] == pytest.approx(5.0, abs=0.1)
    assert good["overshoot_m"] == pytest.approx(2.5, abs=0.01)
    assert good["reversal_m"] == pytest.approx(0.0, abs=0.01)
    assert good["height_loss_m"] == pytest.approx(0.0, abs=1e-6)
    assert good["rest_distance_m"] == pytest.approx(2.25, abs=0.05)  # below 0.5 m/s
    assert good["max_distance_m"] == pytest.approx(2.5, abs=0.01)
    assert good["height_gain_m"] == pytest.approx(0.0, abs=1e-6)
    assert 1.0 < good["rest_after_s"] < 3.5
    assert good["window_reversal_m"] == pytest.approx(0.0, abs=0.01)
    bad = stop_report(swing_track(4.0, 1.0), 10.0)
    assert bad["reversal_m"] == pytest.approx(4.0, abs=0.01)
    assert bad["window_reversal_m"] == pytest.approx(4.0, abs=0.01)
    assert bad["height_loss_m"] == pytest.approx(1.0, abs=1e-6)
    assert bad["rest_after_s"] > 6.0
    assert bad["rest_distance_m"] == pytest.approx(1.5, abs=0.05)
    assert bad["max_distance_m"] == pytest.approx(2.5, abs=0.01)


def test_a_drift_long_after_the_stop_is_not_the_stop() -> None:
    """At rest 2.5 m on; 8 s after the signal HOLD creeps 1 m back at 0.25 m/s."""
    track = swing_track(0.0, 0.0)
    late = track.t_s > 18.0
    track.ned_m[late, 0] -= np.clip((track.t_s[late] - 18.0) * 0.25, 0.0, 1.0)
    track.vel_ned_m_s = np.gradient(track.ned_m, 0.02, axis=0)
    out = stop_report(track, 10.0)
    assert out["reversal_m"] == pytest.approx(0.0, abs=0.01)
    assert out["window_reversal_m"] == pytest.approx(1.0, abs=0.01)
    assert out["rest_distance_m"] == pytest.approx(2.25, abs=0.05)


def test_stop_report_without_truth_after_the_signal() -> None:
    out = stop_report(swing_track(0.0, 0.0), 100.0)
    assert out["error"] == "no ground truth after the signal"


def test_a_real_px4_sitl_ulog() -> None:
    """tests/data/sitl/README.md: factory_floor flown by coaa-sitl on PX4 SITL 02e73e3b6f."""
    track = load_track([DATA / "factory_floor_sitl.ulg"])
    assert track.truth_ref is not None and track.est_ref is not None
    assert track.truth_ref[:2] == pytest.approx((47.397742, 8.545594), abs=1e-5)
    world = build_world({"type": "factory_floor"})
    out = flight_truth(track, world, world.start, 0.4, 2.5)
    assert out["collisions"] == 0
    assert out["truth_samples"] == 2509
    assert out["min_clearance_m"] == pytest.approx(0.764, abs=1e-3)
    (iv,) = out["truth"]["intervals"]
    assert iv["armed_s"] == pytest.approx(61.94, abs=0.01)
    assert iv["takeoff_s"] == pytest.approx(7.58, abs=0.01)
    assert iv["landing_s"] == pytest.approx(10.84, abs=0.01)
    est = out["truth"]["estimator"]
    # EKF2's origin is not the SIH's: 0.3 m north, 0.09 m west of it.
    assert est["origin_offset_ne_m"] == pytest.approx([0.297, -0.089], abs=1e-3)
    assert 0.2 < est["error_p50_m"] < 0.5
    # The same samples through the accumulator one by one.
    tally = ClearanceTally(world, world.start, 0.4)
    for n, e, d in track.ned_m:
        tally.add(float(n), float(e), float(-d))
    assert tally.truth.samples == out["truth_samples"]
    assert math.isclose(tally.truth.min_clearance_m, out["min_clearance_m"], abs_tol=5e-4)


def test_a_ulog_without_ground_truth_is_refused(tmp_path: Path) -> None:
    from pyulog import ULog

    ulog = ULog(str(DATA / "factory_floor_sitl.ulg"), ["vehicle_status"])
    path = tmp_path / "no_truth.ulg"
    ulog.write_ulog(str(path))
    with pytest.raises(ValueError, match="no vehicle_local_position_groundtruth"):
        load_track([path])
