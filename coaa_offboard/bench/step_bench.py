"""``coaa-bench step``: control-tick latency and replan latency.

Tick: one ``CoaaPlanner.step`` with a 360-beam scan integrated every tick (the worst case;
the sensor runs at half the loop rate), the two closest obstacles, the vector field and the
filter, no replan, on a palm-oil estate at R_OBS 10 m, timed with ``perf_counter_ns`` along
a flight through it. Replan: ``ReplanRequest.solve`` (distance transform, inflation, danger
cost, A*, split-and-merge) on the 512 x 512 benchmark grid of ``core.astar``.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from coaa_offboard.core.astar import astar, benchmark_grid
from coaa_offboard.core.grid import OccupancyGrid
from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.core.params import PlannerParams
from coaa_offboard.core.planner import CoaaPlanner, ReplanRequest, VehicleState2D, Waypoint
from coaa_offboard.sim.engine import map_spec_for
from coaa_offboard.sim.rangefinder import RangefinderParams, simulate_scan
from coaa_offboard.sim.worlds import palm_estate


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--ticks", type=int, default=2000, help="ticks to time")
    parser.add_argument("--replans", type=int, default=30, help="replans to time")
    parser.add_argument("--seed", type=int, default=0)


def _tick_latencies(ticks: int, seed: int) -> np.ndarray:
    world = palm_estate(seed)
    params = PlannerParams()
    grid = OccupancyGrid(map_spec_for(world, 0.5, 10.0))
    goal = world.goal
    planner = CoaaPlanner(params, grid, [Waypoint(*goal)], inline_replan=False)
    sensor = RangefinderParams()
    pos = np.array(world.start, dtype=np.float64)
    vel = np.zeros(2)
    out_ns = np.zeros(ticks, dtype=np.int64)
    t = 0.0
    for k in range(ticks):
        scan = simulate_scan(world, pos[0], pos[1], 0.0, sensor, t)
        t0 = time.perf_counter_ns()
        out = planner.step(VehicleState2D(pos.copy(), vel.copy()), scan, t)
        out_ns[k] = time.perf_counter_ns() - t0
        if out.replan is not None:
            planner.accept_plan(out.replan.solve())
        vel = np.zeros(2) if out.hold_position else out.velocity_ne_m_s
        pos = pos + vel * params.dt_s
        t += params.dt_s
        if planner.done:  # fly the route again from the start
            planner = CoaaPlanner(params, grid, [Waypoint(*goal)], inline_replan=False)
            pos = np.array(world.start, dtype=np.float64)
    return out_ns / 1e3


def _replan_latencies(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, int]:
    blocked, start, goal = benchmark_grid(512, seed)
    spec = GridSpec(0.0, 0.0, 0.5, 512, 512)
    params = PlannerParams()
    request = ReplanRequest(
        occupied=blocked,
        spec=spec,
        start_cell=start,
        goal_cell=goal,
        goal_ne_m=np.array(spec.cell_to_world(*goal), dtype=np.float64),
        inflation_m=0.0,
        danger_weight=params.danger_weight,
        danger_radius_m=params.danger_radius_m,
        sam_tolerance_m=params.sam_tolerance_m,
        requested_at_s=0.0,
        reason="benchmark",
        leg=0,
    )
    request.solve()  # warm-up: JIT cache load
    full, bare = [], []
    expansions = 0
    for _ in range(n):
        t0 = time.perf_counter()
        plan = request.solve()
        full.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        astar(blocked, start, goal)
        bare.append(time.perf_counter() - t0)
        expansions = plan.astar.expansions
    return np.array(full) * 1e3, np.array(bare) * 1e3, expansions


def run(args: argparse.Namespace) -> int:
    ticks_us = _tick_latencies(args.ticks, args.seed)
    full_ms, bare_ms, expansions = _replan_latencies(args.replans, args.seed)
    result = {
        "scene": "palm_estate, 360-beam scan every tick, R_OBS 10 m, map 0.5 m",
        "ticks": int(ticks_us.size),
        "p50_us": round(float(np.percentile(ticks_us, 50)), 1),
        "p99_us": round(float(np.percentile(ticks_us, 99)), 1),
        "max_us": round(float(ticks_us.max()), 1),
        "replan_grid": "512x512 benchmark_grid",
        "replans": int(full_ms.size),
        "replan_median_ms": round(float(np.median(full_ms)), 2),
        "replan_p99_ms": round(float(np.percentile(full_ms, 99)), 2),
        "astar_only_median_ms": round(float(np.median(bare_ms)), 2),
        "replan_expansions": expansions,
    }
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:>22}: {value}")
    return 0
