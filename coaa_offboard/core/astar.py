"""Grid A* of the COAA* core (8-connected, octile, no corner cutting, optional cell cost).

COAA* (A* plus a vector field) replans a global path on an occupancy grid with A* and a
"danger" cost that grows near obstacles; this module is that A*. The classic reference is
P. E. Hart, N. J. Nilsson, B. Raphael, "A Formal Basis for the Heuristic Determination of
Minimum Cost Paths", IEEE Trans. SSC 4(2), 1968.

Semantics (fixed here, relied on by the planner and the MovingAI benchmark):

- ``blocked[i, j]`` True means impassable (``i`` north row, ``j`` east column, see
  :mod:`coaa_offboard.core.gridspec`). The caller passes only *occupied* cells; unknown
  cells are free.
- 8-connected. Step length 1 orthogonally, sqrt(2) diagonally [cells].
- No corner cutting: a diagonal move needs both orthogonally adjacent cells free.
- ``cell_cost`` (every value >= 1): a step costs ``step length * cell_cost[destination]``.
  ``None`` means all ones, i.e. the octile distance used by the MovingAI benchmarks.
- Heuristic: octile distance to the goal. Admissible and consistent because every step
  costs at least its length, so a closed cell is never reopened.
- Ties on ``f`` go to the larger ``g`` (deeper node, fewer expansions in open space), then to
  the earlier insertion; the result is fully deterministic.
- A blocked start is allowed (the map may wrongly mark the vehicle's own cell occupied; the
  vehicle may leave it). A blocked goal, a start or goal outside the grid, or an unreachable
  goal give :attr:`PathStatus.NO_PATH` (an expected outcome, returned as a value).

Why numba: a plain ``heapq`` A* in Python takes about 0.8 s per 512x512 replan, far too slow
to replan in flight. Compiled libraries (pyastar2d, tcod) each bring their own diagonal,
corner-cutting and cost semantics, which differ from the ones above. ``numba.njit`` gives
exactly these semantics at compiled speed. ``cache=True`` stores the machine code next to
this file so only the first run on a machine pays the compile time; ``nogil=True`` lets a
replan on an executor thread run without holding up the event loop. The search itself keeps
everything in numpy work arrays reused between calls (one set per thread): a flattened cost
grid padded with one blocked border (no bounds checks), an indexed binary heap with
decrease-key (no stale entries), a heap-position/closed array and a parent array.
"""

from __future__ import annotations

import enum
import math
import threading
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray
from scipy import ndimage

from coaa_offboard.core.edt import squared_edt, squared_edt_bounded

SQRT2 = math.sqrt(2.0)

BoolArray = NDArray[np.bool_]
FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


class PathStatus(enum.Enum):
    """Outcome of a search."""

    FOUND = "found"
    NO_PATH = "no_path"


@dataclass(frozen=True)
class AStarResult:
    """Result of :func:`astar`.

    Parameters
    ----------
    status
        FOUND or NO_PATH.
    path
        Cells ``(i, j)``, start to goal inclusive, shape (k, 2) int64; shape (0, 2) on NO_PATH.
    cost
        Sum of step costs (length times destination cell cost); ``inf`` on NO_PATH.
    length_cells
        Octile geometric length of the path [cells]; ``inf`` on NO_PATH.
    expansions
        Number of cells taken off the open list and expanded.
    reason
        Human-readable explanation (empty when FOUND).
    """

    status: PathStatus
    path: IntArray
    cost: float
    length_cells: float
    expansions: int
    reason: str = ""

    @property
    def found(self) -> bool:
        return self.status is PathStatus.FOUND


# --------------------------------------------------------------------------- compiled core


@njit(cache=True, inline="always")
def _before(f1: float, g1: float, t1: int, f2: float, g2: float, t2: int) -> bool:
    """Heap order: smaller f, then larger g, then earlier insertion (smaller tag).

    Written branch-free (bitwise on booleans): about 10 % faster than nested ``if``.
    """
    return (f1 < f2) | ((f1 == f2) & ((g1 > g2) | ((g1 == g2) & (t1 < t2))))


