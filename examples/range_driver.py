"""Template: feed a real 2D range sensor to ``coaa-fly`` over Zenoh.

Copy this file, replace :class:`StandInDevice` with your sensor (a serial/USB lidar SDK, a
ROS-less driver, anything Python can read), set :class:`SensorGeometry` for your sensor and
its mounting, and run it on the vehicle's companion computer next to ``coaa-fly``::

    python examples/range_driver.py --vehicle uav1                 # forever, 10 Hz
    python examples/range_driver.py --vehicle uav1 --count 50      # 50 scans, then exit
    python examples/range_driver.py --vehicle uav1 --zenoh-config my-zenoh.json5

Each revolution becomes one :class:`coaa_offboard.core.scan.Scan` in the body FRD frame,
published with the app's own :class:`~coaa_offboard.zenoh_io.bridge.ScanPublisher` on
``coaa/<vehicle>/sensor/scan``, the key ``coaa-fly`` subscribes to (docs/zenoh.md). The
contract, in short:

* beam ``k`` points at ``angle_min_rad + k * angle_increment_rad`` from the vehicle's nose,
  positive towards the right (clockwise seen from above), in radians;
* ``NaN`` = invalid beam (ignored by the planner), ``+inf`` = nothing within
  ``range_max_m`` (free space up to it);
* ``timestamp_s`` = UNIX time (``time.time()``) at which the revolution was taken.

Exit codes: 0 after ``--count`` scans; 130 / 143 after SIGINT / SIGTERM (128 + the signal,
as ``coaa-fly``); 2 for a bad option or a scan the codec refuses (the sensor geometry is
wrong); 1 for anything else (the sensor failed, no subscriber for ``--count``).
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType

import numpy as np
from numpy.typing import NDArray

from coaa_offboard.core.scan import Scan
from coaa_offboard.errors import ConfigError
from coaa_offboard.zenoh_io.bridge import ScanPublisher
from coaa_offboard.zenoh_io.config import ZenohSettings, load_config_file, open_session
from coaa_offboard.zenoh_io.keys import check_vehicle_id

PROG = "range_driver.py"
EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
SUBSCRIBER_WAIT_S = 10.0
"""With ``--count``, how long to wait for a subscriber before the first scan [s]."""

# Per-beam status codes of the stand-in device. Real SDKs have their own (a quality byte, a
# distance of 0 for "no measurement", an error flag): map them in to_scan() below.
BEAM_OK, BEAM_NO_RETURN, BEAM_INVALID = 0, 1, 2


# --- 1. The sensor: REPLACE THIS PART with your device's SDK ------------------------------


@dataclass(frozen=True)
class Revolution:
    """One revolution as the device reports it, in the device's own terms.

    Parameters
    ----------
    distance_m
        Distance per beam, beam 0 first [m].
    status
        Per beam: BEAM_OK, BEAM_NO_RETURN (nothing within range) or BEAM_INVALID.
    """

    distance_m: NDArray[np.float64]
    status: NDArray[np.uint8]


class StandInDevice:
    """A stand-in for a real lidar: the same deterministic revolution every time.

    360 beams, 1 deg apart, clockwise from the nose: a room whose walls are 4-6 m away,
    nothing within range in the 20 beams straight behind, and every 30th beam invalid (as
    dust or a propeller arm would make it).
    """

    N_BEAMS = 360

    def read_ranges(self) -> Revolution:
        """Block until one revolution is complete and return it (here: at once).

        Replace with your SDK's call, e.g. ``lidar.iter_scans()`` / ``grab_scan()``. If the
        SDK reports points at irregular angles, bin them into fixed beams here.
        """
        k = np.arange(self.N_BEAMS)
        distance_m = 5.0 + np.cos(np.radians(k))  # 6 m ahead, 4 m behind
        status = np.full(self.N_BEAMS, BEAM_OK, dtype=np.uint8)
        status[170:190] = BEAM_NO_RETURN
        status[k % 30 == 0] = BEAM_INVALID
        return Revolution(distance_m, status)

    def close(self) -> None:
        """Release the device (close the serial port, stop the motor)."""


# --- 2. The sensor's geometry: SET THESE for your sensor and how it is mounted -----------


@dataclass(frozen=True)
class SensorGeometry:
    """Where the beams point and how far they reach, in the vehicle's body frame.

    Parameters
    ----------
    angle_min_rad
        Body bearing of beam 0, from the nose, positive to the right [rad]. A sensor whose
        zero points elsewhere adds its yaw on the frame here (beam 0 towards the tail: pi).
    angle_increment_rad
        Step between beams, positive clockwise seen from above [rad]. A sensor that counts
        counter-clockwise (ROS ``LaserScan`` convention, or one mounted upside down) gets a
        negative step, or reverse its ranges in to_scan().
    range_min_m, range_max_m
        The sensor's valid interval [m]: closer returns are ignored (the propellers), and
        anything at or beyond range_max_m counts as free space.
    mount_forward_m, mount_right_m
        Where the sensor's centre sits relative to the vehicle's centre (the point whose
        position PX4 estimates; PX4's EKF2_IMU_POS_X/Y place its IMU relative to the same
        point): forward and right positive [m]. A lidar 12 cm ahead of the centre and 3 cm
        to its left is (0.12, -0.03). The planner places every beam from this point: an
        offset left at 0 shifts every obstacle by the offset. At most 10 m (the codec's
        limit), in metres, not millimetres.
    """

    angle_min_rad: float = 0.0
    angle_increment_rad: float = math.radians(1.0)
    range_min_m: float = 0.15
    range_max_m: float = 12.0
    mount_forward_m: float = 0.0
    mount_right_m: float = 0.0


def to_scan(rev: Revolution, geometry: SensorGeometry, timestamp_s: float) -> Scan:
    """The app's scan for one revolution.

    If your sensor cannot tell "nothing within range" from "bad reading", make both NaN: an
    invalid beam only loses information, a false +inf clears map cells that may hold an
    obstacle.
    """
    ranges_m = rev.distance_m.astype(np.float32)  # a copy
    ranges_m[rev.status == BEAM_NO_RETURN] = np.inf
    ranges_m[rev.status == BEAM_INVALID] = np.nan
    return Scan(
        timestamp_s=timestamp_s,
        angle_min_rad=geometry.angle_min_rad,
        angle_increment_rad=geometry.angle_increment_rad,
        range_min_m=geometry.range_min_m,
        range_max_m=geometry.range_max_m,
        ranges_m=ranges_m,
        mount_forward_m=geometry.mount_forward_m,
        mount_right_m=geometry.mount_right_m,
        frame_id="body_frd",
    )


# --- 3. Publishing: nothing to change below -------------------------------------------------


class ScanRefused(ConfigError):
    """The codec refused a scan: the sensor geometry (or a reading) is implausible."""


class StopSignal:
    """SIGINT and SIGTERM set an event that the publishing loop waits on (a clean stop)."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signum: int | None = None

    def install(self) -> None:
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, self._handle)

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        self.signum = signum
        self.event.set()


