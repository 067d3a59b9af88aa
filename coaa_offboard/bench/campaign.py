"""``coaa-bench campaign --worlds N --seed S``: COAA* flown in many seeded random worlds.

World ``k`` of a campaign is a pure function of ``(S, k)``: its kind is ``kinds[k % len]``
(every kind of :data:`KINDS` in turn, or those chosen); its seed, fence, start, goal and
sensor seed come from ``np.random.default_rng([S, k])``. Each world is walled
(:func:`walled`), so the world is all there is and no flight can leave it to go round.

Start and goal are drawn uniformly from the cells that keep ``ENDPOINT_CLEARANCE_M`` from
every obstacle and lie inside the fence, 15-45 m apart (:class:`WorldKind`); a pair counts
as *reachable* when both lie in one 4-connected component (``scipy.ndimage.label``) of the
planner's inflated map (cells whose centre is at least the A* inflation, the vehicle radius
plus one map cell, from every obstacle: :meth:`World.free_space_mask`, conservative).
Unreachable draws are counted and drawn again; only reachable pairs are flown.

The flight: :func:`coaa_offboard.sim.engine.run_mission` with the PX4 vehicle model, one
control period of latency each way (state and command, as ``coaa-fly`` on MAVSDK), and a
noisy rangefinder (``SENSOR_NOISE_STD_M``, ``SENSOR_DROPOUT_PROB``); the planner knows
nothing at take-off. The oracle is ``coaa-bench navigate``'s: the optimal length at V_max
(:func:`coaa_offboard.bench.navigate_bench.oracle_time_from_length_s`), the optimal length
being the octile A* length over the cells a disc of the vehicle's radius fits in. Each
flight is given ``10 * oracle + 60`` s of simulated time, as ``navigate`` does.

Every failed world is written out as a case file (the world's ``build_world`` mapping and
the scenario), replayed by ``coaa-bench campaign --replay CASE.json``.

Fences: every world gets a random fence (:func:`sample_fence`, the one place one is drawn):
an inclusion polygon that cuts off part of the world, and exclusion circles and rectangles
inside it, with the default 2 m margin; start and goal are drawn, and reachability and the
oracle computed, inside the fence minus its margin (grown by the inflation for the
planner's map). :func:`fence_for_planner` hands it to ``run_mission``, whose planner
enforces it and whose truth check counts ``fence_breaches`` (ticks outside the fence).
"""

from __future__ import annotations

import json
import math
import time
import traceback
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from coaa_offboard.bench.navigate_bench import oracle_time_from_length_s
from coaa_offboard.core.astar import PathStatus, astar
from coaa_offboard.core.fence import DEFAULT_MARGIN_M, Fence, fence_from_shapes
from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.core.params import PlannerParams
from coaa_offboard.core.planner import Waypoint, inflation_for
from coaa_offboard.errors import ConfigError
from coaa_offboard.sim.engine import Algorithm, RunResult, SimConfig, run_mission
from coaa_offboard.sim.rangefinder import RangefinderParams
from coaa_offboard.sim.vehicle import VehicleParams
from coaa_offboard.sim.world import World
from coaa_offboard.sim.worlds import build_world

CASE_FORMAT = "coaa-campaign-case/1"
"""``format`` field of a case file."""

ENDPOINT_CLEARANCE_M = 1.5
"""Start and goal keep this far from every obstacle [m] (the A* inflation, 0.9 m, plus a
little: a goal inside the inflation of a wall is one A* cannot reach)."""

WALL_M = 0.5
"""Thickness of the wall drawn round every campaign world [m]."""

SENSOR_NOISE_STD_M = 0.02
"""Gaussian range noise of the campaign's rangefinder [m]."""

SENSOR_DROPOUT_PROB = 0.01
"""Probability that a beam returns NaN."""

LINK_DELAY_TICKS = 1
"""Latency of state and of command, each way, in control periods (``SimConfig``)."""

MAX_DRAWS = 50
"""Unreachable start/goal draws per fence before the fence is drawn again."""

FENCE_REDRAWS = 5
"""Fences drawn per world before it is given up as having no reachable pair."""

MIN_DISTANCE_FLOOR_M = 8.0
"""Start and goal are never nearer than this, whatever the world's size [m]."""


@dataclass(frozen=True)
class WorldKind:
    """One kind of campaign world: a ``build_world`` mapping without its seed.

    Parameters
    ----------
    name
        Name in the report.
    spec
        ``build_world`` mapping; generated types get ``seed`` added per world.
    seeded
        Whether the generator takes a seed (MovingAI maps do not: only start and goal vary).
    min_distance_m, max_distance_m
        Start and goal at least / at most this far apart, straight line [m] (the most keeps
        a flight in a large map to seconds of computing).
    """

    name: str
    spec: Mapping[str, Any]
    seeded: bool = True
    min_distance_m: float = 15.0
    max_distance_m: float = 45.0


