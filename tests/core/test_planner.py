"""The COAA* planner (Figure 1) and the continuous-A* baseline, on small synthetic worlds.

The vehicle here is kinematic (it flies the command exactly) so that the tests check the
planner alone; the simulator's tests fly the PX4 vehicle model.
"""

from __future__ import annotations

import numpy as np
import pytest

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
from coaa_offboard.sim.rangefinder import RangefinderParams, simulate_scan
from coaa_offboard.sim.world import World

SPEC = GridSpec(-10.0, -20.0, 0.25, 200, 160)  # 50 m north x 40 m east


def _world(blocked: np.ndarray, goal: tuple[float, float]) -> World:
    return World("test", SPEC, blocked, start=(0.0, 0.0), goal=goal)


def _u_trap() -> np.ndarray:
    """A U open towards the start (south), across the straight line to the goal."""
    ii, jj = np.meshgrid(np.arange(SPEC.n_rows), np.arange(SPEC.n_cols), indexing="ij")
    n, e = SPEC.cell_to_world(ii, jj)
    back = (np.abs(n - 15.0) < 0.5) & (np.abs(e) < 8.0)
    sides = (np.abs(np.abs(e) - 8.0) < 0.5) & (n > 7.0) & (n < 15.5)
    return back | sides


def _fly(planner: Planner, world: World, max_s: float = 120.0) -> tuple[np.ndarray, float]:
    """Kinematic flight; returns the trajectory and the closest approach to an obstacle."""
    sensor = RangefinderParams()
    pos = np.array(world.start, dtype=np.float64)
    vel = np.zeros(2)
    dt = planner.params.dt_s
    traj = [pos.copy()]
    t = 0.0
    min_clear = np.inf
    while t < max_s and not planner.done:
        scan = simulate_scan(world, pos[0], pos[1], 0.0, sensor, t)
        out = planner.step(VehicleState2D(pos.copy(), vel.copy()), scan, t)
        vel = np.zeros(2) if out.hold_position else out.velocity_ne_m_s
        pos = pos + vel * dt
        t += dt
        traj.append(pos.copy())
        min_clear = min(min_clear, float(world.clearance_m(pos[0], pos[1])))
    return np.array(traj), min_clear


def _grid() -> OccupancyGrid:
    return OccupancyGrid(GridSpec(-15.0, -25.0, 0.5, 120, 100))


def test_open_field_goes_straight_without_astar() -> None:
    world = _world(np.zeros(SPEC.shape, dtype=bool), (30.0, 5.0))
    planner = CoaaPlanner(PlannerParams(), _grid(), [Waypoint(30.0, 5.0)])
    traj, _ = _fly(planner, world)
    assert planner.done
    assert planner.counters.astar_calls == 0
    # Straight line: every point within 0.2 m of the segment start-goal.
    d = np.array([30.0, 5.0]) / np.hypot(30.0, 5.0)
    off = np.abs(traj[:, 0] * d[1] - traj[:, 1] * d[0])
    assert float(np.max(off)) < 0.2
    assert np.hypot(*(traj[-1] - [30.0, 5.0])) <= 1.0


@pytest.mark.parametrize("trigger", [Trigger.PAPER, Trigger.IMPROVED])
def test_u_trap_gets_stuck_then_astar_escapes(trigger: Trigger) -> None:
    # The paper's trigger is flown with the smoother filter K = 0.4 s: with the default 0.2 s
    # the vehicle swings in the trap fast enough that the mean speed never falls below the
    # threshold and A* never runs (the limit cycle the improved trigger is for).
    world = _world(_u_trap(), (30.0, 0.0))
    tau = 0.4 if trigger is Trigger.PAPER else PlannerParams().filter_tau_s
    params = PlannerParams(trigger=trigger, filter_tau_s=tau)
    planner = CoaaPlanner(params, _grid(), [Waypoint(30.0, 0.0)])
    traj, min_clear = _fly(planner, world, max_s=150.0)
    assert planner.done, planner.counters.events
    assert planner.counters.astar_calls >= 1
    assert min_clear > 0.5
    assert np.hypot(*(traj[-1] - [30.0, 0.0])) <= 1.0


def test_waypoints_in_order_with_hold() -> None:
    world = _world(np.zeros(SPEC.shape, dtype=bool), (0.0, 0.0))
    mission = [Waypoint(10.0, 0.0, hold_s=1.0), Waypoint(10.0, 10.0), Waypoint(0.0, 0.0)]
    planner = CoaaPlanner(PlannerParams(), _grid(), mission)
    sensor = RangefinderParams()
    pos, t, held, reached = np.zeros(2), 0.0, 0, []
    while t < 60.0 and not planner.done:
        out = planner.step(
            VehicleState2D(pos.copy(), np.zeros(2)),
            simulate_scan(world, pos[0], pos[1], 0.0, sensor, t),
            t,
        )
        reached += [e for e in out.status.events if "reached" in e]
        if out.status.mode is PlannerMode.HOLD:
            held += 1
            assert out.hold_position
        else:
            pos = pos + out.velocity_ne_m_s * planner.params.dt_s
        t += planner.params.dt_s
    assert planner.done
    assert reached == ["waypoint 0 reached", "waypoint 1 reached", "waypoint 2 reached"]
    assert held == pytest.approx(20, abs=1)  # 1 s at 20 Hz


