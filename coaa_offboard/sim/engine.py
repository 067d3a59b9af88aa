"""Offline simulation engine: the COAA* core flown against the vehicle model and a
simulated rangefinder in a ground-truth world, faster than real time, deterministic by seed.

One tick of the control loop (``rate_hz``, 20 Hz default):

1. the sensor produces a scan when it is due (``RangefinderParams.rate_hz``),
2. the planner steps (map update, vector field, filter) and, when it asks for one, its A*
   replan is solved (distance transform, A*, split-and-merge): ``cpu_s`` counts these two
   alone, split into ``tick_cpu_s`` and ``planning_cpu_s``; ``mapping_cpu_s`` is the part
   of the ticks spent integrating scans into the map (every planner pays it alike) and
   ``algorithm_cpu_s`` the rest,
3. the command goes to the vehicle model as PX4 would receive it, and the model advances
   one control period,
4. the truth is checked: clearance to the nearest obstacle, collisions, and, with a fence
   (``SimConfig.fence``, enforced by the planner), the distance to the fence and the ticks
   the vehicle spent outside it (``fence_breaches``).

The vehicle flies at constant altitude; the planner is horizontal, as in the paper.
"""

from __future__ import annotations

import enum
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from coaa_offboard.core.fence import Fence
from coaa_offboard.core.grid import OccupancyGrid
from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.core.params import PlannerParams
from coaa_offboard.core.planner import (
    CoaaPlanner,
    ContinuousAStarPlanner,
    Planner,
    PlannerMode,
    VehicleState2D,
    Waypoint,
    inflation_for,
)
from coaa_offboard.core.setpoints import AnchorShaper
from coaa_offboard.sim.rangefinder import RangefinderParams, simulate_scan
from coaa_offboard.sim.vehicle import Setpoint, VehicleModel, VehicleParams, VehicleState
from coaa_offboard.sim.world import World


class Algorithm(enum.Enum):
    COAA = "coaa"
    CONTINUOUS_ASTAR = "continuous-astar"


@dataclass(frozen=True)
class SimConfig:
    """Simulation settings.

    Parameters
    ----------
    algorithm
        COAA* or the continuous-A* baseline.
    max_time_s
        Give up after this much simulated time [s].
    altitude_m
        Flight altitude above the take-off point [m].
    map_resolution_m
        Resolution of the planner's learned map M_L [m].
    map_margin_m
        Extra map around the world's box [m].
    vehicle
        Vehicle model parameters (its ``radius_m`` is the collision radius).
    sensor
        Rangefinder model.
    seed
        Seed of the sensor noise.
    prior_map
        Optional ``map_server`` YAML of a map learned by an earlier flight.
    record_every
        Keep every k-th tick of the trajectory.
    anchor_max_m
        Largest lead of the position setpoint over the vehicle
        (:class:`coaa_offboard.core.setpoints.AnchorShaper`, as ``coaa-fly`` sends) [m].
    state_delay_ticks, command_delay_ticks
        Latency of the live link, in control periods: the planner sees the vehicle's state
        (and scans are taken) this many ticks late, and a setpoint reaches the vehicle this
        many ticks after it was computed (``coaa-fly`` on MAVSDK: telemetry and the send
        path each add up to about one period). 0 for none.
    fence
        A fence in the frame of the waypoints (the world's), enforced by the planner and
        checked against the truth; None for none.
    """

    algorithm: Algorithm = Algorithm.COAA
    max_time_s: float = 600.0
    altitude_m: float = 5.0
    map_resolution_m: float = 0.5
    map_margin_m: float = 10.0
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    sensor: RangefinderParams = field(default_factory=RangefinderParams)
    seed: int = 0
    prior_map: Path | None = None
    record_every: int = 2
    anchor_max_m: float = 1.0
    state_delay_ticks: int = 0
    command_delay_ticks: int = 0
    fence: Fence | None = None