KINDS: tuple[WorldKind, ...] = (
    # Estates at three planting densities (9 m spacing is the usual 143 palms/ha).
    WorldKind("estate-95ha", {"type": "palm_estate", "rows": 4, "cols": 4, "spacing_m": 11.0,
                              "margin_m": 3.0}),
    WorldKind("estate-143ha", {"type": "palm_estate", "rows": 4, "cols": 4, "margin_m": 3.0}),
    WorldKind("estate-205ha", {"type": "palm_estate", "rows": 5, "cols": 5, "spacing_m": 7.5,
                               "margin_m": 3.0}),
    WorldKind("factory", {"type": "factory_floor"}, min_distance_m=20.0),
    WorldKind("forest", {"type": "random", "kind": "forest", "size_m": 30.0}),
    WorldKind("scattered", {"type": "random", "kind": "scattered", "size_m": 30.0}),
    WorldKind("blocks", {"type": "random", "kind": "blocks", "size_m": 30.0}),
    WorldKind("maze", {"type": "random", "kind": "maze", "size_m": 30.0, "maze_cell_m": 5.0}),
    WorldKind("room-32-4@2.5m", {"type": "movingai", "map": "room-32-32-4.map", "cell_m": 2.5},
              seeded=False),
    WorldKind("room-64-8@2.5m", {"type": "movingai", "map": "room-64-64-8.map", "cell_m": 2.5},
              seeded=False),
    WorldKind("maze-32-4@1m", {"type": "movingai", "map": "maze-32-32-4.map", "cell_m": 1.0},
              seeded=False),
    WorldKind("maze-32-2@1.5m", {"type": "movingai", "map": "maze-32-32-2.map", "cell_m": 1.5},
              seeded=False),
    WorldKind("maze-32-2@2m", {"type": "movingai", "map": "maze-32-32-2.map", "cell_m": 2.0},
              seeded=False),
    WorldKind("random-32-10@1m", {"type": "movingai", "map": "random-32-32-10.map",
                                  "cell_m": 1.0}, seeded=False),
    WorldKind("random-32-10@1.5m", {"type": "movingai", "map": "random-32-32-10.map",
                                    "cell_m": 1.5}, seeded=False),
    WorldKind("random-64-20@2m", {"type": "movingai", "map": "random-64-64-20.map",
                                  "cell_m": 2.0}, seeded=False),
    WorldKind("warehouse@1.5m", {"type": "movingai", "map": "warehouse-10-20-10-2-1.map",
                                 "cell_m": 1.5}, seeded=False),
    WorldKind("warehouse@1m", {"type": "movingai", "map": "warehouse-10-20-10-2-1.map",
                               "cell_m": 1.0}, seeded=False),
    WorldKind("berlin@0.25m", {"type": "movingai", "map": "Berlin_1_256.map", "cell_m": 0.25},
              seeded=False),
    WorldKind("boston@0.5m", {"type": "movingai", "map": "Boston_2_256.map", "cell_m": 0.5},
              seeded=False),
)  # fmt: skip
"""Every kind of world the project has, sized so that a world flies in seconds."""

KIND_NAMES = tuple(k.name for k in KINDS)


