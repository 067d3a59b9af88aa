"""``coaa-telemetry``: watch one vehicle or the whole fleet over Zenoh.

Examples::

    coaa-telemetry                      # all vehicles, live table, tcp/127.0.0.1:7447
    coaa-telemetry --vehicle uav1 --json | jq .
    coaa-telemetry --zenoh-config router-client.json5
"""

from __future__ import annotations

import argparse
import json
import queue
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import zenoh
from rich.console import Console
from rich.live import Live
from rich.table import Table

from coaa_offboard.errors import CoaaError, PayloadError
from coaa_offboard.zenoh_io.codec import decode_json
from coaa_offboard.zenoh_io.config import DEFAULT_ENDPOINT, ZenohSettings, open_session
from coaa_offboard.zenoh_io.keys import ALL_VEHICLES, EVENTS, ROOT, check_vehicle_id, parse_key


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="coaa-telemetry", description="Live telemetry of COAA* vehicles over Zenoh."
    )
    p.add_argument(
        "--vehicle", default="all", help="vehicle id, or 'all' (default) for the whole fleet"
    )
    p.add_argument("--json", action="store_true", help="print raw samples, one JSON per line")
    p.add_argument("--zenoh-config", type=Path, help="Zenoh JSON5 config file (router, TLS)")
    p.add_argument(
        "--connect",
        default=DEFAULT_ENDPOINT,
        help=f"loopback endpoint to connect to (default {DEFAULT_ENDPOINT})",
    )
    p.add_argument("--count", type=int, help="exit after this many samples")
    p.add_argument("--duration", type=float, help="exit after this many seconds")
    return p


@dataclass
class VehicleView:
    """What the live table shows for one vehicle."""

    msgs: dict[str, dict[str, Any]] = field(default_factory=dict)
    last_event: str = ""
    received_s: float = 0.0


def _fmt_vec(v: Any, nd: int = 1) -> str:
    if not isinstance(v, list):
        return "-"
    return " ".join("-" if x is None else f"{x:.{nd}f}" for x in v)


def _fmt(v: Any, spec: str = ".1f") -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float | int):
        return format(v, spec)
    return str(v)


def render(views: dict[str, VehicleView], now_s: float) -> Table:
    """The fleet table: one row per vehicle."""
    table = Table(title="COAA* telemetry", expand=False)
    for col in (
        "vehicle", "mode", "armed", "pos NED [m]", "vel NED [m/s]", "yaw [deg]", "batt",
        "cmd [m/s]", "planner", "target [m]", "stuck", "last event", "age [s]",
    ):  # fmt: skip
        table.add_column(col)
    for vehicle in sorted(views):
        view = views[vehicle]
        st = view.msgs.get("telemetry/state", {})
        cmd = view.msgs.get("telemetry/command", {})
        pl = view.msgs.get("telemetry/planner", {})
        table.add_row(
            vehicle,
            _fmt(st.get("mode")),
            _fmt(st.get("armed")),
            _fmt_vec(st.get("position_ned_m")),
            _fmt_vec(st.get("velocity_ned_m_s")),
            _fmt(st.get("yaw_deg"), ".0f"),
            _fmt(st.get("battery_remaining"), ".0%"),
            _fmt_vec(cmd.get("velocity_ned_m_s")),
            _fmt(pl.get("mode")),
            _fmt_vec(pl.get("target_ned_m")),
            _fmt(pl.get("stuck")),
            view.last_event or "-",
            f"{now_s - view.received_s:.1f}",
        )
    return table


Item = tuple[str, bytes, str]


def _subscribe(
    session: zenoh.Session, vehicle: str, inbox: queue.SimpleQueue[Item]
) -> list[zenoh.Subscriber[None]]:
    def on_sample(s: zenoh.Sample) -> None:
        # Never block a Zenoh thread: an unbounded SimpleQueue put does not wait.
        inbox.put((str(s.key_expr), s.payload.to_bytes(), str(s.encoding)))

    return [
        session.declare_subscriber(f"{ROOT}/{vehicle}/telemetry/*", on_sample),
        session.declare_subscriber(f"{ROOT}/{vehicle}/{EVENTS}", on_sample),
    ]


def run(
    args: argparse.Namespace,
    out: TextIO,
    stop: threading.Event | None = None,
    *,
    width: int | None = None,
) -> int:
    """Run the viewer until ``stop``, ``--count``, ``--duration`` or Ctrl-C; exit code.

    ``width`` fixes the table width (default: the terminal's).
    """
    vehicle = ALL_VEHICLES if args.vehicle == "all" else check_vehicle_id(args.vehicle)
    settings = (
        ZenohSettings(config_file=args.zenoh_config)
        if args.zenoh_config
        else ZenohSettings(connect=(args.connect,))
    )
    stop = stop or threading.Event()
    deadline = None if args.duration is None else time.monotonic() + args.duration
    inbox: queue.SimpleQueue[Item] = queue.SimpleQueue()
    views: dict[str, VehicleView] = {}
    n_samples = 0
    with open_session(settings) as session:
        _subs = _subscribe(session, vehicle, inbox)
        live = (
            None if args.json else Live(console=Console(file=out, width=width), auto_refresh=False)
        )
        try:
            if live is not None:
                live.start()
            while not stop.is_set():
                if deadline is not None and time.monotonic() > deadline:
                    break
                if args.count is not None and n_samples >= args.count:
                    break
                try:
                    key_expr, payload, encoding = inbox.get(timeout=0.1)
                except queue.Empty:
                    if live is not None:
                        live.update(render(views, time.monotonic()), refresh=True)
                    continue
                n_samples += 1
                try:
                    msg: dict[str, Any] | None = decode_json(payload)
                    error = None
                except PayloadError as exc:
                    msg, error = None, str(exc)
                if args.json:
                    line: dict[str, Any] = {"key": key_expr, "encoding": encoding}
                    line.update({"payload": msg} if error is None else {"error": error})
                    out.write(json.dumps(line, separators=(",", ":")) + "\n")
                    out.flush()
                    continue
                parsed = parse_key(key_expr)
                if parsed is None or msg is None:
                    continue
                view = views.setdefault(parsed[0], VehicleView())
                view.received_s = time.monotonic()
                if parsed[1] == EVENTS:
                    view.last_event = str(msg.get("event", "?"))
                else:
                    view.msgs[parsed[1]] = msg
                if live is not None and inbox.empty():
                    live.update(render(views, view.received_s), refresh=True)
        finally:
            if live is not None:
                live.stop()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return run(args, sys.stdout)
    except KeyboardInterrupt:
        return 130
    except (CoaaError, ValueError) as exc:
        print(f"coaa-telemetry: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