@njit(cache=True, inline="always")
def _octile(ai: int, aj: int) -> float:
    """Octile distance [cells] for absolute offsets ``ai``, ``aj`` (the A* heuristic)."""
    if ai > aj:
        return ai + (SQRT2 - 1.0) * aj
    return aj + (SQRT2 - 1.0) * ai


# Neighbour order N, S, W, E, then the diagonals (the order breaks ties, so it is fixed).
_OFF_I = np.array([-1, 1, 0, 0, -1, -1, 1, 1], dtype=np.int64)
_OFF_J = np.array([0, 0, -1, 1, -1, 1, -1, 1], dtype=np.int64)
_STEP = np.array([1.0, 1.0, 1.0, 1.0, SQRT2, SQRT2, SQRT2, SQRT2])
_CELL_MASK = np.int64(0xFFFFFFFF)
_UNSEEN = np.int32(-1)
_CLOSED = np.int32(-2)


@njit(cache=True, nogil=True)
def _search(
    blocked: NDArray[np.bool_],
    cost: NDArray[np.float64],
    use_cost: bool,
    rows: int,
    cols: int,
    si: int,
    sj: int,
    gi: int,
    gj: int,
    cost_p: NDArray[np.float64],
    pos: NDArray[np.int32],
    g: NDArray[np.float64],
    parent: NDArray[np.int32],
    hf: NDArray[np.float64],
    hg: NDArray[np.float64],
    ht: NDArray[np.int64],
) -> tuple[NDArray[np.int64], float, int]:
    """A* on a ``rows x cols`` grid; returns (flat path in the unpadded grid, cost, expansions).

    The path is empty if the goal is unreachable. Works on a copy of the cost padded with
    one blocked cell on every side, so neighbour indices never leave the array; a blocked
    cell has cost ``inf``. The last seven arguments are work arrays of at least
    ``(rows + 2) * (cols + 2)`` elements (:class:`_Workspace`); their contents are ignored.

    The heap code is written out inline, and no array is ever reassigned: helper calls or
    a growing heap make numba reference-count the arrays (atomic increments) in the inner
    loop, which took half the run time.
    """
    w = cols + 2
    n = (rows + 2) * w
    inf = np.inf
    # pos[cell]: index in the heap, _UNSEEN or _CLOSED.
    cost_p[: w + 1] = inf
    pos[: w + 1] = _UNSEEN
    for i in range(rows):
        base = (i + 1) * w + 1
        for j in range(cols):
            if blocked[i, j]:
                cost_p[base + j] = inf
            elif use_cost:
                cost_p[base + j] = cost[i, j]
            else:
                cost_p[base + j] = 1.0
            pos[base + j] = _UNSEEN
        cost_p[base + cols] = inf  # east border, then west border of the next row
        cost_p[base + cols + 1] = inf
        pos[base + cols] = _UNSEEN
        pos[base + cols + 1] = _UNSEEN
    cost_p[n - w :] = inf
    pos[n - w :] = _UNSEEN

    # g and parent are valid where pos != _UNSEEN (parent: except at the start).
    # Indexed binary heap in parallel arrays with decrease-key: at most one entry per cell,
    # so no stale entries and a fixed capacity. The tag packs (push counter << 32 | cell):
    # one int64 gives both the last tie-break and the cell. A cell whose g improves gets a
    # new counter, exactly as if it had been pushed again, so cells are expanded in the
    # same order as with a lazy-deletion heap.

    start = (si + 1) * w + (sj + 1)
    goal = (gi + 1) * w + (gj + 1)
    g[start] = 0.0
    hf[0] = _octile(abs(si - gi), abs(sj - gj))
    hg[0] = 0.0
    ht[0] = start
    pos[start] = 0
    size = 1
    counter = 1
    expansions = 0
    found = False
    gi1 = gi + 1
    gj1 = gj + 1

    while size > 0:
        cur = ht[0] & _CELL_MASK
        cur_g = hg[0]
        pos[cur] = _CLOSED
        size -= 1
        if size > 0:
            # Sift the last entry down from the root.
            ef = hf[size]
            eg = hg[size]
            et = ht[size]
            k = 0
            child = 1
            while child < size:
                r = child + 1
                if r < size and _before(hf[r], hg[r], ht[r], hf[child], hg[child], ht[child]):
                    child = r
                if not _before(hf[child], hg[child], ht[child], ef, eg, et):
                    break
                hf[k] = hf[child]
                hg[k] = hg[child]
                ht[k] = ht[child]
                pos[ht[k] & _CELL_MASK] = k
                k = child
                child = 2 * k + 1
            hf[k] = ef
            hg[k] = eg
            ht[k] = et
            pos[et & _CELL_MASK] = k
        expansions += 1
        if cur == goal:
            found = True
            break

        ci = cur // w
        cj = cur - ci * w
        for d in range(8):
            nb = cur + _OFF_I[d] * w + _OFF_J[d]
            c = cost_p[nb]
            if c == inf:
                continue  # blocked
            p = pos[nb]
            if p == _CLOSED:
                continue
            if d >= 4 and (cost_p[cur + _OFF_I[d] * w] == inf or cost_p[cur + _OFF_J[d]] == inf):
                continue  # Corner cutting is forbidden.
            ng = cur_g + _STEP[d] * c
            if p != _UNSEEN and ng >= g[nb]:
                continue
            g[nb] = ng
            parent[nb] = cur
            # Octile heuristic (padding shifts both coordinates by one, so it cancels).
            ef = ng + _octile(abs(ci + _OFF_I[d] - gi1), abs(cj + _OFF_J[d] - gj1))
            eg = ng
            et = (np.int64(counter) << 32) | nb
            counter += 1
            if p == _UNSEEN:
                k = size
                size += 1
            else:
                k = p
            # Sift up (a new entry, or an improved one: f never increases) ...
            k0 = k
            while k > 0:
                q = (k - 1) >> 1
                if not _before(ef, eg, et, hf[q], hg[q], ht[q]):
                    break
                hf[k] = hf[q]
                hg[k] = hg[q]
                ht[k] = ht[q]
                pos[ht[k] & _CELL_MASK] = k
                k = q
            if k == k0 and p != _UNSEEN:
                # ... or down: f may round to its old value while g drops and the counter
                # grows, which makes the entry later in the order than before.
                child = 2 * k + 1
                while child < size:
                    r = child + 1
                    if r < size and _before(hf[r], hg[r], ht[r], hf[child], hg[child], ht[child]):
                        child = r
                    if not _before(hf[child], hg[child], ht[child], ef, eg, et):
                        break
                    hf[k] = hf[child]
                    hg[k] = hg[child]
                    ht[k] = ht[child]
                    pos[ht[k] & _CELL_MASK] = k
                    k = child
                    child = 2 * k + 1
            hf[k] = ef
            hg[k] = eg
            ht[k] = et
            pos[nb] = k

    if not found:
        return np.empty(0, dtype=np.int64), np.inf, expansions

    count = 1
    node = goal
    while node != start:
        node = parent[node]
        count += 1
    path = np.empty(count, dtype=np.int64)
    node = goal
    for t in range(count - 1, -1, -1):
        pi = node // w
        path[t] = (pi - 1) * cols + (node - pi * w - 1)
        node = parent[node]
    return path, g[goal], expansions