@dataclass(frozen=True)
class Scenario:
    """One campaign flight, everything needed to fly it again.

    Parameters
    ----------
    campaign_seed, index
        Where it came from: world ``index`` of campaign ``campaign_seed``.
    kind
        :class:`WorldKind` name.
    world
        The ``build_world`` mapping (walled by :func:`walled` before flying).
    start_ne_m, goal_ne_m
        Take-off and target [m].
    sim_seed
        Seed of the sensor noise.
    max_time_s
        Simulated time allowed [s].
    oracle_length_m
        Optimal length for a disc of the vehicle's radius [m].
    fence
        The fence, as JSON, or None (:func:`sample_fence`).
    state_delay_ticks, command_delay_ticks
        Link latency (``SimConfig``) [control periods].
    sensor_noise_std_m, sensor_dropout_prob
        Rangefinder noise (``RangefinderParams``) [m], [-].
    """

    campaign_seed: int
    index: int
    kind: str
    world: dict[str, Any]
    start_ne_m: tuple[float, float]
    goal_ne_m: tuple[float, float]
    sim_seed: int
    max_time_s: float
    oracle_length_m: float
    fence: dict[str, Any] | None = None
    state_delay_ticks: int = LINK_DELAY_TICKS
    command_delay_ticks: int = LINK_DELAY_TICKS
    sensor_noise_std_m: float = SENSOR_NOISE_STD_M
    sensor_dropout_prob: float = SENSOR_DROPOUT_PROB

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready mapping (:meth:`from_json` reads it back)."""
        d = asdict(self)
        d["start_ne_m"] = list(self.start_ne_m)
        d["goal_ne_m"] = list(self.goal_ne_m)
        return d

    @classmethod
    def from_json(cls, data: Any, where: str = "scenario") -> Scenario:
        """Read a scenario back; a missing or wrong field is a ConfigError naming it."""
        if not isinstance(data, Mapping):
            raise ConfigError(f"{where} must be a JSON object, got {type(data).__name__}")
        names = {f for f in cls.__dataclass_fields__}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ConfigError(f"{where}: unknown field(s) {unknown}")

        def get(name: str, types: tuple[type, ...], default: Any = ...) -> Any:
            if name not in data:
                if default is ...:
                    raise ConfigError(f"{where}.{name} is required")
                return default
            value = data[name]
            if isinstance(value, bool) or not isinstance(value, types):
                if value is None and default is None:
                    return None
                names_ = " or ".join(t.__name__ for t in types)
                raise ConfigError(f"{where}.{name} must be {names_}, got {value!r}")
            return value

        def point(name: str) -> tuple[float, float]:
            value = data.get(name)
            if not (
                isinstance(value, list)
                and len(value) == 2
                and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
            ):
                raise ConfigError(f"{where}.{name} must be [north_m, east_m], got {value!r}")
            return (float(value[0]), float(value[1]))

        world = get("world", (dict,))
        fence = get("fence", (dict,), None)
        return cls(
            campaign_seed=get("campaign_seed", (int,)),
            index=get("index", (int,)),
            kind=get("kind", (str,)),
            world=dict(world),
            start_ne_m=point("start_ne_m"),
            goal_ne_m=point("goal_ne_m"),
            sim_seed=get("sim_seed", (int,)),
            max_time_s=float(get("max_time_s", (int, float))),
            oracle_length_m=float(get("oracle_length_m", (int, float))),
            fence=None if fence is None else dict(fence),
            state_delay_ticks=get("state_delay_ticks", (int,), LINK_DELAY_TICKS),
            command_delay_ticks=get("command_delay_ticks", (int,), LINK_DELAY_TICKS),
            sensor_noise_std_m=float(get("sensor_noise_std_m", (int, float), SENSOR_NOISE_STD_M)),
            sensor_dropout_prob=float(
                get("sensor_dropout_prob", (int, float), SENSOR_DROPOUT_PROB)
            ),
        )


@dataclass(frozen=True)
class CampaignOptions:
    """Settings shared by every world of a campaign.

    Parameters
    ----------
    kinds
        Names of the world kinds to cycle through (default all of :data:`KINDS`).
    max_time_s
        If set, overrides ``10 * oracle + 60`` as every flight's time limit [s].
    fences
        Draw a random fence per world (:func:`sample_fence`).
    """

    kinds: tuple[str, ...] = KIND_NAMES
    max_time_s: float | None = None
    fences: bool = True


@dataclass
class _Draw:
    start_ne_m: tuple[float, float]
    goal_ne_m: tuple[float, float]
    oracle_length_m: float
    unreachable_draws: int


def walled(world: World, thickness_m: float = WALL_M) -> World:
    """``world`` with a blocked border of ``thickness_m`` (at least one cell) drawn outside
    it: the origin moves out by the wall, every position keeps its meaning."""
    res = world.spec.resolution_m
    pad = max(1, math.ceil(thickness_m / res - 1e-9))
    blocked = np.pad(world.blocked, pad, mode="constant", constant_values=True)
    s = world.spec
    spec = GridSpec(s.origin_n_m - pad * res, s.origin_e_m - pad * res, res, *blocked.shape)
    return World(
        name=world.name,
        spec=spec,
        blocked=blocked,
        start=world.start,
        goal=world.goal,
        waypoints=world.waypoints,
        description=world.description + ", walled",
    )


def campaign_world(spec: Mapping[str, Any]) -> World:
    """The walled world of a ``build_world`` mapping (raises ConfigError on a bad one)."""
    return walled(build_world(spec))


def planner_inflation_m(
    vehicle: VehicleParams | None = None, config: SimConfig | None = None
) -> float:
    """The A* inflation the simulated planner uses [m] (vehicle radius plus one map cell)."""
    cfg = config or SimConfig()
    v = vehicle or cfg.vehicle
    return inflation_for(v.radius_m, cfg.map_resolution_m)


FENCE_MARGIN_M = DEFAULT_MARGIN_M
"""Margin of every campaign fence: the planner keeps the vehicle's centre this far inside [m]."""


