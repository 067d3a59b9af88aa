"""core.fence: point queries, signed distance and the grid layers the planner uses."""

from __future__ import annotations

import time

import numpy as np
import pytest

from coaa_offboard.core.fence import Fence, FenceCircle, FencePolygon, fence_from_shapes
from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.mission.geo import point_in_polygon

SQUARE = [(0.0, 0.0), (20.0, 0.0), (20.0, 20.0), (0.0, 20.0)]
ODD = [(0.0, 0.0), (40.0, 5.0), (35.0, 50.0), (10.0, 30.0), (-5.0, 45.0)]


def test_contains_and_signed_distance_of_a_square_with_holes() -> None:
    fence = fence_from_shapes(
        [SQUARE],
        [[(8.0, 8.0), (12.0, 8.0), (12.0, 12.0), (8.0, 12.0)]],
        exclusion_circles=[((4.0, 16.0), 2.0)],
    )
    assert fence.contains(5.0, 5.0)
    assert fence.signed_distance_m(5.0, 10.0) == pytest.approx(3.0)  # 3 m from the hole
    assert fence.signed_distance_m(1.0, 5.0) == pytest.approx(1.0)  # 1 m from the edge
    assert not fence.contains(10.0, 10.0)
    assert fence.signed_distance_m(10.0, 10.0) == pytest.approx(-2.0)  # 2 m into the hole
    assert not fence.contains(25.0, 5.0)
    assert fence.signed_distance_m(25.0, 5.0) == pytest.approx(-5.0)
    assert not fence.contains(4.0, 16.5)
    assert fence.signed_distance_m(4.0, 19.0) == pytest.approx(1.0)  # edge and disc both 1 m
    assert fence.contains(0.0, 10.0)  # on the boundary counts as inside
    assert Fence().empty and Fence().contains(1e6, -1e6)


def test_inclusions_intersect_as_px4_does() -> None:
    fence = fence_from_shapes([SQUARE], inclusion_circles=[((0.0, 0.0), 10.0)])
    assert fence.contains(5.0, 5.0)
    assert not fence.contains(15.0, 15.0)  # in the square, outside the circle
    assert not fence.contains(-5.0, 0.0)  # in the circle, outside the square


def test_point_queries_match_mission_point_in_polygon() -> None:
    rng = np.random.default_rng(3)
    pts = rng.uniform(-20.0, 60.0, (3000, 2))
    fence = Fence(inclusion_polygons=(FencePolygon(tuple(ODD)),))
    want = np.array([point_in_polygon((float(n), float(e)), ODD) for n, e in pts])
    assert np.array_equal(fence.contains_points(pts[:, 0], pts[:, 1]), want)


def test_shapes_reject_bad_geometry() -> None:
    with pytest.raises(ValueError, match="positive radius"):
        FenceCircle((0.0, 0.0), 0.0)
    with pytest.raises(ValueError, match="at least 3 vertices"):
        FencePolygon(((0.0, 0.0), (1.0, 1.0)))
    with pytest.raises(ValueError, match="margin"):
        Fence(margin_m=-1.0)


def _exact(fence: Fence, spec: GridSpec) -> np.ndarray:
    ii, jj = np.mgrid[0 : spec.n_rows, 0 : spec.n_cols]
    n, e = spec.cell_to_world(ii, jj)
    return fence.signed_distances_m(n, e)


@pytest.mark.parametrize("res", [0.5, 1.0, 0.25])
def test_signed_distance_grid_is_exact_within_its_band(res: float) -> None:
    # Vertices on cell boundaries and centres alike, a thin exclusion, a fence reaching
    # beyond the grid on one side.
    fence = fence_from_shapes(
        [ODD, [(-30.0, -30.0), (30.0, -30.0), (30.0, 80.0), (-30.0, 80.0)]],
        [[(15.0, 10.0), (20.0, 10.0), (20.0, 10.2), (15.0, 10.2)]],
        [((20.0, 20.0), 30.0)],
        [((5.0, 35.0), 3.0)],
    )
    spec = GridSpec(-10.0, -10.0, res, int(45 / res), int(45 / res))
    band = 4.0
    sd = fence.signed_distance_grid(spec, band)
    exact = _exact(fence, spec)
    assert np.array_equal(sd >= 0.0, exact >= 0.0)
    assert np.abs(np.clip(exact, -band, band) - sd).max() < 1e-9
    blocked = fence.rasterise(spec, 2.0)
    assert np.array_equal(blocked, exact < 2.0)
    layer, outside = Fence(
        fence.inclusion_polygons,
        fence.exclusion_polygons,
        fence.inclusion_circles,
        fence.exclusion_circles,
        1.5,
    ).layers(spec)
    assert np.array_equal(layer, exact < 1.5) and np.array_equal(outside, exact < 0.0)


def test_boundary_beyond_the_grid_still_shrinks_it() -> None:
    # The fence edge is 1 m east of the grid's east side: the margin reaches into the grid.
    fence = fence_from_shapes([[(-50.0, -50.0), (50.0, -50.0), (50.0, 11.0), (-50.0, 11.0)]])
    spec = GridSpec(0.0, 0.0, 0.5, 20, 20)  # east edge at 10 m
    blocked = fence.rasterise(spec, 2.0)
    _, e = spec.cell_to_world(0, np.arange(20))
    assert np.array_equal(blocked[0], e > 9.0)


def test_layers_of_a_large_grid_are_fast() -> None:
    """The planner computes them once per grid: a 1 km x 1 km map at 0.5 m with a 64-vertex
    fence and 20 exclusion circles takes well under a second."""
    ang = np.linspace(0.0, 2.0 * np.pi, 64, endpoint=False)
    poly = [(500.0 + 480.0 * np.cos(a), 500.0 + 450.0 * np.sin(a)) for a in ang]
    circles = [((100.0 + 40.0 * k, 500.0), 5.0) for k in range(20)]
    fence = fence_from_shapes([poly], exclusion_circles=circles)
    spec = GridSpec(0.0, 0.0, 0.5, 2000, 2000)
    t0 = time.process_time()
    layer, outside = fence.layers(spec)
    took = time.process_time() - t0
    print(f"layers of a 2000x2000 grid: {took:.2f} s CPU")
    assert took < 3.0
    assert layer[1000, 1100] is np.False_ and outside[0, 0] is np.True_
    # Spot-check against the exact query.
    rng = np.random.default_rng(0)
    ii, jj = rng.integers(0, 2000, 5000), rng.integers(0, 2000, 5000)
    n, e = spec.cell_to_world(ii, jj)
    assert np.array_equal(layer[ii, jj], fence.signed_distances_m(n, e) < fence.margin_m)


def test_layer_thickness_keeps_a_wall_along_the_margin() -> None:
    fence = fence_from_shapes([SQUARE], margin_m=2.0)
    spec = GridSpec(-10.0, -10.0, 0.5, 80, 80)
    layer, outside = fence.layers(spec, thickness_m=1.5)
    exact = _exact(fence, spec)
    assert np.array_equal(layer, (exact < 2.0) & (exact >= -1.5))
    assert np.array_equal(outside, exact < 0.0)


def test_a_fence_pickles_for_a_process_pool() -> None:
    import pickle

    fence = fence_from_shapes([SQUARE], exclusion_circles=[((5.0, 5.0), 1.0)], margin_m=1.5)
    again = pickle.loads(pickle.dumps(fence))
    assert again == fence and hash(again) == hash(fence)
    assert again.signed_distance_m(5.0, 3.0) == pytest.approx(1.0)
