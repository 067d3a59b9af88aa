"""``coaa-bench fleet``: N simulated vehicles on one Zenoh network (printed figures).

``coaa-bench fleet [--vehicles 1,2,4,8,10] [--duration-s 40] [--json]``

For each N the bench opens one Zenoh **router** (a ``mode: "router"`` session in this
process, ``tcp/127.0.0.1:PORT``, multicast scouting off) and starts N vehicles. A vehicle is
two processes:

- a *sim worker* (``python -m coaa_offboard.bench.fleet_bench _sim ...``, this module): a
  :class:`~coaa_offboard.mock.MockAutopilot` sending MAVLink to ``127.0.0.1:PORT`` and a
  :class:`~coaa_offboard.sim.rangefinder_node.RangefinderNode` publishing scans of the
  mission's world on ``coaa/<vehicle>/sensor/scan``, as a Zenoh client of the router;
- ``coaa-fly MISSION --connect udpin://127.0.0.1:PORT --zenoh-config FILE`` (the real app,
  ``python -m coaa_offboard.app.cli``), also a client of the router, with a generated mission
  whose ``sensor.vehicle_id`` is ``uav<k>``.

``coaa-fly --sim`` is not used: it starts its own peer session and takes the vehicle id from
the mission, so it cannot join a shared router.

Measurement window: it opens when every vehicle's flight log shows the ``follow`` state
(all vehicles are flying their mission) and lasts ``--duration-s``. Then the bench stops the
apps with SIGINT (they hold and write ``summary.json``), then the workers, then the router.

- **CPU per vehicle**: utime+stime from ``/proc/<pid>/stat`` of the app and of its sim
  worker, sampled at both ends of the window, as % of one core.
- **Setpoint interval**: from the ``command`` lines of each ``flight.jsonl`` inside the window
  (and ``summary.json``'s whole-flight p99). A *deadline miss* is an interval above 2x the
  nominal 50 ms.
- **Host stalls**: one canary process per CPU (``python -m coaa_offboard.bench.fleet_bench
  _canary --cpu K``, :func:`_canary_main`; no coaa code, pinned to CPU ``K`` with
  ``sched_setaffinity``, ``SCHED_FIFO`` when allowed) runs from before the vehicles start
  to the end of the window, sleeping 1 ms in a loop and recording every gap over 20 ms.
  A stall of one vCPU shows up on that CPU's canary only. The clock is
  ``CLOCK_MONOTONIC``, which is what ``time.monotonic()`` reads on Linux: the ``t_s`` of
  the app's ``command`` lines (taken right after each send, rounded to 0.1 ms) and the
  window's ends are on it already, so nothing is converted. Each miss is classified by
  :func:`classify_misses_by_cpu`: ``host`` if it is within the deadline once the time
  stalled on *any* CPU (the union of all canaries' gaps) inside it is taken out, else
  ``app``. The same rule with only the time when *every* CPU was stalled (what one
  unpinned canary sees) is reported next to it as ``cause_all_cpus``.
- **Scan-to-setpoint latency**: the worker records ``time.monotonic()`` when it publishes each
  scan (the scan's payload ``timestamp_s`` is UNIX time, ``time.time()``, read just before).
  The app's log times are ``time.monotonic()`` too (one system-wide clock). The app's loop is
  pipelined: the tick that collects planner output ``i`` (a ``planner`` log line at ``T_i``)
  starts step ``i+1`` with the newest scan, and that step's command is sent at the first
  ``command`` line at or after ``T_{i+1}``. A scan published at ``p`` (arriving at ``p + d``,
  ``d`` the measured router-path transit p50) is taken by the first step starting at
  ``T_i >= p + d``, unless a newer scan arrived first (then it is counted as superseded).
  Latency = that command's time - ``p``: publish -> Zenoh -> planner step -> MAVLink send.
- **Scan messages alone**: :mod:`coaa_offboard.zenoh_io.scan_bench`'s latency and burst
  throughput, run through the router (client -> router -> client) before the fleet.

All traffic is on 127.0.0.1. Every child runs in its own process group and is stopped and
reaped before the next N (also on Ctrl-C / SIGTERM); workers also exit by themselves after
``--max-s`` or when the bench dies.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any, TextIO

import numpy as np
import yaml

NOMINAL_RATE_HZ = 20.0
MISS_FACTOR = 2.0
DEFAULT_MISSION = Path(__file__).resolve().parents[2] / "missions" / "random_blocks.yaml"
_CLK_TCK = os.sysconf("SC_CLK_TCK")


# ---------------------------------------------------------------------------- helpers
def _stat_fields(pid: int) -> list[str] | None:
    """``/proc/<pid>/stat`` from its field 3 on (after the command name); None if gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return text[text.rindex(")") + 2 :].split()


def proc_cpu_s(pid: int) -> float | None:
    """utime + stime of ``pid`` from ``/proc/<pid>/stat`` [s]; None if it is gone."""
    fields = _stat_fields(pid)
    if fields is None:
        return None
    return (int(fields[11]) + int(fields[12])) / _CLK_TCK  # fields 14 and 15 of stat(5)


def proc_nice(pid: int) -> int | None:
    """The nice value of ``pid``'s main thread (field 19 of ``/proc/<pid>/stat``)."""
    fields = _stat_fields(pid)
    return None if fields is None else int(fields[16])


def proc_exec_s(pid: int) -> dict[int, float] | None:
    """Run time of each thread of ``pid`` [s]: ``se.sum_exec_runtime``, the first field of
    ``/proc/<pid>/task/<tid>/schedstat`` (nanoseconds, exact); None if it is gone.

    A cross-check of ``proc_cpu_s``: Linux scales utime+stime to this run time
    (``cputime_adjust``), and in the fifth run the two agreed to 0.1 points per N."""
    out: dict[int, float] = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return None
    for tid in tids:
        try:
            ns = Path(f"/proc/{pid}/task/{tid}/schedstat").read_text().split()[0]
        except (OSError, IndexError):
            continue  # the thread ended meanwhile
        out[int(tid)] = int(ns) / 1e9
    return out


def exec_delta_s(before: Mapping[int, float], after: Mapping[int, float]) -> float:
    """Run time between two :func:`proc_exec_s` samples [s]; a thread born in between
    counts from 0, one that ended in between is lost (the pools here live all flight)."""
    return sum(t1 - before.get(tid, 0.0) for tid, t1 in after.items())


def machine_cpu_s(stat_text: str | None = None) -> tuple[float, float, float]:
    """(busy, total, steal) CPU seconds of the whole machine since boot, from the ``cpu``
    line of ``/proc/stat`` (user nice system idle iowait irq softirq steal).

    Busy counts steal: time the hypervisor gave this VM's vCPUs to someone else, in slices
    too short for the canaries to see as a stall, which the fleet cannot use either."""
    text = Path("/proc/stat").read_text() if stat_text is None else stat_text
    parts = text.splitlines()[0].split()[1:]
    ticks = [int(x) for x in parts[:8]]
    total = sum(ticks)
    idle = ticks[3] + ticks[4]
    steal = ticks[7] if len(ticks) > 7 else 0
    return (total - idle) / _CLK_TCK, total / _CLK_TCK, steal / _CLK_TCK


def _pct(values: Sequence[float], q: float) -> float | None:
    return round(float(np.percentile(np.asarray(values), q)), 2) if len(values) else None


def _client_config(path: Path, router_endpoint: str) -> Path:
    """A Zenoh JSON5 config: client of the router, loopback only, multicast off."""
    conf = {
        "mode": "client",
        "connect": {"endpoints": [router_endpoint]},
        "listen": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}},
    }
    path.write_text("// coaa-bench fleet: client of the bench's router\n" + json.dumps(conf))
    return path


