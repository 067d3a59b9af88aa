"""The executor state machine against the fake autopilot and a virtual clock."""

from __future__ import annotations

import asyncio
import dataclasses
import threading
from typing import Any

import numpy as np
import pytest
from app_missions import make_mission

from coaa_offboard.app.autopilot import Mode
from coaa_offboard.app.executor import (
    Executor,
    ExecutorConfig,
    FlightResult,
    State,
    make_mission_planner,
)
from coaa_offboard.app.fakes import FakeAutopilot, FakeClock, FakeFaults, FakeScans
from coaa_offboard.bench.faults_bench import HangingPlanner as _HangingPlanner
from coaa_offboard.core.planner import PlannerMode, PlannerOutput, VehicleState2D

WAYPOINTS = "  - {north_m: 15.0, east_m: 0.0}\n  - {north_m: 15.0, east_m: 10.0}"


@pytest.fixture(autouse=True, scope="module")
def _warm_planner() -> None:
    """Compile the planner's numba kernels before virtual time starts running."""
    from coaa_offboard.app.fakes import empty_scan

    planner = make_mission_planner(make_mission(waypoints=WAYPOINTS), 20.0)
    planner.step(VehicleState2D(np.zeros(2), np.zeros(2), 0.0), empty_scan(), 0.0)


async def _until(predicate: Any, timeout_s: float = 30.0) -> None:
    """Poll ``predicate`` every real millisecond (the tests' virtual time runs meanwhile)."""
    for _ in range(int(timeout_s / 0.001)):
        if predicate():
            return
        await asyncio.sleep(0.001)
    raise AssertionError("condition not reached")


def _config(**kw: Any) -> ExecutorConfig:
    base: dict[str, Any] = {
        "altitude_m": 2.5,
        "planner_deadline_s": 5.0,
        "planner_stall_abort_s": 10.0,
        "follow_timeout_s": 60.0,
    }
    base.update(kw)
    return ExecutorConfig(**base)


def _fly(
    faults: FakeFaults | None = None,
    *,
    config: dict[str, Any] | None = None,
    scans_silent_from_s: float | None = None,
    wrap: Any = None,
    during: Any = None,
    end_action: str = "land",
    watchdog: bool = False,
    recorder: Any = None,
    waypoints: str = WAYPOINTS,
    geofence: Any = None,
) -> tuple[FlightResult, FakeAutopilot, Executor]:
    clock = FakeClock()
    ap = FakeAutopilot(clock, faults)
    mission = make_mission(waypoints=waypoints, end_action=end_action)
    planner: Any = make_mission_planner(mission, 20.0)
    if wrap is not None:
        planner = wrap(planner)
    scans = FakeScans(
        clock, None if scans_silent_from_s is None else clock.now() + scans_silent_from_s
    )
    cfg = _config(end_action=mission.end_action, **(config or {}))
    ex = Executor(
        ap, planner, scans, cfg, clock=clock, watchdog=watchdog, recorder=recorder,
        geofence=geofence,
    )  # fmt: skip

    async def main() -> FlightResult:
        async with asyncio.TaskGroup() as tg:
            if during is not None:
                tg.create_task(during(ex, ap, clock))
            return await ex.run()

    try:
        result = asyncio.run(asyncio.wait_for(main(), 60.0))
    finally:
        ex.close()
    return result, ap, ex


def test_flies_every_waypoint_then_lands() -> None:
    result, ap, _ = _fly()
    assert result.ok, result.message
    assert result.exit_reason == "mission_complete"
    assert result.final_state is State.DONE
    assert (result.waypoints_reached, result.waypoints_total) == (2, 2)
    assert ap.calls[:4] == ["connect", "wait_healthy", "arm", "takeoff"]
    assert ap.calls[-1] == "land"
    assert np.hypot(ap.p[0] - 15.0, ap.p[1] - 10.0) < 1.5
    assert not ap.armed and ap.p[2] == 0.0
    # The first setpoint preceded offboard start, and it was a hold.
    _, first = ap.setpoints[0]
    assert first.hold and first.velocity_ned_m_s is None
    # Moving commands carried a feed-forward, never more than the bounded lead ahead.
    moving = [sp for _, sp in ap.setpoints if not sp.hold]
    assert moving
    assert all(sp.velocity_ned_m_s is not None for sp in moving)
    assert result.flight_time_s > 0


