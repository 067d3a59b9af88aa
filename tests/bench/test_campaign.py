"""``coaa-bench campaign``: worlds and reachable pairs, rows through the pool and a local
Dask cluster (loopback only), failure cases and their replay, bad input."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from coaa_offboard.bench import campaign, campaign_cli
from coaa_offboard.bench.campaign import CampaignOptions, Scenario
from coaa_offboard.bench.campaign_engines import run_jobs
from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.core.params import PlannerParams
from coaa_offboard.sim.vehicle import VehicleParams
from coaa_offboard.sim.world import World

# Two quick kinds: a generated one and a MovingAI one.
TINY = CampaignOptions(kinds=("blocks", "random-32-10@1.5m"))
FLOWN_KEYS = {
    "index", "kind", "status", "success", "reason", "collisions", "fence_breaches",
    "min_clearance_m", "flight_time_s", "oracle_time_s", "ratio", "path_length_m", "wall_s",
    "build_s", "unreachable_draws", "scenario", "total_s", "total_cpu_s",
}  # fmt: skip
# Figures that must not depend on the engine (the rest are wall-clock times).
DETERMINISTIC = ("status", "success", "collisions", "flight_time_s", "min_clearance_m",
                 "ratio", "path_length_m", "scenario")  # fmt: skip


def cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    campaign_cli.add_arguments(parser)
    return campaign_cli.run(parser.parse_args(argv))


def check_row(row: dict[str, Any], seed: int, index: int) -> None:
    """A flown row, checked against its own world and scenario."""
    assert set(row) >= FLOWN_KEYS
    assert row["index"] == index and row["kind"] == TINY.kinds[index % 2]
    assert row["status"] == "ok" and row["success"] is True, row
    assert row["collisions"] == 0 and row["reason"] == "mission complete"
    sc = Scenario.from_json(row["scenario"])
    assert (sc.campaign_seed, sc.index, sc.kind) == (seed, index, row["kind"])
    world = campaign.campaign_world(sc.world)
    # Start and goal: free, apart, and reachable on the inflated map.
    radius = VehicleParams().radius_m
    for p in (sc.start_ne_m, sc.goal_ne_m):
        assert float(world.clearance_m(*p)) >= campaign.ENDPOINT_CLEARANCE_M - 0.1
    assert math.dist(sc.start_ne_m, sc.goal_ne_m) >= 0.4 * 15.0
    assert world.reachable(sc.start_ne_m, sc.goal_ne_m, campaign.planner_inflation_m())
    # The vehicle never came nearer than its radius; it can't beat the oracle.
    assert row["min_clearance_m"] >= radius
    assert sc.oracle_length_m >= math.dist(sc.start_ne_m, sc.goal_ne_m) - 1e-6
    assert row["oracle_time_s"] == round(sc.oracle_length_m / PlannerParams().v_max_m_s, 3)
    assert row["ratio"] >= 1.0 and row["flight_time_s"] > 0
    assert row["path_length_m"] >= math.dist(sc.start_ne_m, sc.goal_ne_m) - 1.0
    oracle_s = sc.oracle_length_m / PlannerParams().v_max_m_s
    assert sc.max_time_s == pytest.approx(10.0 * oracle_s + 60.0, abs=2e-3)


def test_draws_only_reachable_pairs() -> None:
    """A wall splits the world in two: every pair drawn lies on one side, and the draws on
    opposite sides are counted as unreachable."""
    spec = GridSpec(0.0, 0.0, 0.1, 300, 300)
    blocked = np.zeros(spec.shape, dtype=np.bool_)
    blocked[:, 148:152] = True
    world = campaign.walled(World("split", spec, blocked, (1.0, 1.0), (2.0, 2.0)))
    rng = np.random.default_rng(3)
    unreachable = 0
    for _ in range(20):
        draw = campaign.draw_start_goal(world, rng, 10.0)
        assert draw is not None
        (_, ea), (_, eb) = draw.start_ne_m, draw.goal_ne_m
        assert (ea < 14.8) == (eb < 14.8)
        assert math.dist(draw.start_ne_m, draw.goal_ne_m) >= 10.0
        assert draw.oracle_length_m >= math.dist(draw.start_ne_m, draw.goal_ne_m) - 1e-6
        unreachable += draw.unreachable_draws
    assert unreachable > 0
    # Closed cells of 5 m: any pair far enough apart lies in two cells; none is drawn.
    for k in range(0, 300, 50):
        blocked[k : k + 4, :] = True
        blocked[:, k : k + 4] = True
    world = campaign.walled(World("cells", spec, blocked, (1.0, 1.0), (2.0, 2.0)))
    assert campaign.draw_start_goal(world, rng, 10.0) is None


def test_world_is_a_function_of_seed_and_index() -> None:
    a, _, _ = campaign.make_scenario(5, 3, TINY)
    b, _, _ = campaign.make_scenario(5, 3, TINY)
    c, _, _ = campaign.make_scenario(5, 4, TINY)
    assert a is not None and b is not None and c is not None
    assert a == b and a != c
    assert Scenario.from_json(json.loads(json.dumps(a.to_json()))) == a


def test_pool_rows(tmp_path: Path) -> None:
    """Four worlds through a 2-process pool: every row checked against its world; the rows
    are those of a serial run."""
    out = campaign_cli.run_campaign(4, 11, TINY, "pool", workers=2, cases_dir=tmp_path)
    rows = out["worlds"]
    assert [r["index"] for r in rows] == [0, 1, 2, 3]
    for k, row in enumerate(rows):
        check_row(row, 11, k)
    s = out["summary"]
    assert (s["worlds"], s["flown"], s["successes"], s["collisions"]) == (4, 4, 4, 0)
    assert s["success_rate"] == 1.0 and s["cases"] == [] and not list(tmp_path.iterdir())
    assert s["min_clearance_m"]["min"] == min(r["min_clearance_m"] for r in rows)
    assert s["ratio"]["p50"] == round(float(np.median([r["ratio"] for r in rows])), 3)
    assert s["worlds_per_min"] > 0 and s["fence_breaches"] == 0 and s["fenced"] == 4
    assert 0 < s["worlds_cpu_s"] == pytest.approx(sum(r["total_cpu_s"] for r in rows), abs=0.1)
    serial = [campaign.run_world((11, k, TINY)) for k in (1, 2)]
    for a, b in zip(serial, rows[1:3], strict=True):
        assert {k: a[k] for k in DETERMINISTIC} == {k: b[k] for k in DETERMINISTIC}


def _listeners() -> set[tuple[str, int]]:
    psutil = pytest.importorskip("psutil")
    me = psutil.Process()
    found: set[tuple[str, int]] = set()
    for p in [me, *me.children(recursive=True)]:
        try:
            for c in p.net_connections(kind="inet"):
                if c.status == psutil.CONN_LISTEN or (c.type == 2 and not c.raddr):
                    found.add((c.laddr.ip, c.laddr.port))
        except psutil.Error:
            pass
    return found


@pytest.mark.timeout(300)
def test_dask_local_cluster_rows() -> None:
    """The same worlds on a local Dask cluster (127.0.0.1, dashboard off): the same rows as
    the pool, and every socket the cluster listens on is on loopback."""
    pytest.importorskip("distributed")
    jobs = [(11, k, TINY) for k in range(3)]
    rows: list[dict[str, Any]] = []
    listening: set[tuple[str, int]] = set()
    for row in run_jobs(jobs, "dask", workers=2):
        listening |= _listeners()
        rows.append(row)
    rows.sort(key=lambda r: int(r["index"]))
    for k, row in enumerate(rows):
        check_row(row, 11, k)
    assert listening, "a Dask cluster listens on something"
    assert {ip for ip, _ in listening} <= {"127.0.0.1"}, listening
    pool = campaign_cli.run_campaign(3, 11, TINY, "pool", workers=2)["worlds"]
    for a, b in zip(pool, rows, strict=True):
        assert {k: a[k] for k in DETERMINISTIC} == {k: b[k] for k in DETERMINISTIC}


def test_failure_case_replays(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A campaign whose flights cannot finish (3 s allowed) writes one case per world; the
    replay of a case flies it again to the same figures and exits 1."""
    cases = tmp_path / "cases"
    code = cli(["--worlds", "2", "--seed", "4", "--kinds", "random-32-10@1.5m", "--max-time-s", "3",
                "--cases", str(cases), "--json", "--workers", "1"])  # fmt: skip
    result = json.loads(capsys.readouterr().out)
    assert code == 1
    s = result["summary"]
    assert (s["flown"], s["successes"], s["success_rate"]) == (2, 0, 0.0)
    files = sorted(cases.iterdir())
    assert [str(f) for f in files] == s["cases"] and len(files) == 2
    case = json.loads(files[1].read_text())
    assert case["format"] == campaign.CASE_FORMAT
    assert case["scenario"] == result["worlds"][1]["scenario"]
    assert case["result"]["reason"] == "timeout" and case["result"]["success"] is False
    assert case["replay"] == f"coaa-bench campaign --replay {files[1]}"
    png = tmp_path / "case.png"
    code = cli(["--replay", str(files[1]), "--json", "--plot", str(png)])
    replayed = json.loads(capsys.readouterr().out)
    assert code == 1 and replayed["reproduced"] is True
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    for key in ("success", "collisions", "flight_time_s", "min_clearance_m", "path_length_m"):
        assert replayed["result"][key] == case["result"][key]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--worlds", "0"], "--worlds must be >= 1"),
        ([], "--worlds N is required"),
        (["--worlds", "2", "--kinds", "blocks,nope"], "unknown kind(s) ['nope']"),
        (["--worlds", "2", "--max-time-s", "0"], "--max-time-s must be > 0"),
        (["--worlds", "2", "--workers", "0"], "--workers must be >= 1"),
        (["--worlds", "2", "--address", "tcp://127.0.0.1:1"], "not the pool"),
    ],
)
def test_bad_options(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli(argv) == 2
    assert message in capsys.readouterr().err


def test_bad_case_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good, _, _ = campaign.make_scenario(1, 0, TINY)
    assert good is not None
    broken = good.to_json()
    broken["start_ne_m"] = [1.0]
    for name, text, message in [
        ("missing.json", None, "cannot read case file"),
        ("garbage.json", "{", "not JSON"),
        ("other.json", "{}", "expected a campaign case"),
        ("start.json", json.dumps({"format": campaign.CASE_FORMAT, "scenario": broken}),
         "scenario.start_ne_m must be [north_m, east_m]"),
    ]:  # fmt: skip
        path = tmp_path / name
        if text is not None:
            path.write_text(text)
        assert cli(["--replay", str(path)]) == 2
        assert message in capsys.readouterr().err


@pytest.mark.parametrize("name", ["case-1-00088-room-32-4-2.5m.json", "case-1-00063-factory.json"])
def test_recorded_cases_are_still_drawn(name: str) -> None:
    """Two failures of a recorded 200-world campaign (tests/data/campaign): the campaign still
    draws exactly their scenarios from (seed, index), so their case files stay replayable."""
    path = Path(__file__).parents[1] / "data" / "campaign" / name
    scenario, recorded = campaign.load_case(path)
    assert recorded["status"] == "failed" and recorded["reason"] == "timeout"
    drawn, _, _ = campaign.make_scenario(scenario.campaign_seed, scenario.index, CampaignOptions())
    assert drawn == scenario
