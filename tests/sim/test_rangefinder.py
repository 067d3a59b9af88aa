"""Tests of the simulated rangefinder against analytic geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.errors import ConfigError
from coaa_offboard.sim.rangefinder import RangefinderParams, cast_rays, simulate_scan
from coaa_offboard.sim.world import World

RES = 0.1
SPEC = GridSpec(origin_n_m=-20.0, origin_e_m=-20.0, resolution_m=RES, n_rows=400, n_cols=400)


def _empty() -> np.ndarray:
    return np.zeros(SPEC.shape, dtype=np.bool_)


def _world(blocked: np.ndarray) -> World:
    return World("test", SPEC, blocked, (0.0, 0.0), (1.0, 1.0))


def _box_world(n0: float, n1: float, e0: float, e1: float) -> World:
    b = _empty()
    i0, j0 = SPEC.world_to_cell(n0 + 1e-9, e0 + 1e-9)
    i1, j1 = SPEC.world_to_cell(n1 - 1e-9, e1 - 1e-9)
    b[int(i0) : int(i1) + 1, int(j0) : int(j1) + 1] = True
    return _world(b)


def _beam(params: RangefinderParams, body_deg: float) -> int:
    angles = np.degrees(params.body_angles_rad())
    return int(np.argmin(np.abs((angles - body_deg + 180.0) % 360.0 - 180.0)))


P = RangefinderParams()


def test_default_beam_layout_follows_scan_convention() -> None:
    scan = simulate_scan(_world(_empty()), 0.0, 0.0, 0.0, P, 12.5)
    assert scan.n_beams == 360
    assert scan.timestamp_s == 12.5
    assert scan.angle_min_rad == pytest.approx(-math.pi)
    assert scan.angle_increment_rad == pytest.approx(math.radians(1.0))
    assert (scan.range_min_m, scan.range_max_m) == (0.1, 10.0)
    np.testing.assert_allclose(scan.body_angles_rad(), P.body_angles_rad())
    # Nothing within range: every beam is a max-range return.
    assert np.all(np.isinf(scan.ranges_m))


def test_partial_fov_puts_beams_on_both_edges() -> None:
    p = RangefinderParams(n_beams=91, fov_deg=90.0)
    a = np.degrees(p.body_angles_rad())
    assert a[0] == pytest.approx(-45.0)
    assert a[-1] == pytest.approx(45.0)


# Walls one cell thick, their near face exactly 5 m from the origin, on each side.
WALLS = {
    0.0: (5.0, 5.1, -20.0, 20.0),  # north
    90.0: (-20.0, 20.0, 5.0, 5.1),  # east
    180.0: (-5.1, -5.0, -20.0, 20.0),  # south
    -90.0: (-20.0, 20.0, -5.1, -5.0),  # west
}


@pytest.mark.parametrize("bearing_deg", list(WALLS))
def test_wall_straight_ahead_is_exact_in_each_direction(bearing_deg: float) -> None:
    world = _box_world(*WALLS[bearing_deg])
    scan = simulate_scan(world, 0.0, 0.0, math.radians(bearing_deg), P, 0.0)
    assert scan.ranges_m[_beam(P, 0.0)] == pytest.approx(5.0, abs=1e-9)
    # A beam 30 deg off the wall normal meets the plane at 5 / cos(30 deg).
    assert scan.ranges_m[_beam(P, 30.0)] == pytest.approx(5.0 / math.cos(math.radians(30)))
    assert scan.ranges_m[_beam(P, -30.0)] == pytest.approx(5.0 / math.cos(math.radians(30)))
    # Looking away from the wall: nothing.
    assert np.isinf(scan.ranges_m[_beam(P, 180.0)])


def test_yaw_rotates_the_scan() -> None:
    world = _box_world(*WALLS[90.0])  # a wall to the east
    for yaw_deg in (0.0, 90.0, 180.0, -90.0, 37.0):
        scan = simulate_scan(world, 0.0, 0.0, math.radians(yaw_deg), P, 0.0)
        # The beam at body angle (90 - yaw) points east, hits at 5 m.
        assert scan.ranges_m[_beam(P, 90.0 - yaw_deg)] == pytest.approx(5.0, abs=1e-9)
    # Right of the nose is east when facing north (bearing = yaw + angle, clockwise).
    north_facing = simulate_scan(world, 0.0, 0.0, 0.0, P, 0.0)
    assert north_facing.ranges_m[_beam(P, 90.0)] == pytest.approx(5.0)
    assert np.isinf(north_facing.ranges_m[_beam(P, -90.0)])


def test_wall_beyond_max_range_is_inf_and_just_inside_is_seen() -> None:
    far = _box_world(10.5, 10.6, -20.0, 20.0)
    assert np.isinf(simulate_scan(far, 0.0, 0.0, 0.0, P, 0.0).ranges_m[_beam(P, 0.0)])
    near = _box_world(9.9, 10.0, -20.0, 20.0)
    assert simulate_scan(near, 0.0, 0.0, 0.0, P, 0.0).ranges_m[_beam(P, 0.0)] == pytest.approx(9.9)


@settings(max_examples=40, deadline=None)
@given(
    st.floats(min_value=2.0, max_value=8.0),
    st.floats(min_value=0.3, max_value=1.5),
    st.floats(min_value=-math.pi, max_value=math.pi),
)
def test_disc_distance_matches_geometry(distance_m: float, radius_m: float, bearing: float) -> None:
    # Disc rasterised by cell centres: its edge is within one cell diagonal of the true circle.
    cn, ce = distance_m * math.cos(bearing), distance_m * math.sin(bearing)
    n, e = SPEC.cell_to_world(np.arange(SPEC.n_rows)[:, None], np.arange(SPEC.n_cols)[None, :])
    world = _world((n - cn) ** 2 + (e - ce) ** 2 <= radius_m**2)
    r = cast_rays(world, 0.0, 0.0, np.array([bearing]), 10.0)[0]
    assert abs(r - (distance_m - radius_m)) <= RES * math.sqrt(2.0)


def test_agrees_with_fine_marching_on_random_world() -> None:
    rng = np.random.default_rng(7)
    blocked = rng.random(SPEC.shape) < 0.002
    world = _world(blocked)
    bearings = rng.uniform(-math.pi, math.pi, 50)
    ranges = cast_rays(world, 0.37, -1.21, bearings, 10.0)
    t = np.arange(0.0, 10.0, 0.001)
    for b, r in zip(bearings, ranges, strict=True):
        hits = world.is_blocked_at(0.37 + t * math.cos(b), -1.21 + t * math.sin(b))
        expected = t[np.argmax(hits)] if hits.any() else math.inf
        assert r == pytest.approx(expected, abs=0.0015)


def test_inside_obstacle_reads_zero_and_outside_grid_is_free() -> None:
    world = _box_world(-1.0, 1.0, -1.0, 1.0)
    assert np.all(simulate_scan(world, 0.0, 0.0, 0.0, P, 0.0).ranges_m == 0.0)
    # Sensor outside the grid, looking at the grid's south edge 3 m away: the box is 24 m in.
    edge = _box_world(-20.0, -19.9, -20.0, 20.0)
    r = cast_rays(edge, -23.0, 0.0, np.array([0.0, math.pi]), 10.0)
    assert r[0] == pytest.approx(3.0)
    assert np.isinf(r[1])


def test_mount_offset_moves_the_sensor() -> None:
    world = _box_world(*WALLS[0.0])
    p = RangefinderParams(mount_forward_m=1.0, mount_right_m=0.5)
    scan = simulate_scan(world, 0.0, 0.0, 0.0, p, 0.0)
    assert scan.ranges_m[_beam(p, 0.0)] == pytest.approx(4.0)
    assert (scan.mount_forward_m, scan.mount_right_m) == (1.0, 0.5)
    # Facing east, forward is east and right is south.
    east_wall = _box_world(*WALLS[90.0])
    scan = simulate_scan(east_wall, 0.0, 0.0, math.pi / 2, p, 0.0)
    assert scan.ranges_m[_beam(p, 0.0)] == pytest.approx(4.0)


def test_noise_and_dropouts_are_seeded_and_reproducible() -> None:
    world = _box_world(-4.0, 4.0, 3.0, 3.5)
    p = RangefinderParams(noise_std_m=0.05, dropout_prob=0.2)
    clean = simulate_scan(world, 0.0, 0.0, 0.0, P, 0.0).ranges_m
    a = simulate_scan(world, 0.0, 0.0, 0.0, p, 0.0, np.random.default_rng(3)).ranges_m
    b = simulate_scan(world, 0.0, 0.0, 0.0, p, 0.0, np.random.default_rng(3)).ranges_m
    c = simulate_scan(world, 0.0, 0.0, 0.0, p, 0.0, np.random.default_rng(4)).ranges_m
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c, equal_nan=True)
    dropped = np.isnan(a)
    assert 0.1 < dropped.mean() < 0.3
    hit = np.isfinite(clean) & ~dropped
    err = a[hit] - clean[hit]
    assert 0.03 < float(np.std(err)) < 0.07
    assert abs(float(np.mean(err))) < 0.02
    # Beams with no obstacle stay max-range (or drop out); noise never invents a return.
    assert np.all(np.isinf(a[np.isinf(clean) & ~dropped]))


def test_noise_requires_rng() -> None:
    with pytest.raises(ValueError, match="rng"):
        simulate_scan(_world(_empty()), 0.0, 0.0, 0.0, RangefinderParams(noise_std_m=0.1), 0.0)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("n_beams", 0),
        ("fov_deg", 400.0),
        ("range_max_m", math.inf),
        ("range_min_m", 20.0),
        ("noise_std_m", -1.0),
        ("dropout_prob", 1.5),
        ("rate_hz", 0.0),
    ],
)
def test_bad_params_raise_config_error_naming_field(field: str, value: float) -> None:
    with pytest.raises(ConfigError, match=f"rangefinder.{field}"):
        RangefinderParams(**{field: value})  # type: ignore[arg-type]
