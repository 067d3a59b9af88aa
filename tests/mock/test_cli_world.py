"""``coaa-mock-px4 --world``: the standalone mock with the simulated rangefinder on Zenoh.

The mock runs as a real process (``python -m coaa_offboard.mock.cli``); a pymavlink peer
listens on the onboard and ground-station ports, a Zenoh peer subscribes to the scan key,
both on loopback.
"""

from __future__ import annotations

import json
import math
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from pymavlink import mavutil

from coaa_offboard.core.scan import Scan
from coaa_offboard.errors import ConfigError
from coaa_offboard.mock.cli import build_parser, config_from_args
from coaa_offboard.mock.config import DEFAULT_HOME
from coaa_offboard.sim.rangefinder_node import load_world_source, parse_world_spec
from coaa_offboard.zenoh_io.bridge import undeclare
from coaa_offboard.zenoh_io.codec import decode_scan
from coaa_offboard.zenoh_io.config import loopback_config
from coaa_offboard.zenoh_io.keys import scan_key

pytestmark = pytest.mark.timeout(90)

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
PX4_OFFBOARD = 6  # main mode (px4_custom_mode.h)


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# --------------------------------------------------------------------------- parsing


def test_world_spec_text() -> None:
    assert parse_world_spec("palm_estate:3") == {"type": "palm_estate", "seed": 3}
    assert parse_world_spec("factory_floor") == {"type": "factory_floor"}
    assert parse_world_spec("random:1,kind=maze,size_m=40.5") == {
        "type": "random",
        "seed": 1,
        "kind": "maze",
        "size_m": 40.5,
    }
    assert parse_world_spec("{type: random, kind: forest, seed: 2}") == {
        "type": "random",
        "kind": "forest",
        "seed": 2,
    }
    for bad in ("palm_estate:x", ":3", "random:1,kind", "{type: [unclosed"):
        with pytest.raises(ConfigError, match="world"):
            parse_world_spec(bad)


def test_world_source_from_mission_and_spec() -> None:
    estate = load_world_source(str(MISSIONS / "estate_inventory.yaml"))
    assert estate.world.name == "palm_estate-3" and estate.mission is not None
    assert estate.vehicle_id == "uav0"
    factory = load_world_source(str(MISSIONS / "factory_floor.yaml"))
    assert factory.sensor_params(15.0).range_max_m == 8.0  # the mission's r_obs_m
    assert factory.sensor_params(15.0).rate_hz == 15.0
    bare = load_world_source("random:2,kind=forest")
    assert bare.mission is None and bare.vehicle_id == "uav0"
    assert bare.sensor_params().range_max_m == 10.0  # the planner default R_OBS
    with pytest.raises(ConfigError, match=r"world\.type"):
        load_world_source("moon:1")


def test_scan_key_is_the_missions(tmp_path: Path) -> None:
    text = (MISSIONS / "factory_floor.yaml").read_text()
    custom = tmp_path / "custom_key.yaml"
    custom.write_text(text + "sensor: {zenoh_key: 'site7/{vehicle}/lidar', vehicle_id: d2}\n")
    source = load_world_source(str(custom))
    assert (source.vehicle_id, source.scan_key()) == ("d2", "site7/d2/lidar")
    assert source.scan_key("d9") == "site7/d9/lidar"  # --vehicle
    bare = load_world_source("palm_estate:3")
    assert (bare.scan_key(), bare.scan_key("v7")) == (
        "coaa/uav0/sensor/scan",
        "coaa/v7/sensor/scan",
    )


def test_home_comes_from_the_world_mission_unless_given() -> None:
    source = load_world_source(str(MISSIONS / "geodetic_estate.yaml"))
    assert source.mission is not None
    home = source.mission.sim_home
    args = build_parser().parse_args(["--world", str(MISSIONS / "geodetic_estate.yaml")])
    from coaa_offboard.mock.cli import _world_home

    config = config_from_args(args, home=_world_home(source))
    assert (config.home.lat_deg, config.home.lon_deg) == (home.lat_deg, home.lon_deg)
    args = build_parser().parse_args(["--home", "52.5,13.4,34", "--world", "palm_estate:3"])
    assert config_from_args(args, home=_world_home(source)).home.lat_deg == 52.5
    assert config_from_args(build_parser().parse_args([])).home == DEFAULT_HOME


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--world", "random:1"], "world.kind is required"),
        (["--world", "missions/none.yaml"], "none.yaml"),
        (["--world", "palm_estate", "--vehicle", "a b"], "--vehicle"),
        (["--world", "palm_estate", "--scan-rate", "0"], "--scan-rate"),
        (["--world", "palm_estate", "--zenoh-listen", "tcp/10.0.0.1:7447"], "not loopback"),
    ],
)
def test_bad_world_options_exit_2_before_binding(argv: list[str], message: str) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "coaa_offboard.mock.cli", *argv],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert message in proc.stderr
    assert "sysid" not in proc.stdout  # never started


# --------------------------------------------------------------------------- process


class _Mock:
    """The CLI as a process, and a MAVLink peer on each of its links."""

    def __init__(self, proc: subprocess.Popen[str], onboard: Any, gcs: Any, zenoh_ep: str):
        self.proc = proc
        self.onboard = onboard
        self.gcs = gcs
        self.zenoh_endpoint = zenoh_ep

    def stop(self) -> tuple[int, str]:
        self.proc.send_signal(signal.SIGINT)
        out, _ = self.proc.communicate(timeout=20)
        return self.proc.returncode, out


