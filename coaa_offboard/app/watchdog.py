"""A command watchdog on its own OS thread: the asyncio loop cannot watch itself.

The control loop calls :meth:`CommandWatchdog.feed` after every fresh command. If no feed
arrives for ``deadline_s`` while the watchdog is armed, the watchdog thread calls
``on_trip`` - in the app, a position hold at the vehicle's current estimated position,
sent through the same MAVSDK offboard plugin (its calls are plain C calls that release the
GIL and are made from executor threads by MAVSDK's own asyncio wrapper too, so calling one
from this thread is as safe). MAVSDK then re-sends the hold instead of the stale command.

The trip is latched until the loop feeds again; the loop then learns how long it was
frozen from :meth:`take_trip` and decides whether to resume or abort.

The thread does not poll: while armed it sleeps until the moment the newest feed would go
stale (``last feed + deadline_s``), looks again and trips if no feed came meanwhile. Fed at
20 Hz with a 150 ms deadline it wakes about 7 times a second instead of 100, and it trips
within about a millisecond of the deadline instead of up to one poll period after it.
:meth:`arm`, :meth:`stop` and the feed that ends a trip wake it at once.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Trip:
    """One watchdog intervention.

    ``last_fresh_s``: clock time of the last fresh command before the freeze;
    ``tripped_s``: when the hold was sent; ``resumed_s``: first feed after it (None while
    still frozen) [s, watchdog clock].
    """

    last_fresh_s: float
    tripped_s: float
    resumed_s: float | None = None

    @property
    def frozen_s(self) -> float:
        end = self.resumed_s if self.resumed_s is not None else self.tripped_s
        return end - self.last_fresh_s


class CommandWatchdog:
    """Watch the command stream from a thread; hold the vehicle when it goes stale.

    Parameters
    ----------
    deadline_s
        Longest allowed gap between fresh commands [s].
    on_trip
        Called on the watchdog thread when the deadline is missed (must be thread-safe
        and quick).
    poll_s
        How long the thread sleeps when there is no deadline to watch (disarmed, or a trip
        that the loop has not ended yet) [s]; :meth:`arm` wakes it early.
    clock
        Monotonic clock [s]; the same one the loop's feeds are measured with.
    """

    def __init__(
        self,
        deadline_s: float,
        on_trip: Callable[[], None],
        *,
        poll_s: float = 0.25,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if deadline_s <= 0.0 or poll_s <= 0.0:
            raise ValueError("deadline_s and poll_s must be positive")
        self.deadline_s = deadline_s
        self._on_trip = on_trip
        self._poll_s = poll_s
        self._clock = clock
        self._lock = threading.Lock()
        self._armed = False
        self._last_fresh_s = 0.0
        self._current: Trip | None = None
        self._finished: list[Trip] = []
        self._trips: list[Trip] = []
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None

    # -- loop side -------------------------------------------------------------------
    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="command-watchdog", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def arm(self) -> None:
        """Start watching (counts from now)."""
        with self._lock:
            self._last_fresh_s = self._clock()
            self._armed = True
        self._wake.set()

    def disarm(self) -> None:
        """Stop watching (before a mode change, at the end)."""
        with self._lock:
            self._armed = False

    def feed(self) -> None:
        """A fresh command was just sent."""
        with self._lock:
            now = self._clock()
            self._last_fresh_s = now
            if self._current is not None:
                done = Trip(self._current.last_fresh_s, self._current.tripped_s, now)
                self._finished.append(done)
                self._trips[-1] = done
                self._current = None
                self._wake.set()  # watch the new deadline now, not after a poll_s sleep

    def take_trip(self) -> Trip | None:
        """The oldest trip the loop has not seen yet (finished by a feed), or None."""
        with self._lock:
            return self._finished.pop(0) if self._finished else None

    @property
    def trips(self) -> list[Trip]:
        """Every trip so far (a copy)."""
        with self._lock:
            return list(self._trips)

    @property
    def last_fresh_s(self) -> float:
        with self._lock:
            return self._last_fresh_s

    def frozen_for_s(self) -> float:
        """How long the current trip has gone without a fresh command, 0 if none is on [s]."""
        with self._lock:
            return self._clock() - self._last_fresh_s if self._current is not None else 0.0

    @property
    def tripped(self) -> bool:
        with self._lock:
            return self._current is not None

    # -- watchdog thread -------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.clear()  # before looking: an arm() from now on ends the sleep below
            with self._lock:
                watching = self._armed and self._current is None
                left_s = self._last_fresh_s + self.deadline_s - self._clock()
                last = self._last_fresh_s
            if watching and left_s < 0.0:
                self._trip(last)
                continue
            # Until the newest feed goes stale (a feed meanwhile moves that moment on; the
            # next look sees it); 1 ms more, so that the look after a timely wake-up trips.
            self._wake.wait(min(left_s + 0.001, self.deadline_s) if watching else self._poll_s)

    def _trip(self, last_fresh_s: float) -> None:
        try:
            self._on_trip()
        except Exception:  # the thread must survive; the loop sees the trip anyway
            _log.exception("watchdog hold failed")
        with self._lock:
            trip = Trip(last_fresh_s, self._clock())
            self._current = trip
            self._trips.append(trip)
