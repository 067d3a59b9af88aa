"""The offline simulation engine: whole flights with the PX4 vehicle model."""

from __future__ import annotations

import numpy as np

from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.core.params import PlannerParams
from coaa_offboard.sim.engine import Algorithm, AnchorShaper, SimConfig, run_mission
from coaa_offboard.sim.world import World
from coaa_offboard.sim.worlds import random_map


def test_anchor_never_leads_more_than_its_bound() -> None:
    shaper = AnchorShaper(1.0)
    pos = np.zeros(2)
    for _ in range(100):  # the vehicle does not move: the anchor must stop 1 m ahead
        anchor = shaper.update(pos, np.array([5.0, 0.0]), False, 0.05)
    assert np.allclose(anchor, [1.0, 0.0])
    held = shaper.update(np.array([0.3, 0.0]), np.zeros(2), True, 0.05)
    assert np.allclose(held, [0.3, 0.0])  # a hold anchors where the vehicle is
    assert np.allclose(shaper.update(np.array([0.5, 0.0]), np.zeros(2), True, 0.05), held)


def test_coaa_flies_the_blocks_map_without_collision() -> None:
    world = random_map("blocks", 1)
    result = run_mission(world, PlannerParams(), SimConfig(Algorithm.COAA, max_time_s=200.0))
    assert result.success, result.reason
    assert result.collisions == 0
    assert result.min_clearance_m > 0.4
    end = result.trajectory_ne_m[-1]
    assert np.hypot(end[0] - world.goal[0], end[1] - world.goal[1]) <= 1.0
    assert 0 < result.astar_calls < 20
    # Flight time can't beat a straight line at V_max.
    straight = np.hypot(world.goal[0] - world.start[0], world.goal[1] - world.start[1])
    assert result.flight_time_s > straight / 5.0
    assert result.cpu_s == result.tick_cpu_s + result.planning_cpu_s


def test_continuous_astar_replans_at_two_hertz() -> None:
    world = random_map("blocks", 1)
    result = run_mission(
        world, PlannerParams(), SimConfig(Algorithm.CONTINUOUS_ASTAR, max_time_s=200.0)
    )
    assert result.success, result.reason
    expected = result.flight_time_s * 2.0
    assert abs(result.astar_calls - expected) <= 2


def test_runs_are_deterministic() -> None:
    world = random_map("scattered", 2)
    a = run_mission(world, PlannerParams(), SimConfig(max_time_s=30.0))
    b = run_mission(world, PlannerParams(), SimConfig(max_time_s=30.0))
    assert np.array_equal(a.trajectory_ne_m, b.trajectory_ne_m)
    assert a.astar_expansions == b.astar_expansions


def test_link_latency_delays_the_vehicle_and_is_still_flown_safely() -> None:
    """100 ms of telemetry and 100 ms of command latency (twice a live MAVSDK link's): the
    vehicle starts later, and the blocks map is still flown without touching anything."""
    world = random_map("blocks", 1)
    cfg = SimConfig(Algorithm.COAA, max_time_s=200.0, record_every=1)
    prompt = run_mission(world, PlannerParams(), cfg)
    late = run_mission(
        world,
        PlannerParams(),
        SimConfig(
            Algorithm.COAA, max_time_s=200.0, record_every=1,
            state_delay_ticks=2, command_delay_ticks=2,
        ),
    )  # fmt: skip
    start = np.asarray(world.start)

    def first_move(traj: np.ndarray) -> int:
        return int(np.argmax(np.hypot(*(traj - start).T) > 0.01))

    # No command reaches the vehicle for two ticks: it sets off two ticks later.
    assert first_move(late.trajectory_ne_m) - first_move(prompt.trajectory_ne_m) >= 2
    assert late.success and late.collisions == 0, late.reason
    assert late.min_clearance_m > 0.4


