"""Grid traversal of line segments and rays, compiled with numba.

The voxel traversal of Amanatides & Woo ("A Fast Voxel Traversal Algorithm for Ray
Tracing", Eurographics 1987) in cell units: a cell ``(i, j)`` covers ``[i, i+1) x [j, j+1)``.
Where a segment passes exactly through a lattice corner, both cells beside the corner are
visited too, so a segment can never slip diagonally between two blocked cells (the corner
cutting that A* forbids). It checks split-and-merge segments and the planner's straight
legs; beside it, the sampled free-space marking of the occupancy map's scan update. Both
run every control tick, so they are compiled rather than numpy-vectorised (numpy allocates
more than it computes for segments of a few dozen cells).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

_EPS = 1e-12


@njit(cache=True, nogil=True)
def _blocked_at(blocked: NDArray[np.bool_], i: int, j: int) -> bool:
    if i < 0 or j < 0 or i >= blocked.shape[0] or j >= blocked.shape[1]:
        return False
    return bool(blocked[i, j])


@njit(cache=True, nogil=True)
def segment_hits(blocked: NDArray[np.bool_], x0: float, y0: float, x1: float, y1: float) -> bool:
    """True if the segment (x0, y0) -> (x1, y1), in cell units (x along rows i, y along
    columns j), visits a blocked cell. Cells outside the array are free."""
    i = int(math.floor(x0))  # noqa: RUF046 (numba typing)
    j = int(math.floor(y0))  # noqa: RUF046 (numba typing)
    dx = x1 - x0
    dy = y1 - y0
    si = 1 if dx > 0 else -1
    sj = 1 if dy > 0 else -1
    if dx != 0.0:
        t_max_x = ((i + 1 - x0) / dx) if dx > 0 else ((x0 - i) / -dx)
        t_delta_x = 1.0 / abs(dx)
    else:
        t_max_x = math.inf
        t_delta_x = math.inf
    if dy != 0.0:
        t_max_y = ((j + 1 - y0) / dy) if dy > 0 else ((y0 - j) / -dy)
        t_delta_y = 1.0 / abs(dy)
    else:
        t_max_y = math.inf
        t_delta_y = math.inf
    if _blocked_at(blocked, i, j):
        return True
    while True:
        t_next = min(t_max_x, t_max_y)
        if t_next > 1.0:
            return False
        if abs(t_max_x - t_max_y) <= _EPS:
            # Exactly through a corner: the two cells beside it count as visited.
            if _blocked_at(blocked, i + si, j) or _blocked_at(blocked, i, j + sj):
                return True
            i += si
            j += sj
            t_max_x += t_delta_x
            t_max_y += t_delta_y
        elif t_max_x < t_max_y:
            i += si
            t_max_x += t_delta_x
        else:
            j += sj
            t_max_y += t_delta_y
        if _blocked_at(blocked, i, j):
            return True


@njit(cache=True, nogil=True)
def mark_samples(
    mask: NDArray[np.bool_],
    x0: float,
    y0: float,
    dir_x: NDArray[np.float64],
    dir_y: NDArray[np.float64],
    length: NDArray[np.float64],
    step: float,
) -> None:
    """Set ``mask`` True on the cells of the points ``(k + 1/2) * step`` along each ray from
    (x0, y0) (cell units) that lie before its ``length``: the occupancy map's free-space
    update. Sampling at half a cell, rather than the exact traversal of :func:`mark_rays`,
    skips cells a beam only clips at a corner, so a beam grazing an obstacle does not erode
    it (measured in the simulator: thin trunks vanished from the map with exact traversal).
    """
    rows, cols = mask.shape
    for k in range(dir_x.shape[0]):
        t = 0.5 * step
        while t < length[k]:
            i = int(math.floor(x0 + dir_x[k] * t))  # noqa: RUF046 (numba typing)
            j = int(math.floor(y0 + dir_y[k] * t))  # noqa: RUF046 (numba typing)
            if 0 <= i < rows and 0 <= j < cols:
                mask[i, j] = True
            t += step
