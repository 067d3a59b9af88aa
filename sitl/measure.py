#!/usr/bin/env python3
"""Fly missions on PX4 SITL with coaa-sitl, fresh each time, and tabulate the ground truth.

    python sitl/measure.py --px4-dir DIR [--instance N] [--gcs-port P] [--zenoh-port P]
        [--runs 5] [--out runs/sitl-measure] [MISSION ...]

Missions default to missions/estate_inventory.yaml and missions/factory_floor.yaml. Each run
is ``coaa-sitl MISSION --fresh --log-dir OUT/<name>-<k>`` (``--mock-runs N``: also
``coaa-fly MISSION --sim`` N times, the mock on a free port, for the mock against PX4); the
table (markdown, the figures of docs/sitl.md) and ``OUT/measure.json`` come from the runs'
summary.json. Also records the coaa-offboard commit (``git describe --always --dirty``) and
PX4's.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
DEFAULT_MISSIONS = ["missions/estate_inventory.yaml", "missions/factory_floor.yaml"]


def _git(cwd: Path, *args: str) -> str:
    res = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, check=False)
    return res.stdout.strip() or "?"


def app_phases(log_dir: Path) -> dict[str, float | None]:
    """From coaa-fly's flight.jsonl, as the app saw them (the same on the mock and on PX4):
    ``app_takeoff_s`` arming to OFFBOARD started, ``app_landing_s`` waiting for the
    landing to done (disarmed)."""
    t: dict[str, float] = {}
    try:
        lines = (log_dir / "flight.jsonl").read_text().splitlines()
    except OSError:
        lines = []
    for line in lines:
        d = json.loads(line)
        if d.get("type") == "event" and d.get("name") not in t:
            t[d["name"]] = d["t_s"]
        if d.get("type") == "state" and d.get("state") not in t:
            t[d["state"]] = d["t_s"]

    def span(a: str, b: str) -> float | None:
        return round(t[b] - t[a], 2) if a in t and b in t else None

    return {
        "app_takeoff_s": span("arm", "offboard_start"),
        "app_landing_s": span("wait_landed", "done"),
    }


def _row(
    name: str, k: int, code: int, s: dict[str, Any], wall_s: float, log_dir: Path, where: str
) -> dict[str, Any]:
    iv = (s.get("truth", {}).get("intervals") or [{}])[0]
    est = s.get("truth", {}).get("estimator", {})
    return {
        "on": where,
        "mission": name,
        "run": k,
        "exit_code": code,
        "exit_reason": s.get("exit_reason"),
        "waypoints": f"{s.get('waypoints_reached')}/{s.get('waypoints_total')}",
        "collisions": s.get("collisions"),
        "min_clearance_m": s.get("min_clearance_m"),
        "truth_samples": s.get("truth_samples"),
        "flight_time_s": s.get("flight_time_s"),
        "armed_s": iv.get("armed_s"),
        "takeoff_s": iv.get("takeoff_s"),
        "climb_90_s": iv.get("climb_90_s"),
        "takeoff_altitude_m": iv.get("takeoff_altitude_m"),
        "offboard_altitude_m": iv.get("offboard_altitude_m"),
        "landing_s": iv.get("landing_s"),
        "landing_drift_m": iv.get("landing_drift_m"),
        "estimate_error_p50_m": est.get("error_p50_m"),
        "estimate_error_max_m": est.get("error_max_m"),
        "origin_offset_ne_m": est.get("origin_offset_ne_m"),
        **app_phases(log_dir),
        "wall_s": round(wall_s, 1),
    }


COLUMNS = [
    "on", "mission", "run", "exit_reason", "waypoints", "collisions", "min_clearance_m",
    "flight_time_s", "takeoff_s", "climb_90_s", "landing_s", "landing_drift_m",
    "offboard_altitude_m", "estimate_error_p50_m", "app_takeoff_s", "app_landing_s",
]  # fmt: skip


def table(rows: list[dict[str, Any]]) -> str:
    out = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for r in rows:
        out.append("| " + " | ".join(str(r.get(c)) for c in COLUMNS) + " |")
    return "\n".join(out)


def ranges(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per mission: runs complete, contacts, and min/median/max of the figures."""
    out: dict[str, dict[str, Any]] = {}
    for name in dict.fromkeys(f"{r['on']}:{r['mission']}" for r in rows):
        rs = [r for r in rows if f"{r['on']}:{r['mission']}" == name]
        done = [r for r in rs if r["exit_reason"] == "mission_complete"]
        summary: dict[str, Any] = {
            "runs": len(rs),
            "complete": len(done),
            "zero_contacts": sum(1 for r in rs if r["collisions"] == 0),
        }
        for key in ("min_clearance_m", "flight_time_s", "takeoff_s", "climb_90_s",
                    "landing_s", "landing_drift_m", "estimate_error_p50_m", "app_takeoff_s",
                    "app_landing_s"):  # fmt: skip
            vals = [r[key] for r in rs if isinstance(r.get(key), int | float)]
            if vals:
                summary[key] = [min(vals), round(statistics.median(vals), 3), max(vals)]
        out[name] = summary
    return out


