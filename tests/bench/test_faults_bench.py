"""coaa-bench faults: three cheap rows on the mock, checked for what the rows say.

The full matrix (19 rows, ~12 minutes on 2 cores) is a benchmark, not a unit test: run
``coaa-bench faults``; ``COAA_FAULTS_FULL=1 pytest tests/bench/test_faults_bench.py`` also runs
it once and checks every row is there.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import numpy as np
import pytest

from coaa_offboard.bench import faults_bench as fb
from coaa_offboard.bench.cli import main as bench_main
from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.errors import PayloadError
from coaa_offboard.sim.rangefinder_node import (
    GARBAGE_PAYLOAD,
    MovingDisc,
    RangefinderNode,
    SensorFault,
)
from coaa_offboard.sim.world import World
from coaa_offboard.zenoh_io.codec import decode_scan_checked

SPEC = GridSpec(origin_n_m=-10.0, origin_e_m=-10.0, resolution_m=0.1, n_rows=200, n_cols=200)
EMPTY = World("empty", SPEC, np.zeros(SPEC.shape, dtype=np.bool_), (0.0, 0.0), (1.0, 1.0))


class _Pose:
    def __init__(self) -> None:
        self.n = 0.0

    def pose(self) -> tuple[float, float, float] | None:
        return self.n, 0.0, 0.0


class _Sink:
    def __init__(self) -> None:
        self.scans: list[object] = []
        self.raw: list[bytes] = []

    def publish(self, scan: object) -> None:
        self.scans.append(scan)

    def publish_bytes(self, payload: bytes) -> None:
        self.raw.append(payload)


def test_frozen_sensor_repeats_the_last_scan_with_fresh_stamps() -> None:
    clock = iter([10.0, 11.0, 12.0])
    pose, sink = _Pose(), _Sink()
    node = RangefinderNode(EMPTY, pose, sink, clock=lambda: next(clock))
    node.scan_once()
    node.set_fault("frozen")
    pose.n = 5.0  # the vehicle moved; a frozen sensor does not see it
    node.scan_once()
    node.scan_once()
    first, *again = sink.scans
    assert [s.timestamp_s for s in sink.scans] == [10.0, 11.0, 12.0]  # type: ignore[attr-defined]
    for s in again:
        assert np.array_equal(s.ranges_m, first.ranges_m, equal_nan=True)  # type: ignore[attr-defined]
    assert node.fault is SensorFault.FROZEN


def test_garbage_sensor_publishes_payloads_the_decoder_refuses() -> None:
    sink = _Sink()
    node = RangefinderNode(EMPTY, _Pose(), sink)
    node.set_fault(SensorFault.GARBAGE)
    assert node.scan_once()
    assert sink.raw == [GARBAGE_PAYLOAD] and not sink.scans
    with pytest.raises(PayloadError):
        decode_scan_checked(GARBAGE_PAYLOAD)


def test_a_moving_disc_is_seen_where_it_is_now() -> None:
    sink = _Sink()
    node = RangefinderNode(EMPTY, _Pose(), sink)
    t0 = time.monotonic()
    # 6 m north, moving north at 1 m/s from t0 - 2 s: at ~8 m now.
    disc = MovingDisc((6.0, 0.0), (1.0, 0.0), 0.5, t0 - 2.0)
    node.add_mover(disc)
    node.scan_once()
    scan = sink.scans[0]
    k = int(
        np.argmin(np.abs(np.arange(scan.n_beams) * scan.angle_increment_rad + scan.angle_min_rad))
    )  # type: ignore[attr-defined]
    ahead = float(scan.ranges_m[k])  # type: ignore[attr-defined]
    assert 7.3 <= ahead <= 7.7  # the near edge of a 0.5 m disc centred ~8 m ahead
    assert disc.clearance_m(8.0, 0.0, t0) == pytest.approx(0.0, abs=0.1)
    assert disc.clearance_m(8.0, 3.0, t0) == pytest.approx(2.5, abs=0.1)
    assert MovingDisc((0.0, 0.0), (1.0, 0.0), 0.5, 0.0, 2.0).centre_at(10.0) == (2.0, 0.0)


def test_fence_geometry() -> None:
    assert fb.point_in_polygon(50.0, 0.0, fb.FENCE_NE_M)
    assert not fb.point_in_polygon(25.0, 0.0, fb.FENCE_NE_M)  # the notch
    assert fb.distance_outside_m(25.0, 0.0, fb.FENCE_NE_M) == pytest.approx(3.0)
    assert fb.distance_outside_m(0.0, 0.0, fb.FENCE_NE_M) == 0.0


def test_unknown_row_is_bad_input(capsys: pytest.CaptureFixture[str]) -> None:
    assert bench_main(["faults", "--only", "link-loss-3s,nope"]) == 2
    assert "nope" in capsys.readouterr().err


@pytest.mark.timeout(420)
def test_three_rows_on_the_mock(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    names = "link-loss-3s,rangefinder-garbage,app-sigint"
    assert bench_main(["faults", "--only", names, "--out", str(tmp_path), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert json.loads((tmp_path / "faults.json").read_text()) == result
    rows = {r["fault"]: r for r in result["faults"]}
    assert list(rows) == names.split(",")
    for r in rows.values():
        assert "error" not in r, r
        assert r["speed_at_injection_m_s"] >= fb.TRIGGER_M_S - 0.1
        assert r["collisions"] == 0
        assert r["log_complete"] is True
        assert r["injected_at_s"] > 5.0
    link = rows["link-loss-3s"]
    # Detected by the app's telemetry timeout (1.5 s) and PX4 holds; travel after the loss is
    # the last setpoint for COM_OF_LOSS_T (1 s) at ~4.5 m/s plus HOLD's stop.
    assert link["detected"] and 1.0 <= link["detection_s"] <= 2.5
    assert link["exit_reason"] == "link_lost" and link["final_mode"] == "HOLD"
    assert 3.0 <= link["stale_travel_m"] <= 12.0
    assert "HOLD" in link["extra"]["modes_after"]
    garbage = rows["rangefinder-garbage"]
    # Undecodable payloads are no scans: the sensor-stale hold (0.5 s), then the abort.
    assert garbage["detected"] and garbage["detection_s"] <= 1.0
    assert garbage["exit_reason"] == "sensor_lost"
    assert garbage["stale_travel_m"] <= 6.0 and garbage["final_mode"] == "HOLD"
    sigint = rows["app-sigint"]
    # A real SIGINT to coaa-fly as a child: stop, exit 130, the mock (which outlived it) HOLDs.
    assert sigint["exit_code"] == 130 and sigint["exit_reason"] == "interrupted"
    assert sigint["detected"] and sigint["detection_s"] <= 0.5
    assert sigint["stale_travel_m"] <= 4.0 and sigint["final_mode"] == "HOLD"
    assert math.isfinite(sigint["stale_travel_m"])


@pytest.mark.slow
@pytest.mark.skipif(
    not os.environ.get("COAA_FAULTS_FULL"), reason="a benchmark: COAA_FAULTS_FULL=1"
)
@pytest.mark.timeout(1800)
def test_full_matrix_on_the_mock(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert bench_main(["faults", "--out", str(tmp_path), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["faults"]
    assert [r["fault"] for r in rows] == list(fb.MOCK_ROWS)
    assert not [r for r in rows if "error" in r]


@pytest.mark.sitl
@pytest.mark.skipif(not os.environ.get("COAA_PX4_DIR"), reason="COAA_PX4_DIR is not set")
@pytest.mark.timeout(900)
def test_two_rows_on_px4_sitl(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Link loss through the UDP proxy and the app SIGKILL on PX4 SITL (``COAA_PX4_INSTANCE``,
    ``COAA_PX4_GCS_PORT``), judged by the SIH truth; a row SITL cannot run says why."""
    argv = [
        "faults", "--px4-dir", os.environ["COAA_PX4_DIR"],
        "--instance", os.environ.get("COAA_PX4_INSTANCE", "0"),
        "--only", "link-loss-3s,app-sigkill,planner-freeze", "--out", str(tmp_path), "--json",
    ]  # fmt: skip
    if os.environ.get("COAA_PX4_GCS_PORT"):
        argv += ["--gcs-port", os.environ["COAA_PX4_GCS_PORT"]]
    assert bench_main(argv) == 0
    rows = {r["fault"]: r for r in json.loads(capsys.readouterr().out)["faults"]}
    link, kill, freeze = rows["link-loss-3s"], rows["app-sigkill"], rows["planner-freeze"]
    assert "hook inside the app" in freeze["skipped"]
    for r in (link, kill):
        assert "error" not in r, r
        assert r["target"] == "px4-sitl" and r["speed_at_injection_m_s"] >= 4.0
        assert r["collisions"] == 0
    assert link["detected"] and link["exit_reason"] == "link_lost"
    assert link["final_mode"] == "HOLD" and link["stale_travel_m"] <= 12.0
    # Killed: PX4 leaves OFFBOARD for HOLD after COM_OF_LOSS_T and lands by NAV_DLL_ACT.
    assert kill["exit_code"] == 137 and kill["detected"]
    assert 0.9 <= kill["extra"]["px4_hold_after_s"] <= 2.5
    assert kill["extra"]["px4_land_after_s"] <= 40.0 and kill["final_mode"] == "LAND"
    assert kill["stale_travel_m"] <= 8.0 and kill["extra"]["climb_m"] <= 1.5
