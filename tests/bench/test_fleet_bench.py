"""``coaa-bench fleet`` end to end with one vehicle: router, mock PX4, rangefinder, coaa-fly.

Loopback only (tcp/127.0.0.1, multicast scouting off; MAVLink on 127.0.0.1). Figures are
printed by the bench, not asserted here; the test checks the JSON shape, that the app really
flew (setpoints were sent and latencies could be matched), and that no child is left.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import pytest

from coaa_offboard.bench import fleet_bench


def _children_of(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        if int(text[text.rindex(")") + 2 :].split()[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_scan_to_setpoint_matches_the_pipelined_tick() -> None:
    # Ticks every 50 ms; planner output collected at 0.00, 0.05, 0.10, 0.15 s, each tick's
    # command right after. The step starting at 0.05 s takes the newest scan (0.02 s; the
    # 0.01 s one is superseded) and its command goes out at the 0.10 s tick; the 0.08 s scan
    # goes into the 0.10 s step, sent at 0.15 s.
    planner = [0.0, 0.05, 0.10, 0.15]
    command = [t + 0.0001 for t in planner]
    lat, superseded = fleet_bench.scan_to_setpoint_ms(
        [0.01, 0.02, 0.08], planner, command, 0.0, (0.0, 1.0)
    )
    assert superseded == 1  # 0.02 arrived before the 0.05 step too: 0.01 was never used
    assert lat == pytest.approx([100.1 - 20.0, 150.1 - 80.0])


def test_fleet_one_vehicle(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser()
    fleet_bench.add_arguments(parser)
    args = parser.parse_args(
        [
            *("--vehicles", "1", "--duration-s", "5", "--scan-count", "100", "--json"),
            *("--keep", str(tmp_path / "fleet")),
        ]
    )
    assert fleet_bench.run(args) == 0
    out = json.loads(capsys.readouterr().out)

    assert set(out) >= {"machine", "scan_bench", "runs", "largest_n_without_misses"}
    sb = out["scan_bench"]
    assert sb["bytes"] == 1524 and sb["latency_us"]["count"] > 0
    assert sb["throughput"]["received"] > 0
    (run,) = out["runs"]
    assert run["vehicles"] == 1 and run["vehicles_in_follow"] == 1
    assert run["window_s"] > 4.0
    for key in ("cpu_per_vehicle_pct", "latency_ms", "setpoint_interval_p99_ms"):
        assert key in run
    (v,) = run["per_vehicle"]
    assert v["setpoints"] > 0 and v["window"]["setpoints"] > 0
    assert v["latency_ms"]["count"] > 0
    assert v["cpu_pct"]["vehicle"] is not None and v["cpu_pct"]["vehicle"] > 0
    assert v["summary"]["setpoint_interval"]["count"] > 0
    assert v["app_exit_code"] == 130  # stopped by the bench's SIGINT, summary written
    assert (tmp_path / "fleet" / "n1" / "uav0" / "log" / "summary.json").is_file()

    assert not any(_alive(pid) for pid in v["pids"].values())
    assert _children_of(os.getpid()) == []
