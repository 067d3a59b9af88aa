"""``coaa-bench campaign``: COAA* in N seeded random worlds, and the replay of a failure.

::

    coaa-bench campaign --worlds N --seed S [--json] [--engine pool|dask] [--workers W]
                        [--address tcp://HOST:8786] [--kinds K1,K2] [--cases DIR]
                        [--out FILE] [--max-time-s T] [--no-fences] [--progress]
    coaa-bench campaign --replay CASE.json [--json] [--plot PNG]

World ``k`` is a function of ``(S, k)`` alone (:mod:`coaa_offboard.bench.campaign`); every
failed world is written to ``--cases DIR`` (default ``campaign-cases``) as a case file that
``--replay`` flies again. See docs/campaign.md.

Exit codes: 0 every flown world succeeded without collision or fence breach and none
raised (``--replay``: the flight succeeded), 1 otherwise, 2 a bad option or case file.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from coaa_offboard.bench.campaign import (
    KIND_NAMES,
    CampaignOptions,
    is_failure,
    replay,
    summarize,
    write_case,
)
from coaa_offboard.bench.campaign_engines import ENGINES, default_workers, run_jobs
from coaa_offboard.errors import ConfigError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the ``campaign`` subcommand's arguments."""
    parser.add_argument("--worlds", type=int, default=None, metavar="N", help="worlds to fly")
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="campaign seed")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--engine", choices=ENGINES, default="pool",
        help="pool: local processes (default); dask: Dask distributed (the [cluster] extra)",
    )  # fmt: skip
    parser.add_argument(
        "--workers", type=int, default=None, metavar="W",
        help="local worker processes (default one per core; ignored with --address)",
    )  # fmt: skip
    parser.add_argument(
        "--address", default=None, metavar="URL",
        help="a running cluster's scheduler (Dask: tcp://HOST:8786)",
    )  # fmt: skip
    parser.add_argument(
        "--kinds", default=None, metavar="K1,K2",
        help=f"world kinds to cycle through (default all: {','.join(KIND_NAMES)})",
    )  # fmt: skip
    parser.add_argument(
        "--cases", type=Path, default=Path("campaign-cases"), metavar="DIR",
        help="where failure cases are written (default campaign-cases)",
    )  # fmt: skip
    parser.add_argument("--out", type=Path, default=None, metavar="FILE",
                        help="also write the JSON result to FILE")  # fmt: skip
    parser.add_argument(
        "--max-time-s", type=float, default=None, metavar="T",
        help="simulated time allowed per flight [s] (default 10 x oracle + 60)",
    )  # fmt: skip
    parser.add_argument("--no-fences", action="store_true", help="fly without random fences")
    parser.add_argument("--progress", action="store_true", help="one line per world on stderr")
    parser.add_argument("--replay", type=Path, default=None, metavar="CASE.json",
                        help="fly a failure case again")  # fmt: skip
    parser.add_argument("--plot", type=Path, default=None, metavar="PNG",
                        help="with --replay: draw the world, fence and track")  # fmt: skip


def _fail(message: str) -> int:
    print(f"coaa-bench campaign: {message}", file=sys.stderr)
    return 2


def _options(args: argparse.Namespace) -> CampaignOptions:
    kinds = KIND_NAMES
    if args.kinds is not None:
        kinds = tuple(k.strip() for k in args.kinds.split(",") if k.strip())
        unknown = [k for k in kinds if k not in KIND_NAMES]
        if unknown or not kinds:
            raise ConfigError(f"--kinds: unknown kind(s) {unknown}; known: {','.join(KIND_NAMES)}")
    if args.max_time_s is not None and not args.max_time_s > 0:
        raise ConfigError(f"--max-time-s must be > 0, got {args.max_time_s}")
    return CampaignOptions(kinds=kinds, max_time_s=args.max_time_s, fences=not args.no_fences)


