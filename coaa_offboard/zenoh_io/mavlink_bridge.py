"""MAVLink -> Zenoh: rangefinders wired to the flight controller, as scans on the sensor key.

PX4 forwards ``OBSTACLE_DISTANCE`` (a 72-sector planar scan) and ``DISTANCE_SENSOR`` (one
beam per sensor). Both become :class:`~coaa_offboard.core.scan.Scan` in ``body_frd``:

* ``OBSTACLE_DISTANCE``: ``distances[i]`` [cm] at ``angle_offset + i * increment`` [deg];
  ``UINT16_MAX`` = unknown -> NaN (invalid beam), ``max_distance + 1`` = no obstacle -> +inf
  (max-range return). Earth-fixed frames (``MAV_FRAME_GLOBAL``/``LOCAL_NED``, index 0 =
  north) are rotated into the body frame with the vehicle yaw; other frames are skipped.
* ``DISTANCE_SENSOR``: the eight horizontal orientations (``MAV_SENSOR_ROTATION_NONE`` ..
  ``YAW_315``, 45 deg apart) are gathered into one 8-beam scan; a sector not heard from for
  ``max_age_s`` is NaN. Up/down sensors are ignored (the planner is planar).

Run: ``coaa-mavlink-bridge --mavlink udpin:127.0.0.1:14540 --vehicle uav1`` (or
``python -m coaa_offboard.zenoh_io.mavlink_bridge ...``).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from coaa_offboard.core.scan import Scan
from coaa_offboard.errors import CoaaError, ConfigError
from coaa_offboard.zenoh_io.bridge import ScanPublisher
from coaa_offboard.zenoh_io.config import (
    DEFAULT_ENDPOINT,
    ZenohSettings,
    load_config_file,
    open_session,
)
from coaa_offboard.zenoh_io.keys import check_vehicle_id, scan_key

PROG = "coaa-mavlink-bridge"
DEFAULT_MAVLINK_URL = "udpin:127.0.0.1:14540"
DEFAULT_VEHICLE = "uav1"
_NET_SCHEMES = ("udp", "udpin", "udpout", "udpbcast", "tcp", "tcpin")

UINT16_MAX = 65535
MAV_FRAME_GLOBAL = 0
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12
_EARTH_FRAMES = (MAV_FRAME_GLOBAL, MAV_FRAME_LOCAL_NED)
_N_SECTORS = 72
_N_ORIENTATIONS = 8  # MAV_SENSOR_ROTATION_NONE (0) .. MAV_SENSOR_ROTATION_YAW_315 (7)


def obstacle_distance_to_scan(msg: Any, *, yaw_rad: float = 0.0) -> Scan | None:
    """Convert an ``OBSTACLE_DISTANCE`` message; None if it cannot be a planar body scan.

    Parameters
    ----------
    msg
        pymavlink message (or any object) with ``time_usec``, ``distances``, ``increment``,
        ``increment_f``, ``angle_offset``, ``min_distance``, ``max_distance``, ``frame``.
    yaw_rad
        Vehicle yaw [rad], used only for earth-fixed frames.
    """
    frame = int(getattr(msg, "frame", MAV_FRAME_BODY_FRD))
    increment_deg = float(getattr(msg, "increment_f", 0.0) or msg.increment)
    if not (increment_deg > 0.0 and math.isfinite(increment_deg)):
        return None
    if frame not in (MAV_FRAME_BODY_FRD, *_EARTH_FRAMES):
        return None
    n = min(_N_SECTORS, int(360.0 // increment_deg + 1e-9))
    raw = np.asarray(msg.distances[:n], dtype=np.float64)
    min_cm, max_cm = float(msg.min_distance), float(msg.max_distance)
    if n < 1 or not max_cm > min_cm >= 0.0:
        return None
    ranges = raw / 100.0
    ranges[raw == UINT16_MAX] = np.nan
    ranges[raw == max_cm + 1] = np.inf
    offset_rad = math.radians(float(getattr(msg, "angle_offset", 0.0)))
    if frame in _EARTH_FRAMES:
        offset_rad -= yaw_rad
    offset_rad = math.remainder(offset_rad, 2.0 * math.pi)
    return Scan(
        timestamp_s=float(msg.time_usec) * 1e-6,
        angle_min_rad=offset_rad,
        angle_increment_rad=math.radians(increment_deg),
        range_min_m=min_cm / 100.0,
        range_max_m=max_cm / 100.0,
        ranges_m=ranges.astype(np.float32),
    )


class DistanceSensorAggregator:
    """Gather ``DISTANCE_SENSOR`` readings of the eight horizontal orientations into a scan.

    Parameters
    ----------
    max_age_s
        A sector whose last reading is older than this is reported invalid (NaN) [s].
    """

    def __init__(self, max_age_s: float = 0.5) -> None:
        self.max_age_s = max_age_s
        self._range_m = np.full(_N_ORIENTATIONS, np.nan)
        self._time_s = np.full(_N_ORIENTATIONS, -np.inf)
        self._min_m = np.full(_N_ORIENTATIONS, np.nan)
        self._max_m = np.full(_N_ORIENTATIONS, np.nan)

    def update(self, msg: Any, now_s: float) -> Scan | None:
        """Add one reading (``orientation``, ``current/min/max_distance`` [cm]); the scan."""
        k = int(msg.orientation)
        if not 0 <= k < _N_ORIENTATIONS:
            return None
        min_m, max_m = float(msg.min_distance) / 100.0, float(msg.max_distance) / 100.0
        if not max_m > min_m >= 0.0:
            return None
        d_m = float(msg.current_distance) / 100.0
        self._range_m[k] = np.inf if d_m >= max_m else d_m
        self._time_s[k], self._min_m[k], self._max_m[k] = now_s, min_m, max_m
        ranges = np.where(now_s - self._time_s <= self.max_age_s, self._range_m, np.nan)
        fresh = np.isfinite(self._time_s) & (now_s - self._time_s <= self.max_age_s)
        return Scan(
            timestamp_s=now_s,
            angle_min_rad=0.0,
            angle_increment_rad=math.pi / 4.0,
            # One interval for all sectors: the tightest that every fresh sensor supports.
            range_min_m=float(np.max(self._min_m[fresh])),
            range_max_m=float(np.min(self._max_m[fresh])),
            ranges_m=ranges.astype(np.float32),
        )


def open_mavlink(url: str) -> Any:
    """Open the pymavlink connection ``url``; a URL that cannot be opened raises ConfigError.

    Raises
    ------
    ConfigError
        Naming ``--mavlink``, the URL and why (bad port, unknown host, refused, serial
        support missing).
    """
    from pymavlink import mavutil

    scheme, sep, address = url.partition(":")
    if sep and scheme in _NET_SCHEMES:
        # Checked here: pymavlink opens the socket before it parses the port, and leaks it.
        host, _, port = address.rpartition(":")
        if not host or not port.isdigit() or int(port) > 65535:
            raise ConfigError(
                f"--mavlink {url!r}: expected {scheme}:HOST:PORT with a port 0-65535 "
                f"(e.g. {DEFAULT_MAVLINK_URL})"
            )
    try:
        return mavutil.mavlink_connection(url)
    except ImportError as exc:  # a serial device: pymavlink needs pyserial for it
        raise ConfigError(
            f"--mavlink {url!r}: not a udpin:/udpout:/tcp: URL, and serial ports need "
            f"pyserial ({exc})"
        ) from exc
    except (OSError, ValueError) as exc:
        raise ConfigError(
            f"--mavlink {url!r}: cannot open (expected e.g. {DEFAULT_MAVLINK_URL}): {exc}"
        ) from exc


def run(mavlink_url: str, settings: ZenohSettings, vehicle_id: str) -> int:
    """Forward scans until Ctrl-C (blocking; one thread).

    Raises
    ------
    ConfigError
        If the MAVLink URL cannot be opened or the Zenoh session cannot be opened.
    """
    conn = open_mavlink(mavlink_url)
    aggregator = DistanceSensorAggregator()
    yaw_rad = 0.0
    try:
        with open_session(settings) as session, ScanPublisher(session, vehicle_id) as pub:
            print(
                f"{PROG}: {mavlink_url} -> {scan_key(vehicle_id)} (Ctrl-C to stop)",
                file=sys.stderr,
            )
            while True:
                msg = conn.recv_match(
                    type=["OBSTACLE_DISTANCE", "DISTANCE_SENSOR", "ATTITUDE"],
                    blocking=True,
                    timeout=1.0,
                )
                if msg is None:
                    continue
                kind = msg.get_type()
                scan: Scan | None = None
                if kind == "ATTITUDE":
                    yaw_rad = float(msg.yaw)
                elif kind == "OBSTACLE_DISTANCE":
                    scan = obstacle_distance_to_scan(msg, yaw_rad=yaw_rad)
                else:
                    scan = aggregator.update(msg, float(msg.time_boot_ms) * 1e-3)
                if scan is not None:
                    try:
                        pub.publish(scan)
                    except ValueError as exc:  # implausible reading: skip, keep bridging
                        print(f"{PROG}: skipped {kind}: {exc}", file=sys.stderr)
    finally:
        conn.close()


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``coaa-mavlink-bridge``."""
    p = argparse.ArgumentParser(
        prog=PROG,
        description=(
            "Forward rangefinders wired to the flight controller (MAVLink OBSTACLE_DISTANCE "
            "and DISTANCE_SENSOR) to Zenoh as scans on coaa/<vehicle>/sensor/scan."
        ),
        epilog=f"example: {PROG} --mavlink {DEFAULT_MAVLINK_URL} --vehicle {DEFAULT_VEHICLE}",
    )
    p.add_argument(
        "--mavlink",
        default=DEFAULT_MAVLINK_URL,
        metavar="URL",
        help=f"pymavlink connection string (default {DEFAULT_MAVLINK_URL})",
    )
    p.add_argument(
        "--vehicle",
        default=DEFAULT_VEHICLE,
        metavar="ID",
        help=f"vehicle id in the scan key, 1-64 of [A-Za-z0-9_-] (default {DEFAULT_VEHICLE})",
    )
    zenoh_where = p.add_mutually_exclusive_group()
    zenoh_where.add_argument(
        "--zenoh-config", type=Path, metavar="FILE", help="Zenoh JSON5 config file (router, TLS)"
    )
    zenoh_where.add_argument(
        "--connect",
        metavar="ENDPOINT",
        help=f"loopback endpoint to connect to (default: rendezvous {DEFAULT_ENDPOINT})",
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``coaa-mavlink-bridge``; exit code 0, 2 (bad input) or 130 (Ctrl-C)."""
    args = build_parser().parse_args(argv)
    try:
        vehicle = check_vehicle_id(args.vehicle)
        if args.zenoh_config is not None:
            load_config_file(args.zenoh_config)  # a bad file fails before any port is opened
            settings = ZenohSettings(config_file=args.zenoh_config)
        elif args.connect:
            settings = ZenohSettings(connect=(args.connect,))
        else:
            settings = ZenohSettings()
        return run(args.mavlink, settings, vehicle)
    except KeyboardInterrupt:
        return 130
    except (CoaaError, ValueError) as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
