"""Exact squared Euclidean distance transform of an occupancy grid, compiled with numba.

The planner needs, for every cell, the distance from its centre to the nearest occupied cell
centre (the clearance), but only below a reach of a few metres: the danger cost vanishes
beyond ``danger_radius_m`` and the inflation beyond ``inflation_m``. Two exact transforms
of the *squared* distance in cells^2 (integers, so no rounding at all):

- :func:`squared_edt`: the whole grid, with the two 1D passes of P. F. Felzenszwalb,
  D. P. Huttenlocher, "Distance Transforms of Sampled Functions", Theory of Computing 8,
  2012 (lower envelope of parabolas). O(rows * cols).
- :func:`squared_edt_bounded`: exact where the distance is at most ``max_cells``, and any
  value above ``max_cells ** 2`` elsewhere. A column pass (vertical distance to the nearest
  occupied cell, capped) and a row pass taking the minimum of ``dj^2 + column^2`` over
  ``|dj| <= max_cells``. O(rows * cols * max_cells), but with no branches in the inner loop,
  so it is faster than the full transform for the reaches the planner uses.

``sqrt(squared)`` is the same float64 as ``scipy.ndimage.distance_transform_edt(~occupied)``
(scipy also takes the root of an exact integer sum of squares), except on a grid with no
occupied cell, where scipy measures to a phantom cell outside the grid and these functions
return "far" everywhere.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

Int32Array = NDArray[np.int32]
Int64Array = NDArray[np.int64]


@njit(cache=True, nogil=True)
def _column_pass(occupied: NDArray[np.bool_], cap: int) -> Int32Array:
    """Vertical distance [cells] to the nearest occupied cell in the same column, <= cap.

    Swept a whole row at a time (down, then up), so memory is read in order.
    """
    rows, cols = occupied.shape
    col = np.empty((rows, cols), dtype=np.int32)
    prev = np.full(cols, cap, dtype=np.int32)
    for i in range(rows):
        for j in range(cols):
            run = 0 if occupied[i, j] else min(prev[j] + 1, cap)
            prev[j] = run
            col[i, j] = run
    prev[:] = cap
    for i in range(rows - 1, -1, -1):
        for j in range(cols):
            run = 0 if occupied[i, j] else min(prev[j] + 1, cap)
            prev[j] = run
            col[i, j] = min(run, col[i, j])
    return col


@njit(cache=True, nogil=True)
def _bounded(occupied: NDArray[np.bool_], max_cells: int) -> Int32Array:
    rows, cols = occupied.shape
    cap = max_cells + 1  # a column distance of cap means "farther than max_cells"
    col = _column_pass(occupied, cap)
    far = np.int32(cap * cap)
    out = np.empty((rows, cols), dtype=np.int32)
    padded = np.full(cols + 2 * max_cells, far, dtype=np.int32)
    best = np.empty(cols, dtype=np.int32)
    for i in range(rows):
        for j in range(cols):
            c = col[i, j]
            padded[max_cells + j] = c * c
            best[j] = c * c
        for dj in range(1, max_cells + 1):
            d2 = np.int32(dj * dj)
            lo = padded[max_cells - dj : max_cells - dj + cols]
            hi = padded[max_cells + dj : max_cells + dj + cols]
            for j in range(cols):
                best[j] = min(best[j], min(lo[j], hi[j]) + d2)
        for j in range(cols):
            out[i, j] = min(best[j], far)
    return out


@njit(cache=True, nogil=True)
def _full(occupied: NDArray[np.bool_]) -> Int64Array:
    rows, cols = occupied.shape
    big = rows + cols + 1  # farther than any cell of the grid
    col = _column_pass(occupied, big)
    inf2 = big * big * 2  # > any squared distance inside the grid, marks "no obstacle"
    out = np.empty((rows, cols), dtype=np.int64)
    f = np.empty(cols, dtype=np.int64)
    v = np.empty(cols, dtype=np.int64)  # parabola apexes of the lower envelope
    z = np.empty(cols + 1, dtype=np.float64)  # their boundaries
    for i in range(rows):
        k = -1
        for q in range(cols):
            c = col[i, q]
            if c >= big:
                continue  # no occupied cell in this column: no parabola
            f[q] = c * c
            if k < 0:
                k = 0
                v[0] = q
                z[0] = -np.inf
                z[1] = np.inf
                continue
            # Intersection of the parabolas at v[k] and q. Numerator and denominator are
            # exact integers; distinct values of s differ by at least 1 / (4 cols^2), far
            # above the rounding of a double for grids below ~5000 cells a side.
            # z[0] = -inf ends the loop.
            s = ((f[q] + q * q) - (f[v[k]] + v[k] * v[k])) / (2.0 * (q - v[k]))
            while s <= z[k]:
                k -= 1
                s = ((f[q] + q * q) - (f[v[k]] + v[k] * v[k])) / (2.0 * (q - v[k]))
            k += 1
            v[k] = q
            z[k] = s
            z[k + 1] = np.inf
        if k < 0:
            for j in range(cols):
                out[i, j] = inf2
            continue
        k = 0
        for j in range(cols):
            while z[k + 1] < j:
                k += 1
            p = v[k]
            out[i, j] = (j - p) * (j - p) + f[p]
    return out


def _checked(occupied: NDArray[np.bool_]) -> NDArray[np.bool_]:
    grid = np.ascontiguousarray(occupied, dtype=np.bool_)
    if grid.ndim != 2:
        raise ValueError(f"occupied must be a 2D array, got shape {grid.shape}")
    return grid


def squared_edt(occupied: NDArray[np.bool_]) -> Int64Array:
    """Exact squared distance [cells^2] from each cell to the nearest occupied cell.

    Parameters
    ----------
    occupied
        Shape (rows, cols), True = occupied (distance 0).

    Returns
    -------
    numpy.ndarray
        int64, same shape. Without any occupied cell every value is
        ``2 * (rows + cols + 1) ** 2``, farther than any two cells of the grid.
    """
    return np.asarray(_full(_checked(occupied)), dtype=np.int64)


def squared_edt_bounded(occupied: NDArray[np.bool_], max_cells: int) -> Int64Array:
    """Squared distance [cells^2] to the nearest occupied cell, exact up to ``max_cells``.

    Parameters
    ----------
    occupied
        Shape (rows, cols), True = occupied (distance 0).
    max_cells
        Reach [cells], >= 0. Where the distance is at most ``max_cells`` the value is exact;
        elsewhere it lies in ``(max_cells ** 2, (max_cells + 1) ** 2]``.

    Returns
    -------
    numpy.ndarray
        int64, same shape.
    """
    if max_cells < 0:
        raise ValueError(f"max_cells must be >= 0, got {max_cells}")
    return np.asarray(_bounded(_checked(occupied), int(max_cells)), dtype=np.int64)
