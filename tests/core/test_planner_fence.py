"""The planner with a fence: A* goes round exclusions, the vector field brakes before fence
edges as before walls, a predicted or actual breach holds.

The vehicle is kinematic with a first-order lag (it follows the command with a 0.3 s time
constant), so the tests check the planner, not a vehicle model.
"""

from __future__ import annotations

import numpy as np

from coaa_offboard.core.fence import Fence, fence_from_shapes
from coaa_offboard.core.grid import OccupancyGrid
from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.core.params import PlannerParams, Trigger
from coaa_offboard.core.planner import (
    CoaaPlanner,
    ContinuousAStarPlanner,
    Planner,
    PlannerMode,
    VehicleState2D,
    Waypoint,
)

SPEC = GridSpec(-10.0, -20.0, 0.5, 100, 80)  # 50 m north x 40 m east
FIELD = [(-5.0, -15.0), (35.0, -15.0), (35.0, 15.0), (-5.0, 15.0)]
WALL = [(10.0, -20.0), (14.0, -20.0), (14.0, 6.0), (10.0, 6.0)]
"""An exclusion across the straight line from (0, 0) to (25, 0), open on the east side."""


def _fly(
    planner: Planner, start: tuple[float, float], seconds: float, v0: tuple[float, float] = (0, 0)
) -> tuple[np.ndarray, np.ndarray, list[tuple[bool, bool, tuple[str, ...]]]]:
    """Fly the lagging kinematic vehicle; return positions, speeds and (fence_hold,
    fence_breach, events) per tick."""
    dt = planner.params.dt_s
    pos = np.array(start, dtype=np.float64)
    vel = np.array(v0, dtype=np.float64)
    track, speeds, flags = [pos.copy()], [float(np.hypot(*vel))], []
    for k in range(int(seconds / dt)):
        out = planner.step(VehicleState2D(pos.copy(), vel.copy()), None, k * dt)
        if out.replan is not None:
            planner.accept_plan(out.replan.solve())
        flags.append((out.status.fence_hold, out.status.fence_breach, out.status.events))
        cmd = np.zeros(2) if out.hold_position else out.velocity_ne_m_s
        vel = vel + (cmd - vel) * min(1.0, dt / 0.3)
        pos = pos + vel * dt
        track.append(pos.copy())
        speeds.append(float(np.hypot(*vel)))
        if planner.done:
            break
    return np.asarray(track), np.asarray(speeds), flags


def test_astar_goes_round_an_exclusion_across_the_straight_line() -> None:
    fence = fence_from_shapes([FIELD], [WALL], margin_m=1.5)
    planner = CoaaPlanner(
        PlannerParams(trigger=Trigger.IMPROVED),
        OccupancyGrid(SPEC),
        [Waypoint(25.0, 0.0)],
        inflation_m=0.9,
        fence=fence,
    )
    track, _, flags = _fly(planner, (0.0, 0.0), 60.0)
    assert planner.done, "the goal beyond the exclusion was not reached"
    events = [e for f in flags for e in f[2]]
    assert "replan (leg blocked)" in events  # the straight leg crosses the fence layer
    sd = fence.signed_distances_m(track[:, 0], track[:, 1])
    print(f"round the exclusion: min distance to the fence {sd.min():.2f} m")
    assert sd.min() > 0.5 * fence.margin_m
    assert not any(f[0] for f in flags) and not any(f[1] for f in flags)
    # It went round the open (east) end of the wall.
    assert track[:, 1].max() > 6.0


def test_astar_never_plans_outside_the_fence() -> None:
    fence = fence_from_shapes([FIELD], [WALL], margin_m=1.5)
    planner = CoaaPlanner(
        PlannerParams(), OccupancyGrid(SPEC), [Waypoint(25.0, 0.0)], inflation_m=0.9, fence=fence
    )
    request = planner._make_request(np.zeros(2), 0.0, "test")
    plan = request.solve()
    blocked, _ = request.planning_grid()
    assert request.fence_outside is not None and not (request.fence_outside & ~blocked).any()
    path = plan.astar.path
    n, e = SPEC.cell_to_world(path[:, 0], path[:, 1])
    assert fence.signed_distances_m(n, e).min() >= 0.0
    # Without the fence the same request goes straight through the wall's cells.
    free = CoaaPlanner(PlannerParams(), OccupancyGrid(SPEC), [Waypoint(25.0, 0.0)])
    p2 = free._make_request(np.zeros(2), 0.0, "test").solve().astar.path
    n2, e2 = SPEC.cell_to_world(p2[:, 0], p2[:, 1])
    assert fence.signed_distances_m(n2, e2).min() < 0.0