def test_enclosed_goal_gives_no_path_and_holds() -> None:
    grid = _grid()
    ring = np.zeros(grid.spec.shape, dtype=bool)
    gi, gj = grid.spec.world_to_cell(20.0, 0.0)
    ring[gi - 3 : gi + 4, gj - 3 : gj + 4] = True
    ring[gi - 2 : gi + 3, gj - 2 : gj + 3] = False
    grid.mark_occupied(ring)
    planner = CoaaPlanner(PlannerParams(), grid, [Waypoint(20.0, 0.0)])
    request = planner._make_request(np.zeros(2), 0.0, "test")
    planner.accept_plan(request.solve())
    assert planner.mode is PlannerMode.NO_PATH
    out = planner.step(VehicleState2D(np.zeros(2), np.zeros(2)), None, 0.05)
    assert out.hold_position
    assert np.array_equal(out.velocity_ne_m_s, [0.0, 0.0])


def test_deferred_replan_is_returned_not_solved() -> None:
    world = _world(_u_trap(), (30.0, 0.0))
    planner = CoaaPlanner(PlannerParams(), _grid(), [Waypoint(30.0, 0.0)], inline_replan=False)
    sensor = RangefinderParams()
    pos, t = np.zeros(2), 0.0
    request = None
    while t < 60.0 and request is None:
        out = planner.step(
            VehicleState2D(pos.copy(), np.zeros(2)),  # never moves: stuck after t_f
            simulate_scan(world, pos[0], pos[1], 0.0, sensor, t),
            t,
        )
        request = out.replan
        t += planner.params.dt_s
    assert request is not None
    assert request.reason == "stuck"
    assert t <= planner.params.stuck_window_s + 2 * planner.params.dt_s
    assert planner.counters.astar_calls == 0
    planner.accept_plan(request.solve())
    assert planner.counters.astar_calls == 1
    assert planner.mode is PlannerMode.FOLLOW_PATH


def test_continuous_astar_replans_at_its_rate_and_arrives() -> None:
    world = _world(_u_trap(), (30.0, 0.0))
    planner = ContinuousAStarPlanner(PlannerParams(), _grid(), [Waypoint(30.0, 0.0)])
    _, min_clear = _fly(planner, world, max_s=150.0)
    assert planner.done
    assert min_clear > 0.5
    flight_s = planner.counters.astar_calls / planner.params.continuous_rate_hz
    assert 5.0 < flight_s < 150.0


def test_step_is_deterministic() -> None:
    world = _world(_u_trap(), (30.0, 0.0))
    runs = []
    for _ in range(2):
        planner = CoaaPlanner(PlannerParams(), _grid(), [Waypoint(30.0, 0.0)])
        traj, _ = _fly(planner, world, max_s=40.0)
        runs.append(traj)
    assert np.array_equal(runs[0], runs[1])


def _time_to_first_waypoint(pass_speed_m_s: float) -> float:
    """The PX4 vehicle model passing 1.6 m beside a waypoint at 2.8 m/s (as measured in the
    estate, seed 1), flown with anchored setpoints as coaa-fly sends them."""
    from coaa_offboard.core.setpoints import AnchorShaper
    from coaa_offboard.sim.vehicle import Setpoint, VehicleModel

    planner = CoaaPlanner(
        PlannerParams(pass_speed_m_s=pass_speed_m_s),
        _grid(),
        [Waypoint(0.0, 0.0), Waypoint(0.0, 15.0)],
    )
    model = VehicleModel(
        initial_position_ned_m=(1.6, 0.0, -5.0),
        initial_velocity_ned_m_s=(0.0, 2.8, 0.0),
        armed=True,
    )
    shaper, t, state = AnchorShaper(1.0), 0.0, model.state
    while t < 20.0 and planner.mission_index == 0:
        pos = state.position_ned_m[:2].copy()
        out = planner.step(VehicleState2D(pos, state.velocity_ned_m_s[:2].copy()), None, t)
        anchor = shaper.update(pos, out.velocity_ne_m_s, out.hold_position, 0.05)
        v = out.velocity_ne_m_s
        ff = (float(v[0]), float(v[1]), 0.0)
        state = model.step(
            Setpoint.position(anchor[0], anchor[1], -5.0, feedforward_ned_m_s=ff), 0.05
        )
        t += 0.05
    return t


def test_pass_through_waypoint_is_reached_not_orbited() -> None:
    """Without the pass-speed cap the lagging vehicle orbits the waypoint outside its 1 m
    acceptance radius for as long as it is let; with it, it arrives in a few seconds."""
    assert _time_to_first_waypoint(2.0) < 5.0
    assert _time_to_first_waypoint(100.0) >= 20.0  # the defect the cap fixes


def test_speed_limits_ahead_and_corridor_are_faster_than_the_papers_in_a_corridor() -> None:
    """A straight corridor 5 m wide: Eq. 10 on D_1 caps the speed near V_max/2 all along;
    on the distance ahead the vehicle flies it near V_max, and no closer to the walls."""
    from coaa_offboard.core.params import SpeedLimit

    ii, jj = np.meshgrid(np.arange(SPEC.n_rows), np.arange(SPEC.n_cols), indexing="ij")
    n, e = SPEC.cell_to_world(ii, jj)
    walls = (np.abs(np.abs(e) - 2.75) < 0.25) & (n > -5.0) & (n < 40.0)
    world = _world(walls, (35.0, 0.0))
    times = {}
    for mode in (SpeedLimit.CLOSEST, SpeedLimit.AHEAD, SpeedLimit.CORRIDOR):
        planner = CoaaPlanner(PlannerParams(speed_limit=mode), _grid(), [Waypoint(35.0, 0.0)])
        traj, min_clear = _fly(planner, world)
        assert planner.done
        assert min_clear > 2.0
        times[mode] = traj.shape[0] * planner.params.dt_s
    assert times[SpeedLimit.AHEAD] < 0.7 * times[SpeedLimit.CLOSEST]
    # The walls alongside slow the ``AHEAD`` reading (2 x 2.5 m: 4.4 m/s), not the corridor's.
    assert times[SpeedLimit.CORRIDOR] < 0.95 * times[SpeedLimit.AHEAD]