@contextmanager
def running_mock(tmp_path: Path, *extra: str) -> Iterator[_Mock]:
    onboard_port, gcs_port = _free_port(socket.SOCK_DGRAM), _free_port(socket.SOCK_DGRAM)
    zenoh_ep = f"tcp/127.0.0.1:{_free_port(socket.SOCK_STREAM)}"
    onboard = mavutil.mavlink_connection(f"udpin:127.0.0.1:{onboard_port}", source_system=245)
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255)
    argv = [
        sys.executable, "-m", "coaa_offboard.mock.cli",
        "--onboard-port", str(onboard_port), "--onboard-local-port", "0",
        "--gcs-port", str(gcs_port), "--gcs-local-port", "0",
        "--ready-after", "1", "--zenoh-listen", zenoh_ep,
        "--truth-json", str(tmp_path / "truth.json"), *extra,
    ]  # fmt: skip
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        yield _Mock(proc, onboard, gcs, zenoh_ep)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)
        onboard.close()
        gcs.close()


@contextmanager
def scan_subscriber(endpoint: str, vehicle: str) -> Iterator[list[tuple[float, Scan]]]:
    got: list[tuple[float, Scan]] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        scan = decode_scan(bytes(sample.payload.to_bytes()))
        with lock:
            got.append((time.monotonic(), scan))

    with zenoh.open(loopback_config(connect=(endpoint,))) as session:
        sub = session.declare_subscriber(scan_key(vehicle), on_sample)
        try:
            yield got
        finally:
            undeclare(sub)


def _wait(predicate: Any, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"{what} not within {timeout_s} s")


def test_scans_on_zenoh_and_heartbeats_on_both_links(tmp_path: Path) -> None:
    with running_mock(tmp_path, "--world", "palm_estate:3", "--vehicle", "v7") as mock:
        hb = mock.onboard.recv_match(type="HEARTBEAT", blocking=True, timeout=30)
        assert hb is not None and hb.autopilot == 12 and hb.type == 2
        gcs_hb = mock.gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
        assert gcs_hb is not None and gcs_hb.get_srcSystem() == 1  # what QGC would see
        with scan_subscriber(mock.zenoh_endpoint, "v7") as scans:
            _wait(lambda: len(scans) >= 12, 20.0, "12 scans")
        code, out = mock.stop()
    assert code == 0, out
    times = np.array([t for t, _ in scans])
    rate_hz = (len(times) - 1) / (times[-1] - times[0])
    assert 7.0 < rate_hz < 13.0, rate_hz  # 10 Hz sensor
    scan = scans[-1][1]
    assert scan.n_beams == 360 and scan.range_max_m == 10.0
    ranges = np.asarray(scan.ranges_m)
    # On the ground at the estate's start, between palms: some within range, not all.
    assert 0 < int(np.isfinite(ranges).sum()) < 360
    assert "scans on coaa/v7/sensor/scan at 10 Hz" in out
    truth = json.loads((tmp_path / "truth.json").read_text())
    assert truth["world"] == "palm_estate-3" and truth["scans_published"] >= 12
    assert truth == {**truth, "collisions": 0, "min_clearance_m": None, "samples": 0}
    assert "collisions 0, min clearance -" in out


def _command(conn: Any, cmd: int, *params: float) -> None:
    values = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(1, 1, cmd, 0, *values)


def test_flying_into_a_wall_is_reported_as_a_collision(tmp_path: Path) -> None:
    """Fly the standalone mock (raw MAVLink, offboard velocity) south into the factory
    floor's outer wall, 2.7 m from the start; the exit report counts the collision."""
    mission = str(MISSIONS / "factory_floor.yaml")
    with running_mock(tmp_path, "--world", mission) as mock:
        conn = mock.onboard
        ready = conn.recv_match(
            type="HEARTBEAT",
            blocking=True,
            timeout=30,
            condition="HEARTBEAT.system_status==3",
        )
        assert ready is not None
        _command(conn, 400, 1.0)  # arm
        _command(conn, 22, *([math.nan] * 7))  # take off to MIS_TAKEOFF_ALT
        with scan_subscriber(mock.zenoh_endpoint, "uav0") as scans:
            pos = conn.recv_match(
                type="LOCAL_POSITION_NED",
                blocking=True,
                timeout=30,
                condition="LOCAL_POSITION_NED.z<-2.0",
            )
            assert pos is not None, "no take-off"
            stop = threading.Event()

            def stream() -> None:
                nan = math.nan
                while not stop.wait(0.05):
                    conn.mav.set_position_target_local_ned_send(
                        0, 1, 1, 1, 0b100111000111, nan, nan, nan, -1.0, 0.0, 0.0,
                        nan, nan, nan, 0.0, nan,
                    )  # fmt: skip

            streamer = threading.Thread(target=stream, daemon=True)
            streamer.start()
            try:
                time.sleep(0.3)
                _command(conn, 176, 1.0, float(PX4_OFFBOARD))
                south = conn.recv_match(
                    type="LOCAL_POSITION_NED", blocking=True, timeout=20,
                    condition="LOCAL_POSITION_NED.x<-3.0",
                )  # fmt: skip
                assert south is not None, "did not fly south"
            finally:
                stop.set()
                streamer.join(2.0)
            airborne_scans = len(scans)
        code, out = mock.stop()
    assert code == 0, out
    truth = json.loads((tmp_path / "truth.json").read_text())
    assert truth["world"] == "factory_floor-0"
    assert truth["collisions"] == 1  # one contact with the wall, entered once
    assert truth["min_clearance_m"] < 0.4 and truth["samples"] > 50
    assert airborne_scans > 20
    assert "collisions 1, min clearance" in out