def run_campaign(
    n_worlds: int,
    seed: int,
    options: CampaignOptions,
    engine: str = "pool",
    workers: int | None = None,
    address: str | None = None,
    cases_dir: Path | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Fly worlds ``0 .. n_worlds-1`` of campaign ``seed``; ``{"summary", "worlds",
    "cases"}`` with the rows sorted by index and one case file per failure."""
    w = workers if workers is not None else default_workers()
    jobs = [(seed, k, options) for k in range(n_worlds)]
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    cases: list[str] = []
    for row in run_jobs(jobs, engine, w, address):
        rows.append(row)
        if is_failure(row) and cases_dir is not None:
            cases.append(str(write_case(row, cases_dir)))
        if progress:
            print(
                f"[{len(rows)}/{n_worlds}] world {row['index']} {row['kind']}: {row['status']}"
                f" ({row.get('reason')}, {row['total_s']:.1f} s)",
                file=sys.stderr,
                flush=True,
            )
    wall_s = time.perf_counter() - t0
    rows.sort(key=lambda r: int(r["index"]))
    summary = {
        "seed": seed,
        "engine": engine,
        "workers": None if address else w,
        "address": address,
        "kinds": list(options.kinds),
        **summarize(rows, wall_s),
        "cases": sorted(cases),
    }
    return {"summary": summary, "worlds": rows}


def _print_summary(s: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    clear = s["min_clearance_m"] or {}
    ratio = s["ratio"] or {}
    table = Table(
        title=(
            f"campaign seed {s['seed']}: {s['successes']}/{s['flown']} reachable worlds ok, "
            f"{s['collisions']} collisions, {s['fence_breaches']} fence breaches ({s['fenced']} "
            f"fenced); {s['worlds']} worlds in "
            f"{s['wall_s']:.0f} s ({s['worlds_per_min']} /min, {s['engine']}); min clearance "
            f"min {clear.get('min')} p5 {clear.get('p5')} m; flight/oracle p50 "
            f"{ratio.get('p50')} p90 {ratio.get('p90')}"
        )
    )
    for col in ("kind", "worlds", "flown", "ok", "coll", "breach", "unreach", "err", "median ratio",
                "min clear m", "median s"):  # fmt: skip
        table.add_column(col, justify="right")
    for name, k in s["per_kind"].items():
        table.add_row(
            name, str(k["worlds"]), str(k["flown"]), str(k["successes"]), str(k["collisions"]),
            str(k["fence_breaches"]),
            str(k["unreachable_worlds"]), str(k["errors"]), str(k["median_ratio"]),
            str(k["min_clearance_m"]), str(k["median_wall_s"]),
        )  # fmt: skip
    Console(file=sys.stdout, width=160).print(table)
    for case in s["cases"]:
        print(f"failure case: {case}")


def run(args: argparse.Namespace) -> int:
    """Run a campaign or a replay and print; returns 0, 1 or 2 (see the module doc)."""
    if args.replay is not None:
        try:
            result = replay(args.replay, args.plot)
        except ConfigError as exc:
            return _fail(str(exc))
        r = result["result"]
        if args.json:
            print(json.dumps(result))
        else:
            print(
                f"{args.replay}: {r['status']} ({r['reason']}), {r['collisions']} collisions, "
                f"flight {r['flight_time_s']} s, min clearance {r['min_clearance_m']} m; "
                f"{'reproduces' if result['reproduced'] else 'differs from'} the recorded run"
            )
        return 0 if r["success"] else 1
    if args.worlds is None:
        return _fail("--worlds N is required (or --replay CASE.json)")
    if args.worlds < 1:
        return _fail(f"--worlds must be >= 1, got {args.worlds}")
    if args.workers is not None and args.workers < 1:
        return _fail(f"--workers must be >= 1, got {args.workers}")
    try:
        options = _options(args)
        result = run_campaign(
            args.worlds, args.seed, options, args.engine, args.workers, args.address,
            args.cases, args.progress,
        )  # fmt: skip
    except ConfigError as exc:
        return _fail(str(exc))
    text = json.dumps(result)
    if args.out is not None:
        args.out.write_text(text + "\n")
    if args.json:
        print(text)
    else:
        _print_summary(result["summary"])
    s = result["summary"]
    good = s["successes"] == s["flown"] and s["collisions"] == 0 and s["errors"] == 0
    return 0 if good and s["fence_breaches"] == 0 else 1