def test_hold_end_action_switches_to_hold() -> None:
    result, ap, _ = _fly(end_action="hold")
    assert result.ok
    assert ap.calls[-1] == "hold"
    assert ap.mode is Mode.HOLD and ap.armed


def test_arming_denied_is_reported_and_nothing_flies() -> None:
    result, ap, _ = _fly(FakeFaults(deny_arming=True))
    assert not result.ok
    assert result.exit_reason == "arming_denied"
    assert "ARM" in result.message
    assert "takeoff" not in ap.calls and ap.setpoints == []


def test_offboard_rejected_after_a_first_accepted_ack() -> None:
    result, ap, _ = _fly(FakeFaults(reject_offboard=True))
    assert result.exit_reason == "offboard_rejected"
    assert "currently not available" in result.message
    assert ap.mode is Mode.HOLD


def test_pilot_takeover_is_not_fought() -> None:
    result, ap, _ = _fly(FakeFaults(pilot_takes_over_after_s=2.0))
    assert result.exit_reason == "mode_taken_away"
    assert "POSCTL" in result.message
    assert ap.mode is Mode.POSCTL
    assert ap.calls.count("start_offboard") == 1  # no retry
    assert "hold" not in ap.calls and "land" not in ap.calls


def test_link_loss_is_detected() -> None:
    result, _, _ = _fly(FakeFaults(link_lost_after_s=2.0))
    assert result.exit_reason == "link_lost"
    assert "link lost" in result.message


def test_sensor_silence_holds_position_then_aborts_with_hold() -> None:
    result, ap, _ = _fly(scans_silent_from_s=1.0)
    # Scans stop 1 s after start: FOLLOW holds from 0.5 s later and aborts 5 s later.
    assert result.exit_reason == "sensor_lost"
    assert "no scan for 5." in result.message
    assert ap.calls[-1] == "hold"
    silent_s = 1000.0 + 1.0
    late = [(t, sp) for t, sp in ap.setpoints if t >= silent_s + 0.55]
    assert late and all(sp.hold for _, sp in late)
    assert len({sp.position_ned_m for _, sp in late}) <= 2  # one latched hold (+ abort's)
    assert late[-1][0] - silent_s == pytest.approx(5.0, abs=0.1)


def test_stop_request_brakes_to_rest_then_switches_to_hold() -> None:
    marks: dict[str, Any] = {}

    async def stop_when_moving(ex: Executor, ap: FakeAutopilot, clock: FakeClock) -> None:
        await _until(lambda: ex.state is State.FOLLOW and np.hypot(*ap.v[:2]) >= 2.0)
        marks["t"], marks["p"], marks["v"] = clock.now(), ap.p[:2].copy(), ap.v[:2].copy()
        ex.request_stop("SIGINT")
        await _until(lambda: "hold" in ap.calls)
        marks["hold_t"], marks["hold_v"] = clock.now(), np.hypot(*ap.v[:2])

    result, ap, ex = _fly(during=stop_when_moving)
    assert result.exit_reason == "interrupted"
    assert "SIGINT" in result.message
    assert ap.mode is Mode.HOLD
    assert ap.setpoints[-1][1].hold
    # HOLD only once at rest (HOLD started while braking swings back on PX4): still for
    # rest_dwell_s after about a second of braking.
    assert marks["hold_v"] < 0.1
    assert ex.config.rest_dwell_s <= marks["hold_t"] - marks["t"] <= ex.config.rest_dwell_s + 2.5
    # Braked towards the rest point half a second ahead, not back to the signal point.
    u = marks["v"] / np.hypot(*marks["v"])
    along = float((ap.p[:2] - marks["p"]) @ u)
    assert 0.3 * np.hypot(*marks["v"]) < along < 0.7 * np.hypot(*marks["v"])
    after = [sp for t, sp in ap.setpoints if t >= marks["t"]]
    assert after and all(sp.hold for sp in after)


def test_stop_request_on_the_ground_arms_nothing() -> None:
    async def stop_in_preflight(ex: Executor, ap: FakeAutopilot, clock: FakeClock) -> None:
        await _until(lambda: ex.state is State.PREFLIGHT)
        ex.request_stop("SIGINT")

    # No scan ever: PREFLIGHT waits for the first one (15 s) when the stop comes.
    result, ap, _ = _fly(scans_silent_from_s=0.0, during=stop_in_preflight)
    assert result.exit_reason == "interrupted"
    assert "nothing armed" in result.message
    assert "arm" not in ap.calls and "takeoff" not in ap.calls and not ap.armed


