"""The simulated rangefinder as a live sensor node: true pose in, scans out on Zenoh.

A thread reads the vehicle's pose at the sensor rate (10 Hz default) - from the mock
autopilot's Python API (:class:`MockPoseSource`), or from any MAVLink autopilot's telemetry
(:class:`MavlinkPoseSource`: LOCAL_POSITION_NED + ATTITUDE, so it can run beside PX4 SITL) -
ray-casts the ground-truth world with :func:`coaa_offboard.sim.rangefinder.simulate_scan`
and publishes the scan with :class:`coaa_offboard.zenoh_io.bridge.ScanPublisher`.

Each scan's ``timestamp_s`` is the time the pose was read, in seconds since the UNIX epoch
(``time.time``, CLOCK_REALTIME), as a real rangefinder driver stamps its scans (a ROS
``LaserScan`` header, a lidar SDK's system time): any process, on this machine or another
one synchronised to it, can compare it with its own clock (docs/zenoh.md, *Timestamps*).

Frames: the vehicle's local NED origin is the take-off point, which the mission files put at
the world's ``start``; the world frame is therefore ``vehicle NED + world.start``.

Faults (``coaa-bench faults``): :meth:`RangefinderNode.pause` silences the sensor,
:meth:`RangefinderNode.set_fault` makes it publish undecodable payloads (``garbage``) or the
same scan again and again with fresh timestamps (``frozen``), and a :class:`MovingDisc` given
to :meth:`RangefinderNode.add_mover` is a moving obstacle the scans see on top of the world.

Standalone: ``coaa-sim-rangefinder MISSION [--mavlink URL] [--zenoh-config FILE]``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import enum
import logging
import math
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import yaml

from coaa_offboard.errors import ConfigError
from coaa_offboard.mission.schema import Mission, PlannerParams, SensorParams
from coaa_offboard.sim.rangefinder import RangefinderParams, simulate_scan
from coaa_offboard.sim.world import World

_log = logging.getLogger(__name__)
_DEFAULT_SENSOR = SensorParams()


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


class SensorFault(enum.Enum):
    """What a faulty rangefinder publishes instead of a fresh scan."""

    NONE = "none"
    GARBAGE = "garbage"
    """Payloads no decoder takes (a driver writing the wrong buffer)."""
    FROZEN = "frozen"
    """The last good scan again and again, with fresh timestamps (a stuck driver)."""


GARBAGE_PAYLOAD = b"\xde\xad\xbe\xef not a scan " * 4
"""What a ``garbage`` sensor publishes: bytes with the scan encoding but no valid header."""


@dataclass(frozen=True)
class MovingDisc:
    """A disc obstacle moving at constant velocity in the world frame, then stopping.

    Parameters
    ----------
    start_ne_m
        World position (north, east) of its centre at ``t0_s`` [m].
    velocity_ne_m_s
        Its velocity (north, east) [m/s].
    radius_m
        Its radius [m].
    t0_s
        When it is at ``start_ne_m`` (``time.monotonic``) [s].
    duration_s
        It stops after moving this long [s].
    """

    start_ne_m: tuple[float, float]
    velocity_ne_m_s: tuple[float, float]
    radius_m: float
    t0_s: float
    duration_s: float = math.inf

    def centre_at(self, t_s: float) -> tuple[float, float]:
        """World position of the centre at ``t_s`` [m]; at its start before ``t0_s``."""
        dt = min(max(t_s - self.t0_s, 0.0), self.duration_s)
        return (
            self.start_ne_m[0] + dt * self.velocity_ne_m_s[0],
            self.start_ne_m[1] + dt * self.velocity_ne_m_s[1],
        )

    def clearance_m(self, north_m: float, east_m: float, t_s: float) -> float:
        """Distance [m] from a world point to the disc's edge at ``t_s`` (0 inside)."""
        cn, ce = self.centre_at(t_s)
        return max(math.hypot(north_m - cn, east_m - ce) - self.radius_m, 0.0)

    def stamped_on(self, world: World, t_s: float) -> World:
        """``world`` with the disc's cells at ``t_s`` blocked (what the sensor sees)."""
        spec = world.spec
        cn, ce = self.centre_at(t_s)
        res = spec.resolution_m
        r_cells = math.ceil(self.radius_m / res) + 1
        ic, jc = spec.world_to_cell(cn, ce)
        i = np.arange(int(ic) - r_cells, int(ic) + r_cells + 1)
        j = np.arange(int(jc) - r_cells, int(jc) + r_cells + 1)
        i = i[(i >= 0) & (i < spec.n_rows)]
        j = j[(j >= 0) & (j < spec.n_cols)]
        blocked = np.array(world.blocked)
        if i.size and j.size:
            ii, jj = np.meshgrid(i, j, indexing="ij")
            n, e = spec.cell_to_world(ii, jj)
            blocked[ii, jj] |= np.hypot(n - cn, e - ce) <= self.radius_m
        return dataclasses.replace(world, blocked=blocked)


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
    clock
        The scans' ``timestamp_s`` [s]; default UNIX time (``time.time``).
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
        clock: Callable[[], float] = time.time,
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
        self._clock = clock
        self._fault = SensorFault.NONE
        self._last_scan: Any = None
        self._movers: tuple[MovingDisc, ...] = ()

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

    def set_fault(self, fault: SensorFault | str) -> None:
        """Publish garbage or frozen scans from now on (``none`` to heal)."""
        self._fault = SensorFault(fault)

    @property
    def fault(self) -> SensorFault:
        return self._fault

    def add_mover(self, disc: MovingDisc) -> None:
        """A moving obstacle the scans see from now on."""
        self._movers = (*self._movers, disc)

    @property
    def movers(self) -> tuple[MovingDisc, ...]:
        return self._movers

    def scan_once(self) -> bool:
        """Cast and publish one scan (or what the fault publishes); False when the pose is
        unknown."""
        t_s = self._clock()
        fault = self._fault
        if fault is SensorFault.GARBAGE:
            publish_bytes = getattr(self._sink, "publish_bytes", None)
            if publish_bytes is None:
                raise TypeError("a garbage sensor needs a sink with publish_bytes (ScanPublisher)")
            publish_bytes(GARBAGE_PAYLOAD)
            self.published += 1
            return True
        if fault is SensorFault.FROZEN and self._last_scan is not None:
            self._sink.publish(dataclasses.replace(self._last_scan, timestamp_s=t_s))
            self.published += 1
            return True
        pose = self._pose.pose()
        if pose is None:
            return False
        n, e, yaw = pose
        world = self.world
        now_s = time.monotonic()
        for disc in self._movers:
            world = disc.stamped_on(world, now_s)
        scan = simulate_scan(
            world,
            n + self.offset_ne_m[0],
            e + self.offset_ne_m[1],
            yaw,
            self.params,
            t_s,
            self._rng,
        )
        self._last_scan = scan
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


