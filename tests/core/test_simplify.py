"""Split-and-merge (Eq. 1)."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from coaa_offboard.core.astar import PathStatus, astar
from coaa_offboard.core.simplify import (
    segment_cells,
    segment_error,
    segment_is_free,
    split_and_merge,
)


def test_straight_line_keeps_only_endpoints() -> None:
    pts = np.stack([np.arange(10.0), np.zeros(10)], axis=1) + 0.5
    assert split_and_merge(pts, 0.1).tolist() == [0, 9]


def test_l_shape_keeps_the_corner() -> None:
    a = np.stack([np.arange(6.0), np.zeros(6)], axis=1)
    b = np.stack([np.full(5, 5.0), np.arange(1.0, 6.0)], axis=1)
    pts = np.vstack([a, b]) + 0.5
    assert split_and_merge(pts, 0.3).tolist() == [0, 5, 10]


def test_segment_error_is_rms_perpendicular_distance() -> None:
    pts = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 0.0]])
    assert np.isclose(segment_error(pts, 0, 2), np.sqrt(1.0 / 3.0))


def test_corner_squeeze_between_diagonal_cells_is_blocked() -> None:
    blocked = np.zeros((4, 4), dtype=bool)
    blocked[1, 2] = blocked[2, 1] = True
    assert not segment_is_free(blocked, np.array([0.5, 0.5]), np.array([3.5, 3.5]))
    cells = {tuple(c) for c in segment_cells(np.array([0.5, 0.5]), np.array([3.5, 3.5]))}
    assert {(0, 0), (1, 1), (2, 2), (3, 3), (1, 2), (2, 1)} <= cells


def test_segment_cells_match_dense_sampling() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        p0, p1 = rng.uniform(0, 20, 2), rng.uniform(0, 20, 2)
        exact = {tuple(c) for c in segment_cells(p0, p1)}
        t = np.linspace(0, 1, 20001)
        dense = {tuple(c) for c in np.floor(p0 + t[:, None] * (p1 - p0)).astype(int)}
        assert dense <= exact
        assert len(exact) <= len(dense) + 4


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), tol=st.floats(0.2, 3.0))
def test_simplified_astar_paths_are_within_tolerance_and_free(seed: int, tol: float) -> None:
    rng = np.random.default_rng(seed)
    blocked = rng.random((30, 30)) < 0.25
    blocked[0, 0] = blocked[29, 29] = False
    res = astar(blocked, (0, 0), (29, 29))
    if res.status is not PathStatus.FOUND:
        return
    pts = res.path.astype(np.float64) + 0.5
    keep = split_and_merge(pts, tol, blocked=blocked)
    assert keep[0] == 0 and keep[-1] == len(pts) - 1
    assert np.all(np.diff(keep) > 0)
    for a, b in itertools.pairwise(keep):
        assert segment_error(pts, int(a), int(b)) <= tol + 1e-12
        assert segment_is_free(blocked, pts[a], pts[b])


def test_compiled_check_agrees_with_the_exact_cell_list() -> None:
    rng = np.random.default_rng(11)
    for _ in range(3000):
        blocked = rng.random((12, 12)) < 0.15
        # Mix arbitrary points with cell centres and lattice points (corner cases).
        kind = rng.integers(3)
        if kind == 0:
            p0, p1 = rng.uniform(0, 12, 2), rng.uniform(0, 12, 2)
        elif kind == 1:
            p0, p1 = rng.integers(0, 12, 2) + 0.5, rng.integers(0, 12, 2) + 0.5
        else:
            p0, p1 = rng.integers(1, 11, 2).astype(float), rng.integers(1, 11, 2).astype(float)
        cells = segment_cells(p0, p1)
        inside = np.all((cells >= 0) & (cells < 12), axis=1)
        exact_blocked = bool(np.any(blocked[cells[inside, 0], cells[inside, 1]]))
        if exact_blocked:
            assert not segment_is_free(blocked, p0, p1), (p0, p1)
        elif kind != 2:
            # Off lattice points the traversal visits exactly the listed cells.
            assert segment_is_free(blocked, p0, p1), (p0, p1)
