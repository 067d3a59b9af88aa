"""``coaa-bench phase1``: the second factory flight starts from the first one's map."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from coaa_offboard.bench import phase1_bench


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> phase1_bench.Phase1Runs:
    return phase1_bench.fly(tmp_path_factory.mktemp("phase1"))


def test_second_run_starts_from_the_prior(runs: phase1_bench.Phase1Runs) -> None:
    assert runs.prior_yaml.exists() and runs.prior_yaml.with_suffix(".pgm").exists()
    learned = int(np.count_nonzero(runs.first.grid.occupied))
    # Same geometry: the prior reproduces every occupied cell the first flight learned.
    assert runs.prior_occupied_cells == learned > 100
    assert runs.first.reason.startswith("mission complete")
    assert runs.second.reason.startswith("mission complete")  # reached the target
    assert runs.second.waypoints_reached == runs.second.waypoints_total == 1
    assert runs.estate_run.waypoints_total == 3


def test_summary_figures(runs: phase1_bench.Phase1Runs) -> None:
    s = phase1_bench.summarize(runs)
    f = s["factory"]
    assert f["prior_occupied_cells"] == f["first_learned_occupied_cells"]
    assert f["speedup"] == round(runs.first.flight_time_s / runs.second.flight_time_s, 3)
    assert f["first"]["flight_time_s"] == round(runs.first.flight_time_s, 3)
    assert s["estate"]["waypoints_total"] == 3


def test_plots_are_small_pngs(runs: phase1_bench.Phase1Runs, tmp_path: Path) -> None:
    paths = phase1_bench.plot(runs, tmp_path)
    assert [p.name for p in paths] == [phase1_bench.FACTORY_PNG, phase1_bench.ESTATE_PNG]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert 5_000 < p.stat().st_size < 200_000


def test_cli_json(capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser()
    phase1_bench.add_arguments(parser)
    code = phase1_bench.run(parser.parse_args(["--json"]))
    result = json.loads(capsys.readouterr().out)
    assert set(result) == {"factory", "estate"}
    ok = all(
        (result["factory"]["first"]["success"], result["factory"]["second"]["success"],
         result["estate"]["success"])
    )  # fmt: skip
    assert code == (0 if ok else 1)
    assert result["factory"]["prior_occupied_cells"] > 0


def test_factory_flies_its_mission_files_map_resolution() -> None:
    from coaa_offboard.mission.loader import load_mission

    mission = load_mission(Path(__file__).parents[2] / "missions" / "factory_floor.yaml")
    assert mission.planner.map_resolution_m == phase1_bench.FACTORY_MAP_RESOLUTION_M


def test_second_run_words_say_saved_or_slower() -> None:
    assert phase1_bench.second_run_words({"time_saved_s": 11.66}) == "11.7 s saved"
    assert phase1_bench.second_run_words({"time_saved_s": -4.7}) == "4.7 s slower"
    assert phase1_bench.second_run_words({"time_saved_s": 0.0}) == "0.0 s saved"
