"""Bad scans: counted by kind, said once per kind, published as an event, and never fresh.

A scan stream that turns bad mid-flight must look to the executor exactly like a silent
sensor: the bridge keeps the last good scan and its arrival time, so its age grows, the
executor holds after ``sensor_hold_s`` and aborts after ``sensor_abort_s``.
"""

from __future__ import annotations

import asyncio
import json
import textwrap
import threading
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import zenoh

from coaa_offboard.app.executor import (
    BridgeScanSource,
    Executor,
    ExecutorConfig,
    FlightResult,
    State,
    make_mission_planner,
)
from coaa_offboard.app.fakes import FakeAutopilot, FakeClock, empty_scan
from coaa_offboard.core.planner import VehicleState2D
from coaa_offboard.core.scan import Scan
from coaa_offboard.mission import parse_mission_yaml
from coaa_offboard.sim.rangefinder_node import GARBAGE_PAYLOAD
from coaa_offboard.zenoh_io.bridge import BadScanNotice, ScanBridge, ScanPublisher
from coaa_offboard.zenoh_io.codec import BadScanKind, encode_scan
from coaa_offboard.zenoh_io.telemetry import BAD_SCAN_EVENT, TelemetryPublisher, bad_scan_reporter

Pair = tuple[zenoh.Session, zenoh.Session]
ScanFactory = Callable[..., Scan]
Wait = Callable[..., None]


class _Clock:
    def __init__(self, t_s: float) -> None:
        self.t_s = t_s

    def __call__(self) -> float:
        return self.t_s


def _all_nan(good: bytes, n: int) -> bytes:
    return good[: len(good) - 4 * n] + np.full(n, np.nan, "<f4").tobytes()


def test_counts_list_every_kind() -> None:
    bridge = ScanBridge(None, "uav1")  # type: ignore[arg-type]  # feed() needs no session
    assert bridge.bad_scan_counts() == {k.value: 0 for k in BadScanKind}
    bridge.feed(GARBAGE_PAYLOAD)
    assert bridge.bad_scan_counts()["garbage"] == 1
    assert sum(bridge.bad_scan_counts().values()) == bridge.stats().dropped_bad == 1


def test_a_stream_going_bad_ages_like_a_silent_sensor(make_scan: ScanFactory) -> None:
    """Good scans, then only bad ones: latest() stays the last good scan, its arrival time
    does not move, wait_next() returns nothing new, and age_s() grows with the clock just as
    it does when nothing arrives at all."""
    good = encode_scan(make_scan(n=16, t_s=7.0))
    bad = [GARBAGE_PAYLOAD, _all_nan(good, 16), good[:-4], good + b"\0\0\0\0"]

    async def run() -> None:
        clock = _Clock(100.0)
        silent = ScanBridge(None, "uav1", clock=clock)  # type: ignore[arg-type]
        bridge = ScanBridge(None, "uav1", clock=clock)  # type: ignore[arg-type]
        for b in (bridge, silent):
            b._event = asyncio.Event()  # what start() sets up, without a session
            b.feed(good)
        first = await bridge.wait_next(0.01)
        assert first is not None and first.received_s == 100.0
        source = BridgeScanSource(bridge)
        for k in range(40):  # 2 s of bad scans at 20 Hz; the silent one gets nothing
            clock.t_s = 100.0 + 0.05 * (k + 1)
            bridge.feed(bad[k % len(bad)])
            reading = source.latest()
            assert reading is not None
            assert (reading.seq, reading.received_s) == (1, 100.0)
            assert (
                bridge.age_s() == pytest.approx(silent.age_s()) == pytest.approx(clock.t_s - 100.0)
            )
        assert await bridge.wait_next(0.01) is None
        assert bridge.stats().good == 1 and bridge.stats().dropped_bad == 40
        assert bridge.bad_scan_counts() == {
            "encoding": 0, "garbage": 10, "version": 0, "size": 20, "field": 0,
            "no_valid_range": 10,
        }  # fmt: skip
        # A good scan again: fresh at once.
        bridge.feed(good)
        assert bridge.age_s() == 0.0 and bridge.stats().good == 2

    asyncio.run(run())


def test_first_bad_scan_of_each_kind_is_an_event_and_one_line(
    peer_pair: Pair, make_scan: ScanFactory, wait: Wait
) -> None:
    """Over Zenoh: the sensor on one peer turns bad, the app on the other publishes one
    ``bad_scan`` event per kind on ``coaa/<v>/events`` and says one line per kind."""
    a, b = peer_pair
    good = encode_scan(make_scan(n=16, t_s=7.0))
    events: list[dict[str, Any]] = []
    lock = threading.Lock()

    def on_event(s: zenoh.Sample) -> None:
        with lock:
            events.append(json.loads(s.payload.to_bytes()))

    lines: list[str] = []

    async def run() -> None:
        sub = a.declare_subscriber("coaa/uav1/events", on_event)
        with (
            TelemetryPublisher(b, "uav1") as tel,
            ScanBridge(b, "uav1", on_bad_kind=bad_scan_reporter(tel, lines.append)) as bridge,
            ScanPublisher(a, "uav1") as pub,
        ):
            for _ in range(500):
                if pub.has_subscribers and tel.matched("events"):
                    break
                await asyncio.sleep(0.01)
            pub.publish_bytes(good)
            for payload in (GARBAGE_PAYLOAD, _all_nan(good, 16)) * 5:
                pub.publish_bytes(payload)
            for _ in range(500):
                if bridge.stats().received == 11 and len(lines) == 2:
                    break
                await asyncio.sleep(0.01)
            assert tel.flush(5.0)
            assert bridge.bad_scan_counts()["garbage"] == 5
            assert bridge.bad_scan_counts()["no_valid_range"] == 5
        sub.undeclare()

    asyncio.run(run())
    wait(lambda: len(events) >= 2)
    assert [e["event"] for e in events] == [BAD_SCAN_EVENT, BAD_SCAN_EVENT]
    assert [e["detail"]["kind"] for e in events] == ["garbage", "no_valid_range"]
    assert all(e["detail"]["key"] == "coaa/uav1/sensor/scan" for e in events)
    assert "header needs 73" in events[0]["detail"]["error"]
    assert len(lines) == 2 and "(garbage)" in lines[0] and "(no_valid_range)" in lines[1]


