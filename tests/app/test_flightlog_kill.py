"""A killed app's flight log: at most 0.1 s lost, and a summary rebuilt from it."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from app_missions import mission_yaml

from coaa_offboard.app.flightlog import rebuild_summary, summary_main


def _last_t(log: Path) -> float:
    t = float("nan")
    for raw in log.read_text().splitlines():
        with contextlib.suppress(ValueError, KeyError):  # a torn last line
            t = float(json.loads(raw)["t_s"])
    return t


@pytest.mark.timeout(150)
def test_sigkill_mid_flight_loses_at_most_a_tenth_of_a_second_and_the_summary_is_rebuilt(
    tmp_path: Path,
) -> None:
    mission = tmp_path / "m.yaml"
    extra = """\
    sim:
      world: {type: random, kind: scattered, seed: 1}
    """
    mission.write_text(mission_yaml("  - {north_m: 40.0, east_m: 40.0}", extra=extra))
    log_dir = tmp_path / "log"
    log = log_dir / "flight.jsonl"
    proc = subprocess.Popen(
        [sys.executable, "-m", "coaa_offboard.app.cli", str(mission), "--sim",
         "--log-dir", str(log_dir), "--no-progress"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 90.0
        flying = False
        while time.monotonic() < deadline and not flying:
            time.sleep(0.25)
            flying = log.is_file() and '"state": "follow"' in log.read_text()
        assert flying, "the flight never reached FOLLOW"
        time.sleep(2.0)
        # CLOCK_MONOTONIC is one clock for every process: the log's t_s compare with ours.
        kill_s = time.monotonic()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    lost_s = kill_s - _last_t(log)
    print(f"\nkilled in FOLLOW: the log's last line {lost_s * 1000:.0f} ms before the kill")
    assert 0.0 <= lost_s <= 0.1
    assert not (log_dir / "summary.json").exists()

    assert summary_main([str(log_dir)]) == 0
    summary = json.loads((log_dir / "summary.json").read_text())
    assert summary["exit_reason"] == "log_ended" and summary["last_state"] == "follow"
    assert summary["rebuilt_from_log"] and not summary["log_complete"]
    assert summary["mission"] == "test_flight" and summary["waypoints_total"] == 1
    assert summary["flight_time_s"] > 2.0 and summary["distance_m"] > 1.0
    assert summary["setpoint_interval"]["count"] > 20
    assert 40.0 <= summary["setpoint_interval"]["p50_ms"] <= 60.0  # the 20 Hz stream
    assert summary_main([str(log_dir)]) == 2  # an existing summary is kept


@pytest.mark.timeout(240)
def test_rebuilt_summary_of_a_finished_flight_agrees_with_the_live_one(tmp_path: Path) -> None:
    from coaa_offboard.app.cli import main

    mission = tmp_path / "m.yaml"
    extra = """\
    sim:
      world: {type: random, kind: scattered, seed: 1}
    """
    mission.write_text(mission_yaml("  - {north_m: 10.0, east_m: -6.0}", extra=extra))
    log_dir = tmp_path / "log"
    assert main([str(mission), "--sim", "--log-dir", str(log_dir), "--no-progress"]) == 0
    live = json.loads((log_dir / "summary.json").read_text())
    rebuilt = rebuild_summary(log_dir / "flight.jsonl")
    assert live["log_complete"] and rebuilt["log_complete"]
    for key in ("exit_reason", "waypoints_total", "waypoints_reached", "astar_calls",
                "stuck_events", "watchdog_trips", "min_obstacle_distance_m"):  # fmt: skip
        assert rebuilt[key] == live[key], key
    assert rebuilt["setpoint_interval"]["count"] >= live["setpoint_interval"]["count"]
    assert rebuilt["distance_m"] == pytest.approx(live["distance_m"], rel=0.1)


def test_rebuild_refuses_an_empty_log_and_skips_a_torn_line(tmp_path: Path) -> None:
    empty = tmp_path / "a" / "flight.jsonl"
    empty.parent.mkdir()
    empty.write_text("")
    assert summary_main([str(empty.parent)]) == 2
    assert summary_main([str(tmp_path / "none")]) == 2
    torn = tmp_path / "b" / "flight.jsonl"
    torn.parent.mkdir()
    torn.write_text('{"t_s": 1.0, "type": "state", "state": "follow"}\n{"t_s": 1.05, "ty')
    out = rebuild_summary(torn)
    assert out["torn_lines"] == 1 and out["last_state"] == "follow"
