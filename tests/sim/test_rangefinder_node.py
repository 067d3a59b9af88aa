"""The live simulated rangefinder: what it stamps on its scans."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.sim.rangefinder_node import RangefinderNode
from coaa_offboard.sim.world import World
from coaa_offboard.zenoh_io.codec import decode_scan, encode_scan

SPEC = GridSpec(origin_n_m=-10.0, origin_e_m=-10.0, resolution_m=0.1, n_rows=200, n_cols=200)
WORLD = World("empty", SPEC, np.zeros(SPEC.shape, dtype=np.bool_), (0.0, 0.0), (1.0, 1.0))


class Pose:
    def pose(self) -> tuple[float, float, float] | None:
        return 1.0, 2.0, 0.5


class Capture:
    def __init__(self) -> None:
        self.scans: list[Any] = []

    def publish(self, scan: Any) -> None:
        self.scans.append(scan)


def test_scans_are_stamped_with_unix_time_that_survives_the_codec() -> None:
    """``timestamp_s`` is seconds since the UNIX epoch, read when the pose is read: another
    process compares it with its own ``time.time()``. The codec keeps it to the bit."""
    sink = Capture()
    node = RangefinderNode(WORLD, Pose(), sink)
    before = time.time()
    assert node.scan_once()
    after = time.time()
    (scan,) = sink.scans
    assert before <= scan.timestamp_s <= after
    assert decode_scan(encode_scan(scan)).timestamp_s == scan.timestamp_s


def test_the_stamp_clock_can_be_injected() -> None:
    sink = Capture()
    node = RangefinderNode(WORLD, Pose(), sink, clock=lambda: 1234.5)
    node.scan_once()
    node.scan_once()
    assert [s.timestamp_s for s in sink.scans] == [1234.5, 1234.5]
