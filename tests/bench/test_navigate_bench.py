"""``coaa-bench navigate``: JSON shape, the oracle time, scenario selection, the map wall."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from coaa_offboard.bench import navigate_bench
from coaa_offboard.core.movingai import load_scenarios, packaged_map_dir
from coaa_offboard.core.params import PlannerParams
from coaa_offboard.sim.worlds import movingai_cell_center

D = packaged_map_dir()
MAP = D / "random-32-32-10.map"
SCEN = D / "random-32-32-10-random-1.scen"

SCENARIO_KEYS = {
    "success", "collisions", "flight_time_s", "oracle_time_s", "ratio", "cpu_s", "astar_calls",
    "min_clearance_m", "line", "bucket", "optimal_length", "reason",
}  # fmt: skip
SUMMARY_KEYS = {
    "scenarios", "successes", "success_rate", "collisions", "median_ratio", "cell_m",
    "algorithm", "map", "scen",
}  # fmt: skip


def run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    navigate_bench.add_arguments(parser)
    return navigate_bench.run(parser.parse_args(argv))


def test_json_two_scenarios(capsys: pytest.CaptureFixture[str]) -> None:
    cell_m = 2.0
    code = run([str(MAP), str(SCEN), "--cell-m", str(cell_m), "--json", "--limit", "2"])
    result = json.loads(capsys.readouterr().out)
    assert set(result) == {"summary", "scenarios"}
    rows, summary = result["scenarios"], result["summary"]
    assert set(summary) >= SUMMARY_KEYS and len(rows) == 2
    assert summary["scenarios"] == 2 and summary["cell_m"] == cell_m
    assert summary["algorithm"] == "coaa"
    v_max = PlannerParams().v_max_m_s
    for row, scen in zip(rows, load_scenarios(SCEN)[:2], strict=True):
        assert set(row) >= SCENARIO_KEYS
        assert row["line"] == scen.line and row["optimal_length"] == scen.optimal_length
        assert row["oracle_time_s"] == scen.optimal_length * cell_m / v_max
        assert row["ratio"] == round(row["flight_time_s"] / row["oracle_time_s"], 4)
        assert row["flight_time_s"] > 0 and row["cpu_s"] > 0 and row["astar_calls"] >= 0
    ok = [r for r in rows if r["success"]]
    assert summary["successes"] == len(ok)
    assert summary["success_rate"] == len(ok) / 2
    assert summary["collisions"] == sum(r["collisions"] for r in rows)
    assert code == (0 if len(ok) == 2 and summary["collisions"] == 0 else 1)


def test_select_every_then_limit() -> None:
    scenarios = load_scenarios(D / "room-64-64-8-random-1.scen")
    chosen = navigate_bench.select_scenarios(scenarios, limit=50, every=20)
    assert len(chosen) == 50
    by_bucket = sorted(scenarios, key=lambda s: s.bucket)
    assert chosen == by_bucket[::20][:50]
    assert chosen[0].bucket == by_bucket[0].bucket and chosen[-1].bucket >= by_bucket[-40].bucket
    assert navigate_bench.select_scenarios(scenarios, limit=3) == scenarios[:3]


def test_walled_world_keeps_cell_centres() -> None:
    world = navigate_bench.walled_world(MAP, 2.0)
    scen = load_scenarios(SCEN)[0]
    n, e = movingai_cell_center(scen.start_x, scen.start_y, 2.0)
    assert not world.is_blocked_at(n, e)
    # One map cell of wall outside every edge of the 32 x 32 map (64 m).
    for pn, pe in ((-1.0, 10.0), (65.0, 10.0), (10.0, -1.0), (10.0, 65.0)):
        assert world.is_blocked_at(pn, pe)


def test_bad_input_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert run([str(tmp_path / "none.map"), str(SCEN), "--cell-m", "2"]) == 2
    assert run([str(MAP), str(SCEN), "--cell-m", "2", "--every", "0"]) == 2
    assert "navigate" in capsys.readouterr().err


def test_workers_give_the_same_flights(capsys: pytest.CaptureFixture[str]) -> None:
    args = [str(MAP), str(SCEN), "--cell-m", "5", "--json", "--limit", "3"]
    run(args)
    serial = json.loads(capsys.readouterr().out)["scenarios"]
    run([*args, "--workers", "2"])
    parallel = json.loads(capsys.readouterr().out)["scenarios"]
    drop = {"wall_s", "cpu_s", "planning_cpu_s"}
    assert [{k: v for k, v in r.items() if k not in drop} for r in serial] == [
        {k: v for k, v in r.items() if k not in drop} for r in parallel
    ]
    assert run([*args, "--workers", "0"]) == 2


def test_known_map_prior_is_the_truth_and_is_flown_from_take_off(tmp_path: Path) -> None:
    """``--known-map``: the prior marks the map's blocked cells (and only cells near them)
    and leaves nothing unknown; flown with it, A* finds the whole way at take-off."""
    from coaa_offboard.core.grid import OccupancyGrid
    from coaa_offboard.sim.engine import SimConfig, map_spec_for

    world = navigate_bench.walled_world(MAP, 5.0)
    prior = navigate_bench.truth_prior(world, tmp_path / "truth.yaml")
    cfg = SimConfig()
    grid = OccupancyGrid(map_spec_for(world, cfg.map_resolution_m, cfg.map_margin_m))
    grid.load_prior(prior)
    assert grid.observed.all()
    n, e = grid.spec.cell_to_world(*np.nonzero(grid.occupied))
    assert np.all(np.asarray(world.clearance_m(n, e)) < 0.25)
    # Every blocked map cell's centre is marked.
    bi, bj = np.nonzero(world.blocked)
    bn, be = world.spec.cell_to_world(bi, bj)
    gi, gj = grid.spec.world_to_cell(bn, be)
    assert grid.occupied[gi, gj].all()

    # Line 32: the straight line is blocked. Map unknown, A* runs as the obstacles are
    # seen (3 times); known, once at take-off, on a prior no scan changes.
    unknown = navigate_bench.navigate(MAP, SCEN, 5.0, limit=3, every=200)
    known = navigate_bench.navigate(MAP, SCEN, 5.0, limit=3, every=200, known_map=True)
    assert known["summary"]["known_map"] and not unknown["summary"]["known_map"]
    assert known["summary"]["successes"] == known["summary"]["scenarios"] == 3
    k, u = known["scenarios"][-1], unknown["scenarios"][-1]
    assert k["line"] == u["line"] == 32
    assert k["astar_calls"] == 1 < u["astar_calls"]
    assert k["flight_time_s"] < u["flight_time_s"]