def test_mission_end_brakes_to_rest_then_hold_then_land() -> None:
    result, ap, _ = _fly()
    assert result.ok, result.message
    assert ap.calls[-2:] == ["hold", "land"]  # HOLD first: PX4 returns to it after landing
    assert ap.mode is Mode.HOLD and not ap.armed


def test_disarmed_in_offboard_is_switched_to_hold_before_arming() -> None:
    result, ap, _ = _fly(FakeFaults(disarmed_in_offboard=True))
    assert result.ok, result.message
    assert ap.calls[:3] == ["connect", "hold", "wait_healthy"]
    assert ap.texts == []  # no "Arming denied: No offboard signal"


def test_unsafe_px4_failsafe_is_refused_before_arming() -> None:
    clock = FakeClock()
    ap = FakeAutopilot(clock)
    ap.params.update({"COM_OBL_RC_ACT": 0, "NAV_RCL_ACT": 2})  # PX4's defaults
    mission = make_mission(waypoints=WAYPOINTS)
    ex = Executor(
        ap, make_mission_planner(mission, 20.0), FakeScans(clock), _config(), clock=clock,
        watchdog=False,
    )  # fmt: skip
    result = asyncio.run(asyncio.wait_for(ex.run(), 60.0))
    assert result.exit_reason == "preflight_failed"
    assert "COM_OBL_RC_ACT = 0 (Position mode)" in result.message
    assert "--allow-unsafe-failsafe" in result.message
    assert "arm" not in ap.calls and ap.setpoints == []

    clock2 = FakeClock()
    ap2 = FakeAutopilot(clock2)
    ap2.params.update({"COM_OBL_RC_ACT": 0, "NAV_RCL_ACT": 2})
    ex2 = Executor(
        ap2, make_mission_planner(mission, 20.0), FakeScans(clock2),
        _config(allow_unsafe_failsafe=True), clock=clock2, watchdog=False,
    )  # fmt: skip
    result2 = asyncio.run(asyncio.wait_for(ex2.run(), 60.0))
    assert result2.ok, result2.message


def test_takeoff_waits_for_the_altitude_climbed_in_hold() -> None:
    seen: dict[str, float] = {}

    async def watch(ex: Executor, ap: FakeAutopilot, clock: FakeClock) -> None:
        send = ap.send_setpoint

        async def first(sp: Any) -> None:  # the FIRST_SETPOINT state's one send
            seen.setdefault("alt", -float(ap.p[2]))
            await send(sp)

        ap.send_setpoint = first  # type: ignore[method-assign]

    result, _, _ = _fly(FakeFaults(takeoff_short_m=0.8), during=watch)
    assert result.ok, result.message
    assert seen["alt"] >= 2.5 - 0.3  # not the 1.7 m where TAKEOFF ended


def test_planner_hang_holds_position_then_aborts() -> None:
    box: dict[str, _HangingPlanner] = {}

    def wrap(p: Any) -> Any:
        box["p"] = _HangingPlanner(p)
        return box["p"]

    async def hang_when_moving(ex: Executor, ap: FakeAutopilot, clock: FakeClock) -> None:
        await _until(lambda: ex.state is State.FOLLOW and np.hypot(*ap.v[:2]) >= 2.0)
        box["p"].hang.set()

    try:
        result, ap, _ = _fly(wrap=wrap, during=hang_when_moving)
    finally:
        box["p"].release.set()
    assert result.exit_reason == "planner_stalled"
    assert ap.calls[-1] == "hold"
    assert ap.setpoints[-1][1].hold
    assert np.hypot(*ap.v[:2]) < 0.5


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="rate_hz"):
        ExecutorConfig(altitude_m=3.0, rate_hz=80.0)
    with pytest.raises(ValueError, match="watchdog"):
        ExecutorConfig(altitude_m=3.0, rate_hz=5.0, watchdog_deadline_s=0.15)


# -- every way out of FOLLOW ends in a hold (the watchdog on, as in flight) -----------------
LONG_LEG = "  - {north_m: 60.0, east_m: 0.0}"


