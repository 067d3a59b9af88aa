"""``coaa-bench navigate MAP.map SCEN.scen --cell-m C``: fly MovingAI scenarios, map unknown.

Each scenario of a MovingAI ``.scen`` file is flown from its start to its goal (the cell
centres of the scenario's ``(x, y)``, i.e. cells ``(i = y, j = x)``) on the ``.map`` scaled so
that one map cell is ``C`` metres, with the vehicle model, the simulated rangefinder and the
Table 1 parameters, the planner knowing nothing at take-off. The oracle is a vehicle that
knew the map and flew its optimal length at V_max: ``oracle_time_s = optimal_length * C /
V_max``; ``ratio = flight_time_s / oracle_time_s`` (never below ~1, since V_max is a bound).

``--known-map`` flies the same scenarios with the whole map known at take-off (the truth
as a prior map, :func:`truth_prior`): what the vehicle's dynamics alone cost against the
oracle, so the rest of the ratio is the price of not knowing the map.

The map is all there is (MovingAI semantics): the world is built once per map and walled by
one blocked map cell on every side, so no flight can leave the map to go round it.
Each flight is given ``10 * oracle + 60`` s of simulated time.

Exit codes: 0 every scenario succeeded without collision, 1 at least one did not,
2 a bad input file or argument.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from coaa_offboard.app.warmup import warm_up_kernels
from coaa_offboard.core.grid import OccupancyGrid
from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.core.movingai import (
    Scenario,
    check_scenarios,
    load_map,
    load_scenarios,
    packaged_map_dir,
)
from coaa_offboard.core.params import PlannerParams
from coaa_offboard.core.planner import Waypoint
from coaa_offboard.errors import ConfigError
from coaa_offboard.sim.engine import Algorithm, SimConfig, map_spec_for, run_mission
from coaa_offboard.sim.world import World
from coaa_offboard.sim.worlds import from_movingai, movingai_cell_center

ProgressFn = Callable[[int, int, dict[str, Any]], None]
"""Called after each scenario with (done, total, that scenario's figures)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the ``navigate`` subcommand's arguments."""
    parser.add_argument("map", type=Path, help="MovingAI .map file")
    parser.add_argument("scen", type=Path, help="MovingAI .scen file for that map")
    parser.add_argument(
        "--cell-m", type=float, required=True, metavar="C", help="size of one map cell [m]"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--limit", type=int, default=None, metavar="K", help="fly only the first K scenarios"
    )
    parser.add_argument(
        "--every",
        type=int,
        default=None,
        metavar="N",
        help="fly every N-th scenario, taken from the list sorted by bucket (spread over "
        "path lengths); applied before --limit",
    )
    parser.add_argument(
        "--workers", type=int, default=1, metavar="N",
        help="fly the scenarios in N processes (default 1; the figures do not change)",
    )  # fmt: skip
    parser.add_argument(
        "--known-map", action="store_true",
        help="start every flight knowing the whole map (the truth as a prior map)",
    )  # fmt: skip
    parser.add_argument(
        "--algorithm",
        choices=[a.value for a in Algorithm],
        default=Algorithm.COAA.value,
        help="planner to fly (default coaa)",
    )


def select_scenarios(
    scenarios: Sequence[Scenario], limit: int | None = None, every: int | None = None
) -> list[Scenario]:
    """``every``: every N-th of the list stably sorted by bucket; then the first ``limit``."""
    chosen = list(scenarios)
    if every is not None:
        chosen = sorted(chosen, key=lambda s: s.bucket)[::every]
    if limit is not None:
        chosen = chosen[:limit]
    return chosen


def resolve(path: Path) -> Path:
    """``path``, or the packaged MovingAI file of that bare name if ``path`` does not exist."""
    packaged = packaged_map_dir() / path.name
    if not path.exists() and path.parent == Path() and packaged.exists():
        return packaged
    return path


def walled_world(map_path: Path, cell_m: float) -> World:
    """The MovingAI world of ``map_path`` with a wall of one map cell around it.

    The wall lies outside the map (origin moved to ``(-cell_m, -cell_m)``), so map cell
    ``(x, y)`` keeps its centre :func:`~coaa_offboard.sim.worlds.movingai_cell_center`.
    """
    inner = from_movingai(map_path, cell_m)
    res = inner.spec.resolution_m
    pad = round(cell_m / res)
    blocked = np.pad(inner.blocked, pad, mode="constant", constant_values=True)
    spec = GridSpec(-pad * res, -pad * res, res, blocked.shape[0], blocked.shape[1])
    return World(
        name=inner.name,
        spec=spec,
        blocked=blocked,
        start=inner.start,
        goal=inner.goal,
        description=inner.description + ", walled",
    )


def truth_prior(world: World, path_yaml: Path) -> Path:
    """Save ``world``'s truth as a ``map_server`` prior on the simulator's learned-map grid
    (``SimConfig`` resolution and margin): a cell is occupied if an obstacle comes within
    half a cell of its centre, free otherwise. Returns ``path_yaml``."""
    cfg = SimConfig()
    grid = OccupancyGrid(map_spec_for(world, cfg.map_resolution_m, cfg.map_margin_m))
    ii, jj = np.meshgrid(np.arange(grid.spec.n_rows), np.arange(grid.spec.n_cols), indexing="ij")
    n, e = grid.spec.cell_to_world(ii, jj)
    grid.mark_occupied(np.asarray(world.clearance_m(n, e)) < 0.5 * grid.spec.resolution_m)
    grid.log_odds[~grid.occupied] = grid.model.clamp_min
    grid.observed[:] = True
    grid.save(path_yaml)
    return path_yaml


def oracle_time_from_length_s(optimal_length_m: float, params: PlannerParams) -> float:
    """The oracle: a vehicle that knew the map flies the optimal length at V_max [s]."""
    return optimal_length_m / params.v_max_m_s


def oracle_time_s(s: Scenario, cell_m: float, params: PlannerParams) -> float:
    """Time of a vehicle that knew the map: the scenario's optimal length at V_max [s]."""
    return oracle_time_from_length_s(s.optimal_length * cell_m, params)


def fly_scenario(
    world: World,
    s: Scenario,
    cell_m: float,
    algorithm: Algorithm,
    params: PlannerParams | None = None,
    prior_map: Path | None = None,
) -> dict[str, Any]:
    """Fly one scenario on ``world`` (from :func:`walled_world`); its figures for JSON.
    ``prior_map``: a map known at take-off (:func:`truth_prior` for the whole map)."""
    p = params or PlannerParams()
    start = movingai_cell_center(s.start_x, s.start_y, cell_m)
    goal = movingai_cell_center(s.goal_x, s.goal_y, cell_m)
    oracle = oracle_time_s(s, cell_m, p)
    config = SimConfig(algorithm=algorithm, max_time_s=10.0 * oracle + 60.0, prior_map=prior_map)
    t0 = time.perf_counter()
    r = run_mission(world, p, config, waypoints=[Waypoint(*goal)], start_ne_m=start)
    wall_s = time.perf_counter() - t0
    return {
        "line": s.line,
        "bucket": s.bucket,
        "start_xy": [s.start_x, s.start_y],
        "goal_xy": [s.goal_x, s.goal_y],
        "optimal_length": s.optimal_length,
        "success": r.success,
        "reason": r.reason,
        "collisions": r.collisions,
        "flight_time_s": round(r.flight_time_s, 3),
        "oracle_time_s": oracle,
        "ratio": round(r.flight_time_s / oracle, 4) if oracle > 0 else None,
        "path_length_m": round(r.path_length_m, 3),
        "cpu_s": round(r.cpu_s, 6),
        "planning_cpu_s": round(r.planning_cpu_s, 6),
        "astar_calls": r.astar_calls,
        "astar_expansions": r.astar_expansions,
        "stuck_events": r.stuck_events,
        "min_clearance_m": round(r.min_clearance_m, 3)
        if math.isfinite(r.min_clearance_m)
        else None,
        "wall_s": round(wall_s, 3),
    }


def summarize(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Success rate, collisions and flight/oracle ratios over the flown scenarios."""
    ok = [r for r in rows if r["success"]]
    ratios = [r["ratio"] for r in ok if r["ratio"] is not None]
    clearances = [r["min_clearance_m"] for r in rows if r["min_clearance_m"] is not None]
    n = len(rows)
    return {
        "scenarios": n,
        "successes": len(ok),
        "success_rate": round(len(ok) / n, 4) if n else None,
        "collisions": int(sum(r["collisions"] for r in rows)),
        "scenarios_with_collisions": sum(1 for r in rows if r["collisions"]),
        "median_ratio": round(float(np.median(ratios)), 3) if ratios else None,
        "p90_ratio": round(float(np.percentile(ratios, 90)), 3) if ratios else None,
        "max_ratio": round(float(np.max(ratios)), 3) if ratios else None,
        "min_clearance_m": round(float(min(clearances)), 3) if clearances else None,
        "median_cpu_s": round(float(np.median([r["cpu_s"] for r in rows])), 4) if n else None,
        "total_astar_calls": int(sum(r["astar_calls"] for r in rows)),
        "failures": [{"line": r["line"], "reason": r["reason"]} for r in rows if not r["success"]],
    }


_WORKER_WORLD: World | None = None


def _init_worker(map_path: Path, cell_m: float) -> None:
    global _WORKER_WORLD
    _WORKER_WORLD = walled_world(map_path, cell_m)
    warm_up_kernels()


def _fly_in_worker(job: tuple[Scenario, float, Algorithm, Path | None]) -> dict[str, Any]:
    assert _WORKER_WORLD is not None
    s, cell_m, algorithm, prior = job
    return fly_scenario(_WORKER_WORLD, s, cell_m, algorithm, prior_map=prior)


def navigate(
    map_path: Path,
    scen_path: Path,
    cell_m: float,
    algorithm: Algorithm = Algorithm.COAA,
    limit: int | None = None,
    every: int | None = None,
    progress: ProgressFn | None = None,
    workers: int = 1,
    known_map: bool = False,
) -> dict[str, Any]:
    """Fly the selected scenarios; ``{"summary": {...}, "scenarios": [...]}``.

    With ``workers`` > 1 the flights run in that many processes (each builds the world once);
    every flight is deterministic, so the figures are the same, only ``wall_s`` changes.
    With ``known_map`` every flight starts knowing the whole map (:func:`truth_prior`).

    Raises
    ------
    ConfigError
        A bad map or scenario file, a scenario that does not fit the map, no scenario left.
    """
    map_path, scen_path = resolve(map_path), resolve(scen_path)
    grid = load_map(map_path)
    scenarios = load_scenarios(scen_path)
    check_scenarios(grid, scenarios, scen_path)
    chosen = select_scenarios(scenarios, limit, every)
    if not chosen:
        raise ConfigError(f"{scen_path}: expected at least one scenario to fly, found none")
    warm_up_kernels()  # else the first flight's CPU includes compiling or loading A*
    t0 = time.perf_counter()
    world = walled_world(map_path, cell_m)
    build_s = time.perf_counter() - t0
    with tempfile.TemporaryDirectory(prefix="coaa-navigate-") as tmp:
        prior = truth_prior(world, Path(tmp) / "truth.yaml") if known_map else None
        rows = _fly_all(world, map_path, chosen, cell_m, algorithm, prior, workers, progress)
    summary = {
        "map": str(map_path),
        "scen": str(scen_path),
        "cell_m": cell_m,
        "algorithm": algorithm.value,
        "known_map": known_map,
        "map_size_cells": [grid.width, grid.height],
        "world_build_s": round(build_s, 3),
        "wall_s": round(time.perf_counter() - t0, 3),
        **summarize(rows),
    }
    return {"summary": summary, "scenarios": rows}


def _fly_all(
    world: World,
    map_path: Path,
    chosen: Sequence[Scenario],
    cell_m: float,
    algorithm: Algorithm,
    prior: Path | None,
    workers: int,
    progress: ProgressFn | None,
) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    if workers > 1 and len(chosen) > 1:
        from concurrent.futures import ProcessPoolExecutor

        jobs = [(s, cell_m, algorithm, prior) for s in chosen]
        with ProcessPoolExecutor(
            min(workers, len(chosen)), initializer=_init_worker, initargs=(map_path, cell_m)
        ) as pool:
            for row in pool.map(_fly_in_worker, jobs):
                rows.append(row)
                if progress is not None:
                    progress(len(rows), len(chosen), row)
        return rows
    for s in chosen:
        rows.append(fly_scenario(world, s, cell_m, algorithm, prior_map=prior))
        if progress is not None:
            progress(len(rows), len(chosen), rows[-1])
    return rows


def _print_table(result: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    s = result["summary"]
    table = Table(
        title=f"{s['algorithm']} on {Path(s['map']).name}, {s['cell_m']:g} m cells, map "
        f"{'known' if s['known_map'] else 'unknown'} "
        f"({s['successes']}/{s['scenarios']} ok, {s['collisions']} collisions, "
        f"median ratio {s['median_ratio']})"
    )
    for col in ("line", "bucket", "ok", "coll", "flight s", "oracle s", "ratio", "cpu s",
                "A* calls", "min clear m"):  # fmt: skip
        table.add_column(col, justify="right")
    for r in result["scenarios"]:
        table.add_row(
            str(r["line"]), str(r["bucket"]), "yes" if r["success"] else r["reason"],
            str(r["collisions"]), f"{r['flight_time_s']:.1f}", f"{r['oracle_time_s']:.1f}",
            "-" if r["ratio"] is None else f"{r['ratio']:.2f}", f"{r['cpu_s']:.3f}",
            str(r["astar_calls"]), str(r["min_clearance_m"]),
        )  # fmt: skip
    Console(file=sys.stdout, width=140).print(table)


def run(args: argparse.Namespace) -> int:
    """Fly and print; returns 0 (all succeeded), 1 (a failure) or 2 (bad input)."""
    for name in ("limit", "every", "workers"):
        value = getattr(args, name)
        if value is not None and value < 1:
            print(f"coaa-bench navigate: --{name} must be >= 1, got {value}", file=sys.stderr)
            return 2
    try:
        result = navigate(
            Path(args.map),
            Path(args.scen),
            float(args.cell_m),
            Algorithm(args.algorithm),
            args.limit,
            args.every,
            workers=args.workers,
            known_map=args.known_map,
        )
    except ConfigError as exc:
        print(f"coaa-bench navigate: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result))
    else:
        _print_table(result)
    s = result["summary"]
    return 0 if s["successes"] == s["scenarios"] and s["collisions"] == 0 else 1