def run(
    device: StandInDevice,
    geometry: SensorGeometry,
    settings: ZenohSettings,
    vehicle_id: str,
    *,
    rate_hz: float,
    count: int | None,
    stop: StopSignal,
) -> int:
    """Publish one scan per revolution at ``rate_hz`` until ``count`` scans or a signal.

    Raises
    ------
    ConfigError
        If the Zenoh session cannot be opened.
    ScanRefused
        If the codec refuses a scan (the geometry is implausible).
    """
    period_s = 1.0 / rate_hz
    sent = 0
    with open_session(settings) as session, ScanPublisher(session, vehicle_id) as pub:
        key = pub.key_expr
        print(f"{PROG}: publishing on {pub.key_expr} at {rate_hz:g} Hz", file=sys.stderr)
        if count is not None:  # a counted run is meant to be received: wait for a reader
            deadline_s = time.monotonic() + SUBSCRIBER_WAIT_S
            while not pub.has_subscribers and not stop.event.is_set():
                stop.event.wait(0.05)
                if time.monotonic() > deadline_s:
                    print(
                        f"{PROG}: no subscriber on {pub.key_expr} within "
                        f"{SUBSCRIBER_WAIT_S:g} s (is coaa-fly on the same Zenoh network?)",
                        file=sys.stderr,
                    )
                    return EXIT_FAILED
        next_s = time.monotonic()
        while (count is None or sent < count) and not stop.event.is_set():
            rev = device.read_ranges()
            # Stamp when the revolution was taken, in UNIX time. If the SDK stamps its scans
            # with the device's own clock, convert that to time.time() instead.
            scan = to_scan(rev, geometry, time.time())
            if bool(np.all(np.isnan(scan.ranges_m))):
                # The app drops a scan with no usable beam; a blinded sensor then reads as
                # no scans at all, and coaa-fly holds after sensor.staleness_hold_s.
                print(f"{PROG}: revolution with no valid beam, not sent", file=sys.stderr)
            else:
                try:
                    pub.publish(scan)
                except ValueError as exc:  # the codec's checks (docs/zenoh.md)
                    raise ScanRefused(
                        f"scan {sent + 1} refused: {exc} (check SensorGeometry and the "
                        "mount options)"
                    ) from exc
                sent += 1
            # A fixed rate; an SDK that blocks until each revolution is complete sets the rate
            # itself, and this wait then returns at once.
            now_s = time.monotonic()
            next_s = max(next_s + period_s, now_s)  # late: go on at once, no catch-up burst
            if stop.event.wait(next_s - now_s):
                break
    print(f"{PROG}: {sent} scan(s) published on {key}", file=sys.stderr)
    return EXIT_OK if stop.signum is None else 128 + stop.signum


