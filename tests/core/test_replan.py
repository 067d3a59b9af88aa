"""ReplanRequest.solve equals a straightforward reference: scipy EDT, numpy cost, heapq A*.

The reference A* is plain Python with the documented semantics of :mod:`core.astar`
(octile, no corner cutting, destination cell cost, ties to the larger g then the earlier
push), so the compiled search must return the same path cell for cell and the same number of
expansions, not only an equally short path.
"""

from __future__ import annotations

import heapq
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from scipy import ndimage

from coaa_offboard.core.astar import SQRT2, PathStatus, benchmark_grid
from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.core.planner import ReplanRequest
from coaa_offboard.core.simplify import split_and_merge

MOVES = [
    (-1, 0, 1.0),
    (1, 0, 1.0),
    (0, -1, 1.0),
    (0, 1, 1.0),
    (-1, -1, SQRT2),
    (-1, 1, SQRT2),
    (1, -1, SQRT2),
    (1, 1, SQRT2),
]  # (di, dj, step length), in the order of core.astar (ties depend on it)


def reference_grid(
    req: ReplanRequest,
) -> tuple[NDArray[np.bool_], NDArray[np.float64] | None]:
    """The planning grid as specified: d from scipy's EDT in metres (no obstacle: infinite)."""
    res = req.spec.resolution_m
    occupied = req.occupied
    if occupied.any():
        clearance_m = ndimage.distance_transform_edt(~occupied) * res
    else:
        clearance_m = np.full(occupied.shape, np.inf)
    blocked = clearance_m < max(req.inflation_m, 0.5 * res)
    r = int(np.ceil(req.inflation_m / res))
    rows, cols = occupied.shape
    for (ci, cj), keep_occupied in ((req.start_cell, False), (req.goal_cell, True)):
        i0, i1 = max(ci - r, 0), min(ci + r + 1, rows)
        j0, j1 = max(cj - r, 0), min(cj + r + 1, cols)
        if i0 < i1 and j0 < j1:
            if keep_occupied:
                blocked[i0:i1, j0:j1] &= occupied[i0:i1, j0:j1]
            else:
                blocked[i0:i1, j0:j1] = False
    if req.danger_weight <= 0.0:
        return blocked, None
    x = np.clip(1.0 - clearance_m / req.danger_radius_m, 0.0, 1.0)
    return blocked, 1.0 + req.danger_weight * x * x


def reference_astar(
    blocked: NDArray[np.bool_],
    start: tuple[int, int],
    goal: tuple[int, int],
    cost: NDArray[np.float64] | None,
) -> tuple[list[tuple[int, int]], float, int]:
    """(path, cost, expansions) with heapq and lazy deletion; ([], inf, n) if no path."""
    rows, cols = blocked.shape

    def h(i: int, j: int) -> float:
        ai, aj = abs(i - goal[0]), abs(j - goal[1])
        return ai + (SQRT2 - 1.0) * aj if ai > aj else aj + (SQRT2 - 1.0) * ai

    def wall(i: int, j: int) -> bool:
        return not (0 <= i < rows and 0 <= j < cols) or bool(blocked[i, j])

    if blocked[goal]:
        return [], math.inf, 0
    g = {start: 0.0}
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    closed: set[tuple[int, int]] = set()
    heap = [(h(*start), -0.0, 0, start)]
    counter = 1
    expansions = 0
    while heap:
        _, neg_g, _, cur = heapq.heappop(heap)
        if cur in closed or -neg_g > g[cur]:
            continue
        closed.add(cur)
        expansions += 1
        if cur == goal:
            path = [cur]
            while path[-1] != start:
                path.append(parent[path[-1]])
            return path[::-1], g[goal], expansions
        for di, dj, length in MOVES:
            nb = (cur[0] + di, cur[1] + dj)
            if wall(*nb) or nb in closed:
                continue
            if di != 0 and dj != 0 and (wall(cur[0] + di, cur[1]) or wall(cur[0], cur[1] + dj)):
                continue
            ng = g[cur] + length * (1.0 if cost is None else float(cost[nb]))
            if ng >= g.get(nb, math.inf):
                continue
            g[nb] = ng
            parent[nb] = cur
            heapq.heappush(heap, (ng + h(*nb), -ng, counter, nb))
            counter += 1
    return [], math.inf, expansions


