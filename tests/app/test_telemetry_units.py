"""Telemetry out of the executor without sockets: event mapping, the scan stamp on every
command (virtual time, so ages are exact), the JIT warm-up before arming, --vehicle."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import textwrap
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pytest

from coaa_offboard.app.cli import main, with_vehicle
from coaa_offboard.app.executor import Executor, ExecutorConfig, TeeRecorder
from coaa_offboard.app.executor import make_mission_planner as make_planner
from coaa_offboard.app.fakes import FakeAutopilot, FakeClock, FakeScans
from coaa_offboard.app.flightlog import FlightLog
from coaa_offboard.app.zenoh_telemetry import ZenohRecorder, contract_event
from coaa_offboard.errors import ConfigError
from coaa_offboard.mission import parse_mission_yaml
from coaa_offboard.mission.schema import Mission

MISSION = textwrap.dedent(
    """\
    version: 1
    name: units
    frame: local_ned
    altitude_m: 2.5
    cruise_speed_m_s: 3.0
    v_max_m_s: 4.0
    acceptance_radius_m: 1.0
    end_action: land
    waypoints:
      - {north_m: 10.0, east_m: 0.0}
      - {north_m: 10.0, east_m: 6.0}
    """
)


def _mission() -> Mission:
    return parse_mission_yaml(MISSION, "units.yaml")


class ListSink:
    def __init__(self) -> None:
        self.calls: list[tuple[str, dict[str, Any]]] = []

    def publish_state(self, msg: Mapping[str, Any]) -> None:
        self.calls.append(("state", dict(msg)))

    def publish_command(self, msg: Mapping[str, Any]) -> None:
        self.calls.append(("command", dict(msg)))

    def publish_planner(self, msg: Mapping[str, Any]) -> None:
        self.calls.append(("planner", dict(msg)))

    def publish_event(self, event: str, detail: Mapping[str, Any] | None = None) -> None:
        self.calls.append(("event", {"event": event, "detail": dict(detail or {})}))

    def of(self, kind: str) -> list[dict[str, Any]]:
        return [m for k, m in self.calls if k == kind]


def test_contract_event_names() -> None:
    assert contract_event("planner", {"what": "stuck"}) == ("stuck", {})
    assert contract_event("planner", {"what": "waypoint 3 reached"}) == (
        "waypoint_reached",
        {"waypoint_index": 3},
    )
    assert contract_event("planner", {"what": "mission complete"}) == ("mission_complete", {})
    assert contract_event("planner", {"what": "replan (stuck)"}) == (
        "replan",
        {"phase": "requested", "reason": "stuck"},
    )
    assert contract_event(
        "astar", {"reason": "stuck", "status": "FOUND", "expansions": 9, "solve_s": 0.01,
                  "waypoints": 4}
    ) == ("replan", {"phase": "solved", "status": "FOUND", "reason": "stuck", "path_len": 4,
                     "expansions": 9, "solve_s": 0.01})  # fmt: skip
    assert contract_event("sensor_stale_hold", {"age_s": 0.6}) == ("sensor_stale", {"age_s": 0.6})
    assert contract_event("watchdog_hold", {"frozen_s": 0.2}) == (
        "failsafe",
        {"kind": "watchdog_hold", "frozen_s": 0.2},
    )
    assert contract_event("abort", {"reason": "link_lost"}) == (
        "failsafe",
        {"kind": "abort", "reason": "link_lost"},
    )
    assert contract_event("jit_warmup", {"warmup_s": 0.1}) is None  # flight log only


def test_fake_flight_commands_carry_the_scan_of_the_step_behind_them(tmp_path: Path) -> None:
    clock = FakeClock()
    ap = FakeAutopilot(clock)
    mission = _mission()
    planner = make_planner(mission, 20.0)
    sink = ListSink()
    zrec = ZenohRecorder(sink, [(w.north_m, w.east_m) for w in planner.mission])
    log = FlightLog(tmp_path)
    cfg = ExecutorConfig(altitude_m=2.5, planner_deadline_s=5.0, planner_stall_abort_s=10.0)
    ex = Executor(
        ap, planner, FakeScans(clock), cfg, clock=clock, recorder=TeeRecorder(log, zrec),
        watchdog=False,
    )  # fmt: skip
    result = asyncio.run(asyncio.wait_for(ex.run(), 60.0))
    log.close()
    assert result.ok, result.message

    # Warm-up ran in PREFLIGHT, before arming.
    order = [e["detail"].get("state") for e in sink.of("event") if e["event"] == "mode_change"]
    assert order[:3] == ["CONNECT", "PREFLIGHT", "ARM"]
    assert ex.warmup_s is not None and ex.warmup_s > 0.0
    lines = log.path.read_text().splitlines()
    warm = next(i for i, ln in enumerate(lines) if '"jit_warmup"' in ln)
    arm = next(i for i, ln in enumerate(lines) if '"state": "arm"' in ln)
    assert warm < arm

    cmds = sink.of("command")
    assert len(cmds) == len(ex.send_times_s)
    assert [c["tick"] for c in cmds] == list(range(1, len(cmds) + 1))
    assert [c["sent_s"] for c in cmds] == ex.send_times_s
    # Braking to rest at the end ("done") is not shaped from a planner output: no scan.
    braking = [c for c in cmds if c["hold"] == "done"]
    assert braking and sum(c["scan_seq"] is not None for c in braking) <= 1  # FOLLOW's last
    stamped = [c for c in cmds if c["scan_seq"] is not None]
    assert len(stamped) >= len(cmds) - len(braking) - 2
    period = cfg.period_s
    for c in stamped:
        # A step uses the scan read on the tick that started it, and its output is sent one
        # or more ticks later: the age is a whole number of periods (virtual time).
        k = c["scan_age_s"] / period
        assert k >= 1.0 - 1e-6 and abs(k - round(k)) < 1e-6, c
    ages = [round(c["scan_age_s"] / period) for c in stamped]
    assert ages.count(1) >= 0.5 * len(ages)  # mostly the very next tick
    plans = sink.of("planner")
    assert len(plans) == ex.scans_used  # FakeScans is always fresh: a new scan every step
    assert plans[-1]["counters"]["scans"] == ex.scans_used
    assert plans[-1]["waypoints_ned_m"] == [[10.0, 0.0], [10.0, 6.0]]
    names = [e["event"] for e in sink.of("event")]
    assert names.count("waypoint_reached") == 2 and names.count("mission_complete") == 1
    # The planner lines of the flight log carry the same scan stamps.
    logged = [ln for ln in lines if '"type": "planner"' in ln]
    assert len(logged) == len(plans) and all('"scan_seq": ' in ln for ln in logged)


def test_warm_up_compiles_every_kernel_in_a_fresh_interpreter() -> None:
    code = textwrap.dedent(
        """\
        from coaa_offboard.core import astar, edt, raster
        # Every kernel the flight calls from Python (edt._column_pass is compiled into
        # edt._bounded, the inline helpers into astar._search).
        kernels = (astar._search, astar._layers, edt._bounded, raster.mark_samples,
                   raster.segment_hits)
        before = [len(k.signatures) for k in kernels]
        from coaa_offboard.app.warmup import warm_up_kernels
        warm_up_kernels()
        import json
        print(json.dumps([before, [len(k.signatures) for k in kernels]]))
        """
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True
    )
    before, after = json.loads(done.stdout.strip().splitlines()[-1])
    assert before == [0] * 5  # nothing compiled (or loaded) at import
    assert all(n >= 1 for n in after), after


def test_vehicle_option(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = _mission()
    assert with_vehicle(m, None) is m
    other = with_vehicle(m, "uav9")
    assert other.sensor.vehicle_id == "uav9" and other.sensor.key == "coaa/uav9/sensor/scan"
    assert m.sensor.vehicle_id == "uav0"  # the original is untouched
    with pytest.raises(ConfigError, match="--vehicle"):
        with_vehicle(m, "bad id")
    f = tmp_path / "m.yaml"
    f.write_text(MISSION)
    assert main([str(f), "--vehicle", "no/slash", "--no-progress"]) == 2
    assert "--vehicle" in capsys.readouterr().err
