"""Compile (or load from numba's on-disk cache) every planner kernel before take-off.

The first call of a ``@njit`` function compiles it, or loads it from ``__pycache__`` when
the cache is warm; cold, that is seconds of CPU. In flight that first call is the first
replan, and a planner that does not return within ``planner_stall_abort_s`` aborts the
flight (the fleet benchmark saw ``planner_stalled`` aborts when N apps compiled at once,
docs/fleet.md). :func:`warm_up_kernels` calls each kernel once on a tiny grid, with the
argument types the flight uses, so PREFLIGHT pays that cost on the ground.

Kernels reached: A* (``astar._search``, with and without a cost layer), the fused danger
layers (``astar._layers``), the bounded EDT (``edt._column_pass``/``_bounded``), the scan
rasteriser (``raster.mark_samples``) and the segment check (``raster.segment_hits``) via a
replan request solved end to end and one scan integrated into a grid.
"""

from __future__ import annotations

import time

import numpy as np

from coaa_offboard.core.astar import astar, benchmark_grid, clearance_layers
from coaa_offboard.core.edt import squared_edt_bounded
from coaa_offboard.core.fence import fence_from_shapes
from coaa_offboard.core.grid import OccupancyGrid
from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.core.params import PlannerParams
from coaa_offboard.core.planner import ReplanRequest
from coaa_offboard.core.scan import Scan
from coaa_offboard.core.simplify import segment_is_free


def warm_up_kernels(
    params: PlannerParams | None = None, inflation_m: float = 0.65, resolution_m: float = 0.5
) -> float:
    """Call every numba kernel of the planner once on a 32 x 32 grid; return the seconds it
    took [s] (milliseconds with a warm cache, seconds when it compiles).

    Parameters
    ----------
    params
        The flight's planner parameters (danger weight and radius, split-and-merge
        tolerance, sensor range); default :class:`PlannerParams`.
    inflation_m, resolution_m
        The flight's obstacle inflation and map cell size [m].
    """
    p = params if params is not None else PlannerParams()
    t0 = time.perf_counter()
    blocked, start, goal = benchmark_grid(32)
    layers, cost = clearance_layers(blocked, resolution_m, inflation_m, 1.0, 2.0)
    astar(layers, start, goal, cost)
    astar(blocked, start, goal)
    squared_edt_bounded(blocked, 4)

    spec = GridSpec(-8.0, -8.0, resolution_m, 32, 32)
    grid = OccupancyGrid(spec)
    ranges = np.full(36, 3.0, dtype=np.float32)
    ranges[::2] = np.inf  # max-range returns take the free-space branch
    scan = Scan(0.0, -np.pi, 2.0 * np.pi / 36.0, 0.1, min(p.r_obs_m, 5.0), ranges)
    grid.integrate_scan(scan, 0.0, 0.0, 0.0, min(p.r_obs_m, 5.0))
    segment_is_free(grid.occupied, np.array([1.0, 1.0]), np.array([30.0, 30.0]))
    occupied = np.zeros(spec.shape, dtype=bool)
    occupied[10:22, 16] = True  # a wall between start and goal: A* must detour
    request = ReplanRequest(
        occupied=occupied,
        spec=spec,
        start_cell=(16, 4),
        goal_cell=(16, 28),
        goal_ne_m=np.array(spec.cell_to_world(16, 28), dtype=np.float64),
        inflation_m=inflation_m,
        danger_weight=p.danger_weight,
        danger_radius_m=p.danger_radius_m,
        sam_tolerance_m=p.sam_tolerance_m,
        requested_at_s=0.0,
        reason="warm-up",
        leg=0,
    )
    request.solve()
    fence = fence_from_shapes(inclusion_polygons=[[(-6.0, -6.0), (-6.0, 6.0), (6.0, 6.0)]])
    fence.signed_distance_m(0.0, 0.0)  # the compiled per-tick fence query
    return time.perf_counter() - t0
