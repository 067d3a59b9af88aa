"""examples/range_driver.py as a user runs it: a subprocess publishing on a Zenoh session of
the test's own (tcp/127.0.0.1, multicast scouting off), received with the app's ScanBridge
(what coaa-fly subscribes with)."""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import zenoh

from coaa_offboard.zenoh_io.bridge import ScanBridge, ScanBridgeStats, ScanSample
from coaa_offboard.zenoh_io.config import loopback_config

DRIVER = Path(__file__).resolve().parents[2] / "examples" / "range_driver.py"
VEHICLE = "uav7"
KEY = f"coaa/{VEHICLE}/sensor/scan"
N_BEAMS = 360
K = np.arange(N_BEAMS)
# The stand-in device's revolution, as its docstring describes it: every 30th beam invalid,
# nothing within range in beams 170-189, walls at 5 + cos(bearing) m elsewhere.
NAN_BEAMS = K % 30 == 0
INF_BEAMS = (K >= 170) & (K < 190) & ~NAN_BEAMS


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def zenoh_net(tmp_path: Path) -> Iterator[tuple[zenoh.Session, Path]]:
    """The test's session listening on a free loopback port, and a config file for the
    driver that connects to it (peer, multicast scouting off)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = tmp_path / "driver-zenoh.json5"
    config.write_text(
        json.dumps(
            {
                "mode": "peer",
                "listen": {"endpoints": []},
                "connect": {"endpoints": [endpoint]},
                "scouting": {"multicast": {"enabled": False}},
            }
        )
    )
    with zenoh.open(loopback_config(listen=(endpoint,))) as session:
        yield session, config


@dataclass
class DriverRun:
    samples: list[ScanSample]
    stats: ScanBridgeStats
    returncode: int
    stderr: str
    t_start_s: float
    t_end_s: float


async def run_driver(
    session: zenoh.Session,
    args: Sequence[str],
    *,
    signal_after: int | None = None,
    signum: int = signal.SIGINT,
    timeout_s: float = 60.0,
) -> DriverRun:
    """Run the driver while a ScanBridge collects; optionally signal it after that many
    scans arrived."""
    samples: list[ScanSample] = []
    t_start_s = time.time()
    with ScanBridge(session, VEHICLE) as scans:
        proc = await asyncio.create_subprocess_exec(
            sys.executable, str(DRIVER), *args, stderr=asyncio.subprocess.PIPE
        )
        async with asyncio.timeout(timeout_s), asyncio.TaskGroup() as tg:
            ended = tg.create_task(proc.communicate())
            while not ended.done():
                sample = await scans.wait_next(timeout_s=0.2)
                if sample is not None:
                    samples.append(sample)
                    if signal_after is not None and len(samples) == signal_after:
                        proc.send_signal(signum)
            while (sample := await scans.wait_next(timeout_s=0.5)) is not None:
                samples.append(sample)  # in flight when the driver exited
        _, stderr = ended.result()
        stats = scans.stats()
    assert proc.returncode is not None
    return DriverRun(samples, stats, proc.returncode, stderr.decode(), t_start_s, time.time())


def test_counted_run_delivers_every_scan_as_the_app_reads_it(
    zenoh_net: tuple[zenoh.Session, Path],
) -> None:
    session, config = zenoh_net
    args = ["--vehicle", VEHICLE, "--count", "12", "--rate-hz", "20"]
    mount = ["--mount-forward-m", "0.12", "--mount-right-m", "-0.03"]
    run = asyncio.run(run_driver(session, [*args, "--zenoh-config", str(config), *mount]))
    assert run.returncode == 0, run.stderr
    assert f"12 scan(s) published on {KEY}" in run.stderr
    # Every scan reached the bridge and decoded; none superseded unread, none dropped.
    assert run.stats.good == 12
    assert run.stats.dropped_bad == 0
    assert len(run.samples) + run.stats.superseded == 12
    assert [s.seq for s in run.samples] == sorted({s.seq for s in run.samples})
    # Only the NaN beams count as invalidated: +inf survives the codec as a max-range return.
    assert run.stats.beams_invalidated == 12 * int(NAN_BEAMS.sum())

    expected_m = (5.0 + np.cos(np.radians(K))).astype(np.float32)
    for sample in run.samples:
        scan = sample.scan
        assert sample.key_expr == KEY
        assert scan.frame_id == "body_frd"
        assert scan.n_beams == N_BEAMS
        assert scan.angle_min_rad == 0.0
        assert scan.angle_increment_rad == pytest.approx(math.pi / 180.0, abs=1e-15)
        np.testing.assert_allclose(scan.body_angles_rad(), np.radians(K), atol=1e-12)
        assert (scan.range_min_m, scan.range_max_m) == (0.15, 12.0)
        assert (scan.mount_forward_m, scan.mount_right_m) == (0.12, -0.03)
        ranges = scan.ranges_m
        np.testing.assert_array_equal(np.isnan(ranges), NAN_BEAMS)
        np.testing.assert_array_equal(np.isposinf(ranges), INF_BEAMS)
        ok = ~NAN_BEAMS & ~INF_BEAMS
        np.testing.assert_array_equal(ranges[ok], expected_m[ok])

    stamps = [s.scan.timestamp_s for s in run.samples]
    assert all(b > a for a, b in itertools.pairwise(stamps))
    # UNIX time, taken while the driver ran (docs/zenoh.md, Timestamps).
    assert run.t_start_s <= stamps[0] and stamps[-1] <= run.t_end_s


@pytest.mark.parametrize(("signum", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_stops_a_run_forever_cleanly(
    zenoh_net: tuple[zenoh.Session, Path], signum: int, code: int
) -> None:
    session, config = zenoh_net
    args = ["--vehicle", VEHICLE, "--rate-hz", "20", "--zenoh-config", str(config)]
    run = asyncio.run(run_driver(session, args, signal_after=3, signum=signum))
    assert run.returncode == code, run.stderr
    assert "Traceback" not in run.stderr
    summary = re.search(rf"(\d+) scan\(s\) published on {KEY}", run.stderr)
    assert summary is not None, run.stderr
    # Scans published before the link was up are lost (nothing waits for a reader when
    # running forever); none arrived that the driver did not report.
    assert 3 <= run.stats.good <= int(summary.group(1))
    assert run.stats.dropped_bad == 0


def test_scan_the_codec_refuses_exits_2_naming_the_field(
    zenoh_net: tuple[zenoh.Session, Path],
) -> None:
    session, config = zenoh_net
    # 120 (millimetres, meant as metres) is beyond the codec's 10 m mount limit.
    args = ["--vehicle", VEHICLE, "--count", "3", "--zenoh-config", str(config)]
    run = asyncio.run(run_driver(session, [*args, "--mount-forward-m", "120"]))
    assert run.returncode == 2, run.stderr
    assert "scan 1 refused" in run.stderr
    assert "mount_forward_m=120.0" in run.stderr
    assert "Traceback" not in run.stderr
    assert run.stats.received == 0


@pytest.mark.parametrize(
    ("args", "names"),
    [
        (["--rate-hz", "0"], "--rate-hz: expected a number > 0"),
        (["--rate-hz", "fast"], "--rate-hz: expected a finite number"),
        (["--count", "0"], "--count: expected an integer >= 1"),
        (["--mount-right-m", "inf"], "--mount-right-m: expected a finite number"),
        (["--vehicle", "uav/1"], "--vehicle: vehicle id 'uav/1' is invalid"),
        (["--zenoh-config", "/nonexistent/z.json5"], "Zenoh config file not found"),
        (["--frobnicate"], "unrecognized arguments: --frobnicate"),
    ],
)
def test_bad_option_exits_2_naming_it(args: list[str], names: str) -> None:
    proc = subprocess.run(
        [sys.executable, str(DRIVER), *args], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2
    assert names in proc.stderr
    assert "Traceback" not in proc.stderr


def test_invalid_zenoh_config_exits_2_naming_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    proc = subprocess.run(
        [sys.executable, str(DRIVER), "--zenoh-config", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert f"{bad}: invalid Zenoh config" in proc.stderr
