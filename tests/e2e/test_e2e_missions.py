"""The shipped missions fly to the end through real MAVSDK and real Zenoh against the mock.

Asserted from the mock's ground truth (100 Hz position samples, mode/armed at 50 Hz, the
setpoints that reached the autopilot), not only from what the app reports: every waypoint
passed within its acceptance radius, no contact with the world, OFFBOARD held for the
whole leg without a PX4 failsafe, landed and disarmed at the end, no gap in the setpoint
stream PX4 would notice. The setpoint interval p99 is printed (``pytest -s``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import Flight, fly_mission_file, path_report

from coaa_offboard.mission.schema import Mission
from coaa_offboard.mock import Px4Mode
from coaa_offboard.sim.worlds import build_world

NOMINAL_MS = 1000.0 / 20.0  # coaa-fly's default 20 Hz


def _check_flew_to_the_end(mission: Mission, flight: Flight) -> None:
    s = flight.summary
    out = flight.outcome
    assert mission.sim is not None
    world = build_world(mission.sim.world.spec())
    report = path_report(mission, world, flight.truth)
    wps = mission.resolved_waypoints()
    gap_s = flight.witness.max_setpoint_gap_s(
        flight.witness.setpoints()[0].t_s, flight.witness.setpoints()[-1].t_s
    )
    iv = s["setpoint_interval"]
    print(
        f"\n{mission.name}: {out.result.message}; wall {flight.wall_s:.0f} s, flight "
        f"{s['flight_time_s']} s, {s['distance_m']} m; setpoint interval p50 {iv['p50_ms']} "
        f"p95 {iv['p95_ms']} p99 {iv['p99_ms']} max {iv['max_ms']} ms; largest gap at the "
        f"mock {1000 * gap_s:.0f} ms; truth: min clearance {report.min_clearance_m:.3f} m "
        f"(radius {report.radius_m} m), {report.collisions} contacts; closest to waypoints "
        + ", ".join(f"{d:.2f}" for d in report.closest_to_waypoint_m)
        + f" m; watchdog trips {s['watchdog_trips']}, stuck {s['stuck_events']}"
    )
    # The app's account.
    assert out.result.ok and out.exit_code == 0, out.result.message
    assert (s["waypoints_reached"], s["waypoints_total"]) == (len(wps), len(wps))
    # Truth: every waypoint was passed within its acceptance radius (+5 cm sampling).
    for wp, d in zip(wps, report.closest_to_waypoint_m, strict=True):
        assert d <= wp.acceptance_radius_m + 0.05, (wp.name, d)
    # Truth: OFFBOARD from the first to the last setpoint of the leg, no failsafe; on the
    # ground and disarmed at the end.
    w = flight.witness
    first_off = w.first(lambda x: x.mode is Px4Mode.OFFBOARD)
    assert first_off is not None
    leg = [x for x in w.samples if x.t_s >= first_off.t_s]
    last_off = max(k for k, x in enumerate(leg) if x.mode is Px4Mode.OFFBOARD)
    assert all(x.mode is Px4Mode.OFFBOARD and x.armed for x in leg[: last_off + 1])
    # The end action: HOLD at rest first (so PX4 disarms into HOLD, not OFFBOARD), then LAND.
    after = [x.mode for x in leg[last_off + 1 :]]
    assert next(m for m in after if m is not Px4Mode.HOLD) is Px4Mode.LAND, after[:5]
    assert not any(x.failsafe for x in w.samples)
    end = np.asarray(flight.truth.p[-1])
    final = wps[-1]
    assert np.hypot(end[0] - final.north_m, end[1] - final.east_m) < 2.0 and end[2] > -0.2
    assert not w.samples[-1].armed
    # Setpoint stream: PX4 never went half of COM_OF_LOSS_T (1 s) without a setpoint, and
    # the app sent at its rate. The tail (p99) is printed, not asserted: on a shared 2-core
    # CI machine it is the machine's (one run saw 159 ms); coaa-bench fleet measures it.
    assert gap_s < 0.5
    assert iv["p50_ms"] < 1.2 * NOMINAL_MS
    # Truth: the airborne path never touched the world (SimStack's watcher and ours),
    # checked last so that a failure here says everything else held.
    assert s["collisions"] == 0 and report.collisions == 0
    assert report.min_clearance_m >= report.radius_m, report.min_clearance_m


@pytest.mark.timeout(300)
def test_estate_inventory_mission_flies_to_the_end(tmp_path: Path) -> None:
    mission, flight = fly_mission_file("estate_inventory.yaml", tmp_path, timeout_s=270.0)
    _check_flew_to_the_end(mission, flight)


@pytest.mark.timeout(240)
def test_factory_floor_mission_flies_to_the_end(tmp_path: Path) -> None:
    mission, flight = fly_mission_file("factory_floor.yaml", tmp_path, timeout_s=210.0)
    _check_flew_to_the_end(mission, flight)