def fly_mock(mission: str, log_dir: Path) -> int:
    """``coaa-fly MISSION --sim``, with the mock on a free UDP port: 14540 may be where
    another engineer's PX4 SITL instance 0 sends, and --sim would take it when it is free."""
    import asyncio

    from coaa_offboard.app.cli import FlyOptions, run_flight
    from coaa_offboard.app.sim_stack import SimStack
    from coaa_offboard.loopback import free_udp_port
    from coaa_offboard.mission import load_mission

    m = load_mission(mission)
    with SimStack(m, mavlink_port=free_udp_port(), ready_after_s=2.0) as stack:
        opts = FlyOptions(log_dir=log_dir, progress=False)
        out = asyncio.run(run_flight(m, opts, sim_stack=stack))
    return out.exit_code


def _fly_one(cmd: list[str], name: str, k: int, log_dir: Path, kind: str) -> dict[str, Any]:
    """Run one flight's command, read its summary.json, print and return its row."""
    t0 = time.monotonic()
    code = subprocess.run(cmd, check=False).returncode
    try:
        s = json.loads((log_dir / "summary.json").read_text())
    except (OSError, ValueError):
        s = {}
    row = _row(name, k, code, s, time.monotonic() - t0, log_dir, kind)
    print(table([row]).splitlines()[-1], flush=True)
    return row


def main() -> int:
    if len(sys.argv) == 4 and sys.argv[1] == "--mock-one":
        return fly_mock(sys.argv[2], Path(sys.argv[3]))
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("missions", nargs="*", default=DEFAULT_MISSIONS)
    ap.add_argument("--px4-dir", required=True)
    ap.add_argument("--instance", default="0")
    ap.add_argument("--gcs-port", default=None)
    ap.add_argument("--zenoh-port", default=None)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--out", type=Path, default=Path("runs/sitl-measure"))
    ap.add_argument(
        "--mock-runs",
        type=int,
        default=0,
        help="also fly each mission N times on the mock (coaa-fly --sim)",
    )
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    meta = {
        "coaa_offboard": _git(REPO, "describe", "--always", "--dirty"),
        "px4": _git(Path(args.px4_dir), "rev-parse", "--short=10", "HEAD"),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "instance": args.instance,
    }
    rows: list[dict[str, Any]] = []
    for mission in args.missions:
        name = Path(mission).stem
        for k in range(1, args.runs + 1):
            log_dir = args.out / f"{name}-{k}"
            cmd = [sys.executable, "-m", "coaa_offboard.sitl.cli", mission, "--px4-dir",
                   args.px4_dir, "--instance", args.instance, "--fresh", "--log-dir",
                   str(log_dir)]  # fmt: skip
            if args.gcs_port:
                cmd += ["--gcs-port", args.gcs_port]
            if args.zenoh_port:
                cmd += ["--zenoh-port", args.zenoh_port]
            rows.append(_fly_one(cmd, name, k, log_dir, "px4"))
        for k in range(1, args.mock_runs + 1):
            log_dir = args.out / f"{name}-mock-{k}"
            cmd = [sys.executable, __file__, "--mock-one", mission, str(log_dir)]
            rows.append(_fly_one(cmd, name, k, log_dir, "mock"))
    result = {"meta": meta, "ranges": ranges(rows), "runs": rows}
    (args.out / "measure.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(meta))
    print(table(rows))
    print(json.dumps(result["ranges"], indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
