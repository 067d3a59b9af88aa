"""``coaa-bench phase1 [--plot DIR] [--json]``: the paper's Phase 1 (Figures 8 and 9).

- **Factory floor, twice** (Figure 8): the first flight starts knowing nothing; the map it
  learned (``RunResult.grid``) is saved as a ROS ``map_server`` YAML+PGM and the second
  flight starts from it (``SimConfig(prior_map=...)``). Reported: both flights and how much
  faster the second is (``speedup`` = first / second flight time).
- **Palm-oil estate inventory route** (Figure 9): start, 2 waypoints, target.

With ``--plot DIR`` the prior map is kept in DIR (``factory_run1_map.yaml``/``.pgm``) and two
PNGs are written: ``phase1_factory.png`` and ``phase1_estate.png``: ground truth (black),
learned map (red), path flown (blue), waypoints, and where A* ran (magenta crosses).
Without it the prior lives in a temporary directory.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from coaa_offboard.core.grid import OccupancyGrid
from coaa_offboard.core.params import PlannerParams
from coaa_offboard.sim.engine import RunResult, SimConfig, map_spec_for, run_mission
from coaa_offboard.sim.world import World
from coaa_offboard.sim.worlds import factory_floor, palm_estate

PRIOR_NAME = "factory_run1_map.yaml"
FACTORY_PNG = "phase1_factory.png"
ESTATE_PNG = "phase1_estate.png"


@dataclass
class Phase1Runs:
    """The three flights and what the second factory flight started from."""

    factory: World
    first: RunResult
    second: RunResult
    prior_yaml: Path
    prior_occupied_cells: int
    estate: World
    estate_run: RunResult


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the ``phase1`` subcommand's arguments."""
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--plot", type=Path, metavar="DIR", help="write the PNGs (and the prior map) here"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the factory and estate")
    parser.add_argument("--max-time-s", type=float, default=600.0)


FACTORY_MAP_RESOLUTION_M = 0.25
"""The factory's learned-map cell size: ``planner.map_resolution_m`` of
``missions/factory_floor.yaml`` (a test checks they agree). On 0.5 m cells a 1.5 m gap
between a pillar and a rack looks as open to A* as a 2 m door; with the first flight's map
the second then planned through such gaps, failed them and flew round (49.5 s against the
first flight's 41.1 s); on 0.25 m cells 54.1 s then 42.4 s."""


def fly(prior_dir: Path, seed: int = 0, max_time_s: float = 600.0) -> Phase1Runs:
    """Fly the factory twice (the second from the first's map, saved in ``prior_dir``) and
    the estate route; the factory on :data:`FACTORY_MAP_RESOLUTION_M` cells."""
    params = PlannerParams()
    config = SimConfig(max_time_s=max_time_s)
    on_cells = SimConfig(max_time_s=max_time_s, map_resolution_m=FACTORY_MAP_RESOLUTION_M)
    factory = factory_floor(seed)
    first = run_mission(factory, params, on_cells)
    prior = prior_dir / PRIOR_NAME
    first.grid.save(prior)
    # What the second flight starts with: the same grid geometry, the prior merged in.
    start_grid = OccupancyGrid(
        map_spec_for(factory, on_cells.map_resolution_m, on_cells.map_margin_m)
    )
    start_grid.load_prior(prior)
    second = run_mission(factory, params, replace(on_cells, prior_map=prior))
    estate = palm_estate(seed)
    return Phase1Runs(
        factory=factory,
        first=first,
        second=second,
        prior_yaml=prior,
        prior_occupied_cells=int(np.count_nonzero(start_grid.occupied)),
        estate=estate,
        estate_run=run_mission(estate, params, config),
    )


def summarize(runs: Phase1Runs) -> dict[str, Any]:
    """The figures, for JSON."""
    a, b = runs.first, runs.second
    return {
        "factory": {
            "world": runs.factory.name,
            "first": a.metrics(),
            "second": b.metrics(),
            "prior_map": str(runs.prior_yaml),
            "prior_occupied_cells": runs.prior_occupied_cells,
            "first_learned_occupied_cells": int(np.count_nonzero(a.grid.occupied)),
            "speedup": round(a.flight_time_s / b.flight_time_s, 3) if b.flight_time_s else None,
            "time_saved_s": round(a.flight_time_s - b.flight_time_s, 3),
            "cpu_first_over_second": round(a.cpu_s / b.cpu_s, 3) if b.cpu_s else None,
        },
        "estate": {
            "world": runs.estate.name,
            "description": runs.estate.description,
            **runs.estate_run.metrics(),
        },
    }


