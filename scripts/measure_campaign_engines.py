"""Measure the campaign engines (docs/campaign.md, "Choosing the engine: measured").

Runs the same worlds through one engine and prints the time to the first row, the total,
the worlds' own time, the overhead (total minus own time over the workers) and every socket
the process tree listened on (sampled every 5 rows), flagging any off loopback::

    .venv/bin/python scripts/measure_campaign_engines.py pool 40
    .venv/bin/python scripts/measure_campaign_engines.py dask 40
    .venv/bin/python scripts/measure_campaign_engines.py ray 40     # needs `pip install ray`

Worlds as measured: seed 7, the ten kinds of ``KINDS_MEASURED``, no fences.
"""

from __future__ import annotations

import os
import sys
import time

import psutil

from coaa_offboard.bench.campaign import CampaignOptions
from coaa_offboard.bench.campaign_engines import run_jobs

KINDS_MEASURED = (
    "estate-143ha", "forest", "scattered", "blocks", "maze", "maze-32-4@1m",
    "random-32-10@1.5m", "warehouse@1m", "boston@0.5m", "estate-205ha",
)  # fmt: skip


def listeners() -> set[tuple[str, str, str, int]]:
    """(process, protocol, address, port) of every listening socket of this process tree."""
    me = psutil.Process()
    found: set[tuple[str, str, str, int]] = set()
    for p in [me, *me.children(recursive=True)]:
        try:
            for c in p.net_connections(kind="inet"):
                udp = c.type == 2
                if c.status == psutil.CONN_LISTEN or (udp and not c.raddr):
                    found.add((p.name()[:15], "udp" if udp else "tcp", c.laddr.ip, c.laddr.port))
        except psutil.Error:
            pass
    return found


def main() -> int:
    engine, n = sys.argv[1], int(sys.argv[2])
    workers = 2
    # As measured: before the campaign drew fences, so without them.
    jobs = [(7, k, CampaignOptions(kinds=KINDS_MEASURED, fences=False)) for k in range(n)]
    t0 = time.perf_counter()
    first = None
    seen: set[tuple[str, str, str, int]] = set()
    rows = []
    for row in run_jobs(jobs, engine, workers):
        if first is None:
            first = time.perf_counter() - t0
        if len(rows) % 5 == 0:
            seen |= listeners()
        rows.append(row)
    total = time.perf_counter() - t0
    own = sum(r["total_s"] for r in rows)
    print(
        f"{engine} n={n} first_row_s={first:.2f} total_s={total:.2f} worlds_own_s={own:.1f} "
        f"overhead_s={total - own / workers:.2f} statuses={sorted({r['status'] for r in rows})} "
        f"load={os.getloadavg()[0]:.2f}"
    )
    print("   listening:", sorted(seen))
    print("   off loopback:", [s for s in seen if s[2] not in ("127.0.0.1", "::1")])
    return 0


if __name__ == "__main__":  # the engines start processes that re-import this file
    sys.exit(main())
