"""The one grid convention of the project (see docs/frames.md).

World frame: local NED, metres, x = north, y = east, origin at the take-off point.
A grid is a 2D array indexed ``[i, j]`` with ``i`` the north index (row) and ``j`` the east
index (column). Cell ``(i, j)`` covers ``[origin_n + i*res, origin_n + (i+1)*res)`` north and
``[origin_e + j*res, origin_e + (j+1)*res)`` east; its centre is at half a cell in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class GridSpec:
    """Geometry of a grid: where it is, how fine, how large.

    Parameters
    ----------
    origin_n_m, origin_e_m
        NED position of the grid's corner (the low-north, low-east corner of cell (0, 0)) [m].
    resolution_m
        Side of one square cell [m].
    n_rows, n_cols
        Number of cells north (i) and east (j).
    """

    origin_n_m: float
    origin_e_m: float
    resolution_m: float
    n_rows: int
    n_cols: int

    def __post_init__(self) -> None:
        if not (self.resolution_m > 0.0 and np.isfinite(self.resolution_m)):
            raise ValueError(f"resolution_m must be positive and finite, got {self.resolution_m}")
        if self.n_rows <= 0 or self.n_cols <= 0:
            raise ValueError(f"grid shape must be positive, got {self.n_rows}x{self.n_cols}")

    @property
    def shape(self) -> tuple[int, int]:
        return (self.n_rows, self.n_cols)

    @classmethod
    def covering(
        cls,
        north_min_m: float,
        north_max_m: float,
        east_min_m: float,
        east_max_m: float,
        resolution_m: float,
    ) -> GridSpec:
        """The smallest grid of the given resolution covering a NED box [m]."""
        n_rows = max(1, int(np.ceil((north_max_m - north_min_m) / resolution_m)))
        n_cols = max(1, int(np.ceil((east_max_m - east_min_m) / resolution_m)))
        return cls(north_min_m, east_min_m, resolution_m, n_rows, n_cols)

    def world_to_cell(
        self, north_m: FloatArray | float, east_m: FloatArray | float
    ) -> tuple[IntArray, IntArray]:
        """Cell indices (i, j) containing NED points (may lie outside the grid)."""
        i = np.floor((np.asarray(north_m, dtype=np.float64) - self.origin_n_m) / self.resolution_m)
        j = np.floor((np.asarray(east_m, dtype=np.float64) - self.origin_e_m) / self.resolution_m)
        return i.astype(np.int64), j.astype(np.int64)

    def cell_to_world(self, i: IntArray | int, j: IntArray | int) -> tuple[FloatArray, FloatArray]:
        """NED centres [m] of cells (i, j)."""
        n = self.origin_n_m + (np.asarray(i, dtype=np.float64) + 0.5) * self.resolution_m
        e = self.origin_e_m + (np.asarray(j, dtype=np.float64) + 0.5) * self.resolution_m
        return n, e

    def contains(self, i: IntArray | int, j: IntArray | int) -> NDArray[np.bool_]:
        """True where (i, j) is a cell of the grid."""
        i_a = np.asarray(i)
        j_a = np.asarray(j)
        return (i_a >= 0) & (i_a < self.n_rows) & (j_a >= 0) & (j_a < self.n_cols)