def _vehicle_mission(base: Path, vehicle: str, out: Path, return_leg: bool, laps: int = 1) -> Path:
    """Copy of the mission YAML with ``sensor.vehicle_id`` set (and, with ``return_leg``,
    the route out and back to the take-off point ``laps`` times)."""
    doc = yaml.safe_load(base.read_text(encoding="utf-8"))
    doc["name"] = f"{doc.get('name', 'mission')}-{vehicle}"
    sensor = dict(doc.get("sensor") or {})
    sensor["vehicle_id"] = vehicle
    doc["sensor"] = sensor
    if return_leg and doc.get("frame", "local_ned") == "local_ned":
        lap = [*doc["waypoints"], {"north_m": 0.0, "east_m": 0.0}]
        doc["waypoints"] = lap * max(1, laps)
    out.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    return out


# -------------------------------------------------------------- host-stall canary
CANARY_SLEEP_S = 0.001
CANARY_GAP_S = 0.020
STALL_TOLERANCE_S = 0.005


def _canary_main(argv: Sequence[str]) -> int:
    """Sleep ~1 ms in a loop on ``CLOCK_MONOTONIC``; write every gap over the threshold.

    The output is JSON lines, flushed as they happen: a ``start`` line (clock, scheduling
    policy, parameters), one ``gap`` line per wake-up later than ``--threshold-ms`` after
    the previous one (``start_s`` = the last wake-up before it, ``end_s`` = the first one
    after it, so the stall lies inside), and an ``end`` line (samples, largest interval,
    the CPUs it was seen on, sampled every 250 wake-ups). ``--cpu K`` pins it to CPU ``K``
    first, so that a stall of that vCPU alone shows up as a gap.
    The loop runs no coaa code. At ``SCHED_FIFO`` it preempts every normal task, so a gap is
    time in which its CPU (pinned) or every CPU (not pinned) ran no normal task: the vCPU
    did not run, or the kernel did not deliver its timer or ran its own work first.
    """
    ap = argparse.ArgumentParser(prog="fleet_bench _canary")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--threshold-ms", type=float, default=CANARY_GAP_S * 1000.0)
    ap.add_argument("--sleep-ms", type=float, default=CANARY_SLEEP_S * 1000.0)
    ap.add_argument("--max-s", type=float, required=True)
    ap.add_argument("--no-fifo", action="store_true", help="stay at the normal policy")
    ap.add_argument("--cpu", type=int, default=None, help="pin to this CPU (sched_setaffinity)")
    args = ap.parse_args(argv)
    stop = False
    if args.cpu is not None:
        try:
            os.sched_setaffinity(0, {args.cpu})
        except OSError as exc:
            print(f"fleet_bench _canary: --cpu {args.cpu}: cannot pin: {exc}", file=sys.stderr)
            return 2

    def on_signal(signum: int, frame: FrameType | None) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    policy = "SCHED_OTHER"
    if not args.no_fifo:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
            policy = "SCHED_FIFO 1"
    clock = time.CLOCK_MONOTONIC  # what time.monotonic() reads on Linux
    sleep_s, threshold_s = args.sleep_ms / 1000.0, args.threshold_ms / 1000.0
    parent = os.getppid()
    samples, largest = 0, 0.0
    ran_on = {_current_cpu()}
    with args.out.open("w", encoding="utf-8") as f:

        def put(line: dict[str, Any]) -> None:
            f.write(json.dumps(line) + "\n")
            f.flush()

        prev = time.clock_gettime(clock)
        t_end = prev + args.max_s
        put(
            {
                "type": "start",
                "t_s": prev,
                "clock": "CLOCK_MONOTONIC",
                "policy": policy,
                "cpu": args.cpu,
                "affinity": sorted(os.sched_getaffinity(0)),
                "sleep_s": sleep_s,
                "threshold_s": threshold_s,
            }
        )
        while not stop:
            time.sleep(sleep_s)
            now = time.clock_gettime(clock)
            samples += 1
            gap = now - prev
            largest = max(largest, gap)
            if gap > threshold_s:
                put({"type": "gap", "start_s": prev, "end_s": now})
            prev = now
            if samples % 250 == 0:
                ran_on.add(_current_cpu())
                if os.getppid() != parent or now > t_end:
                    break
        ran_on.add(_current_cpu())
        put(
            {
                "type": "end",
                "t_s": prev,
                "samples": samples,
                "max_interval_s": largest,
                "ran_on_cpus": sorted(c for c in ran_on if c is not None),
            }
        )
    return 0


def _current_cpu() -> int | None:
    """The CPU this thread last ran on (field 39 of ``/proc/thread-self/stat``)."""
    try:
        text = Path("/proc/thread-self/stat").read_text()
    except OSError:
        return None
    return int(text[text.rindex(")") + 2 :].split()[36])


@dataclass
class Canary:
    """A running :func:`_canary_main` child (own process group) and its output file."""

    proc: subprocess.Popen[bytes]
    out: Path
    cpu: int | None = None  # the CPU it is pinned to; None: not pinned
    cpu0: float | None = None
    cpu1: float | None = None

    @classmethod
    def start(
        cls, out: Path, max_s: float, cpu: int | None = None, ready_timeout_s: float = 10.0
    ) -> Canary:
        """Start the canary (pinned to ``cpu`` if given) and wait until it samples.

        RuntimeError if it does not start, with the last line of its log.
        """
        cmd = [sys.executable, "-m", "coaa_offboard.bench.fleet_bench", "_canary"]
        cmd += ["--out", str(out), "--max-s", f"{max_s:.0f}"]
        if cpu is not None:
            cmd += ["--cpu", str(cpu)]
        log = out.with_suffix(".log")
        proc = _spawn(cmd, log)
        canary = cls(proc, out, cpu)
        t_end = time.monotonic() + ready_timeout_s
        while not (out.is_file() and out.stat().st_size > 0):
            if proc.poll() is not None or time.monotonic() > t_end:
                canary.stop()
                tail = log.read_text(errors="replace").strip().splitlines()[-1:]
                where = "" if cpu is None else f" on CPU {cpu}"
                raise RuntimeError(
                    f"host-stall canary{where} did not start (exit {proc.returncode})"
                    + (f": {tail[0]}" if tail else "")
                )
            time.sleep(0.01)
        return canary

    def sample_cpu(self) -> float | None:
        return proc_cpu_s(self.proc.pid)

    def stop(self) -> None:
        _signal(self.proc, signal.SIGTERM)
        _reap(self.proc, 5.0)

    def read(self) -> dict[str, Any]:
        """``start`` line fields, ``end`` line fields and ``gaps`` as (start, end) [s]."""
        out: dict[str, Any] = {"gaps": []}
        for rec in _read_log(self.out):
            if rec.get("type") == "gap":
                out["gaps"].append((float(rec["start_s"]), float(rec["end_s"])))
            elif rec.get("type") in ("start", "end"):
                out[str(rec.pop("type"))] = rec
        return out


def start_canaries(workdir: Path, max_s: float, cpus: Sequence[int]) -> list[Canary]:
    """One canary pinned to each of ``cpus`` (``canary-cpu<K>.jsonl`` in ``workdir``).

    RuntimeError if any of them does not start; the ones already started are stopped.
    """
    canaries: list[Canary] = []
    try:
        for cpu in cpus:
            canaries.append(Canary.start(workdir / f"canary-cpu{cpu}.jsonl", max_s, cpu=cpu))
    except RuntimeError:
        for c in canaries:
            c.stop()
        raise
    return canaries


def _merged(spans: Sequence[tuple[float, float]], pad_s: float) -> list[tuple[float, float]]:
    """``spans`` widened by ``pad_s`` on both sides, sorted and merged where they meet."""
    out: list[tuple[float, float]] = []
    for a, b in sorted((a - pad_s, b + pad_s) for a, b in spans):
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


def _covered_s(a: float, b: float, merged: Sequence[tuple[float, float]]) -> float:
    """Length of (a, b) inside the union of the disjoint sorted spans ``merged`` [s]."""
    return sum(max(0.0, min(b, e) - max(a, s)) for s, e in merged)


