"""The simulated rangefinder as a live sensor node: true pose in, scans out on Zenoh.

A thread reads the vehicle's pose at the sensor rate (10 Hz default) - from the mock
autopilot's Python API (:class:`MockPoseSource`), or from any MAVLink autopilot's telemetry
(:class:`MavlinkPoseSource`: LOCAL_POSITION_NED + ATTITUDE, so it can run beside PX4 SITL) -
ray-casts the ground-truth world with :func:`coaa_offboard.sim.rangefinder.simulate_scan`
and publishes the scan with :class:`coaa_offboard.zenoh_io.bridge.ScanPublisher`.

Frames: the vehicle's local NED origin is the take-off point, which the mission files put at
the world's ``start``; the world frame is therefore ``vehicle NED + world.start``.

Standalone: ``coaa-sim-rangefinder MISSION [--mavlink URL] [--zenoh-config FILE]``.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from coaa_offboard.errors import ConfigError
from coaa_offboard.sim.rangefinder import RangefinderParams, simulate_scan
from coaa_offboard.sim.world import World

_log = logging.getLogger(__name__)


class PoseSource(Protocol):
    def pose(self) -> tuple[float, float, float] | None:
        """(north_m, east_m, yaw_rad) in the vehicle's local NED, or None if unknown."""


class MockPoseSource:
    """True pose from an in-process :class:`coaa_offboard.mock.MockAutopilot`."""

    def __init__(self, mock: Any) -> None:
        self._mock = mock

    def pose(self) -> tuple[float, float, float] | None:
        state = self._mock.vehicle_state
        p = state.position_ned_m
        return float(p[0]), float(p[1]), float(state.yaw_rad)


class MavlinkPoseSource:
    """Pose from an autopilot's LOCAL_POSITION_NED and ATTITUDE over MAVLink (pymavlink).

    Parameters
    ----------
    url
        pymavlink connection string, e.g. ``udpin:127.0.0.1:14550`` (PX4's GCS link).
    """

    def __init__(self, url: str) -> None:
        from pymavlink import mavutil

        self._conn: Any = mavutil.mavlink_connection(url, source_system=246)
        self._lock = threading.Lock()
        self._ne: tuple[float, float] | None = None
        self._yaw = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mavlink-pose", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self._conn.recv_match(
                type=["LOCAL_POSITION_NED", "ATTITUDE"], blocking=True, timeout=0.2
            )
            if msg is None:
                continue
            with self._lock:
                if msg.get_type() == "LOCAL_POSITION_NED":
                    self._ne = (float(msg.x), float(msg.y))
                else:
                    self._yaw = float(msg.yaw)

    def pose(self) -> tuple[float, float, float] | None:
        with self._lock:
            if self._ne is None:
                return None
            return self._ne[0], self._ne[1], self._yaw

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self._conn.close()


class ScanSink(Protocol):
    def publish(self, scan: Any) -> None: ...


class RangefinderNode:
    """Publish simulated scans at ``params.rate_hz`` from a thread.

    Parameters
    ----------
    world
        Ground truth.
    pose
        Where the vehicle is.
    sink
        Where scans go (a ScanPublisher).
    params
        Sensor model.
    seed
        Noise seed.
    offset_ne_m
        World position of the vehicle's NED origin [m]; default ``world.start``.
    """

    def __init__(
        self,
        world: World,
        pose: PoseSource,
        sink: ScanSink,
        params: RangefinderParams | None = None,
        *,
        seed: int = 0,
        offset_ne_m: tuple[float, float] | None = None,
    ) -> None:
        self.world = world
        self._pose = pose
        self._sink = sink
        self.params = params if params is not None else RangefinderParams()
        self._rng = np.random.default_rng(seed)
        self.offset_ne_m = offset_ne_m if offset_ne_m is not None else world.start
        self._stop = threading.Event()
        self._paused = threading.Event()
        self._thread: threading.Thread | None = None
        self.published = 0
        self._t0 = time.monotonic()

    def start(self) -> RangefinderNode:
        self._thread = threading.Thread(target=self._run, name="sim-rangefinder", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def pause(self, paused: bool = True) -> None:
        """Stop publishing (a silent sensor) until ``pause(False)``."""
        if paused:
            self._paused.set()
        else:
            self._paused.clear()

    def scan_once(self) -> bool:
        """Cast and publish one scan; False when the pose is unknown."""
        pose = self._pose.pose()
        if pose is None:
            return False
        n, e, yaw = pose
        scan = simulate_scan(
            self.world,
            n + self.offset_ne_m[0],
            e + self.offset_ne_m[1],
            yaw,
            self.params,
            time.monotonic() - self._t0,
            self._rng,
        )
        self._sink.publish(scan)
        self.published += 1
        return True

    def _run(self) -> None:
        period = 1.0 / self.params.rate_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            if not self._paused.is_set():
                try:
                    self.scan_once()
                except Exception:
                    _log.exception("simulated scan failed")
            next_t += period
            delay = next_t - time.monotonic()
            if delay < -period:
                next_t = time.monotonic()
            self._stop.wait(max(delay, 0.0))


def _world_of(mission_path: str) -> tuple[World, Any]:
    from coaa_offboard.mission import load_mission
    from coaa_offboard.sim.worlds import build_world

    mission = load_mission(mission_path)
    if mission.sim is None:
        raise ConfigError(f"{mission_path}: sim: expected a sim section with the world")
    return build_world(mission.sim.world.spec()), mission


def main(argv: Sequence[str] | None = None) -> int:
    """``coaa-sim-rangefinder``: publish simulated scans for a mission's world."""
    ap = argparse.ArgumentParser(
        prog="coaa-sim-rangefinder",
        description="Simulated 2D rangefinder: reads the vehicle pose over MAVLink, ray-casts "
        "the mission's ground-truth world, publishes scans on Zenoh.",
    )
    ap.add_argument("mission", help="mission YAML with a sim.world section")
    ap.add_argument(
        "--mavlink",
        default="udpin:127.0.0.1:14550",
        help="pymavlink URL of the autopilot's telemetry (default: %(default)s)",
    )
    ap.add_argument("--zenoh-config", default=None, help="Zenoh JSON5 config file")
    ap.add_argument("--rate-hz", type=float, default=10.0, help="scan rate [Hz]")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    from coaa_offboard.zenoh_io.bridge import ScanPublisher
    from coaa_offboard.zenoh_io.config import ZenohSettings, open_session

    try:
        world, mission = _world_of(args.mission)
        params = RangefinderParams(rate_hz=args.rate_hz, range_max_m=mission.planner.r_obs_m)
        settings = ZenohSettings(config_file=args.zenoh_config)
        session = open_session(settings)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    source = MavlinkPoseSource(args.mavlink)
    with session, ScanPublisher(session, mission.sensor.vehicle_id) as pub:
        node = RangefinderNode(world, source, pub, params, seed=args.seed).start()
        print(f"publishing scans of {world.name} on {pub.key_expr} at {args.rate_hz:g} Hz")
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
        finally:
            node.stop()
            source.close()
    return 0 if math.isfinite(node.published) else 1
