#!/usr/bin/env python3
"""Cut a PX4 SITL ULog down to what coaa-sitl's ground-truth analysis reads, for tests/data.

Keeps ``vehicle_local_position_groundtruth`` (every sample, 50 Hz), ``vehicle_status``
(every sample) and ``vehicle_local_position`` (every ``--est-every``-th sample) from
``--start-s`` on, drops every other topic, the logged messages and the parameters, and
writes a ULog that pyulog reads back (``ULog.write_ulog``). A 62 s flight's 16.5 MB ULog
becomes 0.9 MB.

    python sitl/record/trim_ulog.py IN.ulg OUT.ulg [--est-every 10] [--start-s T]

Needs pyulog (a dependency of coaa-offboard).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from pyulog import ULog

TOPICS = ["vehicle_local_position_groundtruth", "vehicle_status", "vehicle_local_position"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src", type=Path)
    ap.add_argument("dst", type=Path)
    ap.add_argument("--est-every", type=int, default=10, help="keep every N-th estimate (10)")
    ap.add_argument(
        "--start-s", type=float, default=0.0, help="drop samples before this PX4 time [s] (0)"
    )
    args = ap.parse_args()
    ulog = ULog(str(args.src), TOPICS)
    for d in ulog.data_list:
        keep = d.data["timestamp"] >= args.start_s * 1e6
        if d.name == "vehicle_local_position":
            every = np.zeros_like(keep)
            every[keep.nonzero()[0][:: args.est_every]] = True
            keep = every
        d.data = {k: v[keep] for k, v in d.data.items()}
    ulog.logged_messages.clear()
    ulog.logged_messages_tagged.clear()
    ulog.changed_parameters.clear()
    ulog.initial_parameters.clear()
    ulog.write_ulog(str(args.dst))
    print(f"{args.src} ({args.src.stat().st_size} B) -> {args.dst} ({args.dst.stat().st_size} B)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
