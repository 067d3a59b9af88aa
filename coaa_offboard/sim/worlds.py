"""Seeded world generators for the simulator and the benchmarks (see docs/worlds.md).

- :func:`palm_estate`: oil palms on a triangular grid with harvesting paths (paper Fig. 6, 9).
- :func:`factory_floor`: a production hall, offices and a racked warehouse (paper Fig. 5, 8).
- :func:`random_map`: the four kinds of the paper's Phase 2 maps (Fig. 7), one maze-like.
- :func:`from_movingai`, :func:`from_map_server`: worlds from benchmark or ROS map files.
- :func:`build_world`: any of the above from a mission file's ``world:`` mapping.

Every generator is a pure function of its arguments; randomness comes only from
``np.random.default_rng(seed)``. Positions are local NED (north_m, east_m) with the grid's
low corner at (0, 0).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.core.mapio import OCCUPIED, UNKNOWN, load_map_server
from coaa_offboard.core.movingai import load_map, packaged_map_dir
from coaa_offboard.errors import ConfigError
from coaa_offboard.sim.world import PointNE, World

VEHICLE_RADIUS_M = 0.5
"""Radius for which every generated start/waypoint/goal chain is guaranteed reachable [m]."""

RANDOM_KINDS = ("scattered", "blocks", "forest", "maze")


# --------------------------------------------------------------------------- rasterising


class _Canvas:
    """A bool grid being drawn on; a cell is blocked when its centre is inside a shape."""

    def __init__(self, spec: GridSpec) -> None:
        self.spec = spec
        self.blocked = np.zeros(spec.shape, dtype=np.bool_)

    def _index_range(self, lo_m: float, hi_m: float, origin_m: float, n: int) -> slice:
        res = self.spec.resolution_m
        lo = max(0, math.ceil((lo_m - origin_m) / res - 0.5))
        hi = min(n - 1, math.floor((hi_m - origin_m) / res - 0.5))
        return slice(lo, max(lo, hi + 1))

    def rect(self, n0: float, n1: float, e0: float, e1: float, value: bool = True) -> None:
        """Fill the box [n0, n1] x [e0, e1] [m]."""
        si = self._index_range(min(n0, n1), max(n0, n1), self.spec.origin_n_m, self.spec.n_rows)
        sj = self._index_range(min(e0, e1), max(e0, e1), self.spec.origin_e_m, self.spec.n_cols)
        self.blocked[si, sj] = value

    def disc(self, n: float, e: float, radius_m: float, value: bool = True) -> None:
        """Fill the disc of ``radius_m`` around (n, e) [m]."""
        si = self._index_range(n - radius_m, n + radius_m, self.spec.origin_n_m, self.spec.n_rows)
        sj = self._index_range(e - radius_m, e + radius_m, self.spec.origin_e_m, self.spec.n_cols)
        if si.start >= si.stop or sj.start >= sj.stop:
            return
        cn, ce = self.spec.cell_to_world(
            np.arange(si.start, si.stop)[:, None], np.arange(sj.start, sj.stop)[None, :]
        )
        inside = (cn - n) ** 2 + (ce - e) ** 2 <= radius_m**2
        if value:
            self.blocked[si, sj] |= inside
        else:
            self.blocked[si, sj] &= ~inside

    def corridor(self, p0: PointNE, p1: PointNE, half_width_m: float) -> None:
        """Clear a straight corridor of ``half_width_m`` from p0 to p1 [m]."""
        length = math.hypot(p1[0] - p0[0], p1[1] - p0[1])
        n_steps = max(1, math.ceil(length / (0.5 * half_width_m)))
        for t in np.linspace(0.0, 1.0, n_steps + 1):
            self.disc(p0[0] + t * (p1[0] - p0[0]), p0[1] + t * (p1[1] - p0[1]), half_width_m, False)

    def outer_wall(self, thickness_m: float) -> None:
        n_m = self.spec.n_rows * self.spec.resolution_m
        e_m = self.spec.n_cols * self.spec.resolution_m
        on, oe = self.spec.origin_n_m, self.spec.origin_e_m
        self.rect(on, on + thickness_m, oe, oe + e_m)
        self.rect(on + n_m - thickness_m, on + n_m, oe, oe + e_m)
        self.rect(on, on + n_m, oe, oe + thickness_m)
        self.rect(on, on + n_m, oe + e_m - thickness_m, oe + e_m)


def _check(ok: bool, field: str, expected: str, value: object) -> None:
    if not ok:
        raise ConfigError(f"{field} must be {expected}, got {value!r}")


def _chain_reachable(world: World, radius_m: float) -> bool:
    legs = world.mission
    return all(world.reachable(a, b, radius_m) for a, b in itertools.pairwise(legs))


def _best_free_near(
    world_blocked: NDArray[np.bool_], spec: GridSpec, p: PointNE, search_m: float
) -> PointNE:
    """The cell centre within ``search_m`` of ``p`` farthest from any obstacle."""
    dist = ndimage.distance_transform_edt(~world_blocked) if world_blocked.any() else None
    i, j = spec.world_to_cell(p[0], p[1])
    r = max(1, int(search_m / spec.resolution_m))
    i0, i1 = max(0, int(i) - r), min(spec.n_rows, int(i) + r + 1)
    j0, j1 = max(0, int(j) - r), min(spec.n_cols, int(j) + r + 1)
    if dist is None or i0 >= i1 or j0 >= j1:
        ci = int(np.clip(i, 0, spec.n_rows - 1))
        cj = int(np.clip(j, 0, spec.n_cols - 1))
    else:
        window = dist[i0:i1, j0:j1]
        wi, wj = np.unravel_index(int(np.argmax(window)), window.shape)
        ci, cj = int(wi) + i0, int(wj) + j0
    n, e = spec.cell_to_world(ci, cj)
    return (float(n), float(e))


# --------------------------------------------------------------------------- palm estate


@dataclass(frozen=True, eq=False)
class PalmLayout:
    """Planting sites of a palm estate.

    Parameters
    ----------
    sites_m
        (N, 2) planting positions (north, east) after jitter [m].
    present
        (N,) False where the palm is missing.
    frond_radius_m
        (N,) radius of each palm's frond obstacle at flight height [m].
    row
        (N,) planting row index of each site (rows run east-west).
    blocks_m
        Planted blocks between harvesting paths, as (n0, n1, e0, e1) boxes [m]; each holds
        exactly ``rows_in_block * cols`` sites (one lattice cell ``spacing * pitch`` each).
    size_m
        Extent (north, east) of the estate including the margin [m].
    """

    sites_m: NDArray[np.float64]
    present: NDArray[np.bool_]
    frond_radius_m: NDArray[np.float64]
    row: NDArray[np.int64]
    blocks_m: tuple[tuple[float, float, float, float], ...]
    size_m: tuple[float, float]

    @property
    def planted_area_m2(self) -> float:
        return float(sum((b[1] - b[0]) * (b[3] - b[2]) for b in self.blocks_m))


def palm_layout(
    seed: int = 0,
    rows: int = 10,
    cols: int = 10,
    spacing_m: float = 9.0,
    frond_radius_m: float = 1.2,
    path_every_rows: int = 4,
    path_width_m: float = 4.0,
    missing_prob: float = 0.03,
    jitter_m: float = 0.3,
    margin_m: float = 8.0,
) -> PalmLayout:
    """Planting sites on a triangular grid (see :func:`palm_estate` for the parameters)."""
    _check(rows >= 1, "palm_estate.rows", ">= 1", rows)
    _check(cols >= 1, "palm_estate.cols", ">= 1", cols)
    _check(3.0 <= spacing_m <= 30.0, "palm_estate.spacing_m", "in [3, 30]", spacing_m)
    _check(
        0.0 <= frond_radius_m < 0.5 * spacing_m - 0.6,
        "palm_estate.frond_radius_m",
        f"in [0, {0.5 * spacing_m - 0.6:g}) so a 0.5 m vehicle fits between palms",
        frond_radius_m,
    )
    _check(path_every_rows >= 1, "palm_estate.path_every_rows", ">= 1", path_every_rows)
    _check(path_width_m >= 0.0, "palm_estate.path_width_m", ">= 0", path_width_m)
    _check(0.0 <= missing_prob < 1.0, "palm_estate.missing_prob", "in [0, 1)", missing_prob)
    _check(
        0.0 <= jitter_m <= 0.1 * spacing_m, "palm_estate.jitter_m", "in [0, spacing/10]", jitter_m
    )
    _check(margin_m >= 2.0, "palm_estate.margin_m", ">= 2", margin_m)
    rng = np.random.default_rng(seed)
    pitch = spacing_m * math.sqrt(3.0) / 2.0  # row-to-row distance of a triangular grid

    r_grid, c_grid = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    r_idx, c_idx = r_grid.ravel(), c_grid.ravel()
    row_n = margin_m + np.arange(rows) * pitch + (np.arange(rows) // path_every_rows) * path_width_m
    north = row_n[r_idx]
    east = margin_m + c_idx * spacing_m + (r_idx % 2) * (0.5 * spacing_m)
    jitter = rng.uniform(-jitter_m, jitter_m, size=(r_idx.size, 2))
    sites = np.column_stack([north, east]) + jitter
    present = rng.random(r_idx.size) >= missing_prob
    fronds = frond_radius_m * rng.uniform(0.85, 1.15, size=r_idx.size)

    blocks = []
    e0 = margin_m - 0.25 * spacing_m
    e1 = e0 + cols * spacing_m
    for first in range(0, rows, path_every_rows):
        last = min(rows, first + path_every_rows) - 1
        blocks.append((row_n[first] - 0.5 * pitch, row_n[last] + 0.5 * pitch, e0, e1))
    size = (
        float(row_n[-1] + margin_m),
        float(
            margin_m + (cols - 1) * spacing_m + (0.5 * spacing_m if rows > 1 else 0.0) + margin_m
        ),
    )
    return PalmLayout(sites, present, fronds, r_idx.astype(np.int64), tuple(blocks), size)


def palm_estate(
    seed: int = 0,
    rows: int = 10,
    cols: int = 10,
    spacing_m: float = 9.0,
    trunk_radius_m: float = 0.3,
    frond_radius_m: float = 1.2,
    path_every_rows: int = 4,
    path_width_m: float = 4.0,
    missing_prob: float = 0.03,
    jitter_m: float = 0.3,
    margin_m: float = 8.0,
    resolution_m: float = 0.1,
) -> World:
    """An oil-palm estate with an inventory route: start, 2 waypoints, target (Fig. 9).

    Parameters
    ----------
    seed
        Seed of jitter, missing palms and frond sizes.
    rows, cols
        Planting rows (running east-west) and palms per row.
    spacing_m
        Palm-to-palm distance of the triangular grid [m]; 9 m gives ~143 palms/ha.
    trunk_radius_m
        Trunk radius [m].
    frond_radius_m
        Nominal radius of the frond obstacle at flight height [m], varied +-15 % per palm.
        The disc stands for the frond bases and the lower fronds that droop to 2-3 m; the
        canopy (~4.5 m radius) is above flight height. 0 gives bare trunks.
    path_every_rows, path_width_m
        A harvesting path ``path_width_m`` wider than a normal inter-row every
        ``path_every_rows`` rows [m].
    missing_prob
        Probability that a planting site is empty (dead or felled palm).
    jitter_m
        Uniform planting error on each axis [m].
    margin_m
        Open ground around the planted area [m].
    resolution_m
        Ground-truth cell size [m].
    """
    _check(trunk_radius_m > 0.0, "palm_estate.trunk_radius_m", "> 0", trunk_radius_m)
    _check(0.02 <= resolution_m <= 0.5, "palm_estate.resolution_m", "in [0.02, 0.5]", resolution_m)
    layout = palm_layout(
        seed,
        rows,
        cols,
        spacing_m,
        frond_radius_m,
        path_every_rows,
        path_width_m,
        missing_prob,
        jitter_m,
        margin_m,
    )
    spec = GridSpec.covering(0.0, layout.size_m[0], 0.0, layout.size_m[1], resolution_m)
    canvas = _Canvas(spec)
    for (n, e), fr in zip(
        layout.sites_m[layout.present], layout.frond_radius_m[layout.present], strict=True
    ):
        canvas.disc(float(n), float(e), max(float(fr), trunk_radius_m))
    size_n, size_e = layout.size_m
    half = 0.5 * margin_m
    start = (half, half)
    goal = (size_n - half, size_e - half)
    # Inventory stops: the most open spot near 1/4 and 3/4 of the way through the estate.
    wp1 = _best_free_near(canvas.blocked, spec, (0.3 * size_n, 0.75 * size_e), 0.6 * spacing_m)
    wp2 = _best_free_near(canvas.blocked, spec, (0.7 * size_n, 0.25 * size_e), 0.6 * spacing_m)
    density = float(layout.present.sum()) / layout.planted_area_m2 * 1e4
    world = World(
        name=f"palm_estate-{seed}",
        spec=spec,
        blocked=canvas.blocked,
        start=start,
        goal=goal,
        waypoints=(wp1, wp2),
        description=(
            f"oil-palm estate {rows}x{cols} palms at {spacing_m:g} m (triangular), "
            f"{int(layout.present.sum())} palms, {density:.0f}/ha planted, seed {seed}"
        ),
    )
    if not _chain_reachable(world, VEHICLE_RADIUS_M):
        raise ConfigError("palm_estate: the inventory route is not reachable with these fields")
    return world


# --------------------------------------------------------------------------- factory floor


def factory_floor(seed: int = 0, resolution_m: float = 0.1) -> World:
    """A 60 m (east) x 40 m (north) factory: production hall, offices, racked warehouse (Fig. 5).

    Layout (east x north): hall A (production, 0-24 x 0-22) with machines placed by ``seed``
    and a 4-pillar grid; offices (0-24 x 22-40): a corridor and three rooms; hall B
    (warehouse, 24-60 x 0-40): 8 rows of pallet racks in two banks with 3 m aisles, a 4 m
    cross aisle with pillars, a loading area at the north end; some rack bays (``seed``) are
    empty and let the vehicle through. Walls 0.3 m, doorways 2-3 m. The vehicle starts in
    hall A's south-west corner and its target is at the east end of a warehouse aisle.
    """
    _check(
        0.02 <= resolution_m <= 0.5, "factory_floor.resolution_m", "in [0.02, 0.5]", resolution_m
    )
    rng = np.random.default_rng(seed)
    size_n, size_e, wall = 40.0, 60.0, 0.3
    spec = GridSpec.covering(0.0, size_n, 0.0, size_e, resolution_m)
    c = _Canvas(spec)
    c.outer_wall(wall)
    # Wall between halls A/offices and hall B, doorways at north 6-9 and 24-26.5.
    c.rect(0.0, size_n, 24.0, 24.0 + wall)
    c.rect(6.0, 9.0, 24.0, 24.0 + wall, False)
    c.rect(24.0, 26.5, 24.0, 24.0 + wall, False)
    # Hall A / corridor wall with a doorway, corridor / rooms wall with three doors.
    c.rect(22.0, 22.0 + wall, 0.0, 24.0)
    c.rect(22.0, 22.0 + wall, 18.0, 20.5, False)
    c.rect(27.0, 27.0 + wall, 0.0, 24.0)
    for door_e in (3.0, 11.0, 19.0):
        c.rect(27.0, 27.0 + wall, door_e, door_e + 2.0, False)
    for part_e in (8.0, 16.0):
        c.rect(27.0, size_n, part_e, part_e + wall)
    # Hall A pillars.
    for pn in (8.0, 15.0):
        for pe in (8.0, 16.0):
            c.rect(pn - 0.25, pn + 0.25, pe - 0.25, pe + 0.25)
    # Hall A machines: rejection-sampled boxes, 2.5 m apart and off the start, doors, pillars.
    keep_out = [(0.3, 7.0, 0.3, 7.0), (4.5, 10.5, 20.0, 24.3), (18.0, 22.3, 16.0, 22.5)]
    keep_out += [
        (pn - 0.25, pn + 0.25, pe - 0.25, pe + 0.25) for pn in (8.0, 15.0) for pe in (8.0, 16.0)
    ]
    machines: list[tuple[float, float, float, float]] = []
    gap = 2.5
    for _ in range(400):
        if len(machines) == 5:
            break
        h, w = rng.uniform(1.5, 3.5), rng.uniform(2.0, 4.5)
        n0, e0 = rng.uniform(2.5, 19.5 - h), rng.uniform(2.5, 21.5 - w)
        box = (n0, n0 + h, e0, e0 + w)
        if all(
            box[0] > o[1] + gap or box[1] < o[0] - gap or box[2] > o[3] + gap or box[3] < o[2] - gap
            for o in keep_out + machines
        ):
            machines.append(box)
    for box in machines:
        c.rect(*box)
    # Hall B racks: 1.2 m deep, 3 m aisles, banks at east 28-41 and 45-57, 2.6 m bays.
    for k in range(8):
        rn0 = 3.0 + 4.2 * k
        for be0, be1 in ((28.0, 41.0), (45.0, 57.0)):
            n_bays = round((be1 - be0) / 2.6)
            bay = (be1 - be0) / n_bays
            for b in range(n_bays):
                if rng.random() < 0.08:
                    continue  # empty bay
                c.rect(rn0, rn0 + 1.2, be0 + b * bay, be0 + (b + 1) * bay)
    for pn in (10.0, 20.0, 30.0):
        c.rect(pn - 0.25, pn + 0.25, 42.75, 43.25)
    start = (3.0, 3.0)
    goal = (3.0 + 4.2 * 6 + 1.2 + 1.5, 55.0)  # east end of the aisle between racks 6 and 7
    world = World(
        name=f"factory_floor-{seed}",
        spec=spec,
        blocked=c.blocked,
        start=start,
        goal=goal,
        description=f"factory 60x40 m: production hall, offices, racked warehouse, seed {seed}",
    )
    if not _chain_reachable(world, VEHICLE_RADIUS_M):  # cannot happen with this plan
        raise AssertionError("factory_floor: target unreachable")
    return world


# --------------------------------------------------------------------------- random maps


def random_map(
    kind: str,
    seed: int = 0,
    size_m: float = 60.0,
    resolution_m: float = 0.1,
    maze_cell_m: float = 6.0,
) -> World:
    """One of the paper's Phase 2 random maps (Fig. 7), square, start and goal at opposite corners.

    Parameters
    ----------
    kind
        ``"scattered"``: discs of radius 0.5-2.5 m covering ~12 %; ``"blocks"``: axis-aligned
        rectangles 1.5-8 m covering ~18 %; ``"forest"``: dense trunks of radius 0.15-0.4 m,
        0.1 per m^2, at least 1.8 m apart; ``"maze"``: a depth-first-search maze of
        ``maze_cell_m`` cells with 0.4 m walls and 5 % of inner walls removed (dead ends,
        concave pockets and a few loops, like the paper's map 4).
    seed
        Seed of the layout.
    size_m
        Side of the square [m] (50-80 m in the benchmarks).
    resolution_m
        Ground-truth cell size [m].
    maze_cell_m
        Corridor pitch of the maze [m].

    The goal is reachable from the start for a vehicle of radius 0.5 m: a layout that fails a
    flood fill is redrawn (same generator, so still a function of ``seed``); after 20 failures
    a straight 3 m wide corridor is carved.
    """
    _check(kind in RANDOM_KINDS, "random.kind", f"one of {RANDOM_KINDS}", kind)
    _check(20.0 <= size_m <= 300.0, "random.size_m", "in [20, 300]", size_m)
    _check(0.02 <= resolution_m <= 0.5, "random.resolution_m", "in [0.02, 0.5]", resolution_m)
    _check(
        2.0 <= maze_cell_m <= size_m / 3.0, "random.maze_cell_m", "in [2, size_m/3]", maze_cell_m
    )
    rng = np.random.default_rng(seed)
    if kind == "maze":
        n_cells = int(size_m // maze_cell_m)
        size_m = n_cells * maze_cell_m
        start = (0.5 * maze_cell_m, 0.5 * maze_cell_m)
        goal = (size_m - 0.5 * maze_cell_m, size_m - 0.5 * maze_cell_m)
    else:
        start = (4.0, 4.0)
        goal = (size_m - 4.0, size_m - 4.0)
    spec = GridSpec.covering(0.0, size_m, 0.0, size_m, resolution_m)
    world: World | None = None
    canvas = _Canvas(spec)
    for _ in range(20):
        canvas = _Canvas(spec)
        if kind == "maze":
            _draw_maze(canvas, rng, maze_cell_m, 0.4, 0.05)
        else:
            _draw_field(canvas, rng, kind, size_m)
            for p in (start, goal):
                canvas.disc(p[0], p[1], 3.0, False)
        world = World(f"random-{kind}-{seed}", spec, canvas.blocked, start, goal)
        if world.reachable(start, goal, VEHICLE_RADIUS_M):
            break
    else:
        canvas.corridor(start, goal, 1.0 + VEHICLE_RADIUS_M)
    coverage = float(canvas.blocked.mean())
    return World(
        name=f"random-{kind}-{seed}",
        spec=spec,
        blocked=canvas.blocked,
        start=start,
        goal=goal,
        description=(
            f"random {kind} map {size_m:g}x{size_m:g} m, {coverage:.0%} blocked, seed {seed}"
        ),
    )


def _draw_field(canvas: _Canvas, rng: np.random.Generator, kind: str, size_m: float) -> None:
    area = size_m * size_m
    if kind == "scattered":
        # E[r^2] for r ~ U(0.5, 2.5) is 2.58 m^2, so a disc covers 8.1 m^2 on average.
        for _ in range(int(0.12 * area / 8.1)):
            n, e = rng.uniform(0.0, size_m, 2)
            canvas.disc(float(n), float(e), float(rng.uniform(0.5, 2.5)))
    elif kind == "blocks":
        # E[h*w] for h, w ~ U(1.5, 8) is 22.6 m^2 (overlaps lower the coverage a little).
        for _ in range(int(0.18 * area / 22.6)):
            h, w = rng.uniform(1.5, 8.0, 2)
            n, e = rng.uniform(0.0, size_m, 2)
            canvas.rect(float(n), float(n + h), float(e), float(e + w))
    else:  # forest
        target = int(0.1 * area)
        trunks: list[tuple[float, float]] = []
        cell = 1.8  # bucket grid for the 1.8 m minimum spacing
        buckets: dict[tuple[int, int], list[tuple[float, float]]] = {}
        for _ in range(20 * target):
            if len(trunks) == target:
                break
            n, e = (float(v) for v in rng.uniform(0.0, size_m, 2))
            bi, bj = int(n // cell), int(e // cell)
            near = (
                q
                for di in (-1, 0, 1)
                for dj in (-1, 0, 1)
                for q in buckets.get((bi + di, bj + dj), ())
            )
            if any((q[0] - n) ** 2 + (q[1] - e) ** 2 < cell * cell for q in near):
                continue
            trunks.append((n, e))
            buckets.setdefault((bi, bj), []).append((n, e))
        for n, e in trunks:
            canvas.disc(n, e, float(rng.uniform(0.15, 0.4)))


def _draw_maze(
    canvas: _Canvas, rng: np.random.Generator, cell_m: float, wall_m: float, loop_frac: float
) -> None:
    """Depth-first-search (recursive backtracker) maze, then remove a few inner walls."""
    size_n = canvas.spec.n_rows * canvas.spec.resolution_m
    n_cells = round(size_n / cell_m)
    # wall_e[i, j]: wall east of cell (i, j); wall_n[i, j]: wall north of cell (i, j).
    wall_e = np.ones((n_cells, n_cells - 1), dtype=np.bool_)
    wall_n = np.ones((n_cells - 1, n_cells), dtype=np.bool_)
    seen = np.zeros((n_cells, n_cells), dtype=np.bool_)
    stack = [(0, 0)]
    seen[0, 0] = True
    while stack:
        i, j = stack[-1]
        options = [
            (i + di, j + dj)
            for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))
            if 0 <= i + di < n_cells and 0 <= j + dj < n_cells and not seen[i + di, j + dj]
        ]
        if not options:
            stack.pop()
            continue
        ni, nj = options[int(rng.integers(len(options)))]
        if ni != i:
            wall_n[min(i, ni), j] = False
        else:
            wall_e[i, min(j, nj)] = False
        seen[ni, nj] = True
        stack.append((ni, nj))
    for walls in (wall_e, wall_n):
        on = np.flatnonzero(walls)
        drop = rng.choice(on, size=int(loop_frac * on.size), replace=False)
        walls.flat[drop] = False
    half = 0.5 * wall_m
    canvas.outer_wall(wall_m)
    for i, j in zip(*np.nonzero(wall_e), strict=True):
        e = (j + 1) * cell_m
        canvas.rect(i * cell_m - half, (i + 1) * cell_m + half, e - half, e + half)
    for i, j in zip(*np.nonzero(wall_n), strict=True):
        n = (i + 1) * cell_m
        canvas.rect(n - half, n + half, j * cell_m - half, (j + 1) * cell_m + half)


# --------------------------------------------------------------------------- map files


def packaged_movingai_path(name: str) -> Path:
    """Path of a map shipped in ``coaa_offboard/data/movingai``, e.g. ``maze-32-32-2.map``."""
    return packaged_map_dir() / name


def movingai_cell_center(x: int, y: int, cell_m: float) -> PointNE:
    """NED centre (north_m, east_m) of MovingAI cell (x, y) in a :func:`from_movingai` world."""
    return ((y + 0.5) * cell_m, (x + 0.5) * cell_m)


def _default_start_goal(spec: GridSpec, blocked: NDArray[np.bool_]) -> tuple[PointNE, PointNE]:
    """Two far-apart points of the largest region a 0.5 m vehicle can roam.

    Preferably at least 1 m from any obstacle and from the edge of the map.
    """
    probe = World("probe", spec, blocked, (0.0, 0.0), (0.0, 0.0))
    labels, n_labels = ndimage.label(probe.free_space_mask(VEHICLE_RADIUS_M))
    if n_labels == 0:
        raise ConfigError("map has no free space for a 0.5 m vehicle")
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    region = labels == int(np.argmax(sizes))
    res = spec.resolution_m
    edge = max(1, math.ceil(1.0 / res))
    roomy = region & (probe.free_distance_cells * res >= 1.0 + res)
    roomy[:edge] = roomy[-edge:] = False
    roomy[:, :edge] = roomy[:, -edge:] = False
    ii, jj = np.nonzero(roomy if roomy.any() else region)
    k0 = int(np.argmin(ii + jj))
    k1 = int(np.argmax((ii - ii[k0]) ** 2 + (jj - jj[k0]) ** 2))
    n0, e0 = spec.cell_to_world(ii[k0], jj[k0])
    n1, e1 = spec.cell_to_world(ii[k1], jj[k1])
    return (float(n0), float(e0)), (float(n1), float(e1))


def from_movingai(
    map_path: str | Path, cell_m: float, max_resolution_m: float | None = 0.5
) -> World:
    """A world from a MovingAI ``.map``: one map cell is ``cell_m`` metres.

    MovingAI ``(x, y)`` becomes cell ``(i = y, j = x)``: x east, y north, origin (0, 0), see
    :func:`movingai_cell_center`. ``. G S`` are free, anything else (``@ O T W``) blocked
    (parsing by :mod:`coaa_offboard.core.movingai`). The ground
    truth is upsampled by an integer factor so its resolution is at most ``max_resolution_m``
    (None keeps one ground-truth cell per map cell): the obstacle squares and the ray casts
    are the same, but clearance and the reachability check get finer. Start and goal are two
    far-apart free points (callers flying ``.scen`` scenarios replace them). ``map_path`` may
    also name a packaged map.
    """
    path = Path(map_path)
    if not path.exists() and packaged_movingai_path(path.name).exists() and path.parent == Path():
        path = packaged_movingai_path(path.name)
    _check(0.05 <= cell_m <= 100.0, "movingai.cell_m", "in [0.05, 100]", cell_m)
    if max_resolution_m is not None:
        _check(max_resolution_m > 0.0, "movingai.max_resolution_m", "> 0", max_resolution_m)
    cells = load_map(path).blocked
    factor = 1 if max_resolution_m is None else max(1, math.ceil(cell_m / max_resolution_m - 1e-9))
    blocked = np.repeat(np.repeat(cells, factor, axis=0), factor, axis=1)
    spec = GridSpec(0.0, 0.0, cell_m / factor, blocked.shape[0], blocked.shape[1])
    start, goal = _default_start_goal(spec, blocked)
    return World(
        name=path.stem,
        spec=spec,
        blocked=blocked,
        start=start,
        goal=goal,
        description=(
            f"MovingAI {path.name}, {cells.shape[1]}x{cells.shape[0]} cells of {cell_m:g} m"
        ),
    )


def from_map_server(path_yaml: str | Path, unknown_blocked: bool = True) -> World:
    """A world from a ROS ``map_server`` YAML + PGM (occupied, and unknown if asked, block)."""
    path = Path(path_yaml)
    occupancy, spec = load_map_server(path)
    blocked = occupancy >= OCCUPIED // 2
    if unknown_blocked:
        blocked |= occupancy == UNKNOWN
    start, goal = _default_start_goal(spec, blocked)
    return World(path.stem, spec, blocked, start, goal, description=f"map_server {path.name}")


# --------------------------------------------------------------------------- from a spec

_INT = (int,)
_NUM = (int, float)
_FIELDS: dict[str, dict[str, tuple[type, ...]]] = {
    "palm_estate": {
        "seed": _INT,
        "rows": _INT,
        "cols": _INT,
        "spacing_m": _NUM,
        "trunk_radius_m": _NUM,
        "frond_radius_m": _NUM,
        "path_every_rows": _INT,
        "path_width_m": _NUM,
        "missing_prob": _NUM,
        "jitter_m": _NUM,
        "margin_m": _NUM,
        "resolution_m": _NUM,
    },
    "factory_floor": {"seed": _INT, "resolution_m": _NUM},
    "random": {
        "kind": (str,),
        "seed": _INT,
        "size_m": _NUM,
        "resolution_m": _NUM,
        "maze_cell_m": _NUM,
    },
    "movingai": {"map": (str,), "cell_m": _NUM, "max_resolution_m": _NUM},
    "map_server": {"yaml": (str,), "unknown_blocked": (bool,)},
}
_REQUIRED = {"random": ("kind",), "movingai": ("map", "cell_m"), "map_server": ("yaml",)}
_COMMON = ("type", "name", "start", "goal", "waypoints")


def build_world(spec: Mapping[str, Any], base_dir: str | Path | None = None) -> World:
    """Build a world from a mapping such as ``{"type": "random", "kind": "maze", "seed": 1}``.

    Types and fields are those of the generators: ``palm_estate``, ``factory_floor``,
    ``random`` (``kind`` required), ``movingai`` (``map``, ``cell_m`` required; ``map`` is a
    path or a packaged map name), ``map_server`` (``yaml`` required). Any type also takes
    ``name``, and ``start``, ``goal`` ``[north_m, east_m]`` and ``waypoints`` (a list of such)
    that replace the generator's suggestion. Relative paths are resolved against ``base_dir``.

    Raises
    ------
    ConfigError
        Unknown type or field, a field of the wrong type or value; the message names it.
    """
    if not isinstance(spec, Mapping):
        raise ConfigError(f"world must be a mapping with a 'type', got {spec!r}")
    kind = spec.get("type")
    if kind not in _FIELDS:
        raise ConfigError(f"world.type must be one of {tuple(_FIELDS)}, got {kind!r}")
    fields = _FIELDS[kind]
    kwargs: dict[str, Any] = {}
    for key, value in spec.items():
        if key in _COMMON:
            continue
        if key not in fields:
            raise ConfigError(
                f"world.{key}: unknown field for type {kind!r} (expected one of "
                f"{(*fields, *_COMMON[1:])})"
            )
        expected = fields[key]
        if isinstance(value, bool) != (bool in expected) or not isinstance(value, expected):
            names = " or ".join(t.__name__ for t in expected)
            raise ConfigError(f"world.{key} must be {names}, got {value!r}")
        kwargs[key] = float(value) if expected is _NUM and isinstance(value, int | float) else value
    for key in _REQUIRED.get(kind, ()):
        if key not in kwargs:
            raise ConfigError(f"world.{key} is required for type {kind!r}")
    base = Path(base_dir) if base_dir is not None else None

    def resolve(p: str) -> Path:
        path = Path(p)
        return base / path if base is not None and not path.is_absolute() else path

    world: World
    if kind == "palm_estate":
        world = palm_estate(**kwargs)
    elif kind == "factory_floor":
        world = factory_floor(**kwargs)
    elif kind == "random":
        world = random_map(**kwargs)
    elif kind == "movingai":
        map_name = kwargs.pop("map")
        path = resolve(map_name)
        if not path.exists() and Path(map_name).parent == Path():
            path = packaged_movingai_path(map_name)
        world = from_movingai(path, **kwargs)
    else:
        world = from_map_server(resolve(kwargs.pop("yaml")), **kwargs)
    return _apply_overrides(world, spec)


def _point(value: object, field: str) -> PointNE:
    if (
        not isinstance(value, Sequence)
        or isinstance(value, str)
        or len(value) != 2
        or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
    ):
        raise ConfigError(f"{field} must be [north_m, east_m], got {value!r}")
    return (float(value[0]), float(value[1]))


def _apply_overrides(world: World, spec: Mapping[str, Any]) -> World:
    changes: dict[str, Any] = {}
    if "name" in spec:
        if not isinstance(spec["name"], str) or not spec["name"]:
            raise ConfigError(f"world.name must be a non-empty string, got {spec['name']!r}")
        changes["name"] = spec["name"]
    points: list[tuple[str, PointNE]] = []
    for key in ("start", "goal"):
        if key in spec:
            changes[key] = _point(spec[key], f"world.{key}")
            points.append((f"world.{key}", changes[key]))
    if "waypoints" in spec:
        raw = spec["waypoints"]
        if not isinstance(raw, Sequence) or isinstance(raw, str):
            raise ConfigError(f"world.waypoints must be a list of [north_m, east_m], got {raw!r}")
        wps = tuple(_point(v, f"world.waypoints[{k}]") for k, v in enumerate(raw))
        changes["waypoints"] = wps
        points += [(f"world.waypoints[{k}]", p) for k, p in enumerate(wps)]
    for field, p in points:
        i, j = world.spec.world_to_cell(p[0], p[1])
        if not world.spec.contains(i, j):
            raise ConfigError(f"{field} {list(p)} is outside the world ({world.size_m} m)")
        if world.is_blocked_at(p[0], p[1]):
            raise ConfigError(f"{field} {list(p)} is inside an obstacle")
    return replace(world, **changes) if changes else world


# --------------------------------------------------------------------------- plotting


def plot_world(
    world: World,
    ax: Any,
    trajectory: NDArray[np.float64] | Sequence[PointNE] | None = None,
    show_mission: bool = True,
) -> None:
    """Draw a world on a matplotlib ``Axes``, north up (east on x, north on y).

    Parameters
    ----------
    world
        World to draw (obstacles black).
    ax
        Target axes (any backend; the benchmarks use Agg).
    trajectory
        Optional (N, 2) array of (north_m, east_m) points drawn as a blue line [m].
    show_mission
        Mark start (green), waypoints (orange, numbered) and goal (red).
    """
    s = world.spec
    extent = (
        s.origin_e_m,
        s.origin_e_m + s.n_cols * s.resolution_m,
        s.origin_n_m,
        s.origin_n_m + s.n_rows * s.resolution_m,
    )
    ax.imshow(
        world.blocked,
        origin="lower",
        extent=extent,
        cmap="gray_r",
        vmin=0,
        vmax=1,
        interpolation="nearest",
    )
    if trajectory is not None:
        traj = np.asarray(trajectory, dtype=np.float64).reshape(-1, 2)
        ax.plot(traj[:, 1], traj[:, 0], "-", color="tab:blue", lw=1.2, label="trajectory")
    if show_mission:
        ax.plot(world.start[1], world.start[0], "o", color="tab:green", ms=8, label="start")
        for k, (n, e) in enumerate(world.waypoints, start=1):
            ax.plot(e, n, "s", color="tab:orange", ms=7)
            ax.annotate(str(k), (e, n), textcoords="offset points", xytext=(5, 5))
        ax.plot(world.goal[1], world.goal[0], "*", color="tab:red", ms=12, label="goal")
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_title(world.name)
