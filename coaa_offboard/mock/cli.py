"""``coaa-mock-px4``: run the mock PX4 autopilot on UDP loopback until interrupted.

Example::

    coaa-mock-px4 --home 47.3977,8.5456,488 --ready-after 2 --fault link-loss=3@30

then fly it with MAVSDK on ``udpin://127.0.0.1:14540``.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Sequence
from types import FrameType

from coaa_offboard.mock.autopilot import MockAutopilot
from coaa_offboard.mock.config import DEFAULT_HOME, DEFAULT_STREAM_RATES_HZ, LinkConfig, MockConfig
from coaa_offboard.mock.faults import Fault, parse_fault
from coaa_offboard.mock.geo import GeoPoint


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
        "--home", type=_home, default=DEFAULT_HOME, help=f"LAT,LON,ALT ({default_home})"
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
    parser.add_argument("--physics-rate", type=float, default=200.0, metavar="HZ", help="(200)")
    parser.add_argument(
        "--rate",
        type=_assignment,
        action="append",
        default=[],
        metavar="MSG=HZ",
        help="stream rate, e.g. ATTITUDE=100; streams: " + ", ".join(DEFAULT_STREAM_RATES_HZ),
    )
    parser.add_argument(
        "--param", type=_assignment, action="append", default=[], metavar="NAME=VALUE"
    )
    parser.add_argument(
        "--fault", type=_fault, action="append", default=[], metavar="NAME[=VALUE][@T]"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of random faults (0)")
    return parser


def config_from_args(args: argparse.Namespace) -> MockConfig:
    """The MockConfig the parsed options describe (raises ValueError when invalid)."""
    return MockConfig(
        home=args.home,
        sysid=args.sysid,
        onboard=LinkConfig(remote_port=args.onboard_port, local_port=args.onboard_local_port),
        gcs=None
        if args.no_gcs
        else LinkConfig(remote_port=args.gcs_port, local_port=args.gcs_local_port),
        ready_after_s=args.ready_after,
        physics_rate_hz=args.physics_rate,
        stream_rates_hz=dict(args.rate),
        params=dict(args.param),
        faults=tuple(args.fault),
        seed=args.seed,
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        config = config_from_args(args)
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
        while not done.wait(5.0):
            p = px4.position_ned_m
            print(
                f"t={px4.time_since_boot_s:7.1f}s mode={px4.mode.name:8s} armed={px4.armed!s:5s} "
                f"ned=({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) m",
                flush=True,
            )
    finally:
        px4.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