# --------------------------------------------------------------------------- public API


class _Workspace(threading.local):
    """Work arrays of :func:`_search`, kept between calls, one set per thread.

    Fresh multi-megabyte arrays cost a page fault per 4 KiB page on every call (about a
    fifth of a 512 x 512 search). Thread-local, so concurrent replans on executor threads
    never share them; a search never calls back into Python, so it cannot re-enter.
    """

    def __init__(self) -> None:
        self.size = -1
        self.grow(0)

    def grow(self, n: int) -> None:
        self.size = n
        self.cost_p = np.empty(n, dtype=np.float64)
        self.pos = np.empty(n, dtype=np.int32)
        self.g = np.empty(n, dtype=np.float64)
        self.parent = np.empty(n, dtype=np.int32)
        self.hf = np.empty(n, dtype=np.float64)
        self.hg = np.empty(n, dtype=np.float64)
        self.ht = np.empty(n, dtype=np.int64)

    def arrays(
        self,
    ) -> tuple[
        FloatArray,
        NDArray[np.int32],
        FloatArray,
        NDArray[np.int32],
        FloatArray,
        FloatArray,
        IntArray,
    ]:
        return self.cost_p, self.pos, self.g, self.parent, self.hf, self.hg, self.ht


_WORKSPACE = _Workspace()


