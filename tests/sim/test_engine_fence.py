"""Offline flights with a fence: the PX4 vehicle model, one tick of link latency each way,
the planner enforcing the fence, the truth checked against it every tick."""

from __future__ import annotations

from coaa_offboard.core.fence import fence_from_shapes
from coaa_offboard.core.params import PlannerParams, Trigger
from coaa_offboard.core.planner import Waypoint
from coaa_offboard.sim.engine import SimConfig, run_mission
from coaa_offboard.sim.worlds import build_world


def _box(n0: float, n1: float, e0: float, e1: float) -> list[tuple[float, float]]:
    return [(n0, e0), (n1, e0), (n1, e1), (n0, e1)]


def test_maze_with_an_exclusion_on_the_straight_route_is_flown_without_a_breach() -> None:
    world = build_world({"type": "random", "kind": "maze", "seed": 1})
    size = world.spec.n_rows * world.spec.resolution_m
    # The maze's outline and a 6 m disc on the diagonal from start (3, 3) to goal (57, 57).
    fence = fence_from_shapes(
        [_box(0.5, size - 0.5, 0.5, size - 0.5)], exclusion_circles=[((30.0, 30.0), 6.0)]
    )
    cfg = SimConfig(fence=fence, state_delay_ticks=1, command_delay_ticks=1, max_time_s=300.0)
    r = run_mission(world, PlannerParams(trigger=Trigger.IMPROVED), cfg)
    print(
        f"maze + fence: success {r.success}, {r.flight_time_s:.1f} s, breaches {r.fence_breaches}, "
        f"min fence distance {r.min_fence_distance_m:.2f} m, holds {r.fence_holds}, "
        f"collisions {r.collisions}"
    )
    assert r.success, r.reason
    assert r.fence_breaches == 0 and r.collisions == 0
    assert r.min_fence_distance_m > 0.0
    m = r.metrics()
    assert m["fence_breaches"] == 0 and m["min_fence_distance_m"] == round(
        r.min_fence_distance_m, 3
    )


def test_a_target_beyond_the_fence_stops_the_vehicle_before_it() -> None:
    """The estate with a fence line at north 40 m and a target at north 60 m: the vehicle
    flies at it with the vector field (A* off: the paper trigger, a long stuck window) and
    stops before the fence as before a wall."""
    world = build_world({"type": "palm_estate", "seed": 3})
    east = world.spec.n_cols * world.spec.resolution_m
    fence = fence_from_shapes([_box(1.0, 40.0, 1.0, east - 1.0)])
    params = PlannerParams(trigger=Trigger.PAPER, stuck_window_s=50.0)
    cfg = SimConfig(state_delay_ticks=1, command_delay_ticks=1, max_time_s=30.0)
    r = run_mission(world, params, cfg, waypoints=[Waypoint(60.0, 10.0)], fence=fence)
    north = float(r.trajectory_ne_m[:, 0].max())
    print(
        f"target beyond the fence: northmost {north:.2f} m (fence at 40 m), breaches "
        f"{r.fence_breaches}, min fence distance {r.min_fence_distance_m:.2f} m, "
        f"holds {r.fence_holds}, path {r.path_length_m:.1f} m"
    )
    assert not r.success and r.fence_breaches == 0 and r.collisions == 0
    assert r.path_length_m > 30.0  # it did fly towards the fence
    assert north < 40.0 - fence.margin_m
    assert r.min_fence_distance_m > 0.0


def test_estate_with_an_exclusion_across_the_route_is_flown_without_a_breach() -> None:
    """The estate (seed 3) in its outline, with a block across the line from the start to the
    first stop and a disc on the last leg (unfenced, the flight spends 57 samples in them)."""
    world = build_world({"type": "palm_estate", "seed": 3})
    north = world.spec.n_rows * world.spec.resolution_m
    east = world.spec.n_cols * world.spec.resolution_m
    fence = fence_from_shapes(
        [_box(1.0, north - 1.0, 1.0, east - 1.0)],
        [_box(-5.0, 30.0, 30.0, 42.0)],
        exclusion_circles=[((80.6, 61.5), 6.0)],
    )
    (n0, e0), (n1, e1) = world.start, world.waypoints[0]
    line = [(n0 + t * (n1 - n0), e0 + t * (e1 - e0)) for t in (k / 50 for k in range(51))]
    assert not all(fence.contains(n, e) for n, e in line)  # the straight route is cut
    cfg = SimConfig(fence=fence, state_delay_ticks=1, command_delay_ticks=1, max_time_s=300.0)
    r = run_mission(world, PlannerParams(), cfg)
    print(
        f"estate + fence: success {r.success}, {r.flight_time_s:.1f} s, breaches "
        f"{r.fence_breaches}, min fence distance {r.min_fence_distance_m:.2f} m, holds "
        f"{r.fence_holds}, collisions {r.collisions}"
    )
    assert r.success, r.reason
    assert r.fence_breaches == 0 and r.collisions == 0
    assert r.min_fence_distance_m > 0.0