def sample_fence(world: World, rng: np.random.Generator) -> dict[str, Any]:
    """The one place a campaign fence is drawn (JSON, read by :func:`fence_from_json`).

    An inclusion polygon of 6-9 vertices, star-shaped about the world's centre (so simple):
    vertex ``k`` at a sorted random bearing, at U(0.65, 1) of the way to the world's edge;
    then 0-2 exclusion circles of radius U(1, 3) m and, one world in two, an exclusion
    rectangle of sides U(1.5, 5) m turned by a random angle, all centred inside the inclusion.
    """
    spec = world.spec
    res = spec.resolution_m
    n0, e0 = spec.origin_n_m + WALL_M, spec.origin_e_m + WALL_M
    n1 = spec.origin_n_m + spec.n_rows * res - WALL_M
    e1 = spec.origin_e_m + spec.n_cols * res - WALL_M
    cn, ce = 0.5 * (n0 + n1), 0.5 * (e0 + e1)
    k = int(rng.integers(6, 10))
    bearings = np.sort(rng.uniform(0.0, 2.0 * math.pi, size=k))
    vertices = []
    for b in bearings:
        dn, de = math.cos(b), math.sin(b)
        # Distance from the centre to the box edge along this bearing.
        to_edge = min(
            (n1 - cn) / abs(dn) if abs(dn) > 1e-9 else math.inf,
            (e1 - ce) / abs(de) if abs(de) > 1e-9 else math.inf,
        )
        r = to_edge * float(rng.uniform(0.65, 1.0))
        vertices.append([round(cn + r * dn, 3), round(ce + r * de, 3)])
    inclusion = fence_from_shapes(inclusion_polygons=[[(v[0], v[1]) for v in vertices]])

    def inside_point() -> tuple[float, float]:
        for _ in range(100):
            p = (float(rng.uniform(n0, n1)), float(rng.uniform(e0, e1)))
            if inclusion.contains(*p):
                return p
        return (cn, ce)

    circles = []
    for _ in range(int(rng.integers(0, 3))):
        c = inside_point()
        circles.append([[round(c[0], 3), round(c[1], 3)], round(float(rng.uniform(1.0, 3.0)), 3)])
    polygons = []
    if rng.random() < 0.5:
        cn_, ce_ = inside_point()
        a, b = rng.uniform(0.75, 2.5, size=2)
        th = float(rng.uniform(0.0, math.pi))
        ct, st = math.cos(th), math.sin(th)
        corners = [(a, b), (-a, b), (-a, -b), (a, -b)]
        polygons.append(
            [[round(cn_ + x * ct - y * st, 3), round(ce_ + x * st + y * ct, 3)] for x, y in corners]
        )
    return {
        "margin_m": FENCE_MARGIN_M,
        "inclusion_polygons": [vertices],
        "exclusion_polygons": polygons,
        "inclusion_circles": [],
        "exclusion_circles": circles,
    }


def fence_from_json(fence: Mapping[str, Any] | None) -> Fence | None:
    """The :class:`Fence` of a scenario's ``fence`` (None for none); ConfigError if bad."""
    if fence is None:
        return None
    try:
        return fence_from_shapes(
            inclusion_polygons=[[(float(n), float(e)) for n, e in p]
                                for p in fence.get("inclusion_polygons", [])],
            exclusion_polygons=[[(float(n), float(e)) for n, e in p]
                                for p in fence.get("exclusion_polygons", [])],
            inclusion_circles=[((float(c[0]), float(c[1])), float(r))
                               for c, r in fence.get("inclusion_circles", [])],
            exclusion_circles=[((float(c[0]), float(c[1])), float(r))
                               for c, r in fence.get("exclusion_circles", [])],
            margin_m=float(fence.get("margin_m", FENCE_MARGIN_M)),
        )  # fmt: skip
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"scenario.fence: not a fence: {exc}") from exc


def fence_mask(world: World, fence: Fence | None, keep_m: float) -> NDArray[np.bool_]:
    """Cells whose centre is at least ``margin + keep_m`` inside the fence (all without one):
    what the planner leaves open when it treats the fence minus its margin as a wall and
    grows walls by ``keep_m``."""
    if fence is None:
        return np.ones(world.spec.shape, dtype=np.bool_)
    need = fence.margin_m + keep_m + world.spec.resolution_m * math.sqrt(0.5)
    mask: NDArray[np.bool_] = fence.signed_distance_grid(world.spec, need + 1.0) >= need
    return mask


