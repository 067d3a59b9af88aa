"""``coaa-mock-px4``: run the mock PX4 autopilot on UDP loopback until interrupted.

Example::

    coaa-mock-px4 --home 47.3977,8.5456,488 --ready-after 2 --fault link-loss=3@30

then fly it with MAVSDK on ``udpin://127.0.0.1:14540``.

With ``--world MISSION_OR_SPEC`` the mock also runs the simulated rangefinder
(:mod:`coaa_offboard.sim.rangefinder_node`) on the vehicle's true pose, publishing scans of
that world on Zenoh (loopback by default), and watches the true path against the world
(:mod:`coaa_offboard.sim.clearance`: collisions, minimum clearance), reported on exit::

    coaa-mock-px4 --world missions/estate_inventory.yaml      # then, in another shell:
    coaa-fly missions/estate_inventory.yaml
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING

from coaa_offboard.mock.autopilot import MockAutopilot
from coaa_offboard.mock.config import DEFAULT_HOME, DEFAULT_STREAM_RATES_HZ, LinkConfig, MockConfig
from coaa_offboard.mock.faults import Fault, parse_fault
from coaa_offboard.mock.geo import GeoPoint
from coaa_offboard.px4_safety import RECOMMENDED_PX4_PARAMS

if TYPE_CHECKING:
    from coaa_offboard.sim.rangefinder_node import WorldSource

STATUS_PERIOD_S = 5.0


def _home(text: str) -> GeoPoint:
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"--home {text!r}: expected LAT,LON,ALT (deg, deg, m)")
    try:
        lat, lon, alt = (float(p) for p in parts)
        return GeoPoint(lat, lon, alt)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--home {text!r}: {exc}") from None


def _fault(text: str) -> Fault:
    try:
        return parse_fault(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _assignment(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"{text!r}: expected NAME=VALUE")
    try:
        return name.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: VALUE must be a number") from None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="coaa-mock-px4",
        description="A mock PX4 multirotor that MAVSDK flies like PX4 SITL (127.0.0.1 only).",
        epilog="Faults: NAME[=VALUE][@AT_S] with NAME one of link-loss, packet-loss, latency, "
        "arming-denied, offboard-rejected, position-lost, pilot-override, low-battery "
        "(see docs/mock_px4.md).",
    )
    default_home = f"{DEFAULT_HOME.lat_deg},{DEFAULT_HOME.lon_deg},{DEFAULT_HOME.alt_m}"
    parser.add_argument(
        "--home",
        type=_home,
        default=None,
        help=f"LAT,LON,ALT (the --world mission's sim home, else {default_home})",
    )
    parser.add_argument("--onboard-port", type=int, default=14540, help="send to (14540)")
    parser.add_argument("--onboard-local-port", type=int, default=14580, help="send from (14580)")
    parser.add_argument("--gcs-port", type=int, default=14550, help="ground station (14550)")
    parser.add_argument("--gcs-local-port", type=int, default=18570, help="send from (18570)")
    parser.add_argument("--no-gcs", action="store_true", help="no ground-station link")
    parser.add_argument("--sysid", type=int, default=1, help="MAVLink system id (1)")
    parser.add_argument(
        "--ready-after", type=float, default=4.0, metavar="S", help="boot to ready [s] (4)"
    )
    parser.add_argument("--physics-rate", type=float, default=100.0, metavar="HZ", help="(100)")
    parser.add_argument(
        "--rate",
        type=_assignment,
        action="append",
        default=[],
        metavar="MSG=HZ",
        help="stream rate, e.g. ATTITUDE=100; streams: " + ", ".join(DEFAULT_STREAM_RATES_HZ),
    )
    parser.add_argument(
        "--param",
        type=_assignment,
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set a PX4 parameter (after the failsafe set coaa-fly expects: offboard loss "
        "Hold, RC loss Hold, data-link loss Land)",
    )
    parser.add_argument(
        "--px4-defaults",
        action="store_true",
        help="start with PX4's stock failsafe parameters instead (coaa-fly refuses to fly "
        "them: offboard loss falls through to Return)",
    )
    parser.add_argument(
        "--fault", type=_fault, action="append", default=[], metavar="NAME[=VALUE][@T]"
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of random faults and sensor noise (0)"
    )
    world = parser.add_argument_group(
        "simulated world",
        "With --world, a simulated rangefinder casts scans of the world from the vehicle's "
        "true pose and publishes them on Zenoh; collisions and the minimum clearance of the "
        "true path are reported on exit.",
    )
    world.add_argument(
        "--world",
        default=None,
        metavar="MISSION_OR_SPEC",
        help="a mission YAML with a sim section (its world, home, vehicle and R_OBS), or a "
        "world spec TYPE[:SEED][,KEY=VALUE...] such as palm_estate:3",
    )
    world.add_argument(
        "--vehicle",
        default=None,
        metavar="ID",
        help="vehicle id in the scan key: the mission's sensor.zenoh_key, else "
        "coaa/<ID>/sensor/scan (default: the mission's sensor.vehicle_id, else uav0)",
    )
    world.add_argument(
        "--scan-rate", type=float, default=10.0, metavar="HZ", help="scan rate [Hz] (10)"
    )
    world.add_argument(
        "--zenoh-config", type=Path, default=None, metavar="FILE", help="Zenoh JSON5 config"
    )
    world.add_argument(
        "--zenoh-listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="listen on tcp/127.0.0.1:PORT (default: tcp/127.0.0.1:7447 if free, else an "
        "ephemeral port connected to it)",
    )
    world.add_argument(
        "--truth-json",
        type=Path,
        default=None,
        metavar="FILE",
        help="write collisions, min_clearance_m, samples and scans_published here on exit",
    )
    return parser


def config_from_args(args: argparse.Namespace, *, home: GeoPoint | None = None) -> MockConfig:
    """The MockConfig the parsed options describe (raises ValueError when invalid).

    ``--home`` wins over ``home`` (the world mission's), which wins over PX4 SITL's home.
    """
    if args.home is not None:
        home = args.home
    return MockConfig(
        home=home if home is not None else DEFAULT_HOME,
        sysid=args.sysid,
        onboard=LinkConfig(remote_port=args.onboard_port, local_port=args.onboard_local_port),
        gcs=None
        if args.no_gcs
        else LinkConfig(remote_port=args.gcs_port, local_port=args.gcs_local_port),
        ready_after_s=args.ready_after,
        physics_rate_hz=args.physics_rate,
        stream_rates_hz=dict(args.rate),
        params={**({} if args.px4_defaults else RECOMMENDED_PX4_PARAMS), **dict(args.param)},
        faults=tuple(args.fault),
        seed=args.seed,
    )


def _world_home(source: WorldSource) -> GeoPoint | None:
    if source.mission is None:
        return None
    h = source.mission.sim_home
    return GeoPoint(h.lat_deg, h.lon_deg, h.alt_m if h.alt_m is not None else DEFAULT_HOME.alt_m)


def _status(px4: MockAutopilot) -> str:
    p = px4.position_ned_m
    return (
        f"t={px4.time_since_boot_s:7.1f}s mode={px4.mode.name:8s} armed={px4.armed!s:5s} "
        f"ned=({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) m"
    )


def _fly_plain(px4: MockAutopilot, done: threading.Event) -> int:
    while not done.wait(STATUS_PERIOD_S):
        print(_status(px4), flush=True)
    return 0


def _fly_in_world(
    px4: MockAutopilot, source: WorldSource, args: argparse.Namespace, done: threading.Event
) -> int:
    """Rangefinder + truth watcher beside the running mock until ``done``."""
    from coaa_offboard.errors import ConfigError
    from coaa_offboard.sim.clearance import ClearanceTally, TruthWatcher
    from coaa_offboard.sim.rangefinder_node import MockPoseSource, publishing_node
    from coaa_offboard.sim.vehicle import VehicleParams
    from coaa_offboard.zenoh_io.config import ZenohSettings, open_session

    world = source.world
    vehicle = args.vehicle if args.vehicle is not None else source.vehicle_id
    try:
        params = source.sensor_params(args.scan_rate)
        settings = ZenohSettings(config_file=args.zenoh_config, listen=tuple(args.zenoh_listen))
        session = open_session(settings)
        node_cm = publishing_node(
            session, world, MockPoseSource(px4), vehicle, params, seed=args.seed,
            key=source.scan_key(args.vehicle),
        )  # fmt: skip
    except (ConfigError, ValueError) as exc:
        print(f"coaa-mock-px4: {exc}", file=sys.stderr)
        return 2
    where = (
        str(args.zenoh_config)
        if args.zenoh_config is not None
        else ", ".join(args.zenoh_listen) or f"loopback, rendezvous {settings.rendezvous}"
    )
    with session, node_cm as (node, pub):
        radius_m = (px4.config.vehicle_params or VehicleParams()).radius_m
        watcher = TruthWatcher(px4, ClearanceTally(world, node.offset_ne_m, radius_m)).start()
        print(
            f"world {world.name} ({source.label}): scans on {pub.key_expr} at "
            f"{params.rate_hz:g} Hz, range {params.range_max_m:g} m, Zenoh {where}",
            flush=True,
        )
        try:
            while not done.wait(STATUS_PERIOD_S):
                t = watcher.truth
                clear = f"{t.min_clearance_m:.2f} m" if math.isfinite(t.min_clearance_m) else "-"
                print(
                    f"{_status(px4)} scans={node.published} collisions={t.collisions} "
                    f"min_clearance={clear}",
                    flush=True,
                )
        finally:
            watcher.stop()
    truth = watcher.truth
    min_clear = round(truth.min_clearance_m, 3) if math.isfinite(truth.min_clearance_m) else None
    report = {
        "world": world.name,
        "collisions": truth.collisions,
        "min_clearance_m": min_clear,
        "samples": truth.samples,
        "scans_published": node.published,
    }
    print(
        f"coaa-mock-px4: world {world.name}: collisions {truth.collisions}, min clearance "
        f"{'-' if min_clear is None else f'{min_clear:.2f} m'} ({truth.samples} airborne "
        f"samples), {node.published} scans published",
        flush=True,
    )
    if args.truth_json is not None:
        args.truth_json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    source: WorldSource | None = None
    if args.world is not None:
        from coaa_offboard.errors import ConfigError
        from coaa_offboard.sim.rangefinder_node import load_world_source
        from coaa_offboard.zenoh_io.config import check_loopback_endpoint
        from coaa_offboard.zenoh_io.keys import check_vehicle_id

        try:
            source = load_world_source(args.world)
        except ConfigError as exc:
            parser.error(f"--world: {exc}")
        if args.vehicle is not None:
            try:
                check_vehicle_id(args.vehicle)
            except ValueError as exc:
                parser.error(f"--vehicle: {exc}")
        if not 0.0 < args.scan_rate <= 50.0:
            parser.error(f"--scan-rate {args.scan_rate:g}: expected 0 < HZ <= 50")
        for endpoint in args.zenoh_listen:
            try:
                check_loopback_endpoint(endpoint)
            except ConfigError as exc:
                parser.error(f"--zenoh-listen: {exc}")
    try:
        config = config_from_args(args, home=None if source is None else _world_home(source))
    except ValueError as exc:
        parser.error(str(exc))
    done = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        done.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        px4 = MockAutopilot(config).start()
    except OSError as exc:
        print(f"coaa-mock-px4: cannot bind: {exc}", file=sys.stderr)
        return 1
    links = [f"onboard 127.0.0.1:{px4.local_port('onboard')} -> 127.0.0.1:{args.onboard_port}"]
    if config.gcs is not None:
        links.append(f"gcs 127.0.0.1:{px4.local_port('gcs')} -> 127.0.0.1:{args.gcs_port}")
    print(f"coaa-mock-px4 sysid {config.sysid}: " + ", ".join(links), flush=True)
    try:
        if source is None:
            return _fly_plain(px4, done)
        return _fly_in_world(px4, source, args, done)
    finally:
        px4.stop()


if __name__ == "__main__":
    sys.exit(main())
