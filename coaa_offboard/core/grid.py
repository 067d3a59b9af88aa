"""The local occupancy map M_L of COAA*, learned from range scans.

The paper assumes an occupancy grid M_L(x, y) that is updated from what the vehicle
perceives within the observation radius R_OBS, so that M_L -> M_G as the vehicle flies
("COAA* algorithm architecture"). This module keeps it as log-odds per cell:

* cells along each beam get ``log_odds_free`` (once per scan, however many beams cross them),
* the cell of a beam's endpoint gets ``log_odds_hit`` (hits win over frees in the same scan),
* max-range returns only free space, and nothing beyond R_OBS is touched.

A cell is *occupied* above ``occupied_threshold``, *unknown* if never observed, else *free*.
Integration is one compiled call per scan: all beams are sampled at half-cell steps inside
a local window around the sensor (:func:`coaa_offboard.core.raster.mark_samples`), then the
window is applied to the map with numpy.
Grid convention: :mod:`coaa_offboard.core.gridspec`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.core.raster import mark_samples
from coaa_offboard.core.scan import Scan

_EIGHT = np.ones((3, 3), dtype=bool)


@dataclass(frozen=True)
class LogOddsModel:
    """Log-odds increments and thresholds of the occupancy update [dimensionless]."""

    log_odds_hit: float = 0.85
    log_odds_free: float = -0.4
    clamp_min: float = -2.0
    clamp_max: float = 3.5
    occupied_threshold: float = 0.5


class OccupancyGrid:
    """Log-odds occupancy grid over a fixed NED box.

    Parameters
    ----------
    spec
        Grid geometry.
    model
        Log-odds increments and thresholds.
    """

    def __init__(self, spec: GridSpec, model: LogOddsModel | None = None) -> None:
        self.spec = spec
        self.model = model or LogOddsModel()
        self.log_odds = np.zeros(spec.shape, dtype=np.float32)
        self.observed = np.zeros(spec.shape, dtype=bool)
        self.occupied = np.zeros(spec.shape, dtype=bool)
        self.version = 0
        """Incremented whenever the set of occupied cells changes."""

    # ------------------------------------------------------------------ queries
    @property
    def unknown(self) -> NDArray[np.bool_]:
        return ~self.observed

    def occupancy_int8(self) -> NDArray[np.int8]:
        """ROS-style trinary occupancy: -1 unknown, 0 free, 100 occupied."""
        out = np.full(self.spec.shape, -1, dtype=np.int8)
        out[self.observed] = 0
        out[self.occupied] = 100
        return out

    def is_occupied_at(self, north_m: float, east_m: float) -> bool:
        i, j = self.spec.world_to_cell(north_m, east_m)
        if not bool(self.spec.contains(i, j)):
            return False
        return bool(self.occupied[int(i), int(j)])

    # ------------------------------------------------------------------ updates
    def integrate_scan(
        self,
        scan: Scan,
        north_m: float,
        east_m: float,
        yaw_rad: float,
        r_obs_m: float,
    ) -> int:
        """Integrate one scan taken at a vehicle pose; return the number of cells touched.

        Parameters
        ----------
        scan
            The scan; see :mod:`coaa_offboard.core.scan` for angles and invalid ranges.
        north_m, east_m, yaw_rad
            Vehicle pose in NED [m, m, rad].
        r_obs_m
            Observation radius R_OBS: nothing beyond it is marked [m].
        """
        res = self.spec.resolution_m
        cos_y, sin_y = np.cos(yaw_rad), np.sin(yaw_rad)
        # Sensor origin: body (forward, right) rotated into NED by yaw.
        sn = north_m + cos_y * scan.mount_forward_m - sin_y * scan.mount_right_m
        se = east_m + sin_y * scan.mount_forward_m + cos_y * scan.mount_right_m

        ranges = np.asarray(scan.ranges_m, dtype=np.float64)
        with np.errstate(invalid="ignore"):
            valid = ~np.isnan(ranges) & (ranges >= scan.range_min_m)
        if not np.any(valid):
            return 0
        reach_m = min(scan.range_max_m, r_obs_m)
        r = ranges[valid]
        is_hit = (r < scan.range_max_m) & (r <= r_obs_m)
        free_len = np.minimum(r, reach_m)
        bearing = yaw_rad + scan.body_angles_rad()[valid]
        dn, de = np.cos(bearing), np.sin(bearing)

        # Local window of cells around the sensor that any beam can reach.
        half = int(np.ceil(reach_m / res)) + 1
        ci, cj = self.spec.world_to_cell(sn, se)
        i0, j0 = int(ci) - half, int(cj) - half
        size = 2 * half + 1
        hit_mask = np.zeros((size, size), dtype=bool)
        free_mask = np.zeros((size, size), dtype=bool)

        # Cells under points every half cell along each beam (compiled, all beams in one
        # call); the end cell of a hit is taken back below.
        x0 = (sn - self.spec.origin_n_m) / res - i0
        y0 = (se - self.spec.origin_e_m) / res - j0
        mark_samples(free_mask, x0, y0, dn, de, free_len / res, 0.5)

        if np.any(is_hit):
            # A return lies on the obstacle's surface; a tenth of a cell further along the
            # beam is inside it. Without the nudge, a surface on a cell boundary (grid-aligned
            # walls) put returns on the free side by rounding, and the wall never settled.
            r_in = r[is_hit] + 0.1 * res
            hn = sn + dn[is_hit] * r_in
            he = se + de[is_hit] * r_in
            hi, hj = self.spec.world_to_cell(hn, he)
            hi, hj = np.clip(hi - i0, 0, size - 1), np.clip(hj - j0, 0, size - 1)
            hit_mask[hi, hj] = True
            # Nor do frees touch a hit's 8 neighbours: a beam grazing a wall crosses the
            # corners of its surface cells, and those frees wore known walls away
            # (measured: 176 wall cells cleared in one MovingAI room flight, each a
            # "door" A* then planned through).
            free_mask &= ~ndimage.binary_dilation(hit_mask, structure=_EIGHT)

        # Clip the window to the grid and apply.
        gi0, gj0 = max(i0, 0), max(j0, 0)
        gi1, gj1 = min(i0 + size, self.spec.n_rows), min(j0 + size, self.spec.n_cols)
        if gi0 >= gi1 or gj0 >= gj1:
            return 0
        wi, wj = slice(gi0 - i0, gi1 - i0), slice(gj0 - j0, gj1 - j0)
        gi, gj = slice(gi0, gi1), slice(gj0, gj1)
        fm, hm = free_mask[wi, wj], hit_mask[wi, wj]
        m = self.model
        lo = self.log_odds[gi, gj]
        lo += np.where(hm, m.log_odds_hit, np.where(fm, m.log_odds_free, 0.0)).astype(np.float32)
        np.clip(lo, m.clamp_min, m.clamp_max, out=lo)
        touched = fm | hm
        self.observed[gi, gj] |= touched
        occ_before = self.occupied[gi, gj]
        occ_after = lo > m.occupied_threshold
        if not np.array_equal(occ_before, occ_after):
            self.occupied[gi, gj] = occ_after
            self.version += 1
        return int(np.count_nonzero(touched))

    def mark_occupied(self, blocked: NDArray[np.bool_]) -> None:
        """Mark cells as known occupied (e.g. from a prior map); others are left alone."""
        if blocked.shape != self.spec.shape:
            raise ValueError(f"mask shape {blocked.shape} != grid shape {self.spec.shape}")
        self.log_odds[blocked] = self.model.clamp_max
        self.observed |= blocked
        self.occupied |= blocked
        self.version += 1

    # ------------------------------------------------------------------ persistence
    def save(self, path_yaml: str | Path) -> None:
        """Save as a ROS ``map_server`` map (YAML + PGM), for a later flight's prior map."""
        from coaa_offboard.core.mapio import save_map_server

        save_map_server(Path(path_yaml), self.occupancy_int8(), self.spec)

    def load_prior(self, path_yaml: str | Path) -> None:
        """Merge a ``map_server`` map learned by an earlier flight into this grid.

        The prior is resampled onto this grid's cells by nearest cell centre, so the two grids
        need not share origin or resolution. Free and occupied cells of the prior become known.
        """
        from coaa_offboard.core.mapio import load_map_server

        occ, prior_spec = load_map_server(Path(path_yaml))
        ii, jj = np.meshgrid(
            np.arange(self.spec.n_rows), np.arange(self.spec.n_cols), indexing="ij"
        )
        n, e = self.spec.cell_to_world(ii, jj)
        pi, pj = prior_spec.world_to_cell(n, e)
        inside = prior_spec.contains(pi, pj)
        values = np.full(self.spec.shape, -1, dtype=np.int16)
        values[inside] = occ[pi[inside], pj[inside]]
        free = values == 0
        occupied = values > 50
        self.log_odds[free] = self.model.clamp_min
        self.log_odds[occupied] = self.model.clamp_max
        self.observed |= free | occupied
        self.occupied = self.log_odds > self.model.occupied_threshold
        self.version += 1