def _gap_world(width_m: float, low_e_m: float) -> World:
    """A wall across the way with one gap ``width_m`` wide and a wide opening 16 m aside."""
    spec = GridSpec(0.0, 0.0, 0.1, 400, 400)
    ii, jj = np.meshgrid(np.arange(400), np.arange(400), indexing="ij")
    n, e = spec.cell_to_world(ii, jj)
    gap = (e > low_e_m) & (e < low_e_m + width_m)
    wall = (np.abs(n - 20.0) < 0.25) & ~gap & ~(e > 36.0)
    mid = low_e_m + 0.5 * width_m
    return World("gap", spec, wall, start=(5.0, mid), goal=(35.0, mid))


def test_a_gap_the_vehicle_cannot_pass_is_closed_and_flown_round() -> None:
    """A 1.8 m gap: A* sees it open, braking keeps the vehicle out of it (0.72 m from each
    side). Without closing it the vehicle circled in front of it until the timeout."""
    world = _gap_world(1.8, 19.25)
    result = run_mission(world, PlannerParams(), SimConfig(Algorithm.COAA, max_time_s=150.0))
    assert result.success, result.reason
    assert result.flight_time_s < 60.0
    assert result.min_clearance_m > 0.4


def test_a_path_corner_is_cut_when_the_line_past_it_is_clear() -> None:
    """Aiming at each A* corner until 1.5 m from it, the lagging vehicle overshoots it and
    braking stops it (5 m/s down to 2.4 m/s at corners of a MovingAI random map); cutting
    the corner once the next leg is in clear sight is faster (over 10 scenarios of that map:
    8 faster, 1 slower, 33 s saved in 493 s, filter K = 0.4 s; on these three 142.2 -> 136.6 s
    with K = 0.2 s) and touches nothing."""
    from coaa_offboard.bench.navigate_bench import fly_scenario, walled_world
    from coaa_offboard.core.movingai import load_scenarios, packaged_map_dir

    world = walled_world(packaged_map_dir() / "random-64-64-20.map", 5.0)
    scenarios = load_scenarios(packaged_map_dir() / "random-64-64-20-random-1.scen")
    total = {0.0: 0.0, 0.8: 0.0}
    for line in (3, 549, 746):
        s = next(x for x in scenarios if x.line == line)
        for lookahead in total:
            r = fly_scenario(
                world, s, 5.0, Algorithm.COAA, PlannerParams(corner_lookahead_s=lookahead)
            )
            assert r["success"] and r["min_clearance_m"] > 0.4, (line, lookahead, r)
            total[lookahead] += r["flight_time_s"]
    assert total[0.8] < 0.97 * total[0.0], total


def test_a_state_lead_keeps_a_slow_link_from_touching_obstacles() -> None:
    """100 ms of state age and 100 ms more before the setpoint arrives: steering from the
    stale position, the vehicle touched a factory rack (0.24 m clearance against its
    0.4 m radius); carried 0.1 s ahead on its velocity it does not. Flown with the smoother
    filter K = 0.4 s, whose lag adds to the link's; with the default 0.2 s neither flight of
    the compare sweep touches (docs/algorithm.md)."""
    from coaa_offboard.sim.worlds import factory_floor

    slow = SimConfig(Algorithm.COAA, max_time_s=150.0, state_delay_ticks=2, command_delay_ticks=2)
    world = factory_floor(1)
    stale = run_mission(world, PlannerParams(filter_tau_s=0.4), slow)
    assert stale.collisions > 0  # the defect the lead fixes
    led = run_mission(world, PlannerParams(filter_tau_s=0.4, state_lead_s=0.1), slow)
    assert led.success, led.reason
    assert led.min_clearance_m > 0.4


def test_cpu_is_split_into_the_map_updates_and_the_algorithm() -> None:
    result = run_mission(random_map("blocks", 1), PlannerParams(), SimConfig(max_time_s=100.0))
    m = result.metrics()
    assert 0.0 < result.mapping_cpu_s < result.tick_cpu_s
    assert result.algorithm_cpu_s == result.cpu_s - result.mapping_cpu_s
    assert m["algorithm_cpu_s"] == round(result.algorithm_cpu_s, 6)
    assert m["mapping_cpu_s"] == round(result.mapping_cpu_s, 6)