def _workspace(n: int) -> _Workspace:
    """This thread's work arrays, grown to at least ``n`` cells."""
    if _WORKSPACE.size < n:
        _WORKSPACE.grow(n)
    return _WORKSPACE


def _no_path(reason: str, expansions: int = 0) -> AStarResult:
    return AStarResult(
        status=PathStatus.NO_PATH,
        path=np.empty((0, 2), dtype=np.int64),
        cost=math.inf,
        length_cells=math.inf,
        expansions=expansions,
        reason=reason,
    )


def path_length_cells(path: IntArray) -> float:
    """Octile geometric length of a cell path [cells] (1 per orthogonal, sqrt(2) per diagonal)."""
    if len(path) < 2:
        return 0.0
    steps = np.abs(np.diff(path, axis=0))
    n_diag = int(np.count_nonzero((steps[:, 0] != 0) & (steps[:, 1] != 0)))
    return float((len(steps) - n_diag) + SQRT2 * n_diag)


def astar(
    blocked: BoolArray,
    start: tuple[int, int],
    goal: tuple[int, int],
    cell_cost: FloatArray | None = None,
) -> AStarResult:
    """Shortest 8-connected path without corner cutting from ``start`` to ``goal``.

    Parameters
    ----------
    blocked
        Shape (rows, cols), True = impassable (occupied cells only; unknown is free).
    start, goal
        Cells ``(i, j)``. A blocked start is allowed; a blocked goal gives NO_PATH.
    cell_cost
        Optional per-cell cost, same shape, finite and >= 1; a step costs its length
        [cells] times the cost of the cell it enters. ``None`` = all ones.

    Returns
    -------
    AStarResult
        FOUND with the path, or NO_PATH with a reason (never raises for a missing path).

    Raises
    ------
    ValueError
        If ``blocked`` is not 2D or ``cell_cost`` has the wrong shape or values < 1.
    """
    grid = np.ascontiguousarray(blocked, dtype=np.bool_)
    if grid.ndim != 2:
        raise ValueError(f"blocked must be a 2D array, got shape {grid.shape}")
    rows, cols = grid.shape
    if cell_cost is None:
        cost = np.ones((1, 1), dtype=np.float64)
        use_cost = False
    else:
        cost = np.ascontiguousarray(cell_cost, dtype=np.float64)
        if cost.shape != grid.shape:
            raise ValueError(f"cell_cost shape {cost.shape} != blocked shape {grid.shape}")
        if not bool(np.all(np.isfinite(cost) & (cost >= 1.0))):
            raise ValueError("cell_cost must be finite and >= 1 everywhere")
        use_cost = True

    si, sj = int(start[0]), int(start[1])
    gi, gj = int(goal[0]), int(goal[1])
    if not (0 <= si < rows and 0 <= sj < cols):
        return _no_path(f"start {(si, sj)} is outside the {rows}x{cols} grid")
    if not (0 <= gi < rows and 0 <= gj < cols):
        return _no_path(f"goal {(gi, gj)} is outside the {rows}x{cols} grid")
    if grid[gi, gj]:
        return _no_path(f"goal {(gi, gj)} is blocked")

    work = _workspace((rows + 2) * (cols + 2))
    flat, total, expansions = _search(
        grid, cost, use_cost, rows, cols, si, sj, gi, gj, *work.arrays()
    )
    if flat.size == 0:
        return _no_path(f"goal {(gi, gj)} is unreachable from start {(si, sj)}", int(expansions))
    path = np.stack([flat // cols, flat % cols], axis=1).astype(np.int64)
    return AStarResult(
        status=PathStatus.FOUND,
        path=path,
        cost=float(total),
        length_cells=path_length_cells(path),
        expansions=int(expansions),
    )


def danger_cost(
    blocked: BoolArray, resolution_m: float, weight: float, radius_m: float
) -> FloatArray:
    """Per-cell "danger" cost for :func:`astar`, growing near obstacles.

    The COAA* paper adds a danger term to the A* cost but gives no formula; we define::

        d    = distance from the cell centre to the nearest blocked cell centre [m]
               (scipy.ndimage.distance_transform_edt(~blocked) * resolution_m)
        cost = 1 + weight * clip(1 - d / radius_m, 0, 1) ** 2

    The penalty is ``weight`` at an obstacle, falls off quadratically and vanishes beyond
    ``radius_m``, so paths keep clear of obstacles where there is room and still squeeze
    through gaps when there is not. The cost never drops below 1, so the octile heuristic
    stays admissible and A* stays optimal for the weighted cost.

    Parameters
    ----------
    blocked
        Shape (rows, cols), True = occupied.
    resolution_m
        Cell side [m], > 0.
    weight
        Extra cost at an obstacle [-], >= 0; 0 gives all ones.
    radius_m
        Distance at which the penalty reaches zero [m], > 0.
    """
    if not resolution_m > 0.0:
        raise ValueError(f"resolution_m must be > 0, got {resolution_m}")
    if not weight >= 0.0:
        raise ValueError(f"weight must be >= 0, got {weight}")
    if not radius_m > 0.0:
        raise ValueError(f"radius_m must be > 0, got {radius_m}")
    grid = np.asarray(blocked, dtype=np.bool_)
    if weight == 0.0 or not grid.any():
        return np.ones(grid.shape, dtype=np.float64)
    d_m = np.asarray(ndimage.distance_transform_edt(~grid), dtype=np.float64) * resolution_m
    closeness = np.clip(1.0 - d_m / radius_m, 0.0, 1.0)
    return np.asarray(1.0 + weight * closeness**2, dtype=np.float64)


# Below this reach [cells] the bounded transform beats the full one (measured on 512 x 512).
_BOUNDED_EDT_MAX_CELLS = 32


@njit(cache=True, nogil=True)
def _layers(
    d2: NDArray[np.int32] | NDArray[np.int64],
    exact2: int,
    resolution_m: float,
    block_below_m: float,
    weight: float,
    radius_m: float,
    want_cost: bool,
) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """Blocked cells and danger cost from squared clearances ``d2`` [cells^2].

    Cells with ``d2 > exact2`` are known to be beyond both ``block_below_m`` and
    ``radius_m``: unblocked, cost exactly 1. The others use the same float64 operations in
    the same order as the numpy expressions in :func:`danger_cost`, so the values are
    bit-identical.
    """
    rows, cols = d2.shape
    blocked = np.zeros((rows, cols), dtype=np.bool_)
    cost = np.ones((rows, cols) if want_cost else (0, 0), dtype=np.float64)
    for i in range(rows):
        for j in range(cols):
            q = d2[i, j]
            if q > exact2:
                continue
            clearance_m = math.sqrt(float(q)) * resolution_m
            blocked[i, j] = clearance_m < block_below_m
            if want_cost:
                x = min(max(1.0 - clearance_m / radius_m, 0.0), 1.0)
                cost[i, j] = 1.0 + weight * x * x
    return blocked, cost


def clearance_layers(
    occupied: BoolArray,
    resolution_m: float,
    block_below_m: float,
    weight: float,
    radius_m: float,
) -> tuple[BoolArray, FloatArray | None]:
    """The A* inputs from an occupancy grid: inflated cells and the danger cost.

    With ``d`` the distance from a cell centre to the nearest occupied cell centre [m]
    (Euclidean distance transform times ``resolution_m``; no occupied cell: infinite)::

        blocked = d < block_below_m
        cost    = 1 + weight * clip(1 - d / radius_m, 0, 1) ** 2   (None if weight == 0)

    Only distances below ``max(block_below_m, radius_m)`` matter, so the transform is
    computed exactly up to that reach only (:func:`~coaa_offboard.core.edt.squared_edt_bounded`)
    when the reach is small, in full otherwise. Values are bit-identical to computing ``d``
    with ``scipy.ndimage.distance_transform_edt`` on a grid with an occupied cell.

    Parameters
    ----------
    occupied
        Shape (rows, cols), True = occupied.
    resolution_m
        Cell side [m], > 0.
    block_below_m
        Cells closer than this to an occupied cell are blocked [m].
    weight
        Extra cost at an obstacle [-], >= 0.
    radius_m
        Distance at which the penalty reaches zero [m], > 0 (unused if ``weight`` is 0).
    """
    if not resolution_m > 0.0:
        raise ValueError(f"resolution_m must be > 0, got {resolution_m}")
    if not weight >= 0.0:
        raise ValueError(f"weight must be >= 0, got {weight}")
    want_cost = weight > 0.0
    if want_cost and not radius_m > 0.0:
        raise ValueError(f"radius_m must be > 0, got {radius_m}")
    grid = np.ascontiguousarray(occupied, dtype=np.bool_)
    if grid.ndim != 2:
        raise ValueError(f"occupied must be a 2D array, got shape {grid.shape}")
    if not grid.any():  # no obstacle: d is infinite everywhere
        ones = np.ones(grid.shape, dtype=np.float64) if want_cost else None
        return np.zeros(grid.shape, dtype=np.bool_), ones
    reach_m = max(block_below_m, radius_m) if want_cost else block_below_m
    # Two cells of margin: any distance above exact_cells is beyond the reach by more than
    # a cell, far beyond any rounding of the float comparisons.
    exact_cells = math.floor(max(reach_m, 0.0) / resolution_m) + 2
    if exact_cells <= _BOUNDED_EDT_MAX_CELLS:
        d2 = squared_edt_bounded(grid, exact_cells)
    else:
        d2 = squared_edt(grid)
    blocked, cost = _layers(
        d2,
        exact_cells * exact_cells,
        float(resolution_m),
        float(block_below_m),
        float(weight),
        float(radius_m),
        want_cost,
    )
    return blocked, (cost if want_cost else None)


def benchmark_grid(
    size: int = 512, seed: int = 0
) -> tuple[BoolArray, tuple[int, int], tuple[int, int]]:
    """A representative hard replan scene: ``(blocked, start, goal)``.

    About 20 % of the cells are covered by random rectangular blobs, and three long walls
    with a few narrow gaps cross the grid, so the search must detour. Start and goal are at
    opposite corners and are guaranteed connected (the scene is redrawn from the same
    seeded generator until they are). Used by the A* and planner benchmarks.
    """
    if size < 16:
        raise ValueError(f"size must be >= 16, got {size}")
    rng = np.random.default_rng(seed)
    start = (1, 1)
    goal = (size - 2, size - 2)
    for _ in range(100):
        blocked = np.zeros((size, size), dtype=np.bool_)
        max_blob = max(2, size // 32)
        while blocked.mean() < 0.17:
            i, j = rng.integers(0, size, 2)
            h, w = rng.integers(1, max_blob + 1, 2)
            blocked[i : i + h, j : j + w] = True
        # Long walls alternating vertical / horizontal, each with a few narrow gaps.
        thickness = max(1, size // 128)
        for k, pos in enumerate(np.linspace(0, size, 5)[1:-1].astype(int)):
            gaps = rng.integers(size // 8, size - size // 8, 3)
            wall = np.ones(size, dtype=np.bool_)
            for gap in gaps:
                wall[gap : gap + max(2, size // 64)] = False
            if k % 2 == 0:
                blocked[:, pos : pos + thickness] |= wall[:, None]
            else:
                blocked[pos : pos + thickness, :] |= wall[None, :]
        blocked[:3, :3] = False
        blocked[-3:, -3:] = False
        # 4-connected components: 4-connectivity implies a path with no corner cutting.
        labels, _ = ndimage.label(~blocked)
        if labels[start] == labels[goal]:
            return blocked, start, goal
    raise RuntimeError(f"could not draw a connected benchmark grid for seed {seed}")
