"""``coaa-bench astar MAP.map SCEN.scen [--json] [--limit K]``: A* on MovingAI scenarios.

Runs every scenario of a MovingAI ``.scen`` file on its ``.map`` with danger weight 0 (pure
octile cost, no corner cutting, the MovingAI convention) and compares the path length with
the file's optimal length. One warm-up search runs first so that JIT compilation (or loading
numba's cache) is not timed. Prints one JSON object with ``--json``, else a short table.

Exit codes: 0 all lengths match, 1 at least one mismatch, 2 a bad input file.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from coaa_offboard.core.astar import PathStatus, astar
from coaa_offboard.core.movingai import check_scenarios, load_map, load_scenarios
from coaa_offboard.errors import ConfigError

REL_TOL = 1e-6


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the ``astar`` subcommand's arguments."""
    parser.add_argument("map", type=Path, help="MovingAI .map file")
    parser.add_argument("scen", type=Path, help="MovingAI .scen file for that map")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--limit", type=int, default=None, metavar="K", help="run only the first K scenarios"
    )


def relative_error(length: float, optimal: float) -> float:
    """|length - optimal| / optimal; with optimal 0 the match must be exact (else inf)."""
    if optimal == 0.0:
        return 0.0 if length == 0.0 else math.inf
    return abs(length - optimal) / optimal


def evaluate(map_path: Path, scen_path: Path, limit: int | None = None) -> dict[str, Any]:
    """Run the scenarios and return the summary figures (raises ConfigError on bad files)."""
    grid = load_map(map_path)
    scenarios = load_scenarios(scen_path)
    check_scenarios(grid, scenarios, scen_path)
    other = sorted({s.map_name for s in scenarios if Path(s.map_name).name != grid.name})
    if other:
        print(
            f"coaa-bench astar: note: {scen_path} names map(s) {', '.join(other[:3])}, "
            f"running them on {grid.name}",
            file=sys.stderr,
        )
    if limit is not None:
        scenarios = scenarios[:limit]
    if not scenarios:
        raise ConfigError(f"{scen_path}: expected at least one scenario, found none")

    first = scenarios[0]
    astar(grid.blocked, first.start_cell, first.goal_cell)  # warm-up: JIT / cache load

    times_ms = np.empty(len(scenarios))
    expansions = np.empty(len(scenarios), dtype=np.int64)
    rel_errors = np.empty(len(scenarios))
    no_path = 0
    for k, s in enumerate(scenarios):
        t0 = time.perf_counter()
        result = astar(grid.blocked, s.start_cell, s.goal_cell)
        times_ms[k] = (time.perf_counter() - t0) * 1e3
        expansions[k] = result.expansions
        if result.status is PathStatus.NO_PATH:
            no_path += 1
        rel_errors[k] = relative_error(result.length_cells, s.optimal_length)
    mismatches = int(np.count_nonzero(~(rel_errors <= REL_TOL)))
    max_rel = float(np.max(rel_errors))
    return {
        "map": str(map_path),
        "scen": str(scen_path),
        "scenarios": len(scenarios),
        "mismatches": mismatches,
        "no_path": no_path,
        # inf (a missing path, or a nonzero length where 0 was expected) is not JSON: null.
        "max_rel_error": max_rel if math.isfinite(max_rel) else None,
        "median_ms": float(np.median(times_ms)),
        "p99_ms": float(np.percentile(times_ms, 99)),
        "max_ms": float(np.max(times_ms)),
        "total_s": float(np.sum(times_ms) / 1e3),
        "expansions_median": float(np.median(expansions)),
    }


def _print_table(summary: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"A* on {Path(summary['map']).name} / {Path(summary['scen']).name}")
    table.add_column("figure")
    table.add_column("value", justify="right")
    table.add_row("scenarios", str(summary["scenarios"]))
    table.add_row("mismatches", str(summary["mismatches"]))
    table.add_row("no path", str(summary["no_path"]))
    max_rel = summary["max_rel_error"]
    table.add_row("max rel. error", "inf" if max_rel is None else f"{max_rel:.3g}")
    table.add_row("median ms", f"{summary['median_ms']:.3f}")
    table.add_row("p99 ms", f"{summary['p99_ms']:.3f}")
    table.add_row("max ms", f"{summary['max_ms']:.3f}")
    table.add_row("median expansions", f"{summary['expansions_median']:.0f}")
    Console(file=sys.stdout).print(table)


def run(args: argparse.Namespace) -> int:
    """Run the benchmark; returns 0 (all match), 1 (a mismatch) or 2 (bad file)."""
    limit: int | None = args.limit
    if limit is not None and limit < 1:
        print(f"coaa-bench astar: --limit must be >= 1, got {limit}", file=sys.stderr)
        return 2
    try:
        summary = evaluate(Path(args.map), Path(args.scen), limit)
    except ConfigError as exc:
        print(f"coaa-bench astar: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(summary))
    else:
        _print_table(summary)
    return 1 if summary["mismatches"] else 0