def _moving(ex: Executor, ap: FakeAutopilot, speed_m_s: float = 2.5) -> bool:
    return ex.state is State.FOLLOW and float(np.hypot(*ap.v[:2])) >= speed_m_s


def _assert_held(ap: FakeAutopilot, ex: Executor, since_s: float) -> None:
    """The last command is a position hold with no feed-forward, the vehicle came to rest
    near it and PX4 was handed HOLD; the watchdog no longer watches (nothing commands)."""
    _, last = ap.setpoints[-1]
    assert last.hold and last.velocity_ned_m_s is None, last
    assert ap.calls[-1] == "hold" and ap.mode is Mode.HOLD
    assert float(np.hypot(*ap.v[:2])) < 0.3
    assert ex.exit_hold_s is not None and ex.exit_hold_s >= since_s
    after = [sp for t, sp in ap.setpoints if t > ex.exit_hold_s]
    assert all(sp.hold for sp in after)  # braking setpoints only, none of the mission's


class _FailingPlanner(_HangingPlanner):
    """``step`` raises once ``fail`` is set."""

    def __init__(self, inner: Any) -> None:
        super().__init__(inner)
        self.fail = threading.Event()

    def step(
        self, state: VehicleState2D, scan: Any, now_s: float, scan_pose: Any = None
    ) -> PlannerOutput:
        if self.fail.is_set():
            raise ZeroDivisionError("planner bug")
        return super().step(state, scan, now_s, scan_pose)


def test_planner_exception_brakes_holds_and_hands_over_to_hold() -> None:
    box: dict[str, Any] = {}

    def wrap(p: Any) -> Any:
        box["p"] = _FailingPlanner(p)
        return box["p"]

    async def fail_when_moving(ex: Executor, ap: FakeAutopilot, clock: FakeClock) -> None:
        await _until(lambda: _moving(ex, ap))
        box["t"], box["p0"] = clock.now(), ap.p[:2].copy()
        box["p"].fail.set()

    result, ap, ex = _fly(wrap=wrap, during=fail_when_moving, watchdog=True, waypoints=LONG_LEG)
    assert result.exit_reason == "internal_error"
    assert "ZeroDivisionError: planner bug" in result.message
    _assert_held(ap, ex, box["t"])
    assert float(np.hypot(*(ap.p[:2] - box["p0"]))) < 4.0


class _BrokenReplan:
    """A replan request whose solve raises (an A* or split-and-merge bug)."""

    reason = "stuck"

    def solve(self) -> Any:
        raise IndexError("A* bug")


class _BrokenAStarPlanner(_HangingPlanner):
    """Asks for one replan, which fails, once the vehicle flies at 2.5 m/s."""

    asked = False

    def step(
        self, state: VehicleState2D, scan: Any, now_s: float, scan_pose: Any = None
    ) -> PlannerOutput:
        out = super().step(state, scan, now_s, scan_pose)
        if not self.asked and float(np.hypot(*state.velocity_ne_m_s)) >= 2.5:
            self.asked = True
            return dataclasses.replace(out, replan=_BrokenReplan())  # type: ignore[arg-type]
        return out


def test_astar_task_exception_brakes_holds_and_hands_over_to_hold() -> None:
    result, ap, ex = _fly(wrap=_BrokenAStarPlanner, watchdog=True, waypoints=LONG_LEG)
    assert result.exit_reason == "internal_error", result.message
    assert "IndexError: A* bug" in result.message
    _assert_held(ap, ex, 1000.0)


def test_mission_timeout_brakes_holds_and_hands_over_to_hold() -> None:
    far = "  - {north_m: 400.0, east_m: 0.0}"  # 100 s of virtual flight: seconds of real time
    result, ap, ex = _fly(config={"follow_timeout_s": 0.6}, watchdog=True, waypoints=far)
    assert result.exit_reason == "timeout"
    # (state timeouts run on the event loop's clock: 0.6 s real is many virtual seconds)
    assert "mission did not finish within 1 s" in result.message
    assert "land" not in ap.calls
    assert (
        max(
            float(np.hypot(*sp.velocity_ned_m_s[:2]))
            for _, sp in ap.setpoints
            if sp.velocity_ned_m_s is not None
        )
        > 2.0
    )  # it was under way
    _assert_held(ap, ex, 1000.0)


