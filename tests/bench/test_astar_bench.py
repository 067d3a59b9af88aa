"""``coaa-bench astar``: JSON shape, exit codes, table output."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from coaa_offboard.bench import astar_bench
from coaa_offboard.core.movingai import packaged_map_dir

D = packaged_map_dir()


def run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    astar_bench.add_arguments(parser)
    return astar_bench.run(parser.parse_args(argv))


def test_json_on_packaged_map(capsys: pytest.CaptureFixture[str]) -> None:
    code = run(
        [
            str(D / "room-64-64-8.map"),
            str(D / "room-64-64-8-random-1.scen"),
            "--json",
            "--limit",
            "25",
        ]
    )
    out = capsys.readouterr().out
    summary = json.loads(out)
    assert code == 0
    assert summary["scenarios"] == 25
    assert summary["mismatches"] == 0 and summary["no_path"] == 0
    assert 0.0 <= summary["max_rel_error"] <= 1e-6
    assert summary["median_ms"] > 0 and summary["p99_ms"] >= summary["median_ms"]
    assert summary["expansions_median"] >= 1
    assert summary["map"].endswith("room-64-64-8.map")
    assert summary["scen"].endswith("room-64-64-8-random-1.scen")


def test_table_output(capsys: pytest.CaptureFixture[str]) -> None:
    code = run([str(D / "maze-32-32-2.map"), str(D / "maze-32-32-2-even-1.scen"), "--limit", "5"])
    out = capsys.readouterr().out
    assert code == 0
    assert "scenarios" in out and "median ms" in out and "mismatches" in out


def test_mismatch_exits_1(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "m.map").write_text("type octile\nheight 2\nwidth 3\nmap\n...\n...\n")
    (tmp_path / "m.scen").write_text(
        "version 1\n0\tm.map\t3\t2\t0\t0\t2\t1\t2.41421356\n"  # right
        "0\tm.map\t3\t2\t0\t0\t2\t0\t3.0\n"  # wrong: the optimum is 2
        "0\tm.map\t3\t2\t1\t1\t1\t1\t0\n"  # start == goal, optimal 0: exact
    )
    code = run([str(tmp_path / "m.map"), str(tmp_path / "m.scen"), "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 1
    assert summary["scenarios"] == 3 and summary["mismatches"] == 1
    assert summary["max_rel_error"] == pytest.approx(1.0 / 3.0)


def test_bad_file_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.scen"
    bad.write_text("version 1\n0\tBerlin_1_256.map\t256\n")
    code = run([str(D / "Berlin_1_256.map"), str(bad), "--json"])
    captured = capsys.readouterr()
    assert code == 2
    assert captured.out == ""
    assert f"{bad}:2: expected 9 tab-separated fields" in captured.err


def test_scen_for_other_map_size_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    code = run([str(D / "maze-32-32-2.map"), str(D / "room-64-64-8-random-1.scen")])
    assert code == 2
    assert "expected map size 32x32" in capsys.readouterr().err


def test_bad_limit_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    code = run([str(D / "maze-32-32-2.map"), str(D / "maze-32-32-2-even-1.scen"), "--limit", "0"])
    assert code == 2
    assert "--limit" in capsys.readouterr().err