def _intersected(
    a: Sequence[tuple[float, float]], b: Sequence[tuple[float, float]]
) -> list[tuple[float, float]]:
    """Intersection of two lists of disjoint sorted spans (disjoint and sorted too)."""
    out: list[tuple[float, float]] = []
    i = j = 0
    while i < len(a) and j < len(b):
        s, e = max(a[i][0], b[j][0]), min(a[i][1], b[j][1])
        if s < e:
            out.append((s, e))
        if a[i][1] < b[j][1]:
            i += 1
        else:
            j += 1
    return out


def classify_misses(
    misses: Sequence[tuple[float, float]],
    gaps: Sequence[tuple[float, float]],
    deadline_s: float,
    tolerance_s: float = STALL_TOLERANCE_S,
) -> list[tuple[str, float]]:
    """Each deadline miss's cause and the host-stall time inside it.

    A miss is the interval (a, b) between two setpoints, b - a > ``deadline_s``; a gap is
    the canary's (start, end). Both on ``CLOCK_MONOTONIC`` [s]. Each gap is widened by
    ``tolerance_s`` on both sides (timestamp rounding, the canary's 1 ms sleep, the wake-up
    right after a stall), and the widened gaps are merged. ``stalled`` = the length of
    (a, b) inside them. The miss is ``"host"`` if ``(b - a) - stalled <= deadline_s``: with
    the host's stall taken out it would have met the deadline. Otherwise it is ``"app"``,
    even if it touches a gap: time not explained by the stall (the app, or the load of the
    fleet itself). Returns ``(cause, stalled_s)`` per miss, in order.
    """
    merged = _merged(gaps, tolerance_s)
    out: list[tuple[str, float]] = []
    for a, b in misses:
        stalled = _covered_s(a, b, merged)
        out.append(("host" if (b - a) - stalled <= deadline_s else "app", stalled))
    return out


@dataclass(frozen=True)
class MissCause:
    """One miss classified against per-CPU canary gaps (times in seconds).

    ``cause``/``stalled_s``: by the time stalled on any CPU (the union of the gaps).
    ``stalled_s_by_cpu``: the part inside each CPU's own widened gaps.
    ``cause_all_cpus``/``stalled_all_cpus_s``: by the time when every CPU was stalled at
    once, which is all that one unpinned canary can see.
    """

    cause: str
    stalled_s: float
    stalled_s_by_cpu: dict[int, float]
    cause_all_cpus: str
    stalled_all_cpus_s: float


def classify_misses_by_cpu(
    misses: Sequence[tuple[float, float]],
    gaps_by_cpu: Mapping[int, Sequence[tuple[float, float]]],
    deadline_s: float,
    tolerance_s: float = STALL_TOLERANCE_S,
) -> list[MissCause]:
    """:func:`classify_misses` with one canary per CPU.

    ``gaps_by_cpu`` maps a CPU id to the gaps of the canary pinned to it. The miss is
    ``"host"`` if it meets ``deadline_s`` once the time stalled on *any* CPU is taken out
    (each gap widened by ``tolerance_s``, then all CPUs' gaps merged). A stall of one vCPU
    can delay any process that is running or queued on it, and the bench cannot tell which
    CPU the late tick waited on, so this rule errs towards the host; ``cause_all_cpus``
    (only time stalled on every CPU at once) errs towards the app. The truth lies between.
    """
    flat = [g for gaps in gaps_by_cpu.values() for g in gaps]
    union = classify_misses(misses, flat, deadline_s, tolerance_s)
    per_cpu = {cpu: _merged(gaps, tolerance_s) for cpu, gaps in gaps_by_cpu.items()}
    joint: list[tuple[float, float]] | None = None
    for merged in per_cpu.values():
        joint = merged if joint is None else _intersected(joint, merged)
    joint = joint or []
    out: list[MissCause] = []
    for (a, b), (cause, stalled) in zip(misses, union, strict=True):
        both = _covered_s(a, b, joint)
        out.append(
            MissCause(
                cause=cause,
                stalled_s=stalled,
                stalled_s_by_cpu={cpu: _covered_s(a, b, m) for cpu, m in per_cpu.items()},
                cause_all_cpus="host" if (b - a) - both <= deadline_s else "app",
                stalled_all_cpus_s=both,
            )
        )
    return out


def canary_figures(
    gaps: Sequence[tuple[float, float]], window: tuple[float, float]
) -> dict[str, Any]:
    """Count, max and share of the window of the canary gaps that overlap ``window``.

    Gaps that overlap or touch (from canaries on different CPUs, or one canary's two
    gaps back to back) are merged first and counted as one stall.
    """
    t0, t1 = window
    inside = _merged([(a, b) for a, b in gaps if a < t1 and b > t0], 0.0)
    stalled = _covered_s(t0, t1, inside)
    lengths = [(b - a) * 1000.0 for a, b in inside]
    return {
        "gaps": len(inside),
        "max_ms": round(max(lengths), 1) if lengths else None,
        "p50_ms": _pct(lengths, 50),
        "stalled_ms": round(stalled * 1000.0, 1),
        "stalled_pct": round(100.0 * stalled / (t1 - t0), 2) if t1 > t0 else None,
    }


def ours_cpu_pct(per_vehicle: Sequence[Mapping[str, Any]]) -> float:
    """CPU of every app and sim worker the bench started [% of a core], for "others" (the
    machine minus ours). A vehicle whose app exited early has no vehicle figure, but its
    sim worker ran on through the window: it is ours, not another job's."""
    return float(
        sum(
            x
            for p in per_vehicle
            for x in (p["cpu_pct"]["app"], p["cpu_pct"]["sim"])
            if x is not None
        )
    )


