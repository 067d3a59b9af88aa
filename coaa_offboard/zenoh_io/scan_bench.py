"""Loopback throughput and latency of ``coaa.scan.v1`` messages (printed, not asserted).

``python -m coaa_offboard.zenoh_io.scan_bench [--beams 360] [--count 2000] [--rate-hz 200]``

:func:`measure` takes two open sessions and returns the figures (:class:`ScanBenchResult`);
``coaa-bench fleet`` calls it with two clients of its router. :func:`main` opens two peer
sessions in this process (one listening on a free tcp/127.0.0.1 port, one connecting) and
prints them. Both ends are in one process, so they share ``time.monotonic``: the bench stamps
its scans with it (not with UNIX time, as a sensor would) to read the latency exactly.
Latency is measured publish -> the asyncio task woken by :class:`ScanBridge` (what the
control loop sees), at a paced rate; throughput is a burst of back-to-back puts counted at a
raw subscriber.
"""

from __future__ import annotations

import argparse
import asyncio
import socket
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from coaa_offboard.core.scan import Scan
from coaa_offboard.zenoh_io.bridge import ScanBridge, ScanPublisher
from coaa_offboard.zenoh_io.codec import encode_scan
from coaa_offboard.zenoh_io.config import loopback_config
from coaa_offboard.zenoh_io.keys import scan_key


def _free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _scan(n_beams: int, t_s: float) -> Scan:
    ranges = np.linspace(0.5, 20.0, n_beams).astype(np.float32)
    return Scan(t_s, -np.pi, 2 * np.pi / n_beams, 0.1, 30.0, ranges)


async def _latency(
    a: zenoh.Session, b: zenoh.Session, n_beams: int, count: int, rate_hz: float
) -> list[float]:
    lat: list[float] = []
    with ScanBridge(b, "bench") as bridge, ScanPublisher(a, "bench") as pub:
        async with asyncio.timeout(10.0):
            while not pub.has_subscribers:  # noqa: ASYNC110
                await asyncio.sleep(0.01)
        for _ in range(count):
            pub.publish(_scan(n_beams, time.monotonic()))
            sample = await bridge.wait_next(timeout_s=1.0)
            if sample is not None:
                lat.append(time.monotonic() - sample.scan.timestamp_s)
            await asyncio.sleep(1.0 / rate_hz)
    return lat


def _throughput(
    a: zenoh.Session, b: zenoh.Session, n_beams: int, count: int
) -> tuple[int, float, float]:
    payload = encode_scan(_scan(n_beams, 0.0))
    got = 0
    t_last = 0.0
    done = threading.Event()
    lock = threading.Lock()

    def on_sample(_s: zenoh.Sample) -> None:
        nonlocal got, t_last
        with lock:
            got += 1
            t_last = time.perf_counter()
            if got == count:
                done.set()

    sub = b.declare_subscriber(scan_key("tput"), on_sample)
    with ScanPublisher(a, "tput") as pub:
        while not pub.has_subscribers:
            time.sleep(0.01)
        t0 = time.perf_counter()
        for _ in range(count):
            pub.publish_bytes(payload)
        t_sent = time.perf_counter() - t0
        done.wait(2.0)  # DROP congestion control may shed part of a burst
        elapsed = t_last - t0
    sub.undeclare()  # type: ignore[no-untyped-call]
    return got, elapsed, t_sent


