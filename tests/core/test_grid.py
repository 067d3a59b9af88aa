"""Occupancy map M_L: transforms, scan integration, persistence."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from coaa_offboard.core.grid import OccupancyGrid
from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.core.scan import Scan


def _grid(res: float = 0.5) -> OccupancyGrid:
    return OccupancyGrid(GridSpec(-20.0, -20.0, res, int(40 / res), int(40 / res)))


def _one_beam(range_m: float, angle_rad: float = 0.0, range_max_m: float = 10.0) -> Scan:
    return Scan(0.0, angle_rad, 0.0, 0.1, range_max_m, np.array([range_m], dtype=np.float32))


def test_world_cell_round_trip() -> None:
    spec = GridSpec(-10.0, 5.0, 0.25, 80, 40)
    i, j = spec.world_to_cell(np.array([-10.0, -9.76, 9.99]), np.array([5.0, 5.26, 14.99]))
    assert i.tolist() == [0, 0, 79]
    assert j.tolist() == [0, 1, 39]
    n, e = spec.cell_to_world(i, j)
    assert n.tolist() == [-9.875, -9.875, 9.875]
    assert e.tolist() == [5.125, 5.375, 14.875]


def test_beam_north_frees_cells_and_marks_endpoint() -> None:
    grid = _grid()
    grid.integrate_scan(_one_beam(5.2), 0.1, 0.1, yaw_rad=0.0, r_obs_m=10.0)
    spec = grid.spec
    hi, hj = spec.world_to_cell(5.3, 0.1)
    assert grid.occupied[hi, hj]
    assert int(np.count_nonzero(grid.occupied)) == 1
    for north in np.arange(0.3, 4.5, 0.5):
        i, j = spec.world_to_cell(north, 0.1)
        assert grid.observed[i, j] and not grid.occupied[i, j]
    # The cell before the return is its neighbour: frees leave it alone (grazing beams).
    before_i, before_j = spec.world_to_cell(4.8, 0.1)
    assert not grid.observed[before_i, before_j]
    beyond_i, beyond_j = spec.world_to_cell(6.3, 0.1)
    assert not grid.observed[beyond_i, beyond_j]


def test_yaw_rotates_beam_to_east() -> None:
    grid = _grid()
    grid.integrate_scan(_one_beam(4.1), 0.1, 0.1, yaw_rad=np.pi / 2, r_obs_m=10.0)
    i, j = grid.spec.world_to_cell(0.1, 4.2)
    assert grid.occupied[i, j]


def test_max_range_marks_only_free_and_r_obs_cuts() -> None:
    grid = _grid()
    grid.integrate_scan(_one_beam(np.inf), 0.1, 0.1, 0.0, r_obs_m=10.0)
    assert not grid.occupied.any()
    i, j = grid.spec.world_to_cell(9.6, 0.1)
    assert grid.observed[i, j]
    grid2 = _grid()
    grid2.integrate_scan(_one_beam(8.0, range_max_m=15.0), 0.1, 0.1, 0.0, r_obs_m=6.0)
    assert not grid2.occupied.any()  # the hit lies beyond R_OBS
    far_i, _ = grid2.spec.world_to_cell(6.6, 0.1)
    assert not grid2.observed[far_i, :].any()


def test_invalid_ranges_are_ignored() -> None:
    grid = _grid()
    ranges = np.array([np.nan, -1.0, 0.01, -np.inf], dtype=np.float32)
    scan = Scan(0.0, 0.0, np.pi / 2, 0.1, 10.0, ranges)
    assert grid.integrate_scan(scan, 0.0, 0.0, 0.0, 10.0) == 0
    assert not grid.observed.any()


def test_mount_offset_moves_the_origin() -> None:
    grid = _grid()
    scan = Scan(0.0, np.pi / 2, 0.0, 0.1, 10.0, np.array([3.0]), mount_forward_m=2.0)
    grid.integrate_scan(scan, 0.1, 0.1, 0.0, 10.0)  # sensor at (2.1, 0.1), beam to the right
    i, j = grid.spec.world_to_cell(2.1, 3.1)
    assert grid.occupied[i, j]


def test_full_scan_of_a_ring_marks_the_ring() -> None:
    grid = _grid(0.25)
    n = 360
    scan = Scan(0.0, -np.pi, 2 * np.pi / n, 0.1, 10.0, np.full(n, 6.0))
    grid.integrate_scan(scan, 0.0, 0.0, 0.3, 10.0)
    ii, jj = np.nonzero(grid.occupied)
    cn, ce = grid.spec.cell_to_world(ii, jj)
    radius = np.hypot(cn, ce)
    assert ii.size > 100
    assert np.all(np.abs(radius - 6.0) < 0.4)
    ci, cj = grid.spec.world_to_cell(np.array([0.0, 3.0, -4.0]), np.array([0.0, 2.0, -1.0]))
    assert np.all(grid.observed[ci, cj]) and not np.any(grid.occupied[ci, cj])


def test_repeated_free_passes_clear_a_stale_obstacle() -> None:
    grid = _grid()
    grid.integrate_scan(_one_beam(3.1), 0.1, 0.1, 0.0, 10.0)
    i, j = grid.spec.world_to_cell(3.3, 0.1)
    assert grid.occupied[i, j]
    version = grid.version
    for _ in range(3):
        grid.integrate_scan(_one_beam(8.0), 0.1, 0.1, 0.0, 10.0)
    assert not grid.occupied[i, j]
    assert grid.version > version


def test_save_and_load_prior(tmp_path: Path) -> None:
    grid = _grid()
    n = 90
    scan = Scan(0.0, -np.pi / 4, np.pi / 2 / n, 0.1, 10.0, np.full(n, 5.0))
    grid.integrate_scan(scan, 0.0, 0.0, 0.0, 10.0)
    path = tmp_path / "learned.yaml"
    grid.save(path)
    fresh = _grid()
    fresh.load_prior(path)
    assert np.array_equal(fresh.occupied, grid.occupied)
    assert np.array_equal(fresh.observed, grid.observed)
    # A coarser grid elsewhere still gets the obstacles at the right place.
    coarse = OccupancyGrid(GridSpec(-10.0, -10.0, 1.0, 20, 20))
    coarse.load_prior(path)
    ii, jj = np.nonzero(coarse.occupied)
    cn, ce = coarse.spec.cell_to_world(ii, jj)
    assert ii.size > 0 and np.all(np.abs(np.hypot(cn, ce) - 5.0) < 1.3)


def test_mark_occupied_rejects_wrong_shape() -> None:
    grid = _grid()
    with pytest.raises(ValueError, match="shape"):
        grid.mark_occupied(np.zeros((3, 3), dtype=bool))


def test_compiled_free_marking_matches_numpy_sampling() -> None:
    """The compiled kernel marks exactly the cells under points every half cell."""
    from coaa_offboard.core.raster import mark_samples

    rng = np.random.default_rng(5)
    for _ in range(50):
        n_beams = 36
        x0, y0 = rng.uniform(10, 11, 2)
        ang = rng.uniform(-np.pi, np.pi, n_beams)
        length = rng.uniform(0, 9, n_beams)
        mask = np.zeros((21, 21), dtype=bool)
        mark_samples(mask, x0, y0, np.cos(ang), np.sin(ang), length, 0.5)
        ref = np.zeros_like(mask)
        for a, ln in zip(ang, length, strict=True):
            t = (np.arange(int(np.ceil(ln / 0.5)) + 1) + 0.5) * 0.5
            t = t[t < ln]
            ref[
                np.floor(x0 + np.cos(a) * t).astype(int), np.floor(y0 + np.sin(a) * t).astype(int)
            ] = True
        assert np.array_equal(mask, ref)


def test_return_on_a_cell_boundary_marks_the_obstacle_side() -> None:
    """A wall whose surface lies exactly on a cell boundary: every return must mark the
    cell behind the surface, never the free cell in front of it."""
    grid = _grid()  # cells of 0.5 m from -20 m: 5.0 m is a boundary
    n = 31
    angles = np.linspace(-0.5, 0.5, n)
    # Sensor at north 0.1 m, wall surface at north 5.0; returns a few ulps short of the
    # surface, as a ray caster's rounding gives them.
    ranges = 4.9 / np.cos(angles) - 1e-12
    scan = Scan(0.0, float(angles[0]), float(angles[1] - angles[0]), 0.1, 10.0, ranges)
    grid.integrate_scan(scan, 0.1, 0.0, 0.0, 10.0)
    ii, _ = np.nonzero(grid.occupied)
    cn, _ = grid.spec.cell_to_world(ii, np.zeros_like(ii))
    assert ii.size > 0
    assert np.all(cn == 5.25)  # the cell [5.0, 5.5), behind the surface


def test_beams_grazing_a_wall_do_not_wear_it_away() -> None:
    """Flying along a grid-aligned wall, beams that meet it at a shallow angle cross the
    corners of its surface cells before their own return; those frees cleared known wall
    cells (each a gap A* would plan through). Frees no longer touch the neighbours of a
    scan's returns, and no wall cell, once seen, is ever cleared."""
    from coaa_offboard.sim.rangefinder import RangefinderParams, simulate_scan
    from coaa_offboard.sim.world import World

    spec = GridSpec(-20.0, -20.0, 0.1, 400, 400)
    ii, jj = np.meshgrid(np.arange(400), np.arange(400), indexing="ij")
    n, e = spec.cell_to_world(ii, jj)
    world = World("wall", spec, (e > 5.0) & (e < 6.0) & (np.abs(n) < 15.0), (0.0, 0.0), (0.0, 0.0))
    grid = _grid()
    seen = np.zeros(grid.spec.shape, dtype=bool)
    cleared = 0
    for k, north in enumerate(np.arange(-10.0, 10.0, 0.25)):
        scan = simulate_scan(world, north, 2.3, 0.1 * k, RangefinderParams(), 0.0)
        grid.integrate_scan(scan, north, 2.3, 0.1 * k, r_obs_m=10.0)
        cleared += int(np.count_nonzero(seen & ~grid.occupied))
        seen |= grid.occupied
    assert seen.sum() > 20
    assert cleared == 0