def package_versions() -> dict[str, str | None]:
    """Python's and the installed versions of the packages the fleet's figures depend on
    (None if one is missing): a dependency's new release can move them, as the scan bench
    may have done between the sixth and seventh runs."""
    from importlib import metadata

    out: dict[str, str | None] = {"python": sys.version.split()[0]}
    for dist in ("eclipse-zenoh", "mavsdk", "pymavlink", "numpy", "numba", "scipy"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    return out


def largest_n(
    runs: Sequence[Mapping[str, Any]], ok: Callable[[Mapping[str, Any]], bool]
) -> int | None:
    """The largest fleet size that met the deadline together with every smaller size run
    (None if the smallest did not): a larger N that passed after a smaller one missed is
    luck of the moment on a shared machine, not capacity (``n_without_*`` lists them)."""
    best: int | None = None
    for run in sorted(runs, key=lambda r: int(r["vehicles"])):
        if not ok(run):
            break
        best = int(run["vehicles"])
    return best


# ---------------------------------------------------------------------- sim worker
def lower_priority(nice: int) -> None:
    """Run this process at ``nice``, also against other sessions.

    Call it before any thread starts: on Linux a nice value is per thread, and inherited.
    With autogroup scheduling (``/proc/sys/kernel/sched_autogroup_enabled``, on here) every
    session is its own CFS group, and each child of the bench starts a session: a thread's
    nice value then only orders the threads inside it, and the group's own weight is its
    autogroup's nice, set through ``/proc/self/autogroup``."""
    set_priority(os.getpid(), nice)


def set_priority(pid: int, nice: int) -> None:
    """Add ``nice`` to the nice value of a child that has just started (it has no threads
    yet; those it starts inherit it), as ``os.nice`` in the child would, and set its
    session's autogroup to ``nice`` (see ``lower_priority``). A negative value needs
    CAP_SYS_NICE."""
    os.setpriority(os.PRIO_PROCESS, pid, os.getpriority(os.PRIO_PROCESS, pid) + nice)
    with contextlib.suppress(OSError):  # no autogroup support: the nice value is enough
        Path(f"/proc/{pid}/autogroup").write_text(f"{nice}\n")


def autogroup_nice(path: Path = Path("/proc/self/autogroup")) -> int | None:
    """This process's autogroup nice value, None without autogroup support.

    Linux prints ``/autogroup-4 nice 0``; a kernel or sandbox that gives the file but not
    that line (CI's machine had no "nice" in it) counts as no support."""
    try:
        text = path.read_text()
    except OSError:
        return None
    m = re.search(r"\bnice\s+(-?\d+)", text)
    return int(m.group(1)) if m else None


def _worker_main(argv: Sequence[str]) -> int:
    """One vehicle's mock PX4 + simulated rangefinder, a Zenoh client of the router."""
    ap = argparse.ArgumentParser(prog="fleet_bench _sim")
    ap.add_argument("--mission", type=Path, required=True)
    ap.add_argument("--mavlink-port", type=int, required=True)
    ap.add_argument("--zenoh-config", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--max-s", type=float, required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--nice", type=int, default=0)
    args = ap.parse_args(argv)
    if args.nice:
        lower_priority(args.nice)

    from coaa_offboard.mission import load_mission
    from coaa_offboard.mock import LinkConfig, MockAutopilot, MockConfig
    from coaa_offboard.mock.geo import GeoPoint
    from coaa_offboard.px4_safety import RECOMMENDED_PX4_PARAMS
    from coaa_offboard.sim.rangefinder import RangefinderParams
    from coaa_offboard.sim.rangefinder_node import MockPoseSource, RangefinderNode
    from coaa_offboard.sim.worlds import build_world
    from coaa_offboard.zenoh_io.bridge import ScanPublisher
    from coaa_offboard.zenoh_io.config import ZenohSettings, open_session

    done = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        done.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    parent = os.getppid()
    t_end = time.monotonic() + args.max_s
    mission = load_mission(args.mission)
    if mission.sim is None:
        print(f"{args.mission}: sim: expected a sim section with the world", file=sys.stderr)
        return 2
    world = build_world(mission.sim.world.spec())
    home = mission.sim_home
    config = MockConfig(
        home=GeoPoint(home.lat_deg, home.lon_deg, home.alt_m or 488.0),
        onboard=LinkConfig(remote_port=args.mavlink_port),
        gcs=None,
        ready_after_s=2.0,
        params=dict(RECOMMENDED_PX4_PARAMS),
        seed=args.seed,
    )
    published_s: list[float] = []

    class RecordingSink:
        """Publishes and records the publish time on ``time.monotonic`` [s]."""

        def __init__(self, pub: ScanPublisher) -> None:
            self._pub = pub

        def publish(self, scan: Any) -> None:
            published_s.append(time.monotonic())
            self._pub.publish(scan)

    mock = MockAutopilot(config).start()
    try:
        session = open_session(ZenohSettings(config_file=args.zenoh_config))
        with session, ScanPublisher(session, mission.sensor.vehicle_id) as pub:
            params = RangefinderParams(range_max_m=mission.planner.r_obs_m)
            node = RangefinderNode(
                world, MockPoseSource(mock), RecordingSink(pub), params, seed=args.seed
            ).start()
            try:
                while not done.wait(0.25):
                    if os.getppid() != parent or time.monotonic() > t_end:
                        break
            finally:
                node.stop()
    finally:
        mock.stop()
        tmp = args.out.with_suffix(".tmp")
        nice = os.getpriority(os.PRIO_PROCESS, 0)
        group = autogroup_nice()
        tmp.write_text(
            json.dumps({"published_s": published_s, "nice": nice, "autogroup_nice": group})
        )
        tmp.replace(args.out)
    return 0


def sim_origin(mission: Any) -> Any:
    """Where the bench's simulated vehicle takes off, as ``make_mission_planner``'s origin:
    the mock's home (``mission.sim_home``) for a geodetic mission, so that one without a
    ``home`` is placed as the app places it about the vehicle's home; None for local_ned."""
    return mission.sim_home if mission.frame == "geodetic" else None


def _warm_main(argv: Sequence[str]) -> int:
    """Fill numba's on-disk cache (EDT, danger layers, A*) and run two planner steps, so
    N apps starting together load compiled code instead of all compiling it at once."""
    ap = argparse.ArgumentParser(prog="fleet_bench _warm")
    ap.add_argument("--mission", type=Path, required=True)
    args = ap.parse_args(argv)
    from coaa_offboard.app.executor import make_mission_planner
    from coaa_offboard.core.astar import astar, benchmark_grid, clearance_layers
    from coaa_offboard.core.planner import VehicleState2D
    from coaa_offboard.mission import load_mission
    from coaa_offboard.sim.rangefinder import RangefinderParams, simulate_scan
    from coaa_offboard.sim.worlds import build_world

    mission = load_mission(args.mission)
    blocked, start, goal = benchmark_grid(64)
    inflated, cost = clearance_layers(blocked, 0.5, 0.5, 1.0, 2.0)
    astar(inflated, start, goal, cost)
    astar(blocked, start, goal)
    if mission.sim is not None:
        world = build_world(mission.sim.world.spec())
        params = RangefinderParams(range_max_m=mission.planner.r_obs_m)
        rng = np.random.default_rng(0)
        scan = simulate_scan(world, world.start[0], world.start[1], 0.0, params, 0.0, rng)
        planner = make_mission_planner(mission, NOMINAL_RATE_HZ, origin=sim_origin(mission))
        for k in range(2):
            planner.step(VehicleState2D(np.zeros(2), np.zeros(2), 0.0), scan, 0.05 * k)
    return 0


def warm_cache(mission: Path, timeout_s: float = 120.0) -> str:
    """Run :func:`_warm_main` in a child; "ok" or why it failed (the bench goes on)."""
    cmd = [sys.executable, "-m", "coaa_offboard.bench.fleet_bench", "_warm"]
    try:
        done = subprocess.run(
            [*cmd, "--mission", str(mission)],
            stdin=subprocess.DEVNULL,
            capture_output=True,
            timeout=timeout_s,
            check=False,
        )
    except subprocess.TimeoutExpired:
        return f"timed out after {timeout_s:.0f} s"
    if done.returncode != 0:
        tail = done.stderr.decode(errors="replace").strip().splitlines()[-1:]
        return f"exit {done.returncode}: {' '.join(tail)}"
    return "ok"


# --------------------------------------------------------------------- fleet runner
@dataclass
class _Vehicle:
    name: str
    dir: Path
    mavlink_port: int
    app: subprocess.Popen[bytes] | None = None
    sim: subprocess.Popen[bytes] | None = None
    follow_s: float | None = None
    log_offset: int = 0
    cpu0: dict[str, float] = field(default_factory=dict)
    cpu1: dict[str, float] = field(default_factory=dict)
    exec0: dict[str, dict[int, float]] = field(default_factory=dict)
    exec1: dict[str, dict[int, float]] = field(default_factory=dict)
    app_nice: int | None = None
    app_autogroup_nice: int | None = None


def _spawn(cmd: list[str], log: Path) -> subprocess.Popen[bytes]:
    with log.open("wb") as f:
        return subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=f,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # own process group: Ctrl-C reaches the bench only
        )


def _signal(proc: subprocess.Popen[bytes] | None, sig: int) -> None:
    if proc is not None and proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)


def _reap(proc: subprocess.Popen[bytes] | None, wait_s: float) -> None:
    """Wait for ``proc`` (already signalled), then SIGKILL its group; always reaps."""
    if proc is None:
        return
    if proc.poll() is None:
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=wait_s)
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)  # leftovers of the group, if any
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=5.0)


def _poll_follow(v: _Vehicle) -> None:
    """Read new lines of the vehicle's flight log; note when it enters ``follow``."""
    path = v.dir / "log" / "flight.jsonl"
    if v.follow_s is not None or not path.is_file():
        return
    with path.open("rb") as f:
        f.seek(v.log_offset)
        data = f.read()
    end = data.rfind(b"\n") + 1
    v.log_offset += end
    for line in data[:end].splitlines():
        if b'"state"' in line and b'"follow"' in line:
            v.follow_s = float(json.loads(line)["t_s"])
            return


def _read_log(path: Path) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    if not path.is_file():
        return out
    for line in path.read_text(encoding="utf-8").splitlines():
        with contextlib.suppress(json.JSONDecodeError):
            out.append(json.loads(line))
    return out


