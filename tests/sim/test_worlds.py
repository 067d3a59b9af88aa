"""Tests of the ground-truth World and the world generators."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure
from scipy import ndimage

from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.core.mapio import save_map_server
from coaa_offboard.errors import ConfigError
from coaa_offboard.sim.world import World
from coaa_offboard.sim.worlds import (
    RANDOM_KINDS,
    build_world,
    factory_floor,
    from_map_server,
    from_movingai,
    movingai_cell_center,
    packaged_movingai_path,
    palm_estate,
    palm_layout,
    plot_world,
    random_map,
)

RADIUS_M = 0.5


def _independent_reachable(world: World, a: tuple[float, float], b: tuple[float, float]) -> bool:
    """Flood fill on the obstacle grid dilated by the vehicle radius (plus a cell)."""
    res = world.spec.resolution_m
    r = math.ceil(RADIUS_M / res) + 1
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    disc = yy**2 + xx**2 <= r**2
    free = ~ndimage.binary_dilation(world.blocked, structure=disc)
    labels, _ = ndimage.label(free)
    ia, ja = world.spec.world_to_cell(a[0], a[1])
    ib, jb = world.spec.world_to_cell(b[0], b[1])
    return bool(labels[ia, ja] != 0 and labels[ia, ja] == labels[ib, jb])


def _check_mission(world: World, min_clearance_m: float = 1.0) -> None:
    for p in world.mission:
        i, j = world.spec.world_to_cell(p[0], p[1])
        assert world.spec.contains(i, j), p
        assert not world.is_blocked_at(p[0], p[1])
        assert float(world.clearance_m(p[0], p[1])) >= min_clearance_m, p
    for a, b in zip(world.mission[:-1], world.mission[1:], strict=True):
        assert world.reachable(a, b, RADIUS_M)
        assert _independent_reachable(world, a, b)


# --------------------------------------------------------------------------- World


def _one_box_world() -> World:
    spec = GridSpec(0.0, 0.0, 0.5, 40, 40)  # 20 m x 20 m
    blocked = np.zeros(spec.shape, dtype=np.bool_)
    blocked[20:22, 20:22] = True  # box [10, 11] x [10, 11] m
    return World("box", spec, blocked, (1.0, 1.0), (19.0, 19.0))


def test_is_blocked_at_and_outside_is_free() -> None:
    w = _one_box_world()
    assert w.is_blocked_at(10.5, 10.5)
    assert not w.is_blocked_at(9.9, 10.5)
    assert not w.is_blocked_at(-5.0, 10.5)
    np.testing.assert_array_equal(
        w.is_blocked_at(np.array([10.2, 12.0]), np.array([10.7, 10.5])), [True, False]
    )


def test_clearance_is_exact_distance_to_obstacle_squares() -> None:
    w = _one_box_world()
    n = np.array([10.5, 13.0, 7.0, 14.0, 10.5])
    e = np.array([7.5, 10.5, 7.0, 15.0, 10.5])
    expected = [2.5, 2.0, math.hypot(3.0, 3.0), math.hypot(3.0, 4.0), 0.0]
    np.testing.assert_allclose(w.clearance_m(n, e), expected, atol=1e-9)
    # Outside the grid: the documented lower bound hypot(4 m to the grid, 10 m inside it).
    assert float(w.clearance_m(10.5, -4.0)) == pytest.approx(math.hypot(4.0, 10.0))
    assert float(w.clearance_m(10.5, 12.25)) == pytest.approx(1.25)


def test_clearance_without_obstacles_is_inf() -> None:
    spec = GridSpec(0.0, 0.0, 1.0, 5, 5)
    w = World("empty", spec, np.zeros(spec.shape, dtype=np.bool_), (1.0, 1.0), (4.0, 4.0))
    assert np.isinf(w.clearance_m(2.0, 2.0))


def test_segment_collides() -> None:
    w = _one_box_world()
    assert w.segment_collides((10.5, 5.0), (10.5, 15.0), 0.2)
    assert not w.segment_collides((12.0, 5.0), (12.0, 15.0), 0.9)
    assert w.segment_collides((12.0, 5.0), (12.0, 15.0), 1.1)


def test_world_rejects_bad_blocked_and_is_read_only() -> None:
    spec = GridSpec(0.0, 0.0, 1.0, 3, 3)
    with pytest.raises(ValueError, match="blocked"):
        World("x", spec, np.zeros((3, 4), dtype=np.bool_), (0.5, 0.5), (2.5, 2.5))
    w = World("x", spec, np.zeros((3, 3), dtype=np.bool_), (0.5, 0.5), (2.5, 2.5))
    with pytest.raises(ValueError):
        w.blocked[0, 0] = True


# --------------------------------------------------------------------------- generators


def _all_generators(seed: int) -> list[World]:
    return [palm_estate(seed), factory_floor(seed)] + [random_map(k, seed) for k in RANDOM_KINDS]


@pytest.mark.parametrize("seed", [0, 1])
def test_generators_are_deterministic_by_seed(seed: int) -> None:
    for a, b, c in zip(
        _all_generators(seed), _all_generators(seed), _all_generators(seed + 10), strict=True
    ):
        np.testing.assert_array_equal(a.blocked, b.blocked)
        assert a.mission == b.mission
        assert a.spec == b.spec
        assert not np.array_equal(a.blocked, c.blocked), a.name


@pytest.mark.parametrize("kind", RANDOM_KINDS)
@pytest.mark.parametrize("seed", range(4))
def test_random_maps_have_reachable_far_apart_goal(kind: str, seed: int) -> None:
    w = random_map(kind, seed)
    assert 50.0 <= w.size_m[0] <= 80.0 and 50.0 <= w.size_m[1] <= 80.0
    assert math.dist(w.start, w.goal) > 0.8 * w.size_m[0]
    assert w.blocked.mean() > 0.01
    _check_mission(w)


def test_random_map_kinds_differ_in_character() -> None:
    cover = {k: float(random_map(k, 0).blocked.mean()) for k in RANDOM_KINDS}
    assert 0.08 < cover["scattered"] < 0.16
    assert 0.10 < cover["blocks"] < 0.22
    forest = random_map("forest", 0)
    _, n_trunks = ndimage.label(forest.blocked)
    assert n_trunks > 300  # dense small trunks: > 0.08 per m^2 over 3600 m^2
    assert cover["forest"] < 0.06


def _maze_walls(w: World, cell_m: float) -> np.ndarray:
    """Number of walls around each maze cell, sampled at the wall midpoints."""
    n_cells = round(w.size_m[0] / cell_m)
    counts = np.zeros((n_cells, n_cells), dtype=np.int64)
    for i in range(n_cells):
        for j in range(n_cells):
            cn, ce = (i + 0.5) * cell_m, (j + 0.5) * cell_m
            h = 0.5 * cell_m - 0.05
            sides = [(cn + h, ce), (cn - h, ce), (cn, ce + h), (cn, ce - h)]
            counts[i, j] = sum(bool(w.is_blocked_at(n, e)) for n, e in sides)
    return counts


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_maze_has_dead_ends_and_is_solvable(seed: int) -> None:
    w = random_map("maze", seed)
    walls = _maze_walls(w, 6.0)
    dead_ends = int((walls == 3).sum())
    assert dead_ends >= 5
    assert int((walls == 4).sum()) == 0  # every cell is connected
    _check_mission(w)


def test_palm_estate_route_and_size() -> None:
    w = palm_estate(3)
    assert len(w.waypoints) == 2
    assert 80.0 < w.size_m[0] < 110.0 and 90.0 < w.size_m[1] < 115.0
    assert w.spec.resolution_m == pytest.approx(0.1)
    _check_mission(w, min_clearance_m=2.0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_palm_density_matches_143_per_hectare(seed: int) -> None:
    w = palm_estate(seed)
    layout = palm_layout(seed)
    # Count the palms actually drawn: one connected blob per palm.
    labels, n_blobs = ndimage.label(w.blocked)
    assert n_blobs == int(layout.present.sum())
    centres = np.array(ndimage.center_of_mass(w.blocked, labels, range(1, n_blobs + 1)))
    north = (centres[:, 0] + 0.5) * w.spec.resolution_m
    east = (centres[:, 1] + 0.5) * w.spec.resolution_m
    in_blocks = np.zeros(n_blobs, dtype=np.bool_)
    for n0, n1, e0, e1 in layout.blocks_m:
        in_blocks |= (north >= n0) & (north < n1) & (east >= e0) & (east < e1)
    missing = int((~layout.present).sum())
    assert missing <= 0.08 * layout.present.size
    # Density over the planted blocks (harvesting paths excluded), missing palms excluded.
    density = (in_blocks.sum() + missing) / layout.planted_area_m2 * 1e4
    assert abs(density - 143.0) / 143.0 < 0.10
    # The blocks exclude the harvesting paths: paths are wider than a normal inter-row.
    gaps = [b1[0] - b0[1] for b0, b1 in zip(layout.blocks_m[:-1], layout.blocks_m[1:], strict=True)]
    assert all(g == pytest.approx(4.0) for g in gaps)


def test_palm_frond_disc_size() -> None:
    w = palm_estate(0, jitter_m=0.0, missing_prob=0.0)
    layout = palm_layout(0, jitter_m=0.0, missing_prob=0.0)
    n, e = layout.sites_m[0]
    r = float(layout.frond_radius_m[0])
    assert w.is_blocked_at(n + 0.9 * r, e)
    assert not w.is_blocked_at(n + r + 0.15, e)
    assert 1.2 * 0.85 <= r <= 1.2 * 1.15


def test_factory_floor_has_walls_halls_and_doors() -> None:
    w = factory_floor(0)
    assert w.size_m == pytest.approx((40.0, 60.0))
    _check_mission(w)
    # Start in the production hall (west of the east-west dividing wall), goal in the warehouse.
    assert w.start[1] < 24.0 < w.goal[1]
    # Outer wall all round, and the dividing wall is solid except at its doorways.
    assert w.is_blocked_at(0.1, 30.0) and w.is_blocked_at(39.9, 30.0)
    assert w.is_blocked_at(20.0, 0.1) and w.is_blocked_at(20.0, 59.9)
    assert w.is_blocked_at(15.0, 24.15) and not w.is_blocked_at(7.5, 24.15)
    # The straight line is blocked: the vehicle must find a door.
    assert w.segment_collides(w.start, w.goal, RADIUS_M)


def test_from_movingai_orientation_and_scale() -> None:
    path = packaged_movingai_path("maze-32-32-2.map")
    lines = path.read_text().splitlines()[4:]
    w = from_movingai(path, cell_m=2.0)
    assert w.size_m == pytest.approx((64.0, 64.0))
    assert w.spec.resolution_m == pytest.approx(0.5)
    for y in range(32):
        for x in range(32):
            n, e = movingai_cell_center(x, y, 2.0)
            assert bool(w.is_blocked_at(n, e)) == (lines[y][x] != "."), (x, y)
    _check_mission(w, min_clearance_m=0.5)
    native = from_movingai("maze-32-32-2.map", cell_m=2.0, max_resolution_m=None)
    assert native.spec.shape == (32, 32)


def test_from_map_server_round_trip(tmp_path: Path) -> None:
    w = random_map("blocks", 5, resolution_m=0.25)
    occ = np.where(w.blocked, 100, 0).astype(np.int8)
    occ[:4, :4] = -1
    save_map_server(tmp_path / "m.yaml", occ, w.spec)
    back = from_map_server(tmp_path / "m.yaml")
    np.testing.assert_array_equal(back.blocked, w.blocked | (occ == -1))
    assert back.spec == w.spec
    assert not from_map_server(tmp_path / "m.yaml", unknown_blocked=False).blocked[0, 0]
    _check_mission(back, min_clearance_m=0.5)


# --------------------------------------------------------------------------- build_world


def test_build_world_every_type(tmp_path: Path) -> None:
    palm = build_world({"type": "palm_estate", "seed": 3, "rows": 4, "cols": 5})
    np.testing.assert_array_equal(palm.blocked, palm_estate(3, rows=4, cols=5).blocked)
    assert build_world({"type": "factory_floor"}).name == "factory_floor-0"
    maze = build_world({"type": "random", "kind": "maze", "seed": 1})
    np.testing.assert_array_equal(maze.blocked, random_map("maze", 1).blocked)
    mai = build_world({"type": "movingai", "map": "room-32-32-4.map", "cell_m": 2})
    assert mai.size_m == pytest.approx((64.0, 64.0))
    save_map_server(
        tmp_path / "x.yaml", np.zeros((20, 30), dtype=np.int8), GridSpec(0.0, 0.0, 0.5, 20, 30)
    )
    ms = build_world({"type": "map_server", "yaml": "x.yaml"}, base_dir=tmp_path)
    assert ms.size_m == pytest.approx((10.0, 15.0))


def test_build_world_overrides_mission() -> None:
    w = build_world(
        {
            "type": "factory_floor",
            "name": "f",
            "start": [3, 5],
            "goal": [35.0, 30.0],
            "waypoints": [[10.0, 30.0]],
        }
    )
    assert (w.name, w.start, w.goal, w.waypoints) == (
        "f",
        (3.0, 5.0),
        (35.0, 30.0),
        ((10.0, 30.0),),
    )


@pytest.mark.parametrize(
    ("spec", "needle"),
    [
        ({"type": "volcano"}, "world.type"),
        ({"seed": 1}, "world.type"),
        ({"type": "random"}, "world.kind"),
        ({"type": "random", "kind": "spiral"}, "random.kind"),
        ({"type": "random", "kind": "maze", "colour": 1}, "world.colour"),
        ({"type": "random", "kind": "maze", "seed": "1"}, "world.seed"),
        ({"type": "random", "kind": "maze", "seed": True}, "world.seed"),
        ({"type": "random", "kind": "maze", "size_m": 5000}, "random.size_m"),
        ({"type": "palm_estate", "rows": 0}, "palm_estate.rows"),
        ({"type": "palm_estate", "frond_radius_m": 4.5}, "palm_estate.frond_radius_m"),
        ({"type": "movingai", "map": "maze-32-32-2.map"}, "world.cell_m"),
        ({"type": "movingai", "map": "nope.map", "cell_m": 1.0}, "nope.map"),
        ({"type": "map_server", "yaml": "/nonexistent/m.yaml"}, "m.yaml"),
        ({"type": "factory_floor", "goal": [1.0]}, "world.goal"),
        ({"type": "factory_floor", "goal": [15.0, 24.15]}, "inside an obstacle"),
        ({"type": "factory_floor", "start": [-3.0, 1.0]}, "outside"),
        ({"type": "factory_floor", "waypoints": [[5, 5], "x"]}, "world.waypoints[1]"),
        ({"type": "factory_floor", "name": ""}, "world.name"),
    ],
)
def test_build_world_errors_name_the_field(spec: dict[str, object], needle: str) -> None:
    with pytest.raises(ConfigError) as info:
        build_world(spec)
    assert needle in str(info.value)


# --------------------------------------------------------------------------- plotting


def test_plot_world_draws_north_up() -> None:
    w = _one_box_world()
    fig = Figure()
    ax = fig.add_subplot()
    traj = np.array([[1.0, 2.0], [5.0, 3.0]])  # (north, east)
    plot_world(w, ax, trajectory=traj)
    assert len(ax.images) == 1
    assert ax.images[0].get_extent() == [0.0, 20.0, 0.0, 20.0]
    line = ax.lines[0]
    np.testing.assert_array_equal(line.get_xdata(), [2.0, 3.0])  # east on x
    np.testing.assert_array_equal(line.get_ydata(), [1.0, 5.0])  # north on y
    assert ax.get_xlabel() == "east [m]"