def fence_for_planner(fence: Mapping[str, Any] | None) -> dict[str, Any]:
    """The one place a scenario's fence is handed to :func:`run_mission` (its keywords)."""
    f = fence_from_json(fence)
    return {} if f is None else {"fence": f}


def _cell_centre(spec: GridSpec, i: int, j: int) -> tuple[float, float]:
    n, e = spec.cell_to_world(i, j)
    return (float(n), float(e))


def draw_start_goal(
    world: World,
    rng: np.random.Generator,
    min_distance_m: float,
    max_distance_m: float = math.inf,
    vehicle: VehicleParams | None = None,
    fence: Fence | None = None,
) -> _Draw | None:
    """Draw start and goal until a pair is reachable on the planner's inflated map.

    Both are drawn uniformly among the cells with ``ENDPOINT_CLEARANCE_M`` of clearance, at
    least ``min_distance_m`` (relaxed to 40 % of the world's side in a small world, never
    below ``MIN_DISTANCE_FLOOR_M``) and at most ``max_distance_m`` apart; reachable = same
    4-connected component of the inflated map (``scipy.ndimage.label``). Returns None after
    ``MAX_DRAWS`` unreachable draws.
    """
    v = vehicle or VehicleParams()
    spec = world.spec
    res = spec.resolution_m
    inflation = planner_inflation_m(v)
    inflated = world.free_space_mask(inflation) & fence_mask(world, fence, inflation)
    labels, _ = ndimage.label(inflated)
    endpoints = world.free_space_mask(ENDPOINT_CLEARANCE_M)
    endpoints &= fence_mask(world, fence, ENDPOINT_CLEARANCE_M)
    ii, jj = np.nonzero(endpoints)
    if ii.size < 2:
        return None
    min_d = max(MIN_DISTANCE_FLOOR_M, min(min_distance_m, 0.4 * max(world.size_m)))
    unreachable = 0
    for _ in range(MAX_DRAWS * 4):
        a, b = rng.integers(0, ii.size, size=2)
        d_m = math.hypot(float(ii[a] - ii[b]), float(jj[a] - jj[b])) * res
        if not min_d <= d_m <= max_distance_m:
            continue  # too close or too far: not a draw
        la, lb = labels[ii[a], jj[a]], labels[ii[b], jj[b]]
        if la == 0 or la != lb:
            unreachable += 1
            if unreachable >= MAX_DRAWS:
                return None
            continue
        oracle = _optimal_length_m(
            world, (int(ii[a]), int(jj[a])), (int(ii[b]), int(jj[b])), v, fence
        )
        return _Draw(
            _cell_centre(spec, int(ii[a]), int(jj[a])),
            _cell_centre(spec, int(ii[b]), int(jj[b])),
            oracle,
            unreachable,
        )
    return None


def _optimal_length_m(
    world: World,
    a: tuple[int, int],
    b: tuple[int, int],
    vehicle: VehicleParams,
    fence: Fence | None = None,
) -> float:
    """Octile A* length over the cells a disc of the vehicle's radius fits in, inside the
    fence minus its margin [m]."""
    free = world.free_space_mask(vehicle.radius_m) & fence_mask(world, fence, 0.0)
    result = astar(~free, a, b)
    if result.status is not PathStatus.FOUND:  # the inflated map's path fits the radius too
        raise RuntimeError(f"no oracle path from {a} to {b} in {world.name}")
    return float(result.length_cells) * world.spec.resolution_m


WORLD_REDRAWS = 5
"""Seeds tried for a world whose generator refuses its own suggested route."""


def _build_kind(kind: WorldKind, rng: np.random.Generator) -> tuple[dict[str, Any], World, int]:
    """A world of ``kind`` with a seed from ``rng``: its mapping, the walled world, and how
    many seeds were refused first (a generator raises when its own suggested route is not
    reachable, e.g. a dense estate's; the campaign draws its own start and goal, but the
    generator's check stands, so the next seed is taken)."""
    for redraw in range(WORLD_REDRAWS):
        spec = dict(kind.spec)
        if kind.seeded:
            spec["seed"] = int(rng.integers(0, 2**31 - 1))
        try:
            return spec, campaign_world(spec), redraw
        except ConfigError as exc:
            if not kind.seeded or "not reachable" not in str(exc) or redraw == WORLD_REDRAWS - 1:
                raise
    raise AssertionError("unreachable")  # pragma: no cover