def scan_to_setpoint_ms(
    published_s: Sequence[float],
    planner_s: Sequence[float],
    command_s: Sequence[float],
    transit_s: float,
    window: tuple[float, float],
) -> tuple[list[float], int]:
    """Latencies [ms] from each scan's publish to the setpoint its planner step produced.

    See the module docstring for the model. Returns (latencies, superseded scans).
    """
    pub = np.asarray(published_s, dtype=np.float64)
    t_plan = np.asarray(planner_s, dtype=np.float64)
    t_cmd = np.asarray(command_s, dtype=np.float64)
    lat: list[float] = []
    superseded = 0
    for j, p in enumerate(pub):
        if not window[0] <= p <= window[1]:
            continue
        i = int(np.searchsorted(t_plan, p + transit_s, side="left"))
        if i + 1 >= t_plan.size:
            continue
        if j + 1 < pub.size and pub[j + 1] + transit_s <= t_plan[i]:
            superseded += 1
            continue
        k = int(np.searchsorted(t_cmd, t_plan[i + 1], side="left"))
        if k < t_cmd.size:
            lat.append((t_cmd[k] - p) * 1000.0)
    return lat, superseded


def _vehicle_figures(
    v: _Vehicle,
    window: tuple[float, float],
    transit_s: float,
    nominal_ms: float,
    gaps_by_cpu: Mapping[int, Sequence[tuple[float, float]]] | None,
) -> tuple[dict[str, Any], list[float]]:
    """One vehicle's figures, and its scan-to-setpoint latencies [ms].

    ``gaps_by_cpu``: each CPU's canary gaps (None: no canaries, misses are not classified).
    """
    log = _read_log(v.dir / "log" / "flight.jsonl")
    left_follow_s = next(
        (
            float(r["t_s"])
            for r in log
            if r.get("type") == "state"
            and r.get("state") != "follow"
            and v.follow_s is not None
            and float(r["t_s"]) > v.follow_s
        ),
        None,
    )
    cmd = [float(r["t_s"]) for r in log if r.get("type") == "command"]
    plan = [float(r["t_s"]) for r in log if r.get("type") == "planner"]
    in_win = [t for t in cmd if window[0] <= t <= window[1]]
    iv = np.diff(np.asarray(in_win)) * 1000.0 if len(in_win) >= 2 else np.zeros(0)
    deadline_s = MISS_FACTOR * nominal_ms / 1000.0
    miss_iv = [(a, b) for a, b in itertools.pairwise(in_win) if b - a > deadline_s]
    causes = (
        classify_misses_by_cpu(miss_iv, gaps_by_cpu, deadline_s)
        if gaps_by_cpu is not None
        else None
    )

    def miss(k: int, a: float, b: float) -> dict[str, Any]:
        c = None if causes is None else causes[k]
        return {
            "start_s": round(a, 4),
            "interval_ms": round((b - a) * 1000.0, 1),
            "stalled_ms": None if c is None else round(c.stalled_s * 1000.0, 1),
            "cause": None if c is None else c.cause,
            "stalled_ms_by_cpu": (
                None
                if c is None
                else {str(cpu): round(x * 1000.0, 1) for cpu, x in c.stalled_s_by_cpu.items()}
            ),
            "stalled_all_cpus_ms": None if c is None else round(c.stalled_all_cpus_s * 1000.0, 1),
            "cause_all_cpus": None if c is None else c.cause_all_cpus,
        }

    misses = [miss(k, a, b) for k, (a, b) in enumerate(miss_iv)]
    published: list[float] = []
    sim_nice: int | None = None
    sim_autogroup_nice: int | None = None
    pub_file = v.dir / "scans.json"
    if pub_file.is_file():
        worker = json.loads(pub_file.read_text())
        published = [float(x) for x in worker["published_s"]]
        sim_nice = worker.get("nice")
        sim_autogroup_nice = worker.get("autogroup_nice")
    lat, superseded = scan_to_setpoint_ms(published, plan, cmd, transit_s, window)
    summary: dict[str, Any] = {}
    sfile = v.dir / "log" / "summary.json"
    if sfile.is_file():
        summary = json.loads(sfile.read_text())
    span = window[1] - window[0]

    def cpu(role: str) -> float | None:
        if role not in v.cpu0 or role not in v.cpu1 or span <= 0:
            return None
        return round(100.0 * (v.cpu1[role] - v.cpu0[role]) / span, 1)

    def exact(role: str) -> float | None:
        if role not in v.exec0 or role not in v.exec1 or span <= 0:
            return None
        return round(100.0 * exec_delta_s(v.exec0[role], v.exec1[role]) / span, 1)

    app_cpu, sim_cpu = cpu("app"), cpu("sim")
    app_x, sim_x = exact("app"), exact("sim")
    sp = summary.get("setpoint_interval", {})
    figures = {
        "vehicle": v.name,
        "pids": {"app": v.app.pid if v.app else None, "sim": v.sim.pid if v.sim else None},
        "sim_nice": sim_nice,
        "sim_autogroup_nice": sim_autogroup_nice,
        "app_nice": v.app_nice,
        "app_autogroup_nice": v.app_autogroup_nice,
        "app_exit_code": v.app.returncode if v.app else None,
        "reached_follow": v.follow_s is not None,
        # It finished the route (or stopped) before the window closed: fewer setpoints.
        "left_follow_in_window": left_follow_s is not None and left_follow_s <= window[1],
        "cpu_pct": {
            "app": app_cpu,
            "sim": sim_cpu,
            "vehicle": None if app_cpu is None or sim_cpu is None else round(app_cpu + sim_cpu, 1),
        },
        "cpu_exact_pct": {
            "app": app_x,
            "sim": sim_x,
            "vehicle": None if app_x is None or sim_x is None else round(app_x + sim_x, 1),
        },
        "setpoints": len(cmd),
        "window": {
            "setpoints": len(in_win),
            "interval_p50_ms": _pct(iv.tolist(), 50),
            "interval_p99_ms": _pct(iv.tolist(), 99),
            "interval_max_ms": round(float(iv.max()), 2) if iv.size else None,
            "deadline_misses": len(miss_iv),
            "misses_host": None if causes is None else sum(c.cause == "host" for c in causes),
            "misses_app": None if causes is None else sum(c.cause == "app" for c in causes),
            "misses_app_all_cpus": (
                None if causes is None else sum(c.cause_all_cpus == "app" for c in causes)
            ),
            "misses": misses,
        },
        "latency_ms": {
            "p50": _pct(lat, 50),
            "p99": _pct(lat, 99),
            "max": round(max(lat), 2) if lat else None,
            "count": len(lat),
            "superseded_scans": superseded,
        },
        "scans_published": len(published),
        "summary": {
            "setpoint_interval": sp,
            "exit_reason": summary.get("exit_reason"),
            "waypoints_reached": summary.get("waypoints_reached"),
            "waypoints_total": summary.get("waypoints_total"),
            "watchdog_trips": summary.get("watchdog_trips"),
        },
    }
    return figures, lat


@contextlib.contextmanager
def _router() -> Iterator[tuple[Any, str]]:
    import zenoh

    from coaa_offboard.loopback import free_tcp_port
    from coaa_offboard.zenoh_io.config import loopback_config

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    with zenoh.open(loopback_config(mode="router", listen=(endpoint,))) as session:
        yield session, endpoint