def test_link_loss_holds_where_the_last_command_led_and_asks_for_hold() -> None:
    marks: dict[str, Any] = {}

    async def watch(ex: Executor, ap: FakeAutopilot, clock: FakeClock) -> None:
        await _until(lambda: ex.state is State.FOLLOW)
        await _until(lambda: ex.exit_hold_s is not None)
        marks["p"] = ap.p[:2].copy()

    result, ap, _ = _fly(
        FakeFaults(link_lost_after_s=3.0), during=watch, watchdog=True, waypoints=LONG_LEG
    )
    assert result.exit_reason == "link_lost"
    assert "holding where the last command was taking the vehicle" in result.message
    _, last = ap.setpoints[-1]
    assert last.hold and last.velocity_ned_m_s is None
    assert ap.calls[-1] == "hold" and ap.mode is Mode.HOLD
    # The hold is ahead of where the vehicle was when the link went, at the rest point of
    # the last moving command: no flying back over the ground it had left.
    assert last.position_ned_m[0] >= marks["p"][0] - 0.5


def test_cancelled_flight_leaves_a_hold_as_the_last_command() -> None:
    seen: dict[str, Any] = {}

    async def cancel_when_moving(ex: Executor, ap: FakeAutopilot, clock: FakeClock) -> None:
        await _until(lambda: _moving(ex, ap))
        seen["ap"] = ap
        for task in asyncio.all_tasks():
            if task.get_coro().__name__ == "main":  # type: ignore[union-attr]
                task.cancel()

    with pytest.raises(asyncio.CancelledError):
        _fly(during=cancel_when_moving, watchdog=True, waypoints=LONG_LEG)
    _, last = seen["ap"].setpoints[-1]
    assert last.hold and last.velocity_ned_m_s is None


class _DiskFull:
    """A flight recorder whose disk fills up after ``ok`` writes."""

    def __init__(self, ok: int) -> None:
        self.ok = ok
        self.writes = 0

    def __getattr__(self, name: str) -> Any:
        def write(*args: Any, **kwargs: Any) -> None:
            self.writes += 1
            if self.writes > self.ok:
                raise OSError(28, "No space left on device")

        return write


def test_a_failing_flight_log_costs_the_log_not_the_flight() -> None:
    rec = _DiskFull(ok=200)
    result, ap, ex = _fly(watchdog=True, recorder=rec)
    assert result.ok, result.message
    assert ap.calls[-2:] == ["hold", "land"]
    assert isinstance(ex.recorder.error, OSError)
    assert rec.writes == 201  # tried once more, then left out


class _BreachingPlanner(_HangingPlanner):
    """Reports the vehicle outside the fence once it flies at 2.5 m/s (a gust, a bad
    estimate: the planner holds before a fence, so a breach is something else's doing)."""

    def step(
        self, state: VehicleState2D, scan: Any, now_s: float, scan_pose: Any = None
    ) -> PlannerOutput:
        out = super().step(state, scan, now_s, scan_pose)
        if float(np.hypot(*state.velocity_ne_m_s)) >= 2.5:
            status = dataclasses.replace(out.status, fence_breach=True, fence_distance_m=-1.2)
            return dataclasses.replace(out, status=status)
        return out


@pytest.mark.parametrize(("action", "calls"), [("hold", ["hold"]), ("land", ["hold", "land"])])
def test_fence_breach_brakes_holds_then_runs_the_fence_action(
    action: str, calls: list[str]
) -> None:
    result, ap, _ex = _fly(
        wrap=_BreachingPlanner, watchdog=True, waypoints=LONG_LEG, config={"fence_action": action}
    )
    assert result.exit_reason == "fence_breach"
    assert "1.2 m outside the mission's fence" in result.message
    assert ap.calls[-len(calls) :] == calls
    _, last = ap.setpoints[-1]
    assert last.hold and last.velocity_ned_m_s is None


class _NoPathPlanner(_HangingPlanner):
    """Finds no way on (walls all round, as the map has it) once at 2.5 m/s."""

    blocked = False

    def step(
        self, state: VehicleState2D, scan: Any, now_s: float, scan_pose: Any = None
    ) -> PlannerOutput:
        out = super().step(state, scan, now_s, scan_pose)
        self.blocked = self.blocked or float(np.hypot(*state.velocity_ne_m_s)) >= 2.5
        if self.blocked:
            status = dataclasses.replace(out.status, mode=PlannerMode.NO_PATH)
            return dataclasses.replace(out, status=status, velocity_ne_m_s=np.zeros(2))
        return out


