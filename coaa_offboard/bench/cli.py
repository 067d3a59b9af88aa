"""``coaa-bench``: benchmarks that print figures (``--json`` for machines).

Subcommands::

    coaa-bench astar MAP.map SCEN.scen [--json] [--limit K]
                                                  A* against MovingAI optimal lengths
    coaa-bench step [--json]                      control-tick and replan latency
    coaa-bench compare [--json] [--plot FILE]     COAA* against continuous A* (Phase 2)
    coaa-bench vehicle [--json]                   vehicle model against recorded PX4 runs
    coaa-bench navigate MAP.map SCEN.scen --cell-m C [--json] [--limit K] [--every N]
                        [--algorithm coaa|continuous-astar]
                                                  fly MovingAI scenarios, map unknown
    coaa-bench phase1 [--plot DIR] [--json]       factory twice (prior map), estate route
    coaa-bench report [--out FILE] [--figures DIR] [--quick]
                                                  regenerate docs/benchmarks.md from runs
    coaa-bench fleet [--vehicles 1,2,4,8,10] [--duration-s 40] [--json]  fleet on one Zenoh router
    coaa-bench faults [--px4-dir DIR] [--only NAMES] [--json]
                                                  the fault matrix (mock, or PX4 SITL)
    coaa-bench soak [--minutes 30] [--json]       RSS, files, threads, misses over missions
    coaa-bench campaign --worlds N --seed S [--json] [--engine pool|dask] [--address URL]
    coaa-bench campaign --replay CASE.json        COAA* in N seeded worlds; replay a failure
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

# subcommand -> (module, help); each module has add_arguments(parser) and run(args) -> int.
_SUBCOMMANDS = {
    "astar": ("coaa_offboard.bench.astar_bench", "A* on MovingAI scenarios (danger weight 0)"),
    "step": ("coaa_offboard.bench.step_bench", "control-tick and replan latency"),
    "compare": ("coaa_offboard.bench.compare_bench", "COAA* vs continuous A* on the 4 maps"),
    "vehicle": ("coaa_offboard.bench.vehicle_bench", "vehicle model vs recorded PX4 SITL"),
    "navigate": ("coaa_offboard.bench.navigate_bench", "fly MovingAI scenarios, map unknown"),
    "phase1": ("coaa_offboard.bench.phase1_bench", "factory twice (prior map), estate route"),
    "report": ("coaa_offboard.bench.report", "regenerate docs/benchmarks.md from runs"),
    "fleet": ("coaa_offboard.bench.fleet_bench", "N simulated vehicles on one Zenoh network"),
    "faults": ("coaa_offboard.bench.faults_bench", "the fault matrix, on the mock or PX4 SITL"),
    "soak": ("coaa_offboard.bench.soak_bench", "missions for M minutes in one app process"),
    "campaign": ("coaa_offboard.bench.campaign_cli", "COAA* in N seeded worlds; replay a failure"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="coaa-bench", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module_name, help_text) in _SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text)
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            p.set_defaults(_missing=module_name)
            continue
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "_missing", None):
        print(f"coaa-bench {args.command}: not available in this build", file=sys.stderr)
        return 2
    code: int = args._run(args)
    return code


if __name__ == "__main__":
    sys.exit(main())
