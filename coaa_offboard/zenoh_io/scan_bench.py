"""Loopback throughput and latency of ``coaa.scan.v1`` messages (printed, not asserted).

``python -m coaa_offboard.zenoh_io.scan_bench [--beams 360] [--count 2000] [--rate-hz 200]``

Two peer sessions in this process (one listening on a free tcp/127.0.0.1 port, one
connecting), so both ends share ``time.monotonic``. Latency is measured publish -> the
asyncio task woken by :class:`ScanBridge` (what the control loop sees), at a paced rate;
throughput is a burst of back-to-back puts counted at a raw subscriber.
"""

from __future__ import annotations

import argparse
import asyncio
import socket
import threading
import time
from collections.abc import Sequence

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


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    p.add_argument("--beams", type=int, default=360)
    p.add_argument("--count", type=int, default=2000)
    p.add_argument("--rate-hz", type=float, default=200.0)
    args = p.parse_args(argv)
    endpoint = _free_endpoint()
    size = len(encode_scan(_scan(args.beams, 0.0)))
    with (
        zenoh.open(loopback_config(listen=(endpoint,))) as a,
        zenoh.open(loopback_config(connect=(endpoint,))) as b,
    ):
        t_end = time.monotonic() + 5.0
        while not b.info.peers_zid() and time.monotonic() < t_end:
            time.sleep(0.01)
        lat = np.array(asyncio.run(_latency(a, b, args.beams, args.count, args.rate_hz)))
        got, elapsed, t_sent = _throughput(a, b, args.beams, args.count * 5)
    us = lat * 1e6
    print(f"scan payload: {args.beams} beams, {size} bytes, loopback {endpoint}")
    print(
        f"latency publish->asyncio wait_next ({len(lat)} scans at {args.rate_hz:.0f} Hz): "
        f"p50 {np.percentile(us, 50):.0f} us, p99 {np.percentile(us, 99):.0f} us, "
        f"max {us.max():.0f} us"
    )
    print(
        f"throughput burst: {args.count * 5} put in {t_sent:.3f} s, {got} received "
        f"(rest dropped by congestion control DROP) in {elapsed:.3f} s = "
        f"{got / elapsed:.0f} scans/s, {got * size / elapsed / 1e6:.1f} MB/s"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
