"""Loopback Zenoh fixtures: every session has multicast scouting off and tcp/127.0.0.1 only."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest
import zenoh

from coaa_offboard.core.scan import Scan
from coaa_offboard.zenoh_io.config import loopback_config


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def peer_pair(endpoint: str) -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """Two peers: the first listens on ``endpoint``, the second connects to it."""
    with (
        zenoh.open(loopback_config(listen=(endpoint,))) as a,
        zenoh.open(loopback_config(connect=(endpoint,))) as b,
    ):
        wait_until(lambda: len(b.info.peers_zid()) > 0)
        yield a, b


def wait_until(cond: Callable[[], bool], timeout_s: float = 5.0) -> None:
    """Poll ``cond`` until it holds; fail the test on timeout (no timing is asserted)."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(0.01)


def _make_scan(n: int = 72, seed: int = 0, t_s: float = 12.5) -> Scan:
    rng = np.random.default_rng(seed)
    return Scan(
        timestamp_s=t_s,
        angle_min_rad=-np.pi,
        angle_increment_rad=2 * np.pi / n,
        range_min_m=0.2,
        range_max_m=30.0,
        ranges_m=rng.uniform(0.2, 35.0, n).astype(np.float32),
        mount_forward_m=0.1,
        mount_right_m=-0.05,
        frame_id="body_frd",
    )


ScanFactory = Callable[..., Scan]


@pytest.fixture
def make_scan() -> ScanFactory:
    """``make_scan(n=72, seed=0, t_s=12.5)``: a valid scan with seeded random ranges."""
    return _make_scan


@pytest.fixture
def wait() -> Callable[..., None]:
    """``wait(cond, timeout_s=5.0)``: poll until ``cond()`` holds, else fail."""
    return wait_until