def _canary_report(
    canaries: Sequence[Canary], error: str | None, window: tuple[float, float]
) -> dict[str, Any]:
    """The ``host_stalls`` figures of one window: all CPUs' canaries, their union and more.

    The top-level ``gaps``, ``max_ms``, ``p50_ms``, ``stalled_ms`` and ``stalled_pct`` are
    those of the union (stalled on any CPU); ``per_cpu`` has each canary's own,
    ``all_cpus`` those of the time when every CPU was stalled at once.
    """
    if not canaries:
        return {"error": error or "not started"}
    span = window[1] - window[0]
    per_cpu: list[dict[str, Any]] = []
    gaps_by_cpu: dict[int, list[tuple[float, float]]] = {}
    starts: list[dict[str, Any]] = []
    for c in canaries:
        got = c.read()
        start, end = got.get("start", {}), got.get("end", {})
        if not start or not end or start["t_s"] > window[0] or end["t_s"] < window[1]:
            return {"error": f"the canary on CPU {c.cpu} did not cover the whole window"}
        cpu = None
        if c.cpu0 is not None and c.cpu1 is not None and span > 0:
            cpu = round(100.0 * (c.cpu1 - c.cpu0) / span, 1)
        key = -1 if c.cpu is None else c.cpu
        gaps_by_cpu[key] = got["gaps"]
        starts.append(start)
        per_cpu.append(
            {
                "cpu": c.cpu,
                "policy": start.get("policy"),
                "affinity": start.get("affinity"),
                "ran_on_cpus": end.get("ran_on_cpus"),
                "cpu_pct": cpu,
                **canary_figures(got["gaps"], window),
            }
        )
    merged = [_merged(g, 0.0) for g in gaps_by_cpu.values()]
    joint = merged[0]
    for m in merged[1:]:
        joint = _intersected(joint, m)
    policies = sorted({str(st.get("policy")) for st in starts})
    cpu_pcts = [p["cpu_pct"] for p in per_cpu]
    return {
        "error": None,
        "policy": ", ".join(policies),
        "clock": starts[0].get("clock"),
        "sleep_ms": round(1000.0 * float(starts[0].get("sleep_s", 0.0)), 2),
        "threshold_ms": round(1000.0 * float(starts[0].get("threshold_s", 0.0)), 2),
        "tolerance_ms": STALL_TOLERANCE_S * 1000.0,
        "cpu_pct": None if None in cpu_pcts else round(sum(cpu_pcts), 1),
        "scope": "union of the per-CPU canaries (stalled on any CPU)",
        "cpus": [p["cpu"] for p in per_cpu],
        **canary_figures([g for gaps in gaps_by_cpu.values() for g in gaps], window),
        "per_cpu": per_cpu,
        "all_cpus": canary_figures(joint, window),
        "gaps_by_cpu": gaps_by_cpu,  # popped by run_fleet before the JSON
    }


def run_fleet(
    n: int,
    *,
    mission: Path,
    duration_s: float,
    workdir: Path,
    transit_s: float,
    boot_timeout_s: float,
    return_leg: bool = True,
    stagger_s: float = 0.0,
    laps: int = 1,
    sim_nice: int = 0,
    app_nice: int = 0,
) -> dict[str, Any]:
    """Fly ``n`` vehicles for one measurement window; the per-N figures.

    ``sim_nice``: the nice value the sim workers run at; ``app_nice``: the apps' (0: the
    bench's)."""
    from coaa_offboard.loopback import free_udp_port

    nominal_ms = 1000.0 / NOMINAL_RATE_HZ
    vehicles: list[_Vehicle] = []
    max_s = boot_timeout_s + duration_s + 60.0
    canaries: list[Canary] = []
    canary_error: str | None = None
    with _router() as (_router_session, endpoint):
        zconf = _client_config(workdir / "zenoh-client.json5", endpoint)
        try:
            try:
                canaries = start_canaries(workdir, max_s, range(os.cpu_count() or 1))
            except RuntimeError as exc:
                canary_error = str(exc)  # the bench goes on; misses stay unclassified
            for k in range(n):
                name = f"uav{k}"
                vdir = workdir / name
                vdir.mkdir(parents=True, exist_ok=True)
                v = _Vehicle(name, vdir, free_udp_port())
                vehicles.append(v)
                m = _vehicle_mission(mission, name, vdir / "mission.yaml", return_leg, laps)
                v.app = _spawn(
                    [
                        sys.executable, "-m", "coaa_offboard.app.cli", str(m),
                        "--connect", f"udpin://127.0.0.1:{v.mavlink_port}",
                        "--zenoh-config", str(zconf),
                        "--log-dir", str(vdir / "log"), "--no-progress",
                    ],
                    vdir / "app.out",
                )  # fmt: skip
                if app_nice:
                    set_priority(v.app.pid, app_nice)
                v.sim = _spawn(
                    [
                        sys.executable, "-m", "coaa_offboard.bench.fleet_bench", "_sim",
                        "--mission", str(m), "--mavlink-port", str(v.mavlink_port),
                        "--zenoh-config", str(zconf), "--out", str(vdir / "scans.json"),
                        "--max-s", f"{max_s:.0f}", "--seed", str(k), "--nice", str(sim_nice),
                    ],
                    vdir / "sim.out",
                )  # fmt: skip
                time.sleep(stagger_s)
            t_boot = time.monotonic()
            while time.monotonic() - t_boot < boot_timeout_s:
                for v in vehicles:
                    _poll_follow(v)
                alive = [v for v in vehicles if v.app is not None and v.app.poll() is None]
                if all(v.follow_s is not None for v in vehicles) or not alive:
                    break
                time.sleep(0.25)
            t0 = time.monotonic()
            bench0, busy0 = os.times(), machine_cpu_s()
            for cn in canaries:
                cn.cpu0 = cn.sample_cpu()
            for v in vehicles:
                if v.app is not None:
                    v.app_nice = proc_nice(v.app.pid)
                    v.app_autogroup_nice = autogroup_nice(Path(f"/proc/{v.app.pid}/autogroup"))
                for role, p in (("app", v.app), ("sim", v.sim)):
                    c = proc_cpu_s(p.pid) if p is not None else None
                    if c is not None:
                        v.cpu0[role] = c
                    x = proc_exec_s(p.pid) if p is not None else None
                    if x is not None:
                        v.exec0[role] = x
            while time.monotonic() - t0 < duration_s:
                if all(v.app is None or v.app.poll() is not None for v in vehicles):
                    break
                time.sleep(0.25)
            t1 = time.monotonic()
            flying_at_end = sum(1 for v in vehicles if v.app is not None and v.app.poll() is None)
            bench1, busy1 = os.times(), machine_cpu_s()
            for cn in canaries:
                cn.cpu1 = cn.sample_cpu()
            for cn in canaries:
                cn.stop()  # the window is over; the shutdown below is not measured
            for v in vehicles:
                for role, p in (("app", v.app), ("sim", v.sim)):
                    c = proc_cpu_s(p.pid) if p is not None else None
                    if c is not None:
                        v.cpu1[role] = c
                    x = proc_exec_s(p.pid) if p is not None else None
                    if x is not None:
                        v.exec1[role] = x
        finally:
            for cn in canaries:
                cn.stop()
            # The apps first (one SIGINT each: they hold while their mock still runs and
            # write summary.json), then the workers.
            for v in vehicles:
                _signal(v.app, signal.SIGINT)
            for v in vehicles:
                _reap(v.app, 20.0)
            for v in vehicles:
                _signal(v.sim, signal.SIGTERM)
            for v in vehicles:
                _reap(v.sim, 10.0)
    span = t1 - t0
    window = (t0, t1)
    stall = _canary_report(canaries, canary_error, window)
    gaps = stall.pop("gaps_by_cpu", None)
    per: list[dict[str, Any]] = []
    lat_all: list[float] = []  # pooled over the vehicles
    for v in vehicles:
        figures, lat = _vehicle_figures(v, window, transit_s, nominal_ms, gaps)
        per.append(figures)
        lat_all.extend(lat)
    cpu_v = [p["cpu_pct"]["vehicle"] for p in per if p["cpu_pct"]["vehicle"] is not None]
    cpu_x = [
        p["cpu_exact_pct"]["vehicle"] for p in per if p["cpu_exact_pct"]["vehicle"] is not None
    ]
    ours = ours_cpu_pct(per)
    bench_cpu = (bench1.user + bench1.system - bench0.user - bench0.system) / span * 100.0
    machine = (busy1[0] - busy0[0]) / span * 100.0 if span > 0 else 0.0
    steal = (busy1[2] - busy0[2]) / span * 100.0 if span > 0 else 0.0
    sp99 = [p["window"]["interval_p99_ms"] for p in per if p["window"]["interval_p99_ms"]]
    sum99 = [
        p["summary"]["setpoint_interval"].get("p99_ms")
        for p in per
        if p["summary"]["setpoint_interval"].get("p99_ms") is not None
    ]
    misses = sum(p["window"]["deadline_misses"] for p in per)
    host = sum(p["window"]["misses_host"] for p in per) if gaps is not None else None
    app = sum(p["window"]["misses_app"] for p in per) if gaps is not None else None
    app_all = sum(p["window"]["misses_app_all_cpus"] for p in per) if gaps is not None else None
    left = sum(1 for p in per if p["left_follow_in_window"])
    complete = flying_at_end == n and left == 0 and span >= 0.9 * duration_s
    flying = sum(1 for p in per if p["reached_follow"])
    aborted = [p["summary"]["exit_reason"] for p in per if p["app_exit_code"] not in (0, 130)]
    return {
        "vehicles": n,
        "window_s": round(span, 2),
        "vehicles_in_follow": flying,
        "vehicles_flying_at_window_end": flying_at_end,
        "vehicles_left_follow_in_window": left,
        "cpu_per_vehicle_pct": {
            "mean": round(float(np.mean(cpu_v)), 1) if cpu_v else None,
            "max": round(max(cpu_v), 1) if cpu_v else None,
        },
        "cpu_per_vehicle_exact_pct": {
            "mean": round(float(np.mean(cpu_x)), 1) if cpu_x else None,
            "max": round(max(cpu_x), 1) if cpu_x else None,
        },
        "router_bench_process_cpu_pct": round(bench_cpu, 1),
        "machine_busy_pct": round(machine, 1),
        # Others' jobs: the busy time that is neither ours nor stolen by the hypervisor.
        "machine_busy_others_pct": round(machine - ours - bench_cpu - steal, 1),
        "machine_steal_pct": round(steal, 1),
        "latency_ms": {
            "p50": _pct(lat_all, 50),
            "p99": _pct(lat_all, 99),
            "count": len(lat_all),
        },
        "setpoint_interval_p99_ms": {
            "window_max": max(sp99) if sp99 else None,
            "summary_max": max(sum99) if sum99 else None,
        },
        "setpoints_in_window": sum(p["window"]["setpoints"] for p in per),
        "deadline_misses": misses,
        "miss_rate_pct": round(
            100.0 * misses / max(1, sum(p["window"]["setpoints"] for p in per)), 3
        ),
        "misses_host": host,
        "misses_app": app,
        "misses_app_all_cpus": app_all,
        "vehicles_missing_deadline": sum(1 for p in per if p["window"]["deadline_misses"]),
        "vehicles_missing_deadline_app": (
            sum(1 for p in per if p["window"]["misses_app"]) if gaps is not None else None
        ),
        "host_stalls": stall,
        "ok": misses == 0 and complete,
        "ok_app": None if app is None else app == 0 and complete,
        "aborted": aborted,
        "per_vehicle": per,
    }


