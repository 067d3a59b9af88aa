"""Split-and-merge (SaM) of COAA*: few waypoints from an A* cell path, Eq. 1.

The paper scores a segment by the mean squared residual of the path points it replaces,
E = 1/(P_{i+1} - P_i) * sum (Y_n - m_i X_n + C_i)^2 (Eq. 1). Written with the slope m_i it is
undefined for north-south segments, so we use the same mean of squared residuals measured
perpendicular to the segment (identical to Eq. 1 up to the factor 1 / (1 + m^2)), and compare
sqrt(E), an RMS distance in metres, with the tolerance.

* Split: a segment whose sqrt(E) exceeds the tolerance, or which crosses an occupied cell,
  is split at its path point farthest from the line (or its middle point if all lie on it).
* Merge: adjacent segments are joined while the joined segment is within tolerance and
  crosses no occupied cell.

"Crosses" is exact: every cell whose interior the segment passes through, plus all four
cells around a grid corner it passes through exactly (so it cannot squeeze diagonally
between two occupied cells, the corner-cutting that A* forbids).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from coaa_offboard.core.raster import segment_hits

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def segment_cells(p0: FloatArray, p1: FloatArray) -> IntArray:
    """Cells (i, j) crossed by the segment p0 -> p1 given in cell units (centre of (i, j) is
    (i + 0.5, j + 0.5)); shape (k, 2), possibly with duplicates."""
    d = p1 - p0
    ts = [np.array([0.0, 1.0])]
    for axis in (0, 1):
        if d[axis] != 0.0:
            lo, hi = sorted((p0[axis], p1[axis]))
            lines = np.arange(np.ceil(lo), np.floor(hi) + 1.0)
            ts.append((lines - p0[axis]) / d[axis])
    t = np.unique(np.clip(np.concatenate(ts), 0.0, 1.0))
    mids = 0.5 * (t[:-1] + t[1:]) if t.size > 1 else t
    pts = p0[None, :] + mids[:, None] * d[None, :]
    cells = [np.floor(pts).astype(np.int64)]
    # Exact passages through a lattice corner: take all four cells around it.
    pts_t = p0[None, :] + t[:, None] * d[None, :]
    near = np.abs(pts_t - np.round(pts_t))
    corner = np.all(near < 1e-9, axis=1)
    if np.any(corner):
        c = np.round(pts_t[corner]).astype(np.int64)
        for di in (-1, 0):
            for dj in (-1, 0):
                cells.append(c + np.array([di, dj]))
    return np.concatenate(cells, axis=0)


def segment_is_free(blocked: NDArray[np.bool_], p0: FloatArray, p1: FloatArray) -> bool:
    """True if the segment (cell units) crosses no blocked cell; outside the grid is free.

    Compiled traversal (:func:`coaa_offboard.core.raster.segment_hits`); it visits every cell
    :func:`segment_cells` lists (tested), so it is at least as strict.
    """
    x0, y0, x1, y1 = float(p0[0]), float(p0[1]), float(p1[0]), float(p1[1])
    if segment_hits(blocked, x0, y0, x1, y1):
        return False
    rows, cols = blocked.shape
    for px, py in ((x0, y0), (x1, y1)):
        if px == np.floor(px) and py == np.floor(py):  # an end on a lattice corner
            ci, cj = int(px), int(py)
            around = blocked[max(ci - 1, 0) : min(ci + 1, rows), max(cj - 1, 0) : min(cj + 1, cols)]
            if bool(np.any(around)):
                return False
    # A segment lying on a grid line touches the cells on both sides of it.
    if x0 == x1 and x0 == np.floor(x0) and segment_hits(blocked, x0 - 0.5, y0, x1 - 0.5, y1):
        return False
    return not (
        y0 == y1 and y0 == np.floor(y0) and segment_hits(blocked, x0, y0 - 0.5, x1, y1 - 0.5)
    )


def _residuals(points: FloatArray, a: int, b: int) -> FloatArray:
    """Perpendicular distances of points a..b to the line through points a and b."""
    p0, p1 = points[a], points[b]
    seg = points[a : b + 1]
    d = p1 - p0
    length = float(np.hypot(d[0], d[1]))
    out: FloatArray
    if length == 0.0:
        out = np.hypot(seg[:, 0] - p0[0], seg[:, 1] - p0[1])
    else:
        out = np.abs(d[0] * (seg[:, 1] - p0[1]) - d[1] * (seg[:, 0] - p0[0])) / length
    return out


def segment_error(points: FloatArray, a: int, b: int) -> float:
    """sqrt(E) of Eq. 1 for the segment from point a to point b (RMS distance)."""
    r = _residuals(points, a, b)
    return float(np.sqrt(np.mean(r * r)))


def split_and_merge(
    points: FloatArray,
    tolerance: float,
    blocked: NDArray[np.bool_] | None = None,
) -> IntArray:
    """Indices of the path points kept as waypoints (always the first and the last).

    Parameters
    ----------
    points
        The path, shape (k, 2), in cell units (cell centres at +0.5) when ``blocked`` is given.
    tolerance
        Maximum sqrt(E) (Eq. 1) of a kept segment, in the units of ``points``.
    blocked
        Occupied cells that no segment may cross; None to skip the check.
    """
    n = int(points.shape[0])
    if n <= 2:
        return np.arange(n, dtype=np.int64)

    def ok(a: int, b: int) -> bool:
        if segment_error(points, a, b) > tolerance:
            return False
        return blocked is None or segment_is_free(blocked, points[a], points[b])

    # Split (iterative, no recursion limit on long paths).
    keep = {0, n - 1}
    stack = [(0, n - 1)]
    while stack:
        a, b = stack.pop()
        if b - a < 2 or ok(a, b):
            continue
        r = _residuals(points, a, b)[1:-1]
        m = a + 1 + (int(np.argmax(r)) if float(np.max(r)) > 0.0 else (b - a) // 2 - 1)
        keep.add(m)
        stack.append((a, m))
        stack.append((m, b))

    # Merge: drop an interior waypoint while the joined segment is acceptable.
    kept = sorted(keep)
    changed = True
    while changed and len(kept) > 2:
        changed = False
        k = 1
        while k < len(kept) - 1:
            if ok(kept[k - 1], kept[k + 1]):
                del kept[k]
                changed = True
            else:
                k += 1
    return np.asarray(kept, dtype=np.int64)