@dataclass(frozen=True)
class ScanBenchResult:
    """What :func:`measure` saw.

    Attributes
    ----------
    beams, payload_bytes
        Scan size: beams per scan and bytes per encoded message.
    rate_hz
        Pace of the latency run [Hz].
    latency_s
        Publish -> ``wait_next`` return of each scan that arrived [s] (may be fewer than
        sent).
    burst_sent, burst_received
        Scans put back to back, and scans the subscriber got (DROP may shed some).
    burst_send_s
        Time the puts took [s].
    burst_elapsed_s
        First put -> last scan received [s].
    """

    beams: int
    payload_bytes: int
    rate_hz: float
    latency_s: tuple[float, ...]
    burst_sent: int
    burst_received: int
    burst_send_s: float
    burst_elapsed_s: float

    def latency_us(self, q: float) -> float | None:
        """Percentile ``q`` of the latency [us]; None if no scan arrived."""
        if not self.latency_s:
            return None
        return float(np.percentile(np.asarray(self.latency_s), q)) * 1e6

    @property
    def scans_per_s(self) -> float | None:
        """Burst throughput [scans/s]."""
        return self.burst_received / self.burst_elapsed_s if self.burst_elapsed_s > 0 else None

    @property
    def mb_per_s(self) -> float | None:
        """Burst throughput [MB/s]."""
        rate = self.scans_per_s
        return None if rate is None else rate * self.payload_bytes / 1e6

    def as_dict(self) -> dict[str, Any]:
        """The figures as JSON (rounded): ``latency_us`` and ``throughput``."""

        def r(x: float | None, nd: int) -> float | None:
            return None if x is None else round(x, nd)

        tput = self.scans_per_s
        return {
            "beams": self.beams,
            "bytes": self.payload_bytes,
            "latency_us": {
                "p50": r(self.latency_us(50), 1),
                "p99": r(self.latency_us(99), 1),
                "max": r(max(self.latency_s) * 1e6 if self.latency_s else None, 1),
                "count": len(self.latency_s),
                "rate_hz": self.rate_hz,
            },
            "throughput": {
                "sent": self.burst_sent,
                "received": self.burst_received,
                "send_s": round(self.burst_send_s, 4),
                "scans_per_s": None if tput is None else round(tput),
                "mb_per_s": r(self.mb_per_s, 1),
            },
        }


def measure(
    publisher: zenoh.Session,
    subscriber: zenoh.Session,
    *,
    n_beams: int = 360,
    count: int = 2000,
    rate_hz: float = 200.0,
    burst: int | None = None,
) -> ScanBenchResult:
    """Latency of ``count`` scans at ``rate_hz``, then a burst of ``burst`` (default
    ``5 * count``) back-to-back scans, from ``publisher``'s session to ``subscriber``'s.

    Both sessions must already be connected to each other (directly or through a router);
    the latency run waits up to 10 s for the subscriber to match. Call it outside a running
    event loop (it runs its own)."""
    n_burst = 5 * count if burst is None else burst
    lat = asyncio.run(_latency(publisher, subscriber, n_beams, count, rate_hz))
    got, elapsed, t_sent = _throughput(publisher, subscriber, n_beams, n_burst)
    return ScanBenchResult(
        beams=n_beams,
        payload_bytes=len(encode_scan(_scan(n_beams, 0.0))),
        rate_hz=rate_hz,
        latency_s=tuple(lat),
        burst_sent=n_burst,
        burst_received=got,
        burst_send_s=t_sent,
        burst_elapsed_s=elapsed,
    )


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    p.add_argument("--beams", type=int, default=360)
    p.add_argument("--count", type=int, default=2000)
    p.add_argument("--rate-hz", type=float, default=200.0)
    args = p.parse_args(argv)
    endpoint = _free_endpoint()
    with (
        zenoh.open(loopback_config(listen=(endpoint,))) as a,
        zenoh.open(loopback_config(connect=(endpoint,))) as b,
    ):
        t_end = time.monotonic() + 5.0
        while not b.info.peers_zid() and time.monotonic() < t_end:
            time.sleep(0.01)
        res = measure(a, b, n_beams=args.beams, count=args.count, rate_hz=args.rate_hz)
    print(f"scan payload: {res.beams} beams, {res.payload_bytes} bytes, loopback {endpoint}")
    if res.latency_s:
        print(
            f"latency publish->asyncio wait_next ({len(res.latency_s)} scans at "
            f"{res.rate_hz:.0f} Hz): p50 {res.latency_us(50):.0f} us, "
            f"p99 {res.latency_us(99):.0f} us, max {max(res.latency_s) * 1e6:.0f} us"
        )
    else:
        print("latency: no scan arrived")
    print(
        f"throughput burst: {res.burst_sent} put in {res.burst_send_s:.3f} s, "
        f"{res.burst_received} received (rest dropped by congestion control DROP) in "
        f"{res.burst_elapsed_s:.3f} s = {res.scans_per_s or 0:.0f} scans/s, "
        f"{res.mb_per_s or 0:.1f} MB/s"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