WORLD_SPEC_HELP = (
    "a mission YAML with a sim.world section, a world spec TYPE[:SEED][,KEY=VALUE...] "
    "(palm_estate:3, factory_floor, random:1,kind=maze, movingai,map=maze-32-32-2.map,"
    "cell_m=1) or a YAML mapping ('{type: random, kind: forest, seed: 2}')"
)


@dataclass(frozen=True)
class WorldSource:
    """The ground-truth world a simulated sensor runs on, and the mission it came from.

    Attributes
    ----------
    world
        Ground truth.
    mission
        The mission file's contents, or None for a bare world spec.
    label
        What the user wrote (file path or spec).
    """

    world: World
    mission: Mission | None
    label: str

    @property
    def vehicle_id(self) -> str:
        """The mission's ``sensor.vehicle_id``, else the schema's default (``uav0``)."""
        sensor = self.mission.sensor if self.mission is not None else _DEFAULT_SENSOR
        return sensor.vehicle_id

    def scan_key(self, vehicle_id: str | None = None) -> str:
        """The mission's ``sensor.zenoh_key`` (``{vehicle}`` filled in with ``vehicle_id`` or
        the mission's id), else ``coaa/<vehicle_id or uav0>/sensor/scan``."""
        sensor = self.mission.sensor if self.mission is not None else _DEFAULT_SENSOR
        return sensor.zenoh_key.replace("{vehicle}", vehicle_id or sensor.vehicle_id)

    def sensor_params(self, rate_hz: float = 10.0) -> RangefinderParams:
        """The rangefinder model: range R_OBS of the mission (default planner otherwise)."""
        planner = self.mission.planner if self.mission is not None else PlannerParams()
        return RangefinderParams(rate_hz=rate_hz, range_max_m=planner.r_obs_m)