def test_a_failing_reporter_does_not_stop_the_scans(make_scan: ScanFactory) -> None:
    def boom(notice: BadScanNotice) -> None:
        raise RuntimeError("reporter down")

    async def run() -> None:
        bridge = ScanBridge(None, "uav1", on_bad_kind=boom)  # type: ignore[arg-type]
        bridge._loop = asyncio.get_running_loop()
        bridge._event = asyncio.Event()
        bridge.feed(GARBAGE_PAYLOAD)
        await asyncio.sleep(0.01)  # the wake-up runs the reporter, which raises
        bridge.feed(encode_scan(make_scan(n=8)))
        assert await bridge.wait_next(0.5) is not None

    asyncio.run(run())


# --- the executor, with the fake autopilot and a bridge fed scans that turn bad ----------

MISSION = textwrap.dedent(
    """\
    version: 1
    name: bad_scans
    frame: local_ned
    altitude_m: 2.5
    cruise_speed_m_s: 3.0
    v_max_m_s: 4.0
    acceptance_radius_m: 1.0
    end_action: land
    waypoints:
      - {north_m: 40.0, east_m: 0.0}
    """
)


def test_executor_holds_then_aborts_when_the_scans_turn_bad_mid_flight() -> None:
    """Scans good at 10 Hz, then garbage and all-NaN scans at 10 Hz from 2 s into FOLLOW:
    the executor holds from 0.5 s later and aborts 5 s after the last good scan, as for a
    silent sensor (``test_sensor_silence_holds_position_then_aborts_with_hold``)."""
    mission = parse_mission_yaml(MISSION)
    planner = make_mission_planner(mission, 20.0)
    planner.step(VehicleState2D(np.zeros(2), np.zeros(2), 0.0), empty_scan(), 0.0)  # JIT
    planner = make_mission_planner(mission, 20.0)
    clock = FakeClock()
    ap = FakeAutopilot(clock)
    bridge = ScanBridge(None, "uav1", clock=clock.now)  # type: ignore[arg-type]
    config = ExecutorConfig(
        altitude_m=2.5,
        planner_deadline_s=5.0,
        planner_stall_abort_s=10.0,
        follow_timeout_s=60.0,
        end_action="land",
    )
    ex = Executor(ap, planner, BridgeScanSource(bridge), config, clock=clock, watchdog=False)
    good = encode_scan(empty_scan())
    bad = (GARBAGE_PAYLOAD, _all_nan(good, empty_scan().n_beams))
    marks: dict[str, float] = {}

    async def sensor() -> None:
        next_s = clock.now()
        k = 0
        while True:
            if clock.now() >= next_s:
                if ex.state is State.FOLLOW and "follow" not in marks:
                    marks["follow"] = clock.now()
                going_bad = "follow" in marks and clock.now() >= marks["follow"] + 2.0
                if going_bad and "bad" not in marks:
                    marks["bad"] = clock.now()
                bridge.feed(bad[k % 2] if going_bad else good)
                k += 1
                next_s += 0.1
            await asyncio.sleep(0.0005)

    async def main() -> FlightResult:
        async with asyncio.TaskGroup() as tg:
            feeder = tg.create_task(sensor())
            try:
                return await ex.run()
            finally:
                feeder.cancel()

    try:
        result = asyncio.run(asyncio.wait_for(main(), 60.0))
    finally:
        ex.close()
    assert result.exit_reason == "sensor_lost", result.message
    assert "no scan for 5." in result.message
    assert ap.calls[-1] == "hold"
    counts = bridge.bad_scan_counts()
    assert counts["garbage"] >= 20 and counts["no_valid_range"] >= 20
    last_good_s = bridge.last_good_s
    assert last_good_s is not None
    assert last_good_s == pytest.approx(marks["bad"] - 0.1, abs=0.06)
    moving_before = [sp for t, sp in ap.setpoints if marks["follow"] < t < last_good_s]
    assert any(not sp.hold for sp in moving_before)  # it was flying before
    late = [(t, sp) for t, sp in ap.setpoints if t >= last_good_s + 0.55]
    assert late and all(sp.hold for _, sp in late)
    assert late[-1][0] - last_good_s == pytest.approx(5.0, abs=0.15)