@dataclass
class RunResult:
    """Metrics of one simulated flight (units in the names)."""

    world: str
    algorithm: str
    success: bool
    reason: str
    flight_time_s: float
    path_length_m: float
    cpu_s: float
    tick_cpu_s: float
    planning_cpu_s: float
    mapping_cpu_s: float
    astar_calls: int
    astar_expansions: int
    stuck_events: int
    collisions: int
    min_clearance_m: float
    waypoints_reached: int
    waypoints_total: int
    ticks: int
    trajectory_ne_m: NDArray[np.float64]
    replan_points_ne_m: NDArray[np.float64]
    grid: OccupancyGrid
    fence_breaches: int = 0
    """Ticks whose true position was outside the fence (0 without a fence)."""
    min_fence_distance_m: float = float("inf")
    """Smallest signed distance of the true position to the fence, negative outside; inf
    without a fence [m]."""
    fence_holds: int = 0
    """Ticks the planner held for the fence (predicted or actual breach)."""

    @property
    def algorithm_cpu_s(self) -> float:
        """CPU time of the planning algorithm alone: ``cpu_s`` without the map updates,
        which every planner pays alike [s]."""
        return self.cpu_s - self.mapping_cpu_s

    def metrics(self) -> dict[str, float | int | bool | str]:
        """The scalar metrics, for JSON."""
        return {
            "success": self.success,
            "reason": self.reason,
            "flight_time_s": round(self.flight_time_s, 3),
            "path_length_m": round(self.path_length_m, 3),
            "cpu_s": round(self.cpu_s, 6),
            "tick_cpu_s": round(self.tick_cpu_s, 6),
            "planning_cpu_s": round(self.planning_cpu_s, 6),
            "mapping_cpu_s": round(self.mapping_cpu_s, 6),
            "algorithm_cpu_s": round(self.algorithm_cpu_s, 6),
            "astar_calls": self.astar_calls,
            "astar_expansions": self.astar_expansions,
            "stuck_events": self.stuck_events,
            "collisions": self.collisions,
            "min_clearance_m": round(self.min_clearance_m, 3),
            "waypoints_reached": self.waypoints_reached,
            "waypoints_total": self.waypoints_total,
            "fence_breaches": self.fence_breaches,
            "min_fence_distance_m": round(self.min_fence_distance_m, 3),
            "fence_holds": self.fence_holds,
        }


def map_spec_for(world: World, resolution_m: float, margin_m: float) -> GridSpec:
    """The learned map's geometry: the world's box plus a margin."""
    s = world.spec
    return GridSpec.covering(
        s.origin_n_m - margin_m,
        s.origin_n_m + s.n_rows * s.resolution_m + margin_m,
        s.origin_e_m - margin_m,
        s.origin_e_m + s.n_cols * s.resolution_m + margin_m,
        resolution_m,
    )


def make_planner(
    params: PlannerParams,
    grid: OccupancyGrid,
    waypoints: Sequence[Waypoint],
    algorithm: Algorithm,
    vehicle_radius_m: float,
    fence: Fence | None = None,
) -> Planner:
    """The planner of an algorithm, with A* inflation from the vehicle radius."""
    inflation = inflation_for(vehicle_radius_m, grid.spec.resolution_m)
    cls = CoaaPlanner if algorithm is Algorithm.COAA else ContinuousAStarPlanner
    return cls(params, grid, waypoints, inflation_m=inflation, inline_replan=False, fence=fence)