def _draw(ax: Any, world: World, r: RunResult, title: str) -> None:
    from matplotlib.colors import ListedColormap

    from coaa_offboard.sim.worlds import plot_world

    plot_world(world, ax, trajectory=r.trajectory_ne_m)
    s = r.grid.spec
    extent = (
        s.origin_e_m,
        s.origin_e_m + s.n_cols * s.resolution_m,
        s.origin_n_m,
        s.origin_n_m + s.n_rows * s.resolution_m,
    )
    learned = np.ma.masked_where(~r.grid.occupied, np.ones(s.shape))
    ax.imshow(
        learned, origin="lower", extent=extent, cmap=ListedColormap(["tab:red"]), alpha=0.6,
        interpolation="nearest", vmin=0, vmax=1,
    )  # fmt: skip
    pts = r.replan_points_ne_m
    if len(pts):
        ax.plot(pts[:, 1], pts[:, 0], "x", color="magenta", ms=6, mew=1.5, label="A* ran")
    w = world.spec
    ax.set_xlim(w.origin_e_m, w.origin_e_m + w.n_cols * w.resolution_m)
    ax.set_ylim(w.origin_n_m, w.origin_n_m + w.n_rows * w.resolution_m)
    ok = "ok" if r.success else r.reason
    ax.set_title(f"{title}: {r.flight_time_s:.1f} s, {r.astar_calls} A* calls ({ok})", fontsize=9)


def plot(runs: Phase1Runs, out_dir: Path) -> list[Path]:
    """Write the factory (Fig. 8) and estate (Fig. 9) PNGs into ``out_dir``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6))
    _draw(axes[0], runs.factory, runs.first, "run 1, no map")
    _draw(axes[1], runs.factory, runs.second, "run 2, run 1's map")
    axes[0].legend(loc="upper left", fontsize=7)
    fig.suptitle("Factory floor twice (cf. paper Fig. 8): red = learned map", fontsize=10)
    fig.tight_layout()
    factory_png = out_dir / FACTORY_PNG
    fig.savefig(factory_png, dpi=80)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6.5, 6.2))
    _draw(ax, runs.estate, runs.estate_run, "estate route")
    ax.legend(loc="lower right", fontsize=7)
    fig.tight_layout()
    estate_png = out_dir / ESTATE_PNG
    fig.savefig(estate_png, dpi=80)
    plt.close(fig)
    return [factory_png, estate_png]


def run(args: argparse.Namespace) -> int:
    """Fly, optionally plot, print; returns 0 when all three flights succeed, else 1."""
    plot_dir: Path | None = args.plot
    with tempfile.TemporaryDirectory(prefix="coaa-phase1-") as tmp:
        prior_dir = plot_dir if plot_dir is not None else Path(tmp)
        prior_dir.mkdir(parents=True, exist_ok=True)
        runs = fly(prior_dir, args.seed, args.max_time_s)
        result = summarize(runs)
        if plot_dir is not None:
            result["figures"] = [str(p) for p in plot(runs, plot_dir)]
        else:
            result["factory"]["prior_map"] = "(temporary)"
    ok = runs.first.success and runs.second.success and runs.estate_run.success
    if args.json:
        print(json.dumps(result))
        return 0 if ok else 1
    f = result["factory"]
    for label, key in (("factory run 1 (no map)", "first"), ("factory run 2 (prior)", "second")):
        m = f[key]
        print(
            f"{label:<24} success {m['success']!s:<5} {m['flight_time_s']:7.1f} s  "
            f"cpu {m['cpu_s']:.3f} s  A* calls {m['astar_calls']:3d}  "
            f"collisions {m['collisions']}  ({m['reason']})"
        )
    print(
        f"second run: first/second flight time {f['speedup']} ({second_run_words(f)}), "
        f"started with "
        f"{f['prior_occupied_cells']} occupied cells from the prior"
    )
    e = result["estate"]
    print(
        f"{'estate route':<24} success {e['success']!s:<5} {e['flight_time_s']:7.1f} s  "
        f"cpu {e['cpu_s']:.3f} s  A* calls {e['astar_calls']:3d}  collisions {e['collisions']}  "
        f"waypoints {e['waypoints_reached']}/{e['waypoints_total']}"
    )
    for path in result.get("figures", []):
        print(f"wrote {path}")
    return 0 if ok else 1


def second_run_words(factory: dict[str, Any]) -> str:
    """What the second factory flight gained on the first: ``11.7 s saved`` or, when it
    was slower, ``4.7 s slower``."""
    saved = float(factory["time_saved_s"])
    return f"{saved:.1f} s saved" if saved >= 0.0 else f"{-saved:.1f} s slower"
