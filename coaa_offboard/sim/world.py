"""Ground-truth world of the simulator: a fine occupancy grid plus a suggested mission.

The world is what the simulated rangefinder sees and what collisions are checked against; the
planner never reads it. Frames and grid indexing follow ``coaa_offboard/core/gridspec.py``
(local NED metres, arrays ``[i = north, j = east]``). Everything outside the grid is free.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from coaa_offboard.core.gridspec import GridSpec

PointNE = tuple[float, float]
"""A horizontal NED position (north_m, east_m) [m]."""


@dataclass(frozen=True, eq=False)
class World:
    """A ground-truth world.

    Parameters
    ----------
    name
        Short identifier (used in benchmark tables).
    spec
        Grid geometry; fine resolution (0.1-0.25 m for generated worlds).
    blocked
        ``[i, j]`` bool array of ``spec.shape``; True is an obstacle at flight height.
    start, goal
        Suggested take-off and target positions (north_m, east_m) [m].
    waypoints
        Suggested intermediate waypoints flown in order between start and goal [m].
    description
        One line for people.
    """

    name: str
    spec: GridSpec
    blocked: NDArray[np.bool_]
    start: PointNE
    goal: PointNE
    waypoints: tuple[PointNE, ...] = field(default=())
    description: str = ""

    def __post_init__(self) -> None:
        if self.blocked.shape != self.spec.shape or self.blocked.dtype != np.bool_:
            raise ValueError(
                f"blocked must be a bool array of shape {self.spec.shape}, "
                f"got {self.blocked.dtype} {self.blocked.shape}"
            )
        view = np.ascontiguousarray(self.blocked).view()
        view.setflags(write=False)
        object.__setattr__(self, "blocked", view)

    @property
    def size_m(self) -> tuple[float, float]:
        """Extent (north, east) of the grid [m]."""
        res = self.spec.resolution_m
        return (self.spec.n_rows * res, self.spec.n_cols * res)

    @property
    def mission(self) -> tuple[PointNE, ...]:
        """Start, waypoints and goal in flight order [m]."""
        return (self.start, *self.waypoints, self.goal)

    def is_blocked_at(
        self, north_m: NDArray[np.float64] | float, east_m: NDArray[np.float64] | float
    ) -> NDArray[np.bool_]:
        """True where a NED point lies in an obstacle cell (outside the grid is free)."""
        i, j = self.spec.world_to_cell(north_m, east_m)
        inside = self.spec.contains(i, j)
        ic = np.clip(i, 0, self.spec.n_rows - 1)
        jc = np.clip(j, 0, self.spec.n_cols - 1)
        return np.asarray(inside & self.blocked[ic, jc])

    @cached_property
    def _nearest_blocked(self) -> tuple[NDArray[np.int64], NDArray[np.int64]] | None:
        """For every cell, the indices of the nearest blocked cell (by centre distance)."""
        if not self.blocked.any():
            return None
        _, idx = ndimage.distance_transform_edt(~self.blocked, return_indices=True)
        return idx[0].astype(np.int64), idx[1].astype(np.int64)

    @cached_property
    def free_distance_cells(self) -> NDArray[np.float64]:
        """Euclidean distance [cells] from each cell centre to the nearest blocked centre."""
        if not self.blocked.any():
            return np.full(self.spec.shape, np.inf)
        dist: NDArray[np.float64] = ndimage.distance_transform_edt(~self.blocked)
        return dist

    def clearance_m(
        self, north_m: NDArray[np.float64] | float, east_m: NDArray[np.float64] | float
    ) -> NDArray[np.float64]:
        """Distance [m] from NED points to the nearest obstacle cell (0 inside one).

        Exact distance to the square of the nearest blocked cell among those nearest to the
        point's cell and its 8 neighbours (from a cached Euclidean distance transform); the
        error is a small fraction of a cell. Outside the grid it is the lower bound
        ``hypot(distance to the grid, clearance at the nearest grid point)``. ``inf`` in a
        world without obstacles.
        """
        n = np.atleast_1d(np.asarray(north_m, dtype=np.float64))
        e = np.atleast_1d(np.asarray(east_m, dtype=np.float64))
        n, e = np.broadcast_arrays(n, e)
        nearest = self._nearest_blocked
        if nearest is None:
            out = np.full(n.shape, np.inf)
            return out if np.ndim(north_m) or np.ndim(east_m) else out.reshape(())
        spec = self.spec
        res = spec.resolution_m
        n_lo, e_lo = spec.origin_n_m, spec.origin_e_m
        n_hi, e_hi = n_lo + spec.n_rows * res, e_lo + spec.n_cols * res
        eps = 1e-9 * res
        nc = np.clip(n, n_lo, n_hi - eps)
        ec = np.clip(e, e_lo, e_hi - eps)
        outside = np.hypot(n - nc, e - ec)
        i, j = spec.world_to_cell(nc, ec)
        best = np.full(n.shape, np.inf)
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                ii = np.clip(i + di, 0, spec.n_rows - 1)
                jj = np.clip(j + dj, 0, spec.n_cols - 1)
                bi, bj = nearest[0][ii, jj], nearest[1][ii, jj]
                # Distance from the point to the square of cell (bi, bj).
                cn0 = n_lo + bi * res
                ce0 = e_lo + bj * res
                dn = np.maximum(np.maximum(cn0 - nc, nc - (cn0 + res)), 0.0)
                de = np.maximum(np.maximum(ce0 - ec, ec - (ce0 + res)), 0.0)
                best = np.minimum(best, np.hypot(dn, de))
        result: NDArray[np.float64] = np.hypot(best, outside)
        return result if np.ndim(north_m) or np.ndim(east_m) else result.reshape(())

    def segment_collides(self, p0: PointNE, p1: PointNE, radius_m: float) -> bool:
        """True if a disc of ``radius_m`` swept from ``p0`` to ``p1`` touches an obstacle.

        Samples the segment every quarter cell (plus both ends); a sample collides when its
        clearance is below ``radius_m``.
        """
        length = math.hypot(p1[0] - p0[0], p1[1] - p0[1])
        n_steps = max(1, math.ceil(length / (0.25 * self.spec.resolution_m)))
        t = np.linspace(0.0, 1.0, n_steps + 1)
        n = p0[0] + t * (p1[0] - p0[0])
        e = p0[1] + t * (p1[1] - p0[1])
        return bool(np.any(self.clearance_m(n, e) < radius_m))

    def free_space_mask(self, radius_m: float) -> NDArray[np.bool_]:
        """Cells whose centre is at least ``radius_m`` from every obstacle (conservative).

        Uses centre-to-centre distance minus half a cell diagonal, so a True cell is free for
        a disc of ``radius_m`` anywhere near its centre.
        """
        res = self.spec.resolution_m
        mask: NDArray[np.bool_] = (
            self.free_distance_cells * res - res * math.sqrt(0.5) >= radius_m
        ) & ~self.blocked
        return mask

    def reachable(self, a: PointNE, b: PointNE, radius_m: float) -> bool:
        """True if a disc of ``radius_m`` can move from ``a`` to ``b`` inside the grid.

        4-connected flood fill of :meth:`free_space_mask`; both points must be in the grid.
        """
        labels, _ = ndimage.label(self.free_space_mask(radius_m))
        ia, ja = self.spec.world_to_cell(a[0], a[1])
        ib, jb = self.spec.world_to_cell(b[0], b[1])
        if not (self.spec.contains(ia, ja) and self.spec.contains(ib, jb)):
            return False
        la, lb = int(labels[ia, ja]), int(labels[ib, jb])
        return la != 0 and la == lb