def run_mission(
    world: World,
    params: PlannerParams,
    config: SimConfig | None = None,
    waypoints: Sequence[Waypoint] | None = None,
    start_ne_m: tuple[float, float] | None = None,
    fence: Fence | None = None,
) -> RunResult:
    """Fly one mission in ``world``; the planner starts knowing nothing (or the prior map).

    Parameters
    ----------
    world
        Ground truth.
    params
        Planner parameters.
    config
        Simulation settings.
    waypoints
        Mission; defaults to the world's suggested waypoints and goal.
    start_ne_m
        Take-off position; defaults to the world's start.
    fence
        A fence in the world's frame, enforced by the planner; default ``config.fence``.
    """
    cfg = config or SimConfig()
    if waypoints is None:
        waypoints = [Waypoint(n, e) for n, e in (*world.waypoints, world.goal)]
    start = start_ne_m if start_ne_m is not None else world.start
    grid = OccupancyGrid(map_spec_for(world, cfg.map_resolution_m, cfg.map_margin_m))
    if cfg.prior_map is not None:
        grid.load_prior(cfg.prior_map)
    fence = fence if fence is not None else cfg.fence
    planner = make_planner(params, grid, waypoints, cfg.algorithm, cfg.vehicle.radius_m, fence)
    fence_breaches = 0
    fence_holds = 0
    min_fence = float("inf")

    dt = params.dt_s
    alt = cfg.altitude_m
    model = VehicleModel(cfg.vehicle, initial_position_ned_m=(start[0], start[1], -alt), armed=True)
    rng = np.random.default_rng(cfg.seed)
    sensor_period = 1.0 / cfg.sensor.rate_hz
    next_scan_s = 0.0
    radius = cfg.vehicle.radius_m

    traj: list[tuple[float, float]] = [start]
    replans: list[tuple[float, float]] = []
    tick_cpu_s = 0.0
    planning_cpu_s = 0.0
    collisions = 0
    in_collision = False
    min_clearance = float("inf")
    path_length = 0.0
    t = 0.0
    ticks = 0
    reason = "timeout"
    state = model.state
    last_calls = 0
    shaper = AnchorShaper(cfg.anchor_max_m)
    seen: deque[VehicleState] = deque(maxlen=cfg.state_delay_ticks + 1)
    sent: deque[Setpoint] = deque()
    while t < cfg.max_time_s:
        seen.append(state)
        state = seen[0]  # what the planner sees (the truth is checked on model.state)
        pos = state.position_ned_m[:2].copy()
        scan = None
        if t + 1e-9 >= next_scan_s:
            scan = simulate_scan(world, pos[0], pos[1], state.yaw_rad, cfg.sensor, t, rng)
            next_scan_s += sensor_period
        vs = VehicleState2D(pos, state.velocity_ned_m_s[:2].copy(), state.yaw_rad)
        c0 = time.process_time()
        out = planner.step(vs, scan, t)
        c1 = time.process_time()
        tick_cpu_s += c1 - c0
        if out.replan is not None:
            # Solved at once (the live app solves it in an executor meanwhile).
            planner.accept_plan(out.replan.solve())
            planning_cpu_s += time.process_time() - c1
        if out.status.astar_calls != last_calls:
            replans.append((float(pos[0]), float(pos[1])))
            last_calls = out.status.astar_calls
        if planner.mode is PlannerMode.DONE:
            reason = "mission complete"
            break
        anchor = shaper.update(pos, out.velocity_ne_m_s, out.hold_position, dt)
        v = out.velocity_ne_m_s if not out.hold_position else np.zeros(2)
        sp = Setpoint.position(
            float(anchor[0]),
            float(anchor[1]),
            -alt,
            feedforward_ned_m_s=(float(v[0]), float(v[1]), 0.0),
        )
        sent.append(sp)
        if len(sent) > cfg.command_delay_ticks:
            sp = sent.popleft()
        else:  # nothing has arrived yet: the vehicle hovers where it took off
            sp = Setpoint.position(float(start[0]), float(start[1]), -alt)
        state = model.step(sp, dt)
        t += dt
        ticks += 1
        new_pos = state.position_ned_m[:2]
        path_length += float(np.hypot(*(new_pos - pos)))
        clearance = float(world.clearance_m(float(new_pos[0]), float(new_pos[1])))
        min_clearance = min(min_clearance, clearance)
        colliding = clearance < radius
        if colliding and not in_collision:
            collisions += 1
        in_collision = colliding
        if fence is not None:
            sd = fence.signed_distance_m(float(new_pos[0]), float(new_pos[1]))
            min_fence = min(min_fence, sd)
            fence_breaches += int(sd < 0.0)
            fence_holds += int(out.status.fence_hold)
        if ticks % cfg.record_every == 0:
            traj.append((float(new_pos[0]), float(new_pos[1])))
    traj.append((float(state.position_ned_m[0]), float(state.position_ned_m[1])))
    c = planner.counters
    reached = planner.mission_index + (1 if planner.done else 0)
    return RunResult(
        world=world.name,
        algorithm=cfg.algorithm.value,
        success=planner.done and collisions == 0,
        reason=reason if collisions == 0 else f"{reason}, {collisions} collision(s)",
        flight_time_s=t,
        path_length_m=path_length,
        cpu_s=tick_cpu_s + planning_cpu_s,
        tick_cpu_s=tick_cpu_s,
        planning_cpu_s=planning_cpu_s,
        mapping_cpu_s=c.mapping_cpu_s,
        astar_calls=c.astar_calls,
        astar_expansions=c.astar_expansions,
        stuck_events=c.stuck_events,
        collisions=collisions,
        min_clearance_m=min_clearance,
        waypoints_reached=reached,
        waypoints_total=len(waypoints),
        ticks=ticks,
        trajectory_ne_m=np.asarray(traj),
        replan_points_ne_m=np.asarray(replans).reshape(-1, 2),
        grid=grid,
        fence_breaches=fence_breaches,
        min_fence_distance_m=min_fence,
        fence_holds=fence_holds,
    )