def make_scenario(
    campaign_seed: int, index: int, options: CampaignOptions
) -> tuple[Scenario | None, World, dict[str, Any]]:
    """World ``index`` of campaign ``campaign_seed``: its scenario (None if the world has no
    reachable pair), the walled world, and draw figures for the report."""
    if not options.kinds:
        raise ConfigError("at least one world kind is needed")
    by_name = {k.name: k for k in KINDS}
    kind = by_name[options.kinds[index % len(options.kinds)]]
    rng = np.random.default_rng([campaign_seed, index])
    t0 = time.perf_counter()
    spec, world, redraws = _build_kind(kind, rng)
    build_s = time.perf_counter() - t0
    info: dict[str, Any] = {"build_s": round(build_s, 3), "world_redraws": redraws}
    unreachable = 0
    fence_draw = 0
    for fence_draw in range(FENCE_REDRAWS if options.fences else 1):  # noqa: B007
        fence = sample_fence(world, rng) if options.fences else None
        draw = draw_start_goal(
            world, rng, kind.min_distance_m, kind.max_distance_m, fence=fence_from_json(fence)
        )
        if draw is not None:
            break
        unreachable += MAX_DRAWS
    info["fence_redraws"] = fence_draw
    if draw is None:
        info["unreachable_draws"] = unreachable
        return None, world, info
    info["unreachable_draws"] = unreachable + draw.unreachable_draws
    oracle_s = oracle_time_from_length_s(draw.oracle_length_m, PlannerParams())
    max_time = options.max_time_s if options.max_time_s is not None else 10.0 * oracle_s + 60.0
    scenario = Scenario(
        campaign_seed=campaign_seed,
        index=index,
        kind=kind.name,
        world=spec,
        start_ne_m=draw.start_ne_m,
        goal_ne_m=draw.goal_ne_m,
        sim_seed=int(rng.integers(0, 2**31 - 1)),
        max_time_s=round(max_time, 3),
        oracle_length_m=round(draw.oracle_length_m, 4),
        fence=fence,
    )
    return scenario, world, info


def sim_config(scenario: Scenario) -> SimConfig:
    """The simulator settings of a scenario."""
    sensor = RangefinderParams(
        noise_std_m=scenario.sensor_noise_std_m, dropout_prob=scenario.sensor_dropout_prob
    )
    return SimConfig(
        algorithm=Algorithm.COAA,
        max_time_s=scenario.max_time_s,
        sensor=sensor,
        seed=scenario.sim_seed,
        state_delay_ticks=scenario.state_delay_ticks,
        command_delay_ticks=scenario.command_delay_ticks,
    )


def fly(
    world: World,
    scenario: Scenario,
    params: PlannerParams | None = None,
    keep: list[RunResult] | None = None,
) -> dict[str, Any]:
    """Fly a scenario in its (walled) world; the row of figures for JSON. ``keep``: a list
    the full :class:`RunResult` (trajectory, learned map) is appended to."""
    p = params or PlannerParams()
    oracle_s = oracle_time_from_length_s(scenario.oracle_length_m, p)
    t0 = time.perf_counter()
    r = run_mission(
        world,
        p,
        sim_config(scenario),
        waypoints=[Waypoint(*scenario.goal_ne_m)],
        start_ne_m=scenario.start_ne_m,
        **fence_for_planner(scenario.fence),
    )
    wall_s = time.perf_counter() - t0
    if keep is not None:
        keep.append(r)
    breaches = r.fence_breaches
    success = r.success and not breaches
    return {
        "status": "ok" if success else "failed",
        "success": success,
        "reason": r.reason,
        "collisions": r.collisions,
        "fence_breaches": breaches,
        "min_fence_distance_m": round(r.min_fence_distance_m, 3)
        if math.isfinite(r.min_fence_distance_m) else None,
        "fence_holds": r.fence_holds,
        "min_clearance_m": round(r.min_clearance_m, 3) if math.isfinite(r.min_clearance_m)
        else None,
        "flight_time_s": round(r.flight_time_s, 3),
        "oracle_time_s": round(oracle_s, 3),
        "ratio": round(r.flight_time_s / oracle_s, 4) if oracle_s > 0 else None,
        "path_length_m": round(r.path_length_m, 3),
        "cpu_s": round(r.cpu_s, 4),
        "astar_calls": r.astar_calls,
        "stuck_events": r.stuck_events,
        "wall_s": round(wall_s, 3),
    }  # fmt: skip


_WARM = False