def test_vector_field_brakes_before_a_fence_edge() -> None:
    """A target beyond the fence (no A*: the paper trigger and a long stuck window): the
    vehicle, at 5 m/s towards the edge, stops closing on it before the margin as before a
    wall (the vector field then slides it along the edge), with no fence hold needed."""
    fence = fence_from_shapes([[(-5.0, -15.0), (20.0, -15.0), (20.0, 15.0), (-5.0, 15.0)]])
    params = PlannerParams(trigger=Trigger.PAPER, stuck_window_s=100.0)
    planner = CoaaPlanner(params, OccupancyGrid(SPEC), [Waypoint(30.0, 0.0)], fence=fence)
    track, speeds, flags = _fly(planner, (0.0, 0.0), 20.0, v0=(5.0, 0.0))
    sd = fence.signed_distances_m(track[:, 0], track[:, 1])
    north_speed = np.diff(track[:, 0]) / planner.params.dt_s
    print(
        f"braking before the fence: max north {track[:, 0].max():.2f} m (edge at 20 m), "
        f"min distance {sd.min():.2f} m, final speed {speeds[-1]:.2f} m/s, "
        f"towards the edge {north_speed[-1]:.2f} m/s"
    )
    assert sd.min() > 0.5 * fence.margin_m
    assert track[:, 0].max() < 20.0 - fence.margin_m  # from 5 m/s, 20 m before the edge
    assert not any(f[0] for f in flags)
    # The same flight without the fence goes through the edge.
    free = CoaaPlanner(params, OccupancyGrid(SPEC), [Waypoint(30.0, 0.0)])
    free_track, _, _ = _fly(free, (0.0, 0.0), 20.0, v0=(5.0, 0.0))
    assert free_track[:, 0].max() > 20.0


def test_predicted_breach_holds() -> None:
    """Too fast for the distance left (8 m/s, 4 m from the edge): the braking envelope ends
    beyond the fence, so the planner holds and says why."""
    fence = fence_from_shapes([[(-5.0, -15.0), (20.0, -15.0), (20.0, 15.0), (-5.0, 15.0)]])
    params = PlannerParams(trigger=Trigger.PAPER, stuck_window_s=100.0, state_lead_s=0.0)
    planner = CoaaPlanner(params, OccupancyGrid(SPEC), [Waypoint(19.0, 0.0)], fence=fence)
    out = planner.step(VehicleState2D(np.array([16.0, 0.0]), np.array([8.0, 0.0])), None, 0.0)
    assert out.hold_position and out.status.fence_hold and not out.status.fence_breach
    assert "fence hold" in out.status.events
    assert out.status.fence_distance_m == 4.0
    assert np.array_equal(out.velocity_ne_m_s, np.zeros(2))
    # At rest in the same place nothing is predicted.
    out = planner.step(VehicleState2D(np.array([16.0, 0.0]), np.zeros(2)), None, 0.05)
    assert not out.status.fence_hold


def test_actual_breach_is_reported_and_holds() -> None:
    fence = fence_from_shapes([FIELD], [WALL])
    for cls in (CoaaPlanner, ContinuousAStarPlanner):
        planner = cls(PlannerParams(), OccupancyGrid(SPEC), [Waypoint(25.0, 0.0)], fence=fence)
        out = planner.step(VehicleState2D(np.array([12.0, 0.0]), np.zeros(2)), None, 0.0)
        assert out.status.fence_breach and out.status.fence_hold and out.hold_position
        assert out.status.fence_distance_m < 0.0
        assert any(e.startswith("fence breach") for e in out.status.events)
        out = planner.step(VehicleState2D(np.array([0.0, 0.0]), np.zeros(2)), None, 0.05)
        assert not out.status.fence_breach and out.status.fence_distance_m > 0.0


def test_fence_is_not_written_into_the_learned_map() -> None:
    grid = OccupancyGrid(SPEC)
    planner = CoaaPlanner(
        PlannerParams(), grid, [Waypoint(25.0, 0.0)], fence=fence_from_shapes([FIELD], [WALL])
    )
    _fly(planner, (0.0, 0.0), 2.0)
    assert not grid.occupied.any() and grid.version == 0
    assert planner._known_occupied().any()


def test_no_fence_and_an_empty_fence_change_nothing() -> None:
    for fence in (None, Fence()):
        planner = CoaaPlanner(PlannerParams(), OccupancyGrid(SPEC), [Waypoint(5.0, 0.0)])
        planner.set_fence(fence)
        out = planner.step(VehicleState2D(np.zeros(2), np.zeros(2)), None, 0.0)
        assert not out.status.fence_hold and out.status.fence_distance_m == float("inf")
        assert planner.mode is PlannerMode.AVOID and not out.hold_position


def test_a_waypoint_within_the_margin_is_still_reached() -> None:
    """The margin gives way round a waypoint inside it (1 m from the edge, margin 2 m)."""
    fence = fence_from_shapes([[(-5.0, -15.0), (20.0, -15.0), (20.0, 15.0), (-5.0, 15.0)]])
    planner = CoaaPlanner(PlannerParams(), OccupancyGrid(SPEC), [Waypoint(19.0, 0.0)], fence=fence)
    track, _, flags = _fly(planner, (0.0, 0.0), 30.0)
    assert planner.done
    assert fence.signed_distances_m(track[:, 0], track[:, 1]).min() >= 0.0
    assert not any(f[1] for f in flags)