def _spec_value(text: str) -> Any:
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def parse_world_spec(text: str) -> dict[str, Any]:
    """``TYPE[:SEED][,KEY=VALUE...]`` or a YAML mapping -> a ``build_world`` spec.

    Raises
    ------
    ConfigError
        Malformed text; the message quotes it.
    """
    stripped = text.strip()
    if stripped.startswith("{"):
        try:
            spec = yaml.safe_load(stripped)
        except yaml.YAMLError as exc:
            raise ConfigError(f"world {text!r}: invalid YAML mapping: {exc}") from None
        if not isinstance(spec, dict):
            raise ConfigError(f"world {text!r}: expected a mapping with a 'type'")
        return spec
    head, *pairs = stripped.split(",")
    kind, colon, seed = head.partition(":")
    if not kind:
        raise ConfigError(f"world {text!r}: expected TYPE[:SEED][,KEY=VALUE...]")
    spec = {"type": kind.strip()}
    if colon:
        try:
            spec["seed"] = int(seed)
        except ValueError:
            raise ConfigError(f"world {text!r}: SEED must be an integer, got {seed!r}") from None
    for pair in pairs:
        key, eq, value = pair.partition("=")
        if not eq or not key.strip():
            raise ConfigError(f"world {text!r}: expected KEY=VALUE, got {pair!r}")
        spec[key.strip()] = _spec_value(value.strip())
    return spec


def load_world_source(text: str) -> WorldSource:
    """A mission file (its ``sim.world``) if ``text`` names one, else a world spec.

    Raises
    ------
    ConfigError
        Bad mission file (MissionError), no ``sim`` section, or a bad world spec.
    """
    from coaa_offboard.mission import load_mission
    from coaa_offboard.sim.worlds import build_world

    path = Path(text)
    if path.suffix.lower() in (".yaml", ".yml", ".plan") or path.is_file():
        mission = load_mission(path)
        if mission.sim is None:
            raise ConfigError(f"{text}: sim: expected a sim section with the world")
        return WorldSource(build_world(mission.sim.world.spec()), mission, text)
    return WorldSource(build_world(parse_world_spec(text)), None, text)


@contextlib.contextmanager
def publishing_node(
    session: Any,
    world: World,
    pose: PoseSource,
    vehicle_id: str,
    params: RangefinderParams | None = None,
    *,
    seed: int = 0,
    key: str | None = None,
) -> Iterator[tuple[RangefinderNode, Any]]:
    """A started :class:`RangefinderNode` publishing on ``key`` (default
    ``coaa/<vehicle_id>/sensor/scan``) of ``session``; yields (node, publisher) and stops
    both on exit."""
    from coaa_offboard.zenoh_io.bridge import ScanPublisher

    with ScanPublisher(session, vehicle_id, key=key) as pub:
        node = RangefinderNode(world, pose, pub, params, seed=seed).start()
        try:
            yield node, pub
        finally:
            node.stop()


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
    from coaa_offboard.zenoh_io.config import ZenohSettings, open_session

    try:
        source = load_world_source(args.mission)
        params = source.sensor_params(args.rate_hz)
        settings = ZenohSettings(config_file=args.zenoh_config)
        session = open_session(settings)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    pose = MavlinkPoseSource(args.mavlink)
    world = source.world
    with (
        session,
        publishing_node(
            session, world, pose, source.vehicle_id, params, seed=args.seed, key=source.scan_key()
        ) as (
            node,
            pub,
        ),
    ):
        print(f"publishing scans of {world.name} on {pub.key_expr} at {args.rate_hz:g} Hz")
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
        finally:
            pose.close()
    return 0 if math.isfinite(node.published) else 1