def make_request(
    occupied: NDArray[np.bool_],
    start: tuple[int, int],
    goal: tuple[int, int],
    inflation_m: float,
    weight: float,
    radius_m: float,
    resolution_m: float = 0.5,
) -> ReplanRequest:
    spec = GridSpec(0.0, 0.0, resolution_m, occupied.shape[0], occupied.shape[1])
    return ReplanRequest(
        occupied=occupied,
        spec=spec,
        start_cell=start,
        goal_cell=goal,
        goal_ne_m=np.array(spec.cell_to_world(*goal), dtype=np.float64),
        inflation_m=inflation_m,
        danger_weight=weight,
        danger_radius_m=radius_m,
        sam_tolerance_m=0.5,
        requested_at_s=0.0,
        reason="test",
        leg=0,
    )


def check_against_reference(req: ReplanRequest) -> None:
    blocked, cost = req.planning_grid()
    ref_blocked, ref_cost = reference_grid(req)
    np.testing.assert_array_equal(blocked, ref_blocked)
    if ref_cost is None:
        assert cost is None
    else:
        assert cost is not None
        np.testing.assert_array_equal(cost, ref_cost)  # bit for bit

    plan = req.solve()
    path, total, expansions = reference_astar(ref_blocked, req.start_cell, req.goal_cell, ref_cost)
    if not path:
        assert plan.astar.status is PathStatus.NO_PATH
        assert plan.waypoints_ne_m.shape == (0, 2)
        return
    assert plan.astar.status is PathStatus.FOUND
    np.testing.assert_array_equal(plan.astar.path, np.array(path, dtype=np.int64))
    assert plan.astar.cost == total
    assert plan.astar.expansions == expansions
    cells = np.array(path, dtype=np.float64) + 0.5
    keep = split_and_merge(cells, req.sam_tolerance_m / req.spec.resolution_m, blocked=ref_blocked)
    assert plan.waypoints_ne_m.shape == (max(len(keep) - 1, 1), 2)
    np.testing.assert_array_equal(plan.waypoints_ne_m[-1], req.goal_ne_m)


@settings(max_examples=150, deadline=None)
@given(
    st.integers(0, 2**31 - 1),
    st.integers(2, 36),
    st.integers(2, 36),
    st.sampled_from([0.0, 0.01, 0.08, 0.2, 0.35]),
    st.sampled_from([0.0, 0.3, 0.6, 1.1]),
    st.sampled_from([0.0, 2.0, 4.0]),
    st.sampled_from([1.0, 3.0, 25.0]),  # 25 m = 50 cells: the full transform
)
def test_solve_equals_reference(
    seed: int,
    rows: int,
    cols: int,
    density: float,
    inflation_m: float,
    weight: float,
    radius_m: float,
) -> None:
    rng = np.random.default_rng(seed)
    occupied = rng.random((rows, cols)) < density
    start = (int(rng.integers(rows)), int(rng.integers(cols)))
    goal = (int(rng.integers(rows)), int(rng.integers(cols)))
    check_against_reference(make_request(occupied, start, goal, inflation_m, weight, radius_m))


def test_benchmark_scene_equals_reference() -> None:
    occupied, start, goal = benchmark_grid(96, seed=2)
    for inflation_m, weight in ((0.0, 4.0), (0.6, 4.0), (0.6, 0.0)):
        check_against_reference(make_request(occupied, start, goal, inflation_m, weight, 3.0))


def test_reruns_identical() -> None:
    occupied, start, goal = benchmark_grid(64, seed=1)
    req = make_request(occupied, start, goal, 0.6, 4.0, 3.0)
    a, b = req.solve(), req.solve()
    np.testing.assert_array_equal(a.astar.path, b.astar.path)
    assert (a.astar.cost, a.astar.expansions) == (b.astar.cost, b.astar.expansions)
    np.testing.assert_array_equal(a.waypoints_ne_m, b.waypoints_ne_m)