# ------------------------------------------------------------------- scan messages
def scan_messages(n_beams: int, count: int, rate_hz: float) -> dict[str, Any]:
    """:func:`coaa_offboard.zenoh_io.scan_bench.measure` through a router: client -> router
    -> client."""
    import zenoh

    from coaa_offboard.zenoh_io import scan_bench
    from coaa_offboard.zenoh_io.config import loopback_config

    with _router() as (_r, endpoint):
        client = loopback_config(mode="client", connect=(endpoint,))
        with zenoh.open(client) as a, zenoh.open(client) as b:
            t_end = time.monotonic() + 5.0
            while not (a.info.routers_zid() and b.info.routers_zid()):
                if time.monotonic() > t_end:
                    raise RuntimeError(f"scan bench: clients did not reach router {endpoint}")
                time.sleep(0.01)
            res = scan_bench.measure(a, b, n_beams=n_beams, count=count, rate_hz=rate_hz)
    return {"path": "client -> router -> client (tcp/127.0.0.1)", **res.as_dict()}


# ------------------------------------------------------------------------- CLI
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--vehicles", default="1,2,4,8,10", help="fleet sizes, comma-separated (1,2,4,8,10)"
    )
    parser.add_argument(
        "--duration-s", type=float, default=40.0, help="measurement window per N [s] (40)"
    )
    parser.add_argument("--mission", type=Path, default=DEFAULT_MISSION, help="mission YAML")
    parser.add_argument(
        "--no-return-leg", action="store_true", help="do not add a waypoint back at take-off"
    )
    parser.add_argument(
        "--laps",
        type=int,
        default=3,
        help="fly the route out and back to take-off this many times (3), so that no "
        "vehicle finishes inside the window",
    )
    parser.add_argument(
        "--boot-timeout-s", type=float, default=None, help="wait for FOLLOW [s] (30 + 6 N)"
    )
    parser.add_argument(
        "--stagger-s", type=float, default=1.0, help="pause between vehicle starts [s] (1)"
    )
    parser.add_argument(
        "--sim-nice",
        type=int,
        default=0,
        help="nice value of each vehicle's sim worker (0: as the apps). In flight the "
        "autopilot and the sensor have CPUs of their own; here they share the app's",
    )
    parser.add_argument(
        "--app-nice",
        type=int,
        default=0,
        help="nice value of each app, and of its autogroup (0: the bench's; negative needs "
        "root). A flight computer runs its control app above everything else",
    )
    parser.add_argument("--scan-count", type=int, default=1000, help="scans for the scan bench")
    parser.add_argument("--no-scan-bench", action="store_true", help="skip the scan bench")
    parser.add_argument("--keep", type=Path, metavar="DIR", help="keep logs in DIR")
    parser.add_argument("--json", action="store_true", help="print JSON")


def _sizes(text: str) -> list[int]:
    try:
        sizes = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise SystemExit(f"coaa-bench fleet: --vehicles {text!r}: expected e.g. 1,2,4") from None
    if not sizes or any(not 1 <= s <= 64 for s in sizes):
        raise SystemExit(f"coaa-bench fleet: --vehicles {text!r}: each N must be 1-64")
    return sizes


class _Terminated(Exception):
    pass


def _on_sigterm(signum: int, frame: FrameType | None) -> None:
    raise _Terminated


