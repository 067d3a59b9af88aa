"""``coaa-bench soak`` for about a minute: two short missions in one app process.

Loopback only (the bench's router on tcp/127.0.0.1, MAVLink on 127.0.0.1). The test checks
that the figures are measured, not made up: both missions flown by the one app process, its
RSS, open files and threads sampled in flight and between missions, no file or thread it
held after the first mission that it did not hold after the last (Zenoh's shared-memory
segments aside, see below), deadline misses classified, no child process left. The 30-minute
figures are in docs/soak.md.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import pytest
import yaml
from procs import children_of

from coaa_offboard.bench import soak_bench

MISSIONS = Path(__file__).resolve().parents[2] / "missions"


def _short_mission(tmp_path: Path) -> Path:
    """random_blocks with its target 12 m out (about 33 s from arming to landed)."""
    doc = yaml.safe_load((MISSIONS / "random_blocks.yaml").read_text())
    doc["waypoints"] = [{"north_m": 8.0, "east_m": 9.5}]
    out = tmp_path / "short.yaml"
    out.write_text(yaml.safe_dump(doc, sort_keys=False))
    return out


def test_slope_is_the_least_squares_line() -> None:
    t_s = [0.0, 60.0, 120.0, 180.0]
    assert soak_bench.slope_per_min(t_s, [10.0, 12.0, 14.0, 16.0]) == pytest.approx(2.0)
    assert soak_bench.slope_per_min(t_s[:2], [1.0, 2.0]) is None


def test_resource_figures_compare_between_mission_samples() -> None:
    S = soak_bench.ProcSample
    samples = [
        S(0.0, 50_000, 3, 2, mission=0, between=True),
        S(10.0, 300_000, 30, 20, mission=0, between=False),  # in flight
        S(40.0, 200_000, 20, 8, mission=1, between=True),
        S(70.0, 320_000, 31, 21, mission=1, between=False),
        S(100.0, 204_800, 20, 8, mission=2, between=True),
    ]
    got = soak_bench.resource_figures(samples)
    assert got["rss_mb"]["after_first_mission"] == pytest.approx(195.31, abs=0.01)
    assert got["rss_mb"]["growth_mb"] == pytest.approx(4.69, abs=0.01)
    assert got["rss_mb"]["fit_samples"] == 3
    assert got["fds"] == {
        "before_first_mission": 3,
        "after_first_mission": 20,
        "after_last_mission": 20,
        "between_missions": [3, 20, 20],
        "max_in_flight": 31,
    }
    assert got["threads"]["max_in_flight"] == 21


def test_misses_are_intervals_over_twice_the_period() -> None:
    cmd = [0.0, 0.05, 0.10, 0.25, 0.30, 0.39]
    assert soak_bench.misses_of(cmd) == [(0.10, 0.25)]  # 90 ms is within the deadline


def test_bad_options_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser()
    soak_bench.add_arguments(parser)
    assert soak_bench.run(parser.parse_args(["--minutes", "0"])) == 2
    assert "--minutes" in capsys.readouterr().err
    assert soak_bench.run(parser.parse_args(["--mission", str(tmp_path / "none.yaml")])) == 2
    assert "--mission" in capsys.readouterr().err


def test_soak_for_about_a_minute(tmp_path: Path) -> None:
    # Children other tests leave for the session (multiprocessing's resource tracker after a
    # spawned pool) are not this run's.
    before = set(children_of(os.getpid()))
    out = soak_bench.run_soak(
        minutes=1.0, mission=_short_mission(tmp_path), workdir=tmp_path, sample_s=1.0
    )
    # Missions flown, each to the end, by the one app process.
    assert out["missions_flown"] >= 2
    assert out["missions_ok"] == out["missions_flown"], out["missions"]
    assert all(m["exit_reason"] == "mission_complete" for m in out["missions"])
    assert all(m["reached_follow"] and m["setpoints_follow"] > 50 for m in out["missions"])
    assert out["app_exit_code"] == 0
    # Sampled: every second, in flight and between missions.
    assert out["samples"] >= 0.5 * out["duration_s"]
    assert out["samples_between_missions"] == out["missions_flown"] + 1
    rss = out["rss_mb"]
    assert 20.0 < rss["before_first_mission"] < rss["after_first_mission"] <= rss["max"]
    assert rss["slope_mb_per_min"] is not None and rss["fit_samples"] >= 10
    fds, threads = out["fds"], out["threads"]
    # In flight the app holds sockets and MAVSDK/Zenoh threads it gives back between missions.
    assert fds["max_in_flight"] > fds["after_first_mission"] > fds["before_first_mission"]
    assert threads["max_in_flight"] > threads["after_first_mission"]
    # Nothing the app opened in a mission is still open after it: no socket, pipe or file
    # more after the last mission than after the first, no thread more. Zenoh keeps a
    # shared-memory segment (/dev/shm/*.zenoh) of a session for a while after it closes;
    # one per mission at most is allowed here, and the 30-minute soak shows whether they
    # pile up (docs/soak.md).
    added = out["fds_added"]
    shm = sum(n for name, n in added.items() if name.startswith("/dev/shm/") and n > 0)
    assert {k: n for k, n in added.items() if not k.startswith("/dev/shm/")} == {}, added
    assert shm <= out["missions_flown"] - 1
    assert out["threads_added"] == {} or sum(out["threads_added"].values()) <= 0
    # Deadline misses measured and each classified (the canaries ran).
    assert out["host_stalls"]["error"] is None
    assert out["setpoints_follow"] == sum(m["setpoints_follow"] for m in out["missions"])
    assert out["misses_host"] + out["misses_app"] == out["deadline_misses"]
    assert set(out["goals"]) == {"rss_growth_mb", "fd_leak", "thread_leak", "app_deadline_misses"}
    # Nothing left running.
    assert set(children_of(os.getpid())) - before == set()