def finite_float(text: str) -> float:
    """argparse type: a finite number."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    value = finite_float(text)
    if value <= 0.0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG,
        description="Publish a 2D range sensor's revolutions as coaa scans over Zenoh.",
    )
    p.add_argument("--vehicle", default="uav1", metavar="ID", help="vehicle id (default uav1)")
    p.add_argument(
        "--rate-hz", type=positive_float, default=10.0, help="scans per second (default 10)"
    )
    p.add_argument(
        "--count", type=positive_int, metavar="N", help="stop after N scans (default: forever)"
    )
    p.add_argument(
        "--zenoh-config",
        type=Path,
        metavar="FILE",
        help="Zenoh JSON5 config (default: the project's loopback settings, multicast off)",
    )
    p.add_argument(
        "--mount-forward-m",
        type=finite_float,
        default=SensorGeometry.mount_forward_m,
        help="sensor position ahead of the vehicle's centre [m] (default 0)",
    )
    p.add_argument(
        "--mount-right-m",
        type=finite_float,
        default=SensorGeometry.mount_right_m,
        help="sensor position right of the vehicle's centre [m] (default 0)",
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)  # exits 2 on a malformed option
    try:
        vehicle_id = check_vehicle_id(args.vehicle)
    except ValueError as exc:
        print(f"{PROG}: --vehicle: {exc}", file=sys.stderr)
        return EXIT_USAGE
    try:
        if args.zenoh_config is not None:
            load_config_file(args.zenoh_config)  # a bad file fails before the sensor opens
            settings = ZenohSettings(config_file=args.zenoh_config)
        else:
            settings = ZenohSettings()
    except ConfigError as exc:
        print(f"{PROG}: --zenoh-config: {exc}", file=sys.stderr)
        return EXIT_USAGE
    geometry = SensorGeometry(
        mount_forward_m=args.mount_forward_m, mount_right_m=args.mount_right_m
    )
    stop = StopSignal()
    stop.install()
    device = StandInDevice()
    try:
        return run(
            device,
            geometry,
            settings,
            vehicle_id,
            rate_hz=args.rate_hz,
            count=args.count,
            stop=stop,
        )
    except ConfigError as exc:  # the Zenoh session, or a scan the codec refused
        print(f"{PROG}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:  # the sensor's port went away
        print(f"{PROG}: sensor failed: {exc}", file=sys.stderr)
        return EXIT_FAILED
    finally:
        device.close()


if __name__ == "__main__":
    raise SystemExit(main())