def run(args: argparse.Namespace) -> int:
    sizes = _sizes(args.vehicles)
    if args.laps < 1:
        print(f"coaa-bench fleet: --laps {args.laps}: expected at least 1", file=sys.stderr)
        return 2
    if not 0 <= args.sim_nice <= 19:
        print(f"coaa-bench fleet: --sim-nice {args.sim_nice}: expected 0-19", file=sys.stderr)
        return 2
    if not -20 <= args.app_nice <= 19:
        print(f"coaa-bench fleet: --app-nice {args.app_nice}: expected -20-19", file=sys.stderr)
        return 2
    if args.app_nice < 0 and os.geteuid() != 0:
        print(
            f"coaa-bench fleet: --app-nice {args.app_nice}: a negative nice value needs root "
            "(CAP_SYS_NICE)",
            file=sys.stderr,
        )
        return 2
    if not args.mission.is_file():
        print(f"coaa-bench fleet: {args.mission}: mission file not found", file=sys.stderr)
        return 2
    from coaa_offboard.errors import MissionError
    from coaa_offboard.mission import load_mission

    try:
        mission = load_mission(args.mission)
    except MissionError as exc:
        print(f"coaa-bench fleet: {exc}", file=sys.stderr)
        return 2
    if mission.sim is None:
        print(
            f"coaa-bench fleet: {args.mission}: sim: expected a sim section with the world "
            "(the bench simulates every vehicle)",
            file=sys.stderr,
        )
        return 2
    old = signal.signal(signal.SIGTERM, _on_sigterm)
    own_dir = args.keep is None
    workdir = Path(tempfile.mkdtemp(prefix="coaa-fleet-")) if own_dir else args.keep
    workdir.mkdir(parents=True, exist_ok=True)
    from coaa_offboard.sim.rangefinder import RangefinderParams

    out: dict[str, Any] = {
        "machine": {"cpus": os.cpu_count(), "loadavg_before": list(os.getloadavg())},
        "versions": package_versions(),
        "mission": str(args.mission),
        "return_leg": not args.no_return_leg,
        "laps": args.laps,
        "sim_nice": args.sim_nice,
        "app_nice": args.app_nice,
        "duration_s": args.duration_s,
        "rate_hz": NOMINAL_RATE_HZ,
        "deadline_miss_ms": MISS_FACTOR * 1000.0 / NOMINAL_RATE_HZ,
        "scan_bench": None,
        "runs": [],
    }
    try:
        transit_s = 0.0
        if not args.no_scan_bench:
            beams = RangefinderParams().n_beams
            out["scan_bench"] = sb = scan_messages(beams, args.scan_count, 200.0)
            transit_s = (sb["latency_us"]["p50"] or 0.0) * 1e-6
            _print_scan(sb, sys.stderr if args.json else sys.stdout)
        out["transit_s"] = transit_s
        for n in sizes:
            ndir = workdir / f"n{n}"
            ndir.mkdir(parents=True, exist_ok=True)
            boot = args.boot_timeout_s if args.boot_timeout_s is not None else 30.0 + 6.0 * n
            warm = warm_cache(args.mission)
            res = run_fleet(
                n,
                mission=args.mission,
                duration_s=args.duration_s,
                workdir=ndir,
                transit_s=transit_s,
                boot_timeout_s=boot,
                return_leg=not args.no_return_leg,
                stagger_s=args.stagger_s,
                laps=args.laps,
                sim_nice=args.sim_nice,
                app_nice=args.app_nice,
            )
            res["numba_warmup"] = warm
            out["runs"].append(res)
            _print_run(res, sys.stderr if args.json else sys.stdout)
    except (KeyboardInterrupt, _Terminated):
        print("coaa-bench fleet: interrupted; children stopped", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, old)
        if own_dir:
            shutil.rmtree(workdir, ignore_errors=True)
    runs = out["runs"]
    classified = all(r["ok_app"] is not None for r in runs)
    out["largest_n_without_misses"] = largest_n(runs, lambda r: bool(r["ok"]))
    out["n_without_misses"] = [r["vehicles"] for r in runs if r["ok"]]
    out["largest_n_without_app_misses"] = (
        largest_n(runs, lambda r: bool(r["ok_app"])) if classified else None
    )
    out["n_without_app_misses"] = [r["vehicles"] for r in runs if r["ok_app"]]
    # The stricter rule, by the time when every CPU was stalled at once (one unpinned canary).
    out["largest_n_without_app_misses_all_cpus"] = (
        largest_n(runs, lambda r: bool(r["ok_app"]) and r["misses_app_all_cpus"] == 0)
        if classified
        else None
    )
    out["machine"]["loadavg_after"] = list(os.getloadavg())
    _print_table(out, sys.stderr if args.json else sys.stdout)
    if args.json:
        print(json.dumps(out, indent=2))
    elif not own_dir:
        print(f"logs: {workdir}")
    return 0


def _print_scan(sb: dict[str, Any], file: TextIO) -> None:
    lat, tp = sb["latency_us"], sb["throughput"]
    print(
        f"scan messages ({sb['beams']} beams, {sb['bytes']} B, {sb['path']}): latency "
        f"p50 {lat['p50']} us p99 {lat['p99']} us max {lat['max']} us ({lat['count']} at "
        f"{lat['rate_hz']:.0f} Hz); burst {tp['received']}/{tp['sent']} received, "
        f"{tp['scans_per_s']} scans/s, {tp['mb_per_s']} MB/s",
        file=file,
        flush=True,
    )


def _print_run(r: dict[str, Any], file: TextIO) -> None:
    lat, sp, cpu = r["latency_ms"], r["setpoint_interval_p99_ms"], r["cpu_per_vehicle_pct"]
    print(
        f"N={r['vehicles']:>2}  window {r['window_s']:.0f} s  follow {r['vehicles_in_follow']}"
        f"/{r['vehicles']}  CPU/vehicle {cpu['mean']}% (max {cpu['max']}%; exact "
        f"{r['cpu_per_vehicle_exact_pct']['mean']}%)  router "
        f"{r['router_bench_process_cpu_pct']}%  machine {r['machine_busy_pct']}% (others "
        f"{r['machine_busy_others_pct']}%, stolen by the hypervisor "
        f"{r['machine_steal_pct']}%)  scan->setpoint p50 {lat['p50']} ms p99 "
        f"{lat['p99']} ms  setpoint p99 {sp['window_max']} ms (summary {sp['summary_max']})"
        f"  misses {r['deadline_misses']} ({r['miss_rate_pct']}%, "
        f"{r['vehicles_missing_deadline']} vehicles; host {r['misses_host']}, app "
        f"{r['misses_app']})  host stalls {_stall_text(r['host_stalls'])}  flying at end "
        f"{r['vehicles_flying_at_window_end']}/{r['vehicles']}"
        + (
            f"  left FOLLOW in the window: {r['vehicles_left_follow_in_window']}"
            if r.get("vehicles_left_follow_in_window")
            else ""
        )
        + (f"  aborted: {', '.join(map(str, r['aborted']))}" if r["aborted"] else ""),
        file=file,
        flush=True,
    )


def _stall_text(st: dict[str, Any]) -> str:
    if st.get("error"):
        return f"unknown ({st['error']})"
    cpus = ", ".join(f"CPU {c['cpu']} {c['gaps']}" for c in st.get("per_cpu", []))
    return (
        f"{st['gaps']} stalls on any CPU > {st['threshold_ms']:.0f} ms ({cpus}; "
        f"on all at once {st['all_cpus']['gaps']}; max {st['max_ms']} ms, "
        f"{st['stalled_pct']}% of the window)"
    )


def _print_table(out: dict[str, Any], file: TextIO) -> None:
    """Per N: deadline misses total / host / app, and the canaries' gaps."""
    print(
        f"deadline misses (interval > {out['deadline_miss_ms']:.0f} ms) by cause; host = "
        "within the deadline once the time stalled on any CPU (per-CPU canaries) is taken "
        "out; app(all) = the same with only the time stalled on every CPU at once",
        file=file,
    )
    print(
        "   N  misses  host   app  app(all)  gaps per CPU  any CPU  all CPUs  max gap ms"
        "  stalled %  policy",
        file=file,
    )
    for r in out["runs"]:
        st = r["host_stalls"]
        if st.get("error"):
            tail = f"  canaries: {st['error']}"
        else:
            per_cpu = "/".join(str(c["gaps"]) for c in st["per_cpu"])
            tail = (
                f"  {per_cpu:>12}  {st['gaps']:>7}  {st['all_cpus']['gaps']:>8}"
                f"  {st['max_ms'] if st['max_ms'] is not None else '-':>10}"
                f"  {st['stalled_pct']:>9}  {st['policy']}"
            )
        host = "-" if r["misses_host"] is None else r["misses_host"]
        app = "-" if r["misses_app"] is None else r["misses_app"]
        app_all = "-" if r.get("misses_app_all_cpus") is None else r["misses_app_all_cpus"]
        print(
            f"{r['vehicles']:>4}  {r['deadline_misses']:>6}  {host:>4}  {app:>4}  {app_all:>8}"
            + tail,
            file=file,
        )
    print(
        f"largest N without deadline misses (and none at a smaller N): "
        f"{out['largest_n_without_misses']}; sizes without: {out['n_without_misses']}",
        file=file,
    )
    print(
        f"largest N without app-caused misses (and none at a smaller N): "
        f"{out['largest_n_without_app_misses']}; sizes without: {out['n_without_app_misses']}",
        file=file,
        flush=True,
    )


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "_sim":
        raise SystemExit(_worker_main(sys.argv[2:]))
    if len(sys.argv) > 1 and sys.argv[1] == "_warm":
        raise SystemExit(_warm_main(sys.argv[2:]))
    if len(sys.argv) > 1 and sys.argv[1] == "_canary":
        raise SystemExit(_canary_main(sys.argv[2:]))
    _p = argparse.ArgumentParser(prog="fleet_bench")
    add_arguments(_p)
    raise SystemExit(run(_p.parse_args()))
