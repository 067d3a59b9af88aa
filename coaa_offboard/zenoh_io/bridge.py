"""Scans over Zenoh: a publisher for sensor nodes, and a bridge into the asyncio control loop.

Zenoh calls subscribers back on its own threads. :class:`ScanBridge` decodes each sample right
there (a few microseconds of numpy), stores the result in a one-element latest-value slot
under a lock held only for a pointer swap, and wakes the event loop with
``loop.call_soon_threadsafe`` at most once per pending wake-up, and only when the loop has
something to wake for: a :meth:`ScanBridge.wait_next` waiting, or a bad payload to warn
about. A control loop that polls :meth:`ScanBridge.latest` at its own tick is not woken once
per scan. The buffer is therefore bounded (one scan, one pending callback) however fast the
sensor publishes or however slow the loop is, and a Zenoh thread never waits on the loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, Self

import zenoh

from coaa_offboard.core.scan import Scan
from coaa_offboard.errors import PayloadError
from coaa_offboard.zenoh_io.codec import (
    MAX_BEAMS,
    SCAN_ENCODING,
    BadScan,
    BadScanKind,
    check_scan_encoding,
    decode_scan_checked,
    encode_scan,
)
from coaa_offboard.zenoh_io.keys import check_vehicle_id, scan_key

_log = logging.getLogger(__name__)


def _check_key(key: str) -> str:
    """A non-empty key expression (Zenoh itself rejects malformed ones at declaration)."""
    if not key or key.startswith("/") or key.endswith("/"):
        raise ValueError(f"scan key {key!r} is not a Zenoh key expression")
    return key


def undeclare(entity: Any) -> None:
    """Undeclare a Zenoh entity (its stub leaves ``undeclare`` unannotated)."""
    entity.undeclare()


def has_subscribers(publisher: zenoh.Publisher) -> bool:
    """Whether a subscriber matches ``publisher``.

    The stub declares ``matching_status`` as ``bool`` but zenoh 1.x returns a
    ``MatchingStatus`` object (always truthy); read its ``matching`` flag.
    """
    status: Any = publisher.matching_status
    return bool(getattr(status, "matching", status))


@dataclass(frozen=True)
class ScanSample:
    """A good scan as the control loop gets it.

    Parameters
    ----------
    scan
        The decoded scan (invalid beams already NaN).
    seq
        1, 2, ... in order of arrival of good scans.
    received_s
        Bridge clock (default ``time.monotonic``) when the sample reached this process [s].
    key_expr
        Key the sample was published on.
    """

    scan: Scan
    seq: int
    received_s: float
    key_expr: str


@dataclass(frozen=True)
class ScanBridgeStats:
    """Counters of a :class:`ScanBridge` (a snapshot).

    ``received`` counts every sample; ``dropped_bad`` those that failed to decode;
    ``superseded`` good scans replaced by a newer one before ``wait_next`` returned them;
    ``beams_invalidated`` NaN/negative ranges turned into invalid beams in good scans;
    ``bad_by_kind`` the dropped samples by :class:`~coaa_offboard.zenoh_io.codec.BadScanKind`
    value (only kinds seen; they sum to ``dropped_bad``).
    """

    received: int = 0
    good: int = 0
    dropped_bad: int = 0
    superseded: int = 0
    beams_invalidated: int = 0
    last_error: str | None = None
    bad_by_kind: Mapping[str, int] = field(default_factory=dict)


@dataclass(frozen=True)
class BadScanNotice:
    """The first bad sample of one kind, as :class:`ScanBridge` reports it (once per kind).

    Parameters
    ----------
    kind
        :class:`~coaa_offboard.zenoh_io.codec.BadScanKind` value.
    error
        The decoder's message for that sample.
    key_expr
        The bridge's key expression.
    t_s
        Bridge clock when it arrived [s].
    """

    kind: str
    error: str
    key_expr: str
    t_s: float

    def text(self) -> str:
        """One line for a terminal or a log."""
        return (
            f"bad scan on {self.key_expr} ({self.kind}): {self.error}; dropped, further"
            f" {self.kind} scans are counted"
        )

    def event_detail(self) -> dict[str, Any]:
        """The ``detail`` of the ``bad_scan`` telemetry event (docs/zenoh.md)."""
        return {"kind": self.kind, "error": self.error, "key": self.key_expr}


class ScanBridge:
    """Subscribe to ``coaa/<vehicle>/sensor/scan`` and hand scans to asyncio.

    Use as a context manager from inside the running loop::

        with ScanBridge(session, "uav1") as scans:
            sample = await scans.wait_next(timeout_s=0.5)

    Parameters
    ----------
    session
        Open Zenoh session.
    vehicle_id
        Vehicle namespace; ``"*"`` takes the scans of every vehicle into one slot.
    loop
        Event loop to wake; default: the running loop at ``__enter__``/``start``.
    clock
        Monotonic clock for ``received_s`` and staleness [s].
    warn_interval_s
        The first bad sample of each kind is a WARNING (and goes to ``on_bad_kind``); later
        ones are summed in at most one INFO line per interval [s].
    max_beams
        Largest beam count accepted.
    key
        Subscribe to this key expression instead of ``coaa/<vehicle>/sensor/scan`` (a
        mission's custom ``sensor.zenoh_key``); used as given.
    on_bad_kind
        Called on the loop thread with a :class:`BadScanNotice` the first time each kind of
        bad sample arrives (say it on the terminal, publish the ``bad_scan`` event:
        :func:`coaa_offboard.zenoh_io.telemetry.bad_scan_reporter`); more can be added
        with :meth:`add_bad_kind_listener`. An exception in it is logged, not raised.

    A bad sample never touches the latest-value slot: :meth:`latest`, :attr:`last_good_s`
    and :meth:`age_s` keep the last good scan, so a stream that turns bad ages exactly like
    a silent sensor and the executor's sensor hold and abort apply.
    """

    def __init__(
        self,
        session: zenoh.Session,
        vehicle_id: str,
        *,
        key: str | None = None,
        loop: asyncio.AbstractEventLoop | None = None,
        clock: Callable[[], float] = time.monotonic,
        warn_interval_s: float = 5.0,
        max_beams: int = MAX_BEAMS,
        logger: logging.Logger = _log,
        on_bad_kind: Callable[[BadScanNotice], None] | None = None,
    ) -> None:
        check_vehicle_id(vehicle_id, allow_wildcard=True)
        self._session = session
        self.key_expr = scan_key(vehicle_id) if key is None else _check_key(key)
        self._loop = loop
        self._clock = clock
        self._warn_interval_s = warn_interval_s
        self._max_beams = max_beams
        self._logger = logger
        self._lock = threading.Lock()
        self._event: asyncio.Event | None = None
        self._subscriber: zenoh.Subscriber[None] | None = None
        # Shared with the Zenoh threads, guarded by _lock.
        self._latest: ScanSample | None = None
        self._consumed_seq = 0
        self._wake_pending = False
        self._waiting = False  # a wait_next is (about to be) waiting on the event
        self._stats = ScanBridgeStats()
        self._new_kinds: list[BadScanNotice] = []  # first of their kind, not yet reported
        # Loop-thread only.
        self._bad_at_last_warn = 0
        self._last_warn_s = -math.inf
        self._bad_listeners: list[Callable[[BadScanNotice], None]] = (
            [] if on_bad_kind is None else [on_bad_kind]
        )

    # -- lifecycle ---------------------------------------------------------------------------

    def start(self) -> None:
        """Declare the Zenoh subscriber (called by ``__enter__``)."""
        if self._loop is None:
            self._loop = asyncio.get_running_loop()
        self._event = asyncio.Event()
        self._subscriber = self._session.declare_subscriber(self.key_expr, self._on_sample)

    def close(self) -> None:
        """Undeclare the subscriber; later samples are ignored."""
        sub, self._subscriber = self._subscriber, None
        if sub is not None:
            undeclare(sub)

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- Zenoh thread ------------------------------------------------------------------------

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        try:
            self.feed(sample.payload.to_bytes(), str(sample.encoding), str(sample.key_expr))
        except Exception:  # never let anything escape into a Zenoh thread
            self._logger.exception("scan bridge callback failed")

    def feed(self, payload: bytes, encoding: str = SCAN_ENCODING, key_expr: str = "") -> None:
        """Process one received payload; thread-safe, never blocks, never raises PayloadError.

        This is what the Zenoh callback runs; bridges that receive scans another way (and
        tests) may call it directly.
        """
        now_s = self._clock()
        error: str | None = None
        kind = ""
        try:
            check_scan_encoding(encoding)
            decoded = decode_scan_checked(payload, max_beams=self._max_beams)
        except PayloadError as exc:
            error = str(exc)
            kind = exc.kind.value if isinstance(exc, BadScan) else BadScanKind.GARBAGE.value
        with self._lock:
            s = self._stats
            if error is not None:
                by_kind = dict(s.bad_by_kind)
                by_kind[kind] = by_kind.get(kind, 0) + 1
                if by_kind[kind] == 1:
                    self._new_kinds.append(
                        BadScanNotice(kind, error, key_expr or self.key_expr, now_s)
                    )
                self._stats = ScanBridgeStats(
                    s.received + 1, s.good, s.dropped_bad + 1, s.superseded,
                    s.beams_invalidated, error, by_kind,
                )  # fmt: skip
            else:
                superseded = self._latest is not None and self._latest.seq > self._consumed_seq
                self._latest = ScanSample(
                    decoded.scan, s.good + 1, now_s, key_expr or self.key_expr
                )
                self._stats = ScanBridgeStats(
                    s.received + 1, s.good + 1, s.dropped_bad, s.superseded + superseded,
                    s.beams_invalidated + decoded.n_invalidated, s.last_error, s.bad_by_kind,
                )  # fmt: skip
            # Polled through latest() (the FOLLOW loop), a good scan needs no wake-up.
            wake = (self._waiting or error is not None) and not self._wake_pending
            self._wake_pending = self._wake_pending or wake
        loop = self._loop
        if wake and loop is not None:
            # A closed loop while Zenoh still delivers: nobody is waiting any more.
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(self._wake)

    # -- event loop --------------------------------------------------------------------------

    def _wake(self) -> None:
        with self._lock:
            self._wake_pending = False
            stats = self._stats
            notices, self._new_kinds = self._new_kinds, []
        if self._event is not None:
            self._event.set()
        for notice in notices:
            self._logger.warning("%s", notice.text())
            for listener in self._bad_listeners:
                try:
                    listener(notice)
                except Exception:  # a failing reporter must not stop the scans
                    self._logger.exception("bad-scan listener failed")
        now_s = self._clock()
        if notices:  # said just now; the interval counts from here
            self._bad_at_last_warn = stats.dropped_bad
            self._last_warn_s = now_s
            return
        new_bad = stats.dropped_bad - self._bad_at_last_warn
        if new_bad > 0 and now_s - self._last_warn_s >= self._warn_interval_s:
            self._logger.info(
                "dropped %d more bad scan payload(s) on %s (total %d of %d, by kind %s);"
                " last: %s",
                new_bad, self.key_expr, stats.dropped_bad, stats.received,
                dict(stats.bad_by_kind), stats.last_error,
            )  # fmt: skip
            self._bad_at_last_warn = stats.dropped_bad
            self._last_warn_s = now_s

    def add_bad_kind_listener(self, listener: Callable[[BadScanNotice], None]) -> None:
        """Call ``listener`` (on the loop thread) with the first bad sample of each kind
        seen from now on (see ``on_bad_kind``)."""
        self._bad_listeners.append(listener)

    def bad_scan_counts(self) -> dict[str, int]:
        """Dropped samples by kind, every :class:`BadScanKind` listed (0 if none), for
        ``summary.json``."""
        by_kind = self.stats().bad_by_kind
        return {k.value: int(by_kind.get(k.value, 0)) for k in BadScanKind}

    def latest(self) -> ScanSample | None:
        """The newest good scan, or None before the first one (does not consume it)."""
        with self._lock:
            return self._latest

    async def wait_next(self, timeout_s: float) -> ScanSample | None:
        """The newest good scan not yet returned by ``wait_next``; None after ``timeout_s``.

        Returns at once if one is already waiting. Scans that arrived in between and were
        replaced are counted in ``stats().superseded``. One consumer per bridge.
        """
        event = self._event
        if event is None:
            raise RuntimeError("ScanBridge.wait_next() before start()")
        try:
            async with asyncio.timeout(timeout_s):
                while True:
                    with self._lock:
                        sample = self._latest
                        if sample is not None and sample.seq > self._consumed_seq:
                            self._consumed_seq = sample.seq
                            return sample
                        event.clear()
                        self._waiting = True
                    await event.wait()
        except TimeoutError:
            return None
        finally:
            with self._lock:
                self._waiting = False

    @property
    def last_good_s(self) -> float | None:
        """Bridge-clock time the newest good scan arrived [s], None before any."""
        sample = self.latest()
        return None if sample is None else sample.received_s

    def age_s(self, now_s: float | None = None) -> float:
        """Seconds since the newest good scan arrived; ``inf`` before any."""
        last = self.last_good_s
        if last is None:
            return math.inf
        return (self._clock() if now_s is None else now_s) - last

    def stats(self) -> ScanBridgeStats:
        """A snapshot of the counters."""
        with self._lock:
            return self._stats


class ScanPublisher:
    """Publish scans on ``coaa/<vehicle>/sensor/scan`` (simulated rangefinder, bridges).

    Scans are latest-value data: congestion control DROP (a stale scan is worth less than a
    blocked sensor loop), express (no batching delay), priority DATA_HIGH.

    Use ``with ScanPublisher(session, "uav1") as pub: pub.publish(scan)``. ``key`` publishes
    on that key expression instead of ``coaa/<vehicle>/sensor/scan``.
    """

    def __init__(self, session: zenoh.Session, vehicle_id: str, *, key: str | None = None) -> None:
        check_vehicle_id(vehicle_id)
        self.key_expr = scan_key(vehicle_id) if key is None else _check_key(key)
        self._publisher: zenoh.Publisher | None = session.declare_publisher(
            self.key_expr,
            encoding=zenoh.Encoding(SCAN_ENCODING),
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.DATA_HIGH,
            express=True,
        )

    @property
    def has_subscribers(self) -> bool:
        """Whether any subscriber (a bridge, a logger) currently matches the scan key."""
        return self._publisher is not None and has_subscribers(self._publisher)

    def publish(self, scan: Scan) -> None:
        """Encode and publish one scan (raises ValueError if the scan itself is invalid)."""
        self.publish_bytes(encode_scan(scan))

    def publish_bytes(self, payload: bytes) -> None:
        """Publish an already encoded payload as is."""
        if self._publisher is None:
            raise RuntimeError(f"ScanPublisher for {self.key_expr} is closed")
        self._publisher.put(payload)

    def close(self) -> None:
        pub, self._publisher = self._publisher, None
        if pub is not None:
            undeclare(pub)

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
