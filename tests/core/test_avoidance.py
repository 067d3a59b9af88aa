"""Obstacle avoidance, Eqs. 2-11."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from coaa_offboard.core.avoidance import (
    ClosestObstacles,
    avoidance_command,
    closest_obstacles,
    per_obstacle_heading,
    sigmoid_speed,
)
from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.core.params import ObstacleMode

V_MAX, D_PROX, K = 5.0, 3.0, 3.0


def _obs(
    *points: tuple[float, float], origin: tuple[float, float] = (0.0, 0.0)
) -> ClosestObstacles:
    p = np.array(points, dtype=np.float64).reshape(-1, 2)
    d = np.hypot(p[:, 0] - origin[0], p[:, 1] - origin[1])
    order = np.argsort(d)
    return ClosestObstacles(p[order], d[order])


def test_free_space_heads_for_target_at_full_speed() -> None:
    cmd = avoidance_command(np.zeros(2), np.array([10.0, 0.0]), _obs(), V_MAX, D_PROX, K)
    assert np.allclose(cmd.velocity_ne_m_s, [V_MAX, 0.0])


def test_obstacle_dead_ahead_turns_perpendicular_towards_target_side() -> None:
    # Target slightly east of the line through the obstacle: turn east.
    u = per_obstacle_heading(np.zeros(2), np.array([20.0, 1.0]), np.array([5.0, 0.0]))
    assert np.allclose(u, [0.0, 1.0])
    u = per_obstacle_heading(np.zeros(2), np.array([20.0, -1.0]), np.array([5.0, 0.0]))
    assert np.allclose(u, [0.0, -1.0])


def test_obstacle_behind_is_ignored() -> None:
    u = per_obstacle_heading(np.zeros(2), np.array([10.0, 0.0]), np.array([-3.0, 0.5]))
    assert np.allclose(u, [1.0, 0.0])


def test_sigmoid_is_half_vmax_at_d_prox() -> None:
    assert sigmoid_speed(D_PROX, V_MAX, D_PROX, K) == V_MAX / 2
    assert sigmoid_speed(np.inf, V_MAX, D_PROX, K) == V_MAX
    assert sigmoid_speed(0.0, V_MAX, D_PROX, K) < 0.001 * V_MAX
    assert sigmoid_speed(-500.0, V_MAX, D_PROX, 10.0) == 0.0


def test_closer_obstacle_dominates_fusion() -> None:
    # Obstacle 1 close, to the north-west; obstacle 2 far, north-east. Target north.
    target = np.array([30.0, 0.0])
    o1, o2 = (4.0, -0.2), (8.0, 0.4)
    cmd = avoidance_command(np.zeros(2), target, _obs(o1, o2), V_MAX, D_PROX, K)
    u1 = per_obstacle_heading(np.zeros(2), target, np.array(o1))
    assert float(np.dot(cmd.heading_ne, u1)) > 0.8


def test_push_back_inside_d_prox() -> None:
    cmd = avoidance_command(np.zeros(2), np.array([10.0, 0.0]), _obs((1.0, 0.0)), V_MAX, D_PROX, K)
    assert cmd.push_back == D_PROX / 1.0
    assert cmd.heading_ne[0] < 0.0  # moving away from the obstacle


@settings(max_examples=300, deadline=None)
@given(
    ox=st.floats(-2.9, 2.9),
    oy=st.floats(-2.9, 2.9),
    tx=st.floats(-50, 50),
    ty=st.floats(-50, 50),
    o2x=st.floats(-10, 10),
    o2y=st.floats(-10, 10),
)
def test_never_heads_towards_an_obstacle_inside_d_prox(
    ox: float, oy: float, tx: float, ty: float, o2x: float, o2y: float
) -> None:
    d1 = float(np.hypot(ox, oy))
    if not 0.05 < d1 < D_PROX or np.hypot(o2x, o2y) <= d1 or np.hypot(tx, ty) < 0.1:
        return
    cmd = avoidance_command(
        np.zeros(2), np.array([tx, ty]), _obs((ox, oy), (o2x, o2y)), V_MAX, D_PROX, K
    )
    u_p2o = np.array([ox, oy]) / d1
    assert float(np.dot(cmd.heading_ne, u_p2o)) < 0.0
    assert 0.0 <= cmd.speed_limit_m_s < V_MAX / 2


def _two_palms() -> tuple[np.ndarray, GridSpec]:
    spec = GridSpec(-10.0, -10.0, 0.25, 80, 80)
    occ = np.zeros(spec.shape, dtype=bool)
    ii, jj = np.meshgrid(np.arange(80), np.arange(80), indexing="ij")
    n, e = spec.cell_to_world(ii, jj)
    occ |= np.hypot(n - 4.0, e - 1.0) < 1.0  # palm A, closest
    occ |= np.hypot(n - 4.0, e + 5.0) < 1.0  # palm B
    return occ, spec


def test_cells_mode_returns_two_cells_of_one_obstacle() -> None:
    occ, spec = _two_palms()
    obs = closest_obstacles(occ, spec, np.zeros(2), 10.0, ObstacleMode.CELLS)
    assert obs.count == 2
    assert np.all(np.hypot(obs.points_ne_m[:, 0] - 4.0, obs.points_ne_m[:, 1] - 1.0) < 1.0)
    assert obs.distances_m[0] <= obs.distances_m[1]


def test_distinct_mode_returns_one_point_per_obstacle() -> None:
    occ, spec = _two_palms()
    obs = closest_obstacles(occ, spec, np.zeros(2), 10.0, ObstacleMode.DISTINCT)
    assert obs.count == 2
    assert np.hypot(obs.points_ne_m[0, 0] - 4.0, obs.points_ne_m[0, 1] - 1.0) < 1.0
    assert np.hypot(obs.points_ne_m[1, 0] - 4.0, obs.points_ne_m[1, 1] + 5.0) < 1.0
    # The closest cell of palm B is the true closest one (brute force); distances are to
    # the cell's edge, half a cell less than to its centre.
    ii, jj = np.nonzero(occ)
    n, e = spec.cell_to_world(ii, jj)
    in_b = np.hypot(n - 4.0, e + 5.0) < 1.0
    expected = np.min(np.hypot(n[in_b], e[in_b])) - 0.5 * spec.resolution_m
    assert np.isclose(obs.distances_m[1], expected)


def test_obstacles_beyond_r_obs_are_ignored() -> None:
    occ, spec = _two_palms()
    obs = closest_obstacles(occ, spec, np.array([-9.0, 0.0]), 10.0)
    assert obs.count == 0
    assert obs.d1_m == np.inf


def test_braking_speed_stops_exactly_at_the_distance() -> None:
    from coaa_offboard.core.avoidance import braking_speed

    for d in (0.5, 2.0, 7.0):
        v = braking_speed(d, 2.5, 0.5)
        assert np.isclose(v * 0.5 + v * v / (2 * 2.5), d)
    assert braking_speed(-1.0, 2.5, 0.5) == 0.0


def test_limit_approach_caps_only_the_closing_part() -> None:
    from coaa_offboard.core.avoidance import braking_speed, limit_approach

    obs = _obs((3.0, 0.0))  # 3 m north
    v = limit_approach(np.array([5.0, 2.0]), np.zeros(2), obs, 1.0, 2.5, 0.5)
    assert np.isclose(v[0], braking_speed(2.0, 2.5, 0.5))
    assert v[1] == 2.0  # the tangential part is kept
    away = limit_approach(np.array([-5.0, 0.0]), np.zeros(2), obs, 1.0, 2.5, 0.5)
    assert np.array_equal(away, [-5.0, 0.0])  # moving away is never limited
    inside = limit_approach(np.array([1.0, 0.0]), np.zeros(2), _obs((0.8, 0.0)), 1.0, 2.5, 0.5)
    assert inside[0] <= 0.0 + 1e-12  # inside the margin: no closing at all


def test_limit_approach_overdrives_when_the_vehicle_is_faster_than_the_curve() -> None:
    from coaa_offboard.core.avoidance import braking_speed, limit_approach

    obs = _obs((5.0, 0.0))
    allowed = braking_speed(4.0, 2.5, 0.5)
    # The vehicle already follows the curve: the command is the curve.
    on = limit_approach(
        np.array([5.0, 0.0]), np.zeros(2), obs, 1.0, 2.5, 0.5,
        measured_ne_m_s=np.array([allowed, 0.0]), overdrive=1.0,
    )  # fmt: skip
    assert np.isclose(on[0], allowed)
    # 1 m/s above the curve: the command goes 1 m/s below it, the tangential part is kept.
    over = limit_approach(
        np.array([5.0, 1.5]), np.zeros(2), obs, 1.0, 2.5, 0.5,
        measured_ne_m_s=np.array([allowed + 1.0, 0.0]), overdrive=1.0,
    )  # fmt: skip
    assert np.isclose(over[0], allowed - 1.0)
    assert over[1] == 1.5
    # Far above it, the command reverses, but never faster than the vehicle approaches.
    far = limit_approach(
        np.array([5.0, 0.0]), np.zeros(2), _obs((1.2, 0.0)), 1.0, 2.5, 0.5,
        measured_ne_m_s=np.array([4.0, 0.0]), overdrive=3.0,
    )  # fmt: skip
    assert np.isclose(far[0], -4.0)


def test_ahead_distance_reads_obstacles_across_the_way_not_alongside() -> None:
    from coaa_offboard.core.avoidance import ahead_distance

    here = np.zeros(2)
    ahead = _obs((4.0, 0.0))
    assert np.isclose(ahead_distance(ahead, here, np.array([1.0, 0.0])), 4.0)
    # A wall alongside at 2.5 m: the point abeam does not count, one 2.5 m on counts 5 m.
    wall = _obs(*[(float(s), 2.5) for s in np.arange(-5.0, 10.5, 0.5)])
    assert np.isclose(ahead_distance(wall, here, np.array([1.0, 0.0])), 5.0)
    assert ahead_distance(ahead, here, np.array([-1.0, 0.0])) == float("inf")  # behind
    assert ahead_distance(ahead, here, np.zeros(2)) == float("inf")
    # The paper's D_1 would give V_max/2 at 2.5 m abeam; ahead it gives 4.4 m/s.
    assert sigmoid_speed(5.0, V_MAX, D_PROX, 1.0) > 4.4


def test_corridor_distance_reads_only_what_lies_in_the_way() -> None:
    from coaa_offboard.core.avoidance import corridor_distance

    here, north = np.zeros(2), np.array([1.0, 0.0])
    # A wall alongside at 2.5 m, however long, is never met by a 0.9 m disc.
    wall = _obs(*[(float(s), 2.5) for s in np.arange(-5.0, 10.5, 0.5)])
    assert corridor_distance(wall, here, north, 0.9) == float("inf")
    # Straight ahead: the disc touches it 0.9 m short of it; 0.5 m off the line, sooner
    # than the centre would pass it by sqrt(0.9^2 - 0.5^2).
    assert np.isclose(corridor_distance(_obs((6.0, 0.0)), here, north, 0.9), 5.1)
    off = corridor_distance(_obs((6.0, 0.5)), here, north, 0.9)
    assert np.isclose(off, 6.0 - np.sqrt(0.9**2 - 0.5**2))
    assert corridor_distance(_obs((-6.0, 0.0)), here, north, 0.9) == float("inf")  # behind
    assert corridor_distance(_obs((0.3, 0.0)), here, north, 0.9) == 0.0  # already touching
    assert corridor_distance(wall, here, np.zeros(2), 0.9) == float("inf")


def test_limit_approach_in_band_ignores_a_wall_the_vehicle_flies_past() -> None:
    """5 m/s north past a wall 2.5 m east: each wall cell taken as a wall square to the line
    to it caps the flight below 4.5 m/s and pushes it off the wall; with ``band_m`` only
    the cells the vehicle would meet braking straight count, and an obstacle in the way is
    still braked for."""
    from coaa_offboard.core.avoidance import braking_speed, limit_approach

    wall = _obs(*[(float(s), 2.5) for s in np.arange(-5.0, 10.5, 0.5)])
    v = np.array([5.0, 0.0])
    every = limit_approach(v, np.zeros(2), wall, 0.72, 2.5, 0.5)
    assert every[0] < 4.5 and every[1] < -0.3
    banded = limit_approach(v, np.zeros(2), wall, 0.72, 2.5, 0.5, measured_ne_m_s=v, band_m=0.9)
    assert np.array_equal(banded, v)
    ahead = _obs((4.0, 0.3))
    capped = limit_approach(v, np.zeros(2), ahead, 0.72, 2.5, 0.5, measured_ne_m_s=v, band_m=0.9)
    assert capped[0] < braking_speed(4.0 - 0.72, 2.5, 0.5) + 0.5
    # The vehicle still drifting east towards the wall at 2 m/s: the cells it would meet
    # along its own velocity count even though the command points away from them.
    drift = np.array([1.0, 2.0])
    near_wall = _obs(*[(float(s), 1.5) for s in np.arange(-5.0, 10.5, 0.5)])
    slowed = limit_approach(
        np.array([5.0, 1.0]), np.zeros(2), near_wall, 0.72, 2.5, 0.5,
        measured_ne_m_s=drift, band_m=0.9,
    )  # fmt: skip
    assert slowed[1] < 1.0


def test_limit_approach_in_band_brakes_for_what_a_turn_sweeps() -> None:
    """Flying north at 2.9 m/s, commanded east: a rack end 1.1 m north-east lies more than
    the band off both rays, but the vehicle turning from one to the other curves into it
    (factory, seed 2: 0.35 m from it, a collision). The wedge between the rays counts; an
    obstacle outside it, or behind the vehicle, does not."""
    from coaa_offboard.core.avoidance import limit_approach

    here, measured, command = np.zeros(2), np.array([2.9, 0.0]), np.array([0.0, 3.0])
    corner = _obs((1.2, 1.4))
    capped = limit_approach(
        command, here, corner, 0.72, 2.5, 0.5, measured_ne_m_s=measured, band_m=0.9
    )
    u = np.array([1.2, 1.4]) / np.hypot(1.2, 1.4)
    assert capped @ u < command @ u - 0.5  # the closing part towards the corner is cut
    for elsewhere in ((-1.2, 1.4), (1.2, -1.4), (-1.5, -1.5)):  # outside the wedge
        kept = limit_approach(
            command, here, _obs(elsewhere), 0.72, 2.5, 0.5, measured_ne_m_s=measured, band_m=0.9
        )
        assert np.array_equal(kept, command), elsewhere
    # Opposed rays (braking straight back) span no wedge, or a whole half plane would
    # count: an obstacle off to the side that the reversing command closes on is free.
    back = np.array([-3.0, 0.01])
    side = limit_approach(
        back, here, _obs((-1.0, 1.5)), 0.72, 2.5, 0.5, measured_ne_m_s=measured, band_m=0.9
    )
    assert np.array_equal(side, back)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    north=st.floats(-12.0, 12.0),
    east=st.floats(-12.0, 12.0),
    within=st.floats(0.5, 15.0),
    distinct=st.booleans(),
)
def test_observe_is_both_lookups_in_one_pass(
    seed: int, north: float, east: float, within: float, distinct: bool
) -> None:
    from coaa_offboard.core.avoidance import observe, occupied_within

    spec = GridSpec(-10.0, -10.0, 0.5, 40, 40)
    occupied = np.random.default_rng(seed).random(spec.shape) < 0.05
    here = np.array([north, east])
    mode = ObstacleMode.DISTINCT if distinct else ObstacleMode.CELLS
    closest, near = observe(occupied, spec, here, 10.0, within, mode)
    want_closest = closest_obstacles(occupied, spec, here, 10.0, mode)
    want_near = occupied_within(occupied, spec, here, within)
    for got, want in ((closest, want_closest), (near, want_near)):
        assert np.array_equal(got.points_ne_m, want.points_ne_m)
        assert np.array_equal(got.distances_m, want.distances_m)
