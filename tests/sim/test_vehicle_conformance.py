"""Conformance of the vehicle model with recorded PX4 SITL (SIH quadrotor) experiments.

The packaged recording (coaa_offboard/data/px4_sitl_runs) is replayed through the model by
the same code as ``coaa-bench vehicle``. Bounds:

* step responses (E1a..E1e): RMS horizontal velocity error against PX4's estimate within
  0.2 m/s per segment (measured 0.07-0.19; the floor of ~0.1 m/s is PX4's estimate wandering
  0.1-0.4 m/s on the uncommanded axis, which the model does not reproduce);
* stale setpoints (E3a/E3b/E3d) and HOLD (E4c): furthest travel past the reference within
  15 % or 0.7 m of the recording, whichever is larger; hold offset within 0.7 m;
* frozen bare velocity (E3c): travel in 10 s within 10 %.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from coaa_offboard.bench.vehicle_bench import (
    CHAINS,
    STEP_SEGMENTS,
    SegmentResult,
    load_recording,
    replay_all,
)
from coaa_offboard.sim.vehicle import Setpoint, VehicleModel


@pytest.fixture(scope="module", params=[0.005, 0.01], ids=["200Hz", "100Hz"])
def results(request: pytest.FixtureRequest) -> dict[str, SegmentResult]:
    """Every bound holds at the simulator's 200 Hz sub-step and the mock autopilot's 100 Hz."""
    return {r.name: r for r in replay_all(load_recording(), physics_dt_s=request.param)}


def test_every_chain_segment_was_replayed(results: dict[str, SegmentResult]) -> None:
    expected = {name for chain in CHAINS for name in chain if not name.endswith("_end")}
    assert set(results) == expected
    assert all(r.duration_s > 2.5 for r in results.values())


@pytest.mark.parametrize("name", STEP_SEGMENTS)
def test_step_response_rms(results: dict[str, SegmentResult], name: str) -> None:
    assert results[name].rms_estimate_m_s < 0.2


def test_step_response_mean_rms(results: dict[str, SegmentResult]) -> None:
    mean = float(np.mean([results[n].rms_estimate_m_s for n in STEP_SEGMENTS]))
    assert mean < 0.15


@pytest.mark.parametrize(
    "name", ["E3a_stale_sent", "E3b_stale_sent", "E3d_stale_sent", "E4c_stop_call"]
)
def test_stale_and_hold_travel(results: dict[str, SegmentResult], name: str) -> None:
    r = results[name]
    tol = max(0.15 * abs(r.travel_recorded_m), 0.7)
    assert abs(r.travel_model_m - r.travel_recorded_m) <= tol
    assert abs(r.hold_model_m - r.hold_recorded_m) <= 0.7


def test_recorded_travels_match_the_documented_facts(results: dict[str, SegmentResult]) -> None:
    # PX4_FACTS: 6.7 m, 1.7 m, 2.5 m past the setpoint; HOLD 7.0-7.4 m.
    assert results["E3a_stale_sent"].travel_recorded_m == pytest.approx(6.7, abs=0.1)
    assert results["E3b_stale_sent"].travel_recorded_m == pytest.approx(1.7, abs=0.1)
    assert results["E3d_stale_sent"].travel_recorded_m == pytest.approx(2.5, abs=0.1)
    assert 7.0 <= results["E4c_stop_call"].travel_recorded_m <= 7.4


def test_frozen_velocity_never_stops(results: dict[str, SegmentResult]) -> None:
    r = results["E3c_frozen"]
    assert r.travel_model_m == pytest.approx(r.travel_recorded_m, rel=0.10)
    assert r.travel_model_m > 40.0


def test_takeoff_matches_the_recorded_climb() -> None:
    rec = load_recording()
    t0 = float(rec.event("takeoff")["t"])
    truth = rec.truth.window(t0, t0 + 11.0)
    z_final = float(truth.position_ned_m[-1, 2])
    model = VehicleModel(t0_s=t0)
    model.set_armed(True)
    sp = Setpoint(position_ned_m=(0.0, 0.0, z_final), max_climb_m_s=1.5)
    z = np.array(
        [model.step(sp, max(float(t) - model.t_s, 0.0)).position_ned_m[2] for t in truth.t_s]
    )
    rms = math.sqrt(float(np.mean((z - truth.position_ned_m[:, 2]) ** 2)))
    assert rms < 0.15

    def t_frac(zs: np.ndarray, frac: float) -> float:
        return float(truth.t_s[np.argmax(zs <= frac * z_final)] - t0)

    for frac in (0.1, 0.5, 0.9):
        assert t_frac(z, frac) == pytest.approx(t_frac(truth.position_ned_m[:, 2], frac), abs=0.4)


def test_bench_json_output(capsys: pytest.CaptureFixture[str]) -> None:
    import argparse
    import json

    from coaa_offboard.bench import vehicle_bench

    parser = argparse.ArgumentParser()
    vehicle_bench.add_arguments(parser)
    assert vehicle_bench.run(parser.parse_args(["--json"])) == 0
    out = json.loads(capsys.readouterr().out)
    names = [s["name"] for s in out["segments"]]
    assert set(STEP_SEGMENTS) <= set(names)
    assert out["summary"]["step_rms_estimate_max_m_s"] < 0.2