def run_world(job: tuple[int, int, CampaignOptions]) -> dict[str, Any]:
    """Build, draw and fly world ``index`` of campaign ``seed`` (``job = (seed, index,
    options)``); never raises: an exception becomes a row with status ``error``. This is the
    task every engine runs."""
    global _WARM
    seed, index, options = job
    if not _WARM:
        from coaa_offboard.app.warmup import warm_up_kernels

        warm_up_kernels()
        _WARM = True
    kind = options.kinds[index % len(options.kinds)] if options.kinds else "?"
    row: dict[str, Any] = {"index": index, "kind": kind}
    t0 = time.perf_counter()
    c0 = time.process_time()
    scenario: Scenario | None = None
    try:
        scenario, world, info = make_scenario(seed, index, options)
        row.update(info)
        if scenario is None:
            row.update(status="unreachable", success=None, reason="no reachable start/goal pair")
        else:
            row.update(fly(world, scenario))
    except Exception as exc:  # the campaign goes on; the row says what happened
        row.update(status="error", success=False, reason=f"{type(exc).__name__}: {exc}",
                   traceback=traceback.format_exc(limit=8))  # fmt: skip
    row["scenario"] = None if scenario is None else scenario.to_json()
    row["total_s"] = round(time.perf_counter() - t0, 3)
    row["total_cpu_s"] = round(time.process_time() - c0, 3)
    return row


def _quantiles(values: Sequence[float], qs: Sequence[float]) -> dict[str, float] | None:
    if not values:
        return None
    arr = np.asarray(values, dtype=np.float64)
    out = {f"p{q:g}": round(float(np.percentile(arr, q)), 3) for q in qs}
    out["min"] = round(float(arr.min()), 3)
    out["max"] = round(float(arr.max()), 3)
    return out


def summarize(rows: Sequence[Mapping[str, Any]], wall_s: float) -> dict[str, Any]:
    """Success where reachable, collisions, fence breaches, the distributions of min
    clearance and flight/oracle, worlds per minute, and the same per kind."""
    flown = [r for r in rows if r["status"] in ("ok", "failed")]
    ok = [r for r in flown if r["success"]]
    clear = [r["min_clearance_m"] for r in flown if r.get("min_clearance_m") is not None]
    ratios = [r["ratio"] for r in ok if r.get("ratio") is not None]
    fenced = [r for r in flown if r["scenario"] and r["scenario"]["fence"] is not None]
    fence_d = [r["min_fence_distance_m"] for r in fenced if r["min_fence_distance_m"] is not None]
    per_kind: dict[str, dict[str, Any]] = {}
    for name in dict.fromkeys(r["kind"] for r in rows):
        rs = [r for r in rows if r["kind"] == name]
        fl = [r for r in rs if r["status"] in ("ok", "failed")]
        kr = [r["ratio"] for r in fl if r["success"] and r.get("ratio") is not None]
        kc = [r["min_clearance_m"] for r in fl if r.get("min_clearance_m") is not None]
        per_kind[name] = {
            "worlds": len(rs),
            "flown": len(fl),
            "successes": sum(1 for r in fl if r["success"]),
            "collisions": sum(r["collisions"] for r in fl),
            "fence_breaches": sum(r["fence_breaches"] for r in fl),
            "unreachable_worlds": sum(1 for r in rs if r["status"] == "unreachable"),
            "errors": sum(1 for r in rs if r["status"] == "error"),
            "median_ratio": round(float(np.median(kr)), 3) if kr else None,
            "min_clearance_m": round(float(min(kc)), 3) if kc else None,
            "median_wall_s": round(float(np.median([r["total_s"] for r in rs])), 3),
            "cpu_s": round(float(sum(r.get("total_cpu_s", 0.0) for r in rs)), 1),
        }
    return {
        "worlds": len(rows),
        "flown": len(flown),
        "successes": len(ok),
        "success_rate": round(len(ok) / len(flown), 4) if flown else None,
        "collisions": int(sum(r["collisions"] for r in flown)),
        "worlds_with_collisions": sum(1 for r in flown if r["collisions"]),
        "fenced": len(fenced),
        "fence_breaches": int(sum(r["fence_breaches"] for r in flown)),
        "worlds_with_fence_breaches": sum(1 for r in flown if r["fence_breaches"]),
        "min_fence_distance_m": _quantiles(fence_d, (1, 5, 50)),
        "unreachable_worlds": sum(1 for r in rows if r["status"] == "unreachable"),
        "unreachable_draws": int(sum(r.get("unreachable_draws", 0) for r in rows)),
        "errors": sum(1 for r in rows if r["status"] == "error"),
        "min_clearance_m": _quantiles(clear, (1, 5, 50)),
        "ratio": _quantiles(ratios, (50, 90, 99)),
        "simulated_s": round(float(sum(r.get("flight_time_s", 0.0) for r in flown)), 1),
        "worlds_cpu_s": round(float(sum(r.get("total_cpu_s", 0.0) for r in rows)), 1),
        "wall_s": round(wall_s, 2),
        "worlds_per_min": round(60.0 * len(rows) / wall_s, 2) if wall_s > 0 else None,
        "per_kind": per_kind,
    }


