"""The command watchdog thread."""

from __future__ import annotations

import threading
import time

import pytest

from coaa_offboard.app.watchdog import CommandWatchdog


def test_trips_once_when_feeds_stop_and_reports_the_freeze() -> None:
    held = threading.Event()
    calls: list[float] = []

    def hold() -> None:
        calls.append(time.monotonic())
        held.set()

    wd = CommandWatchdog(0.05, hold, poll_s=0.005)
    wd.start()
    try:
        wd.arm()
        for _ in range(10):  # fed every 10 ms: never trips
            wd.feed()
            time.sleep(0.01)
        assert not held.is_set()
        last = wd.last_fresh_s
        assert held.wait(2.0)
        time.sleep(0.1)
        assert len(calls) == 1  # latched: one hold per freeze
        assert calls[0] - last >= 0.05
        assert wd.tripped
        assert wd.take_trip() is None  # not finished until the loop feeds again
        # ...but the loop waking from the freeze can read how long it has lasted.
        assert wd.frozen_for_s() >= 0.15
        wd.feed()
        assert wd.frozen_for_s() == 0.0
        trip = wd.take_trip()
        assert trip is not None
        assert trip.last_fresh_s == last
        assert trip.frozen_s >= 0.15
        assert not wd.tripped
    finally:
        wd.stop()


def test_disarmed_watchdog_never_trips() -> None:
    calls: list[int] = []
    wd = CommandWatchdog(0.02, lambda: calls.append(1), poll_s=0.005)
    wd.start()
    try:
        time.sleep(0.1)
        wd.arm()
        wd.disarm()
        time.sleep(0.1)
    finally:
        wd.stop()
    assert calls == []


def test_a_failing_hold_does_not_kill_the_thread() -> None:
    def boom() -> None:
        raise RuntimeError("no link")

    wd = CommandWatchdog(0.02, boom, poll_s=0.005)
    wd.start()
    try:
        wd.arm()
        deadline = time.monotonic() + 2.0
        while not wd.tripped and time.monotonic() < deadline:
            time.sleep(0.01)
        assert wd.tripped
    finally:
        wd.stop()


def test_rejects_bad_deadline() -> None:
    with pytest.raises(ValueError):
        CommandWatchdog(0.0, lambda: None)
