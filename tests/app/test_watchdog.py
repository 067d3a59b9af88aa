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

    # The deadline is far above the feed interval: a loaded CI machine has stalled this
    # thread's 10 ms sleep past a 50 ms deadline.
    deadline_s = 0.5
    wd = CommandWatchdog(deadline_s, hold, poll_s=0.005)
    wd.start()
    try:
        wd.arm()
        for _ in range(10):  # fed every 10 ms: never trips
            wd.feed()
            time.sleep(0.01)
        assert not held.is_set()
        last = wd.last_fresh_s
        assert held.wait(5.0)
        time.sleep(0.1)
        assert len(calls) == 1  # latched: one hold per freeze
        assert calls[0] - last >= deadline_s
        assert wd.tripped
        assert wd.take_trip() is None  # not finished until the loop feeds again
        # ...but the loop waking from the freeze can read how long it has lasted.
        assert wd.frozen_for_s() >= deadline_s + 0.1
        wd.feed()
        assert wd.frozen_for_s() == 0.0
        trip = wd.take_trip()
        assert trip is not None
        assert trip.last_fresh_s == last
        assert trip.frozen_s >= deadline_s + 0.1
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


def _thread_clock() -> tuple[list[float], object]:
    """time.monotonic that records the calls made from any thread but the caller's."""
    main = threading.get_ident()
    calls: list[float] = []

    def clock() -> float:
        now = time.monotonic()
        if threading.get_ident() != main:
            calls.append(now)
        return now

    return calls, clock


def test_fed_watchdog_sleeps_until_the_deadline_instead_of_polling() -> None:
    looks, clock = _thread_clock()
    # Fed every 20 ms against a 0.3 s deadline, so a stalled test thread does not trip it.
    wd = CommandWatchdog(0.3, lambda: None, poll_s=0.005, clock=clock)  # type: ignore[arg-type]
    wd.start()
    try:
        wd.arm()
        time.sleep(0.05)
        looks.clear()
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.6:  # fed every 20 ms for 0.6 s
            wd.feed()
            time.sleep(0.02)
        n_looks = len(looks)
    finally:
        wd.stop()
    assert not wd.trips
    # One look per deadline (2) plus slack for late wake-ups; polling every 5 ms gives 120.
    assert n_looks <= 20, n_looks


def test_arm_and_the_feed_that_ends_a_trip_wake_a_long_sleep() -> None:
    held: list[float] = []
    wd = CommandWatchdog(0.05, lambda: held.append(time.monotonic()), poll_s=30.0)
    wd.start()
    try:
        time.sleep(0.05)  # the thread is in its 30 s disarmed sleep
        t_arm = time.monotonic()
        wd.arm()
        deadline = t_arm + 2.0
        while not held and time.monotonic() < deadline:
            time.sleep(0.005)
        assert held and held[0] - t_arm < 1.0
        time.sleep(0.05)  # tripped: the thread sleeps poll_s until the loop feeds
        wd.feed()  # the loop resumes ...
        t_feed = time.monotonic()
        while len(held) < 2 and time.monotonic() < t_feed + 2.0:
            time.sleep(0.005)  # ... and freezes again at once: no feed after this one
        assert len(held) == 2 and held[1] - t_feed < 1.0
    finally:
        wd.stop()
    assert [t.resumed_s is not None for t in wd.trips] == [True, False]
