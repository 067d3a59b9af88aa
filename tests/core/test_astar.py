"""Grid A*: MovingAI optimal lengths, properties on random grids, reference Dijkstra."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from coaa_offboard.core.astar import (
    SQRT2,
    PathStatus,
    astar,
    benchmark_grid,
    danger_cost,
    path_length_cells,
)
from coaa_offboard.core.movingai import load_map, load_scenarios, packaged_map_dir

SCEN_FILES = sorted(packaged_map_dir().glob("*.scen"))
NEIGHBOURS = [(-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1)]


def octile(a: tuple[int, int], b: tuple[int, int]) -> float:
    di, dj = abs(a[0] - b[0]), abs(a[1] - b[1])
    return max(di, dj) + (SQRT2 - 1.0) * min(di, dj)


def reference_distances(
    blocked: NDArray[np.bool_], start: tuple[int, int], cost: NDArray[np.float64] | None
) -> NDArray[np.float64]:
    """Dijkstra (scipy) on a graph built independently with the same move rules."""
    rows, cols = blocked.shape
    src: list[int] = []
    dst: list[int] = []
    wgt: list[float] = []
    for i in range(rows):
        for j in range(cols):
            if blocked[i, j] and (i, j) != start:
                continue  # only the start may be left while blocked
            for di, dj in NEIGHBOURS:
                ni, nj = i + di, j + dj
                if not (0 <= ni < rows and 0 <= nj < cols) or blocked[ni, nj]:
                    continue
                if di != 0 and dj != 0 and (blocked[i + di, j] or blocked[i, j + dj]):
                    continue
                step = SQRT2 if di != 0 and dj != 0 else 1.0
                src.append(i * cols + j)
                dst.append(ni * cols + nj)
                wgt.append(step * (1.0 if cost is None else float(cost[ni, nj])))
    n = rows * cols
    graph = coo_matrix((wgt, (src, dst)), shape=(n, n)).tocsr()
    dist = dijkstra(graph, directed=True, indices=start[0] * cols + start[1])
    return np.asarray(dist, dtype=np.float64).reshape(rows, cols)


# --------------------------------------------------------------------------- MovingAI


@pytest.mark.parametrize("scen_path", SCEN_FILES, ids=[p.name for p in SCEN_FILES])
def test_movingai_optimal_lengths(scen_path: Path) -> None:
    scenarios = load_scenarios(scen_path)
    grid = load_map(packaged_map_dir() / scenarios[0].map_name)
    assert len(scenarios) >= 200
    bad = []
    for s in scenarios:
        result = astar(grid.blocked, s.start_cell, s.goal_cell)
        assert result.status is PathStatus.FOUND, (s.line, result.reason)
        if s.optimal_length == 0.0:
            ok = result.length_cells == 0.0
        else:
            ok = abs(result.length_cells - s.optimal_length) <= 1e-6 * s.optimal_length
        if not ok:
            bad.append((s.line, result.length_cells, s.optimal_length))
        # With unit cost, cost and geometric length are the same sum.
        assert result.cost == pytest.approx(result.length_cells, rel=1e-12)
    assert bad == []


def test_movingai_trees_are_blocked_for_optimality() -> None:
    # The warehouse map's shelves are 'T'; treating them as free would shorten paths.
    d = packaged_map_dir()
    grid = load_map(d / "warehouse-10-20-10-2-1.map")
    assert grid.blocked.sum() > 0
    s = load_scenarios(d / "warehouse-10-20-10-2-1-random-1.scen")[0]
    assert astar(grid.blocked, s.start_cell, s.goal_cell).length_cells == pytest.approx(
        s.optimal_length, rel=1e-6
    )


# --------------------------------------------------------------------------- exact cases


def test_open_grid_is_octile() -> None:
    blocked = np.zeros((10, 20), dtype=bool)
    r = astar(blocked, (0, 0), (9, 19))
    assert r.status is PathStatus.FOUND
    assert r.cost == pytest.approx(10 + 9 * SQRT2)
    assert r.length_cells == pytest.approx(10 + 9 * SQRT2)
    assert tuple(r.path[0]) == (0, 0) and tuple(r.path[-1]) == (9, 19)
    assert r.path.dtype == np.int64 and r.path.shape[1] == 2
    assert r.reason == ""


def test_start_equals_goal() -> None:
    r = astar(np.zeros((3, 3), dtype=bool), (1, 1), (1, 1))
    assert r.status is PathStatus.FOUND
    assert r.path.tolist() == [[1, 1]]
    assert r.cost == 0.0 and r.length_cells == 0.0


def test_no_corner_cutting_exact() -> None:
    # . #
    # # .   the diagonal (0,0)->(1,1) squeezes between two blocked cells: forbidden.
    blocked = np.array([[False, True], [True, False]])
    assert astar(blocked, (0, 0), (1, 1)).status is PathStatus.NO_PATH
    # One side free is still cutting a corner: the path must go round (two steps).
    blocked = np.array([[False, True], [False, False]])
    r = astar(blocked, (0, 0), (1, 1))
    assert r.path.tolist() == [[0, 0], [1, 0], [1, 1]]
    assert r.cost == pytest.approx(2.0)


def test_blocked_start_may_be_left() -> None:
    blocked = np.zeros((5, 5), dtype=bool)
    blocked[2, 2] = True
    r = astar(blocked, (2, 2), (2, 4))
    assert r.status is PathStatus.FOUND
    assert r.cost == pytest.approx(2.0)
    assert not blocked[tuple(r.path[1:].T)].any()


def test_no_path_walled_off_goal() -> None:
    blocked = np.zeros((9, 9), dtype=bool)
    blocked[5:8, 5] = blocked[5:8, 7] = blocked[5, 5:8] = blocked[7, 5:8] = True
    r = astar(blocked, (0, 0), (6, 6))
    assert r.status is PathStatus.NO_PATH
    assert r.path.shape == (0, 2)
    assert math.isinf(r.cost) and math.isinf(r.length_cells)
    assert "unreachable" in r.reason
    assert r.expansions == int((~blocked).sum()) - 1  # everything reachable was expanded


def test_no_path_blocked_goal() -> None:
    blocked = np.zeros((4, 4), dtype=bool)
    blocked[3, 3] = True
    r = astar(blocked, (0, 0), (3, 3))
    assert r.status is PathStatus.NO_PATH and "blocked" in r.reason


@pytest.mark.parametrize(
    ("start", "goal"), [((-1, 0), (2, 2)), ((0, 4), (2, 2)), ((0, 0), (4, 0)), ((0, 0), (0, -1))]
)
def test_no_path_outside_grid(start: tuple[int, int], goal: tuple[int, int]) -> None:
    r = astar(np.zeros((4, 4), dtype=bool), start, goal)
    assert r.status is PathStatus.NO_PATH and "outside" in r.reason
    assert r.path.shape == (0, 2)


def test_bad_cell_cost_raises() -> None:
    blocked = np.zeros((3, 3), dtype=bool)
    with pytest.raises(ValueError, match="shape"):
        astar(blocked, (0, 0), (2, 2), np.ones((2, 3)))
    with pytest.raises(ValueError, match=">= 1"):
        astar(blocked, (0, 0), (2, 2), np.full((3, 3), 0.5))
    with pytest.raises(ValueError, match="2D"):
        astar(np.zeros(3, dtype=bool), (0, 0), (0, 2))


def test_cell_cost_detours_around_expensive_cells() -> None:
    blocked = np.zeros((3, 5), dtype=bool)
    cost = np.ones((3, 5))
    cost[1, 1:4] = 10.0  # the straight row 1 is expensive; rows 0 and 2 are cheap
    r = astar(blocked, (1, 0), (1, 4), cost)
    assert not any(tuple(c) in {(1, 1), (1, 2), (1, 3)} for c in r.path)
    assert r.cost == pytest.approx(2 + 2 * SQRT2)
    assert r.length_cells == pytest.approx(2 + 2 * SQRT2)


def test_danger_cost_formula() -> None:
    blocked = np.zeros((1, 7), dtype=bool)
    blocked[0, 0] = True
    c = danger_cost(blocked, resolution_m=0.5, weight=4.0, radius_m=2.0)
    d_m = np.arange(7) * 0.5
    np.testing.assert_allclose(c[0], 1 + 4.0 * np.clip(1 - d_m / 2.0, 0, 1) ** 2)
    assert c[0, 0] == 5.0 and c[0, 4] == 1.0 and c[0, 6] == 1.0
    np.testing.assert_array_equal(danger_cost(blocked, 0.5, 0.0, 2.0), np.ones((1, 7)))
    np.testing.assert_array_equal(danger_cost(np.zeros((2, 2), bool), 1.0, 3.0, 1.0), 1.0)
    with pytest.raises(ValueError):
        danger_cost(blocked, 0.5, -1.0, 2.0)


def test_benchmark_grid_connected_and_deterministic() -> None:
    blocked, start, goal = benchmark_grid(128, seed=3)
    again, _, _ = benchmark_grid(128, seed=3)
    np.testing.assert_array_equal(blocked, again)
    assert start == (1, 1) and goal == (126, 126)
    assert 0.15 < blocked.mean() < 0.35
    labels, _ = ndimage.label(~blocked)
    assert labels[start] == labels[goal] != 0
    r = astar(blocked, start, goal)
    assert r.status is PathStatus.FOUND
    assert r.length_cells > octile(start, goal)  # the walls force a detour


# --------------------------------------------------------------------------- properties


@st.composite
def scenes(draw: st.DrawFn) -> tuple[NDArray[np.bool_], tuple[int, int], tuple[int, int]]:
    rows = draw(st.integers(1, 12))
    cols = draw(st.integers(1, 12))
    density = draw(st.sampled_from([0.0, 0.15, 0.3, 0.45]))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    blocked = rng.random((rows, cols)) < density
    start = (draw(st.integers(0, rows - 1)), draw(st.integers(0, cols - 1)))
    goal = (draw(st.integers(0, rows - 1)), draw(st.integers(0, cols - 1)))
    if draw(st.booleans()):
        blocked[goal] = False
    return blocked, start, goal


def check_path(
    blocked: NDArray[np.bool_],
    start: tuple[int, int],
    goal: tuple[int, int],
    path: NDArray[np.int64],
) -> None:
    assert tuple(path[0]) == start and tuple(path[-1]) == goal
    for c in path[1:]:
        assert not blocked[c[0], c[1]], "path enters a blocked cell"
    for a, b in itertools.pairwise(path):
        di, dj = int(b[0] - a[0]), int(b[1] - a[1])
        assert max(abs(di), abs(dj)) == 1, "consecutive cells are not 8-neighbours"
        if di != 0 and dj != 0:
            assert not blocked[a[0] + di, a[1]] and not blocked[a[0], a[1] + dj], "corner cut"


@settings(max_examples=300, deadline=None)
@given(scenes(), st.sampled_from([0.0, 2.0, 8.0]))
def test_properties_and_reference(
    scene: tuple[NDArray[np.bool_], tuple[int, int], tuple[int, int]], weight: float
) -> None:
    blocked, start, goal = scene
    cost = None if weight == 0.0 else danger_cost(blocked, 0.5, weight, 1.5)
    r = astar(blocked, start, goal, cost)
    ref = reference_distances(blocked, start, cost)[goal]
    if blocked[goal] or not np.isfinite(ref):
        assert r.status is PathStatus.NO_PATH
        assert r.path.shape == (0, 2) and math.isinf(r.cost)
        return
    assert r.status is PathStatus.FOUND
    check_path(blocked, start, goal, r.path)
    assert r.cost == pytest.approx(ref, rel=1e-9, abs=1e-12)
    assert r.cost >= octile(start, goal) - 1e-9
    assert r.length_cells == pytest.approx(path_length_cells(r.path))
    assert r.length_cells <= r.cost + 1e-9
    # Cost recomputed from the path equals the reported cost.
    c = np.ones(blocked.shape) if cost is None else cost
    steps = np.abs(np.diff(r.path, axis=0)).sum(axis=1)
    recomputed = sum(
        (SQRT2 if s == 2 else 1.0) * c[p[0], p[1]] for s, p in zip(steps, r.path[1:], strict=True)
    )
    assert r.cost == pytest.approx(recomputed, rel=1e-12, abs=1e-12)
    again = astar(blocked, start, goal, cost)
    np.testing.assert_array_equal(again.path, r.path)
    assert (again.cost, again.expansions) == (r.cost, r.expansions)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from([0.0, 3.0]))
def test_reference_on_larger_grids(seed: int, weight: float) -> None:
    rng = np.random.default_rng(seed)
    blocked = rng.random((40, 40)) < 0.3
    blocked[0, 0] = blocked[39, 39] = False
    cost = None if weight == 0.0 else danger_cost(blocked, 1.0, weight, 3.0)
    r = astar(blocked, (0, 0), (39, 39), cost)
    ref = reference_distances(blocked, (0, 0), cost)[39, 39]
    if np.isfinite(ref):
        assert r.cost == pytest.approx(ref, rel=1e-9)
        check_path(blocked, (0, 0), (39, 39), r.path)
    else:
        assert r.status is PathStatus.NO_PATH


def test_concurrent_searches_match_serial() -> None:
    """Work arrays are per thread: searches on executor threads do not disturb each other."""
    from concurrent.futures import ThreadPoolExecutor

    scenes = [benchmark_grid(size, seed) for size, seed in ((64, 0), (96, 1), (48, 2), (128, 3))]
    costs = [danger_cost(b, 0.5, 4.0, 3.0) for b, _, _ in scenes]
    serial = [astar(b, s, g, c) for (b, s, g), c in zip(scenes, costs, strict=True)]
    jobs = [i % len(scenes) for i in range(24)]
    with ThreadPoolExecutor(max_workers=4) as pool:
        results = list(pool.map(lambda i: astar(*scenes[i], costs[i]), jobs))
    for i, r in zip(jobs, results, strict=True):
        np.testing.assert_array_equal(r.path, serial[i].path)
        assert (r.cost, r.expansions) == (serial[i].cost, serial[i].expansions)