def is_failure(row: Mapping[str, Any]) -> bool:
    """A flown world that did not succeed, or one whose run raised."""
    return row["status"] in ("failed", "error")


def write_case(row: Mapping[str, Any], cases_dir: Path) -> Path:
    """Write a failed world as a case file; returns its path."""
    cases_dir.mkdir(parents=True, exist_ok=True)
    sc = row.get("scenario")
    seed = sc["campaign_seed"] if sc else "x"
    path = cases_dir / f"case-{seed}-{row['index']:05d}-{row['kind'].replace('@', '-')}.json"
    result = {k: v for k, v in row.items() if k != "scenario"}
    case = {
        "format": CASE_FORMAT,
        "replay": f"coaa-bench campaign --replay {path}",
        "scenario": sc,
        "result": result,
    }
    path.write_text(json.dumps(case, indent=1) + "\n")
    return path


def load_case(path: Path) -> tuple[Scenario, dict[str, Any]]:
    """Read a case file: its scenario and recorded result (ConfigError when unreadable)."""
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read case file: {exc.strerror}") from exc
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: not JSON: {exc}") from exc
    if not isinstance(data, dict) or data.get("format") != CASE_FORMAT:
        raise ConfigError(f"{path}: expected a campaign case (format {CASE_FORMAT!r})")
    if data.get("scenario") is None:
        raise ConfigError(f"{path}: the case has no scenario (its world raised before one)")
    scenario = Scenario.from_json(data["scenario"], f"{path}: scenario")
    recorded = data.get("result")
    return scenario, dict(recorded) if isinstance(recorded, dict) else {}


_COMPARED = ("success", "collisions", "fence_breaches", "flight_time_s", "min_clearance_m")


def replay(path: Path, plot: Path | None = None) -> dict[str, Any]:
    """Fly a case file's scenario again; ``reproduced`` when the outcome matches the record.
    ``plot``: also draw the world, the fence and the flown track to that image file."""
    scenario, recorded = load_case(path)
    world = campaign_world(scenario.world)
    from coaa_offboard.app.warmup import warm_up_kernels

    warm_up_kernels()
    runs: list[RunResult] = []
    row = fly(world, scenario, keep=runs)
    if plot is not None:
        plot_case(world, scenario, runs[0], row, plot)
    same = all(row.get(k) == recorded.get(k) for k in _COMPARED if k in recorded)
    return {"case": str(path), "scenario": scenario.to_json(), "result": row,
            "recorded": recorded, "reproduced": same}  # fmt: skip


def plot_case(
    world: World, scenario: Scenario, run: RunResult, row: Mapping[str, Any], path: Path
) -> None:
    """Draw a replayed case: the world, the fence (inclusion purple, exclusions red), the
    track (blue)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    from coaa_offboard.sim.worlds import plot_world

    n, e = world.size_m
    fig, ax = plt.subplots(figsize=(8.0, 8.0 * n / max(e, 1e-9) + 0.8))
    plot_world(world, ax, trajectory=run.trajectory_ne_m, show_mission=False)
    fence = scenario.fence or {}
    for poly, colour in [(p, "tab:purple") for p in fence.get("inclusion_polygons", [])] + [
        (p, "tab:red") for p in fence.get("exclusion_polygons", [])
    ]:
        pts = np.asarray([*poly, poly[0]], dtype=np.float64)
        ax.plot(pts[:, 1], pts[:, 0], color=colour, lw=1.2)
    for (cn, ce), r in fence.get("exclusion_circles", []):
        ax.add_patch(Circle((ce, cn), r, fill=False, color="tab:red", lw=1.2))
    (sn, se), (gn, ge) = scenario.start_ne_m, scenario.goal_ne_m
    ax.plot([se], [sn], "o", color="tab:green", ms=8)
    ax.plot([ge], [gn], "*", color="tab:red", ms=12)
    ax.set_title(
        f"{scenario.kind} (campaign {scenario.campaign_seed}, world {scenario.index}): "
        f"{row['status']}, {row['reason']}, {row['flight_time_s']} s"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