def test_no_path_for_no_path_abort_s_holds_and_hands_over_instead_of_hovering_on() -> None:
    result, ap, _ex = _fly(
        wrap=_NoPathPlanner, watchdog=True, waypoints=LONG_LEG, config={"no_path_abort_s": 5.0}
    )
    assert result.exit_reason == "no_path"
    assert "no way to waypoint 1" in result.message and "for 5 s" in result.message
    assert ap.calls[-1] == "hold" and ap.mode is Mode.HOLD
    _, last = ap.setpoints[-1]
    assert last.hold and last.velocity_ned_m_s is None


def test_the_mission_fence_is_uploaded_to_px4_before_arming_and_a_refusal_arms_nothing() -> None:
    from coaa_offboard.app.geofence import geofence_from_ned

    square = [(-30.0, -30.0), (-30.0, 30.0), (30.0, 30.0), (30.0, -30.0)]

    def fence(home: Any) -> Any:
        return geofence_from_ned(home, inclusion_polygons=[square])

    result, ap, _ = _fly(geofence=fence)
    assert result.ok, result.message
    assert ap.calls.index("upload_geofence") < ap.calls.index("arm")
    assert len(ap.geofence.inclusion_polygons) == 1

    refused, ap2, _ = _fly(FakeFaults(refuse_geofence=True), geofence=fence)
    assert refused.exit_reason == "preflight_failed"
    assert "arm" not in ap2.calls and ap2.setpoints == []


class _FrozenScans(FakeScans):
    """Scans with one return ahead; from ``frozen_from_s`` on, the same scan again and again
    with fresh sequence numbers and arrival times (a hung driver's publisher)."""

    def __init__(self, clock: FakeClock, frozen_from_s: float) -> None:
        super().__init__(clock)
        self.frozen_from_s = frozen_from_s
        self._k = 0

    def latest(self) -> Any:
        from coaa_offboard.app.executor import ScanReading

        reading = super().latest()
        assert reading is not None
        now = self.clock.now()
        if now < self.frozen_from_s:
            self._k += 1
        ranges = reading.scan.ranges_m.copy()
        ranges[0] = 9.0 - 0.01 * (self._k % 50)  # a wall far ahead, a little nearer each time
        scan = dataclasses.replace(reading.scan, ranges_m=ranges)
        return ScanReading(scan, reading.seq, reading.received_s)


def test_a_frozen_rangefinder_is_a_silent_one() -> None:
    clock = FakeClock()
    ap = FakeAutopilot(clock)
    mission = make_mission(waypoints=LONG_LEG)
    scans = _FrozenScans(clock, frozen_from_s=clock.now() + 8.0)
    ex = Executor(
        ap, make_mission_planner(mission, 20.0), scans, _config(), clock=clock, watchdog=True
    )
    try:
        result = asyncio.run(asyncio.wait_for(ex.run(), 60.0))
    finally:
        ex.close()
    assert result.exit_reason == "sensor_lost", result.message
    assert "repeated one scan" in result.message and "frozen" in result.message
    assert ap.calls[-1] == "hold"
    _, last = ap.setpoints[-1]
    assert last.hold and last.velocity_ned_m_s is None


def test_identical_scans_while_hovering_or_with_no_return_are_not_frozen() -> None:
    from coaa_offboard.app.executor import ScanFreshness, ScanReading
    from coaa_offboard.app.fakes import empty_scan

    wall = empty_scan()
    wall = dataclasses.replace(wall, ranges_m=np.where(np.arange(36) == 0, 4.0, wall.ranges_m))
    hover, empty = ScanFreshness(), ScanFreshness()
    for k in range(100):  # 5 s at 20 Hz
        t = 100.0 + 0.05 * k
        assert hover.fresh_since_s(ScanReading(wall, k, t), 0.01 * (k % 3), 0.0) == t
        assert empty.fresh_since_s(ScanReading(empty_scan(), k, t), 0.2 * k, 0.0) == t
    moving = ScanFreshness()
    ages = [
        101.0 - moving.fresh_since_s(ScanReading(wall, k, 100.0 + 0.05 * k), 0.2 * k, 0.0)
        for k in range(21)
    ]
    assert moving.frozen and ages[-1] == pytest.approx(1.0)  # counted from the first repeat
