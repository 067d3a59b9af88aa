"""``coaa-bench soak``: mission after mission in one long-lived app process (printed figures).

``coaa-bench soak [--minutes 30] [--mission FILE] [--sample-s 2] [--json]``

A leak shows only in a process that lives through many flights, so the app under test is one
process, started once: ``python -m coaa_offboard.bench.soak_bench _app`` (:func:`_app_main`).
It reads one request per line on stdin and flies each with ``coaa-fly``'s own entry point
(:func:`coaa_offboard.app.cli.main`: MAVSDK to the mock over UDP, scans in and telemetry out
over Zenoh, flight log and ``summary.json`` written), then answers on a line of its own.
Around it the bench runs, as ``coaa-bench fleet`` does (docs/fleet.md):

- one Zenoh **router** (a ``mode: "router"`` session in the bench process, on
  ``tcp/127.0.0.1:<free port>``, multicast off); the app joins it as a client with the JSON5
  config the bench writes (``--zenoh-config``);
- per mission a fresh *sim worker* (``python -m coaa_offboard.bench.fleet_bench _sim``: a
  mock PX4 sending MAVLink to a free UDP port on 127.0.0.1 and the simulated rangefinder
  publishing the mission's world, a client of the router), stopped after the flight;
- one host-stall canary pinned to each CPU (``fleet_bench.start_canaries``) for the whole run.

Missions are flown until ``--minutes`` have passed (the last one started before then is
flown to its end). A sampler thread reads the app's ``/proc/<pid>/status`` (``VmRSS``,
``Threads``) and counts ``/proc/<pid>/fd`` every ``--sample-s``; one more sample is taken
between missions, after the app has answered and before the next request, when no flight's
resources should be held. Figures:

- **RSS**: between-mission RSS after the first mission (numba's compiled code and MAVSDK
  are loaded by then) and after the last, their difference, and the slope of a least-squares
  line through every sample from the end of the first mission on [MB/min].
- **Open files and threads**: before the first mission, after the first and after the last
  (between missions), and the largest in flight.
- **Deadline misses**: the intervals between consecutive ``command`` lines of each flight's
  log in FOLLOW longer than 2x the nominal 50 ms, classified ``host`` or ``app`` by
  :func:`coaa_offboard.bench.fleet_bench.classify_misses_by_cpu` against the canaries' gaps
  (the fleet bench's rule, not a copy of it).

The goals (issue 13): RSS growth < 20 MB over 30 minutes, no file or thread leak, no
app-caused deadline miss. The bench prints whether each was met; it asserts nothing.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import itertools
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import IO, Any, TextIO

import numpy as np

from coaa_offboard.bench import fleet_bench

DEFAULT_MISSION = fleet_bench.DEFAULT_MISSION
VEHICLE = "soak"
GOAL_RSS_GROWTH_MB = 20.0
DEADLINE_MS = fleet_bench.MISS_FACTOR * 1000.0 / fleet_bench.NOMINAL_RATE_HZ


# ------------------------------------------------------------------ the app process
def _app_main(argv: Sequence[str]) -> int:
    """Fly the missions asked for on stdin, one after the other, in this one process.

    Each stdin line is a JSON object ``{"mission": PATH, "connect": URL, "log_dir": DIR}``;
    it is flown with :func:`coaa_offboard.app.cli.main` (``--zenoh-config`` from the command
    line, ``--no-progress``) and answered on the original stdout with ``{"exit_code": N}``
    (or ``{"exit_code": null, "error": ...}`` if the flight raised). Anything the app prints
    goes to stderr. Exits 0 at end of input.
    """
    ap = argparse.ArgumentParser(prog="soak_bench _app")
    ap.add_argument("--zenoh-config", type=Path, required=True)
    args = ap.parse_args(argv)
    from coaa_offboard.app import cli

    # The replies keep the real stdout; the app's own prints go to stderr.
    reply = os.fdopen(os.dup(sys.stdout.fileno()), "w", encoding="utf-8")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    for line in sys.stdin:
        if not line.strip():
            continue
        req = json.loads(line)
        out: dict[str, Any]
        try:
            code = cli.main(
                [
                    str(req["mission"]),
                    "--connect", str(req["connect"]),
                    "--zenoh-config", str(args.zenoh_config),
                    "--log-dir", str(req["log_dir"]),
                    "--no-progress",
                ]
            )  # fmt: skip
            out = {"exit_code": code}
        except Exception as exc:  # reported to the bench, which counts the mission as failed
            out = {"exit_code": None, "error": f"{type(exc).__name__}: {exc}"}
        sys.stdout.flush()
        if os.environ.get("COAA_SOAK_GC"):  # diagnosis: a full collection after each flight
            import gc

            out["gc_collected"] = gc.collect()
        out["py_threads"] = sorted(t.name for t in threading.enumerate())
        out["zenoh_sessions_alive"] = _alive_sessions()
        out["py_allocated_blocks"] = sys.getallocatedblocks()
        out["py_objects_by_type"] = _objects_by_type()
        reply.write(json.dumps(out) + "\n")
        reply.flush()
    return 0


def _alive_sessions() -> int:
    """``zenoh.Session`` objects still in memory (no collection is forced: one only a
    reference cycle keeps is counted until Python's cyclic collector runs by itself)."""
    import gc

    import zenoh

    sessions = [o for o in gc.get_objects() if isinstance(o, zenoh.Session)]
    if os.environ.get("COAA_SOAK_REFERRERS") and sessions:
        _print_referrers(sessions[0])
    return len(sessions)


def _objects_by_type(top: int = 40) -> dict[str, int]:
    """The ``top`` most common types among the objects the garbage collector tracks."""
    import gc

    counts = collections.Counter(type(o).__name__ for o in gc.get_objects())
    return dict(counts.most_common(top))


def _print_referrers(obj: object, depth: int = 4) -> None:
    """What holds ``obj``, ``depth`` levels up, on stderr (``COAA_SOAK_REFERRERS=1``)."""
    import gc
    import types

    frontier = [(obj, "")]
    seen = {id(obj)}
    for level in range(depth):
        nxt: list[tuple[object, str]] = []
        for o, _ in frontier:
            for r in gc.get_referrers(o):
                if id(r) in seen or isinstance(r, types.FrameType) or r is frontier:
                    continue
                seen.add(id(r))
                desc = type(r).__name__
                if isinstance(r, dict):
                    desc += f" keys={list(r)[:8]}"
                elif isinstance(r, types.FunctionType | types.MethodType):
                    desc += f" {getattr(r, '__qualname__', '')}"
                elif isinstance(r, types.CellType):
                    desc += " cell"
                print(f"soak referrers L{level}: {desc} <- {type(o).__name__}", file=sys.stderr)
                nxt.append((r, desc))
        frontier = nxt[:12]


# ------------------------------------------------------------------------- sampling
@dataclass(frozen=True)
class ProcSample:
    """One reading of a process (``t_s`` on ``time.monotonic``)."""

    t_s: float
    rss_kb: int
    fds: int
    threads: int
    mission: int
    """Missions answered by the app so far."""
    between: bool
    """Taken between missions (the app idle), not in flight."""


def open_files(pid: int) -> collections.Counter[str]:
    """What ``pid``'s open fds point at (``socket:[N]`` counted as ``socket``, as are pipes
    and anonymous inodes; a deleted file under its old name), counted; empty if it is
    gone."""
    out: collections.Counter[str] = collections.Counter()
    with contextlib.suppress(FileNotFoundError, ProcessLookupError):
        for fd in os.listdir(f"/proc/{pid}/fd"):
            with contextlib.suppress(OSError):
                target = os.readlink(f"/proc/{pid}/fd/{fd}").removesuffix(" (deleted)")
                out[target.split(":[", 1)[0] if ":[" in target else target] += 1
    return out


def thread_names(pid: int) -> collections.Counter[str]:
    """``pid``'s threads by name (``/proc/<pid>/task/*/comm``), counted."""
    out: collections.Counter[str] = collections.Counter()
    with contextlib.suppress(FileNotFoundError, ProcessLookupError):
        for tid in os.listdir(f"/proc/{pid}/task"):
            with contextlib.suppress(OSError):
                out[Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()] += 1
    return out


def mapped_rss_kb(pid: int) -> dict[str, int]:
    """Resident memory of ``pid`` by kind of mapping [kB]: ``shm`` (``/dev/shm``, Zenoh's
    shared-memory segments), ``file`` (other files: libraries), ``anon`` (heap, stacks,
    anonymous maps), from ``/proc/<pid>/smaps``; empty if it is gone."""
    out = {"shm": 0, "file": 0, "anon": 0}
    kind = "anon"
    try:
        lines = Path(f"/proc/{pid}/smaps").read_text().splitlines()
    except (FileNotFoundError, ProcessLookupError):
        return {}
    for line in lines:
        head = line.split(maxsplit=5)
        if head and "-" in head[0] and len(head) >= 5:  # a mapping's header line
            path = head[5] if len(head) > 5 else ""
            kind = (
                "shm"
                if path.startswith("/dev/shm/")
                else "file"
                if path.startswith("/")
                else "anon"
            )
        elif line.startswith("Rss:"):
            out[kind] += int(line.split()[1])
    return out


def counter_diff(a: Mapping[str, int], b: Mapping[str, int]) -> dict[str, int]:
    """``b - a`` per key, the keys that changed only."""
    return {k: b.get(k, 0) - a.get(k, 0) for k in sorted({*a, *b}) if b.get(k, 0) != a.get(k, 0)}


def read_proc(pid: int) -> tuple[int, int, int] | None:
    """``(VmRSS [kB], open fds, threads)`` of ``pid``; None if it is gone."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        fds = len(os.listdir(f"/proc/{pid}/fd"))
    except (FileNotFoundError, ProcessLookupError):
        return None
    fields = dict(line.split(":", 1) for line in status.splitlines() if ":" in line)
    rss_kb = int(fields["VmRSS"].split()[0])
    threads = int(fields["Threads"])
    return rss_kb, fds, threads


class Sampler:
    """A thread that samples ``pid`` every ``every_s`` (and on :meth:`take`)."""

    def __init__(self, pid: int, every_s: float) -> None:
        self.pid = pid
        self.every_s = every_s
        self.samples: list[ProcSample] = []
        self.mission = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="soak-sampler", daemon=True)

    def start(self) -> Sampler:
        self._thread.start()
        return self

    def take(self, *, between: bool = False) -> ProcSample | None:
        got = read_proc(self.pid)
        if got is None:
            return None
        with self._lock:
            s = ProcSample(time.monotonic(), *got, mission=self.mission, between=between)
            self.samples.append(s)
        return s

    def _run(self) -> None:
        while not self._stop.wait(self.every_s):
            self.take()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)


def slope_per_min(t_s: Sequence[float], y: Sequence[float]) -> float | None:
    """Least-squares slope of ``y`` against ``t_s`` [unit of y per minute]; None if < 3 points
    or no time span."""
    if len(t_s) < 3 or max(t_s) - min(t_s) <= 0.0:
        return None
    t_min = (np.asarray(t_s, dtype=np.float64) - t_s[0]) / 60.0
    slope, _ = np.polyfit(t_min, np.asarray(y, dtype=np.float64), 1)
    return float(slope)


def resource_figures(samples: Sequence[ProcSample]) -> dict[str, Any]:
    """RSS growth, its slope and the fd/thread counts from the samples (see the module)."""
    between = [s for s in samples if s.between]
    before = next((s for s in samples if s.mission == 0), None)
    first = next((s for s in between if s.mission == 1), None)
    last = between[-1] if between else None
    fit = [s for s in samples if first is not None and s.t_s >= first.t_s]

    def mb(kb: int | None) -> float | None:
        return None if kb is None else round(kb / 1024.0, 2)

    slope = slope_per_min([s.t_s for s in fit], [s.rss_kb / 1024.0 for s in fit])
    growth = None if first is None or last is None else mb(last.rss_kb - first.rss_kb)
    out: dict[str, Any] = {
        "samples": len(samples),
        "samples_between_missions": len(between),
        "rss_mb": {
            "before_first_mission": mb(before.rss_kb if before else None),
            "after_first_mission": mb(first.rss_kb if first else None),
            "after_last_mission": mb(last.rss_kb if last else None),
            "growth_mb": growth,
            "slope_mb_per_min": None if slope is None else round(slope, 4),
            "fit_samples": len(fit),
            "fit_span_min": round((fit[-1].t_s - fit[0].t_s) / 60.0, 2) if fit else None,
            "max": mb(max(s.rss_kb for s in samples)) if samples else None,
            "between_missions": [mb(s.rss_kb) for s in between],
        },
    }
    for name in ("fds", "threads"):
        out[name] = {
            "before_first_mission": getattr(before, name) if before else None,
            "after_first_mission": getattr(first, name) if first else None,
            "after_last_mission": getattr(last, name) if last else None,
            "between_missions": [getattr(s, name) for s in between],
            "max_in_flight": max(
                (getattr(s, name) for s in samples if not s.between), default=None
            ),
        }
    return out


# ---------------------------------------------------------------------- flight logs
def follow_commands(log_path: Path) -> tuple[list[float], dict[str, Any]]:
    """``t_s`` of the ``command`` lines sent in FOLLOW, and a few facts of the flight."""
    follow = False
    cmd: list[float] = []
    states: list[str] = []
    for rec in fleet_bench._read_log(log_path):
        kind = rec.get("type")
        if kind == "state":
            states.append(str(rec.get("state")))
            follow = rec.get("state") == "follow"
        elif kind == "command" and follow:
            cmd.append(float(rec["t_s"]))
    return cmd, {"reached_follow": "follow" in states, "last_state": states[-1] if states else None}


def misses_of(cmd_s: Sequence[float]) -> list[tuple[float, float]]:
    """Intervals between consecutive commands longer than the deadline [s, s]."""
    deadline_s = DEADLINE_MS / 1000.0
    return [(a, b) for a, b in itertools.pairwise(cmd_s) if b - a > deadline_s]


# --------------------------------------------------------------------------- runner
@dataclass
class _App:
    proc: subprocess.Popen[str]
    stdin: IO[str]
    stdout: IO[str]


def _start_app(zconf: Path, log: Path) -> _App:
    cmd = [sys.executable, "-m", "coaa_offboard.bench.soak_bench", "_app"]
    with log.open("wb") as f:
        proc = subprocess.Popen(
            [*cmd, "--zenoh-config", str(zconf)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=f,
            text=True,
            start_new_session=True,
        )
    assert proc.stdin is not None and proc.stdout is not None
    return _App(proc, proc.stdin, proc.stdout)


def _set_shm(path: Path, enabled: bool) -> None:
    """Set ``transport/shared_memory/enabled`` in the bench's client config file."""
    head, _, body = path.read_text().partition("\n")
    conf = json.loads(body)
    conf.setdefault("transport", {})["shared_memory"] = {"enabled": enabled}
    path.write_text(f"{head}\n{json.dumps(conf)}")


def _stop_group(proc: subprocess.Popen[str]) -> None:
    """SIGTERM the app's process group if it still runs, then SIGKILL it; always reaps."""
    for sig, wait_s in ((signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        if proc.poll() is not None:
            break
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=wait_s)


def _read_reply(app: _App, timeout_s: float) -> dict[str, Any] | None:
    """The app's next reply line, or None on timeout or if it exited."""
    got: list[str] = []
    reader = threading.Thread(target=lambda: got.append(app.stdout.readline()), daemon=True)
    reader.start()
    reader.join(timeout_s)
    if not got or not got[0]:
        return None
    reply: dict[str, Any] = json.loads(got[0])
    return reply


def run_soak(
    *,
    minutes: float,
    mission: Path,
    workdir: Path,
    sample_s: float = 2.0,
    mission_timeout_s: float = 300.0,
    keep_logs: bool = False,
    zenoh_shm: bool | None = None,
) -> dict[str, Any]:
    """Fly missions for ``minutes`` in one app process; the figures (see the module).

    ``zenoh_shm``: set ``transport/shared_memory/enabled`` in the app's client config
    (None: Zenoh's default)."""
    from coaa_offboard.loopback import free_udp_port

    t_start = time.monotonic()
    load_start = Path("/proc/loadavg").read_text().split()[:3]
    mission_file = fleet_bench._vehicle_mission(
        mission, VEHICLE, workdir / "mission.yaml", return_leg=False
    )
    warm = fleet_bench.warm_cache(mission_file)
    max_s = minutes * 60.0 + mission_timeout_s + 120.0
    rows: list[dict[str, Any]] = []
    commands: list[list[float]] = []
    canaries: list[fleet_bench.Canary] = []
    canary_error: str | None = None
    app: _App | None = None
    sampler: Sampler | None = None
    window: tuple[float, float] = (t_start, t_start)
    empty: collections.Counter[str] = collections.Counter()
    first_detail = last_detail = (empty, empty)
    first_objects: dict[str, int] = {}
    last_objects: dict[str, int] = {}
    with fleet_bench._router() as (_router_session, endpoint):
        zconf = fleet_bench._client_config(workdir / "zenoh-client.json5", endpoint)
        if zenoh_shm is not None:
            _set_shm(zconf, zenoh_shm)
        try:
            try:
                canaries = fleet_bench.start_canaries(workdir, max_s, range(os.cpu_count() or 1))
            except RuntimeError as exc:
                canary_error = str(exc)  # misses stay unclassified
            app = _start_app(zconf, workdir / "app.log")
            time.sleep(1.0)  # its imports
            sampler = Sampler(app.proc.pid, sample_s)
            sampler.take(between=True)
            sampler.start()
            t0 = time.monotonic()
            window = (t0, t0)
            for k in itertools.count():
                if k > 0 and time.monotonic() - t0 >= minutes * 60.0:
                    break
                if app.proc.poll() is not None:
                    break
                port = free_udp_port()
                mdir = workdir / f"m{k:03d}"
                mdir.mkdir()
                sim = fleet_bench._spawn(
                    [
                        sys.executable, "-m", "coaa_offboard.bench.fleet_bench", "_sim",
                        "--mission", str(mission_file), "--mavlink-port", str(port),
                        "--zenoh-config", str(zconf), "--out", str(mdir / "scans.json"),
                        "--max-s", f"{mission_timeout_s + 30.0:.0f}", "--seed", str(k),
                    ],
                    mdir / "sim.log",
                )  # fmt: skip
                t_m = time.monotonic()
                try:
                    req = {
                        "mission": str(mission_file),
                        "connect": f"udpin://127.0.0.1:{port}",
                        "log_dir": str(mdir / "log"),
                    }
                    app.stdin.write(json.dumps(req) + "\n")
                    app.stdin.flush()
                    reply = _read_reply(app, mission_timeout_s)
                finally:
                    fleet_bench._signal(sim, signal.SIGTERM)
                    fleet_bench._reap(sim, 5.0)
                sampler.mission = k + 1
                sampler.take(between=True)
                detail = (open_files(app.proc.pid), thread_names(app.proc.pid))
                mapped = mapped_rss_kb(app.proc.pid)
                objects = {} if reply is None else dict(reply.get("py_objects_by_type") or {})
                if k == 0:
                    first_detail = detail
                    first_objects = objects
                last_detail = detail
                last_objects = objects
                cmd, facts = follow_commands(mdir / "log" / "flight.jsonl")
                commands.append(cmd)
                summary: dict[str, Any] = {}
                with contextlib.suppress(FileNotFoundError, json.JSONDecodeError):
                    summary = json.loads((mdir / "log" / "summary.json").read_text())
                rows.append(
                    {
                        "mission": k,
                        "wall_s": round(time.monotonic() - t_m, 1),
                        "exit_code": None if reply is None else reply.get("exit_code"),
                        "error": "no reply (timeout or app exited)"
                        if reply is None
                        else reply.get("error"),
                        "exit_reason": summary.get("exit_reason"),
                        "flight_time_s": summary.get("flight_time_s"),
                        "setpoints_follow": len(cmd),
                        "setpoint_p99_ms": summary.get("setpoint_interval", {}).get("p99_ms"),
                        "rss_kb_after": mapped,
                        "py_allocated_blocks_after": None
                        if reply is None
                        else reply.get("py_allocated_blocks"),
                        "py_threads_after": None if reply is None else reply.get("py_threads"),
                        "zenoh_sessions_alive_after": None
                        if reply is None
                        else reply.get("zenoh_sessions_alive"),
                        **facts,
                    }
                )
                if not keep_logs:
                    shutil.rmtree(mdir / "log", ignore_errors=True)
                if reply is None:
                    break
            window = (t0, time.monotonic())
        finally:
            if sampler is not None:
                sampler.stop()
            if app is not None:
                with contextlib.suppress(OSError):
                    app.stdin.close()
                with contextlib.suppress(subprocess.TimeoutExpired):
                    app.proc.wait(timeout=10.0)
                _stop_group(app.proc)
                app.stdout.close()
            for c in canaries:
                c.stop()
    return _figures(
        minutes=minutes,
        mission=mission,
        rows=rows,
        commands=commands,
        samples=sampler.samples if sampler is not None else [],
        canaries=canaries,
        canary_error=canary_error,
        window=window,
        extra={
            "warm_cache": warm,
            "sample_s": sample_s,
            "zenoh_shm": zenoh_shm,
            "app_exit_code": None if app is None else app.proc.returncode,
            "loadavg_start": load_start,
            "loadavg_end": Path("/proc/loadavg").read_text().split()[:3],
            "cpus": os.cpu_count(),
            # What the app held after the last mission and not after the first.
            "fds_added": counter_diff(first_detail[0], last_detail[0]),
            "threads_added": counter_diff(first_detail[1], last_detail[1]),
            # Python objects (gc-tracked, the most common types) after the last mission
            # minus after the first: a Python-level leak shows here, a native one does not.
            "py_objects_added": {
                k: v
                for k, v in sorted(
                    counter_diff(first_objects, last_objects).items(), key=lambda kv: -kv[1]
                )
                if v > 0
            },
            "open_files_after_first_mission": dict(first_detail[0]),
            "threads_after_first_mission": dict(first_detail[1]),
        },
    )


def _figures(
    *,
    minutes: float,
    mission: Path,
    rows: list[dict[str, Any]],
    commands: list[list[float]],
    samples: Sequence[ProcSample],
    canaries: Sequence[fleet_bench.Canary],
    canary_error: str | None,
    window: tuple[float, float],
    extra: Mapping[str, Any],
) -> dict[str, Any]:
    stalls = fleet_bench._canary_report(canaries, canary_error, window)
    gaps_by_cpu = stalls.pop("gaps_by_cpu", None)
    misses = [m for cmd in commands for m in misses_of(cmd)]
    causes = (
        fleet_bench.classify_misses_by_cpu(misses, gaps_by_cpu, DEADLINE_MS / 1000.0)
        if gaps_by_cpu is not None
        else None
    )
    res = resource_figures(samples)
    host = None if causes is None else sum(c.cause == "host" for c in causes)
    app = None if causes is None else sum(c.cause == "app" for c in causes)
    growth = res["rss_mb"]["growth_mb"]
    fds, threads = res["fds"], res["threads"]
    n_ok = sum(r["exit_code"] == 0 for r in rows)
    goals = {
        "rss_growth_mb": {"value": growth, "goal": f"< {GOAL_RSS_GROWTH_MB:g}",
                          "met": None if growth is None else growth < GOAL_RSS_GROWTH_MB},
        "fd_leak": {"value": [fds["after_first_mission"], fds["after_last_mission"]],
                    "goal": "after last mission <= after first",
                    "met": None if fds["after_last_mission"] is None
                    else fds["after_last_mission"] <= fds["after_first_mission"]},
        "thread_leak": {"value": [threads["after_first_mission"], threads["after_last_mission"]],
                        "goal": "after last mission <= after first",
                        "met": None if threads["after_last_mission"] is None
                        else threads["after_last_mission"] <= threads["after_first_mission"]},
        "app_deadline_misses": {"value": app, "goal": "0",
                                "met": None if app is None else app == 0},
    }  # fmt: skip
    return {
        "minutes": minutes,
        "mission": str(mission),
        "duration_s": round(window[1] - window[0], 1),
        "missions_flown": len(rows),
        "missions_ok": n_ok,
        "missions_failed": len(rows) - n_ok,
        **res,
        "deadline_ms": DEADLINE_MS,
        "setpoints_follow": sum(len(c) for c in commands),
        "deadline_misses": len(misses),
        "misses_host": host,
        "misses_app": app,
        "misses_app_all_cpus": (
            None if causes is None else sum(c.cause_all_cpus == "app" for c in causes)
        ),
        "misses": [
            {
                "start_s": round(a, 4),
                "interval_ms": round((b - a) * 1000.0, 1),
                "cause": None if causes is None else causes[i].cause,
                "stalled_ms": None if causes is None else round(causes[i].stalled_s * 1000.0, 1),
            }
            for i, (a, b) in enumerate(misses)
        ],
        "host_stalls": stalls,
        "goals": goals,
        "missions": rows,
        **extra,
    }


# ------------------------------------------------------------------------------ CLI
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--minutes", type=float, default=30.0, help="fly missions this long (default 30)"
    )
    parser.add_argument(
        "--mission",
        type=Path,
        default=DEFAULT_MISSION,
        help="a mission with a sim section (default missions/random_blocks.yaml)",
    )
    parser.add_argument(
        "--sample-s", type=float, default=2.0, help="sampling period of the app [s] (default 2)"
    )
    parser.add_argument(
        "--mission-timeout-s",
        type=float,
        default=300.0,
        help="give up on a mission after this long [s] (default 300)",
    )
    parser.add_argument("--workdir", type=Path, help="keep the run's files here")
    parser.add_argument(
        "--keep-logs", action="store_true", help="keep every flight's log (default: deleted)"
    )
    parser.add_argument(
        "--zenoh-shm",
        choices=("default", "on", "off"),
        default="default",
        help="Zenoh shared memory in the app's and sim's client config (default: Zenoh's)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")


class _Terminated(Exception):
    pass


def _on_sigterm(signum: int, frame: FrameType | None) -> None:
    raise _Terminated


def run(args: argparse.Namespace) -> int:
    if not args.minutes > 0:
        print(f"coaa-bench soak: --minutes: expected > 0, got {args.minutes:g}", file=sys.stderr)
        return 2
    if not 0.1 <= args.sample_s <= 60.0:
        print(f"coaa-bench soak: --sample-s: expected 0.1-60, got {args.sample_s:g}",
              file=sys.stderr)  # fmt: skip
        return 2
    if not args.mission.is_file():
        print(f"coaa-bench soak: --mission: {args.mission}: file not found", file=sys.stderr)
        return 2
    from coaa_offboard.errors import ConfigError
    from coaa_offboard.mission import load_mission

    try:
        if load_mission(args.mission).sim is None:
            raise ConfigError("sim: the soak needs a sim section with the world")
    except ConfigError as exc:
        print(f"coaa-bench soak: --mission: {args.mission}: {exc}", file=sys.stderr)
        return 2
    keep = args.workdir is not None
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="coaa-soak-"))
    workdir.mkdir(parents=True, exist_ok=True)
    old = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        out = run_soak(
            minutes=args.minutes,
            mission=args.mission,
            workdir=workdir,
            sample_s=args.sample_s,
            mission_timeout_s=args.mission_timeout_s,
            keep_logs=args.keep_logs,
            zenoh_shm={"default": None, "on": True, "off": False}[args.zenoh_shm],
        )
    except (_Terminated, KeyboardInterrupt):
        print("coaa-bench soak: stopped", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, old)
        if not keep:
            shutil.rmtree(workdir, ignore_errors=True)
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        _print(out, sys.stdout)
    return 0


def _print(out: Mapping[str, Any], file: TextIO) -> None:
    rss, fds, th = out["rss_mb"], out["fds"], out["threads"]
    print(
        f"soak {out['duration_s']:.0f} s: missions {out['missions_flown']} "
        f"({out['missions_ok']} ok)\n"
        f"  RSS after first mission {rss['after_first_mission']} MB, after last "
        f"{rss['after_last_mission']} MB: growth {rss['growth_mb']} MB, slope "
        f"{rss['slope_mb_per_min']} MB/min ({rss['fit_samples']} samples)\n"
        f"  fds {fds['before_first_mission']} -> {fds['after_first_mission']} -> "
        f"{fds['after_last_mission']} (max in flight {fds['max_in_flight']}); threads "
        f"{th['before_first_mission']} -> {th['after_first_mission']} -> "
        f"{th['after_last_mission']} (max in flight {th['max_in_flight']})\n"
        f"  deadline misses (> {out['deadline_ms']:.0f} ms) {out['deadline_misses']} of "
        f"{out['setpoints_follow']} setpoints: host {out['misses_host']}, app "
        f"{out['misses_app']}",
        file=file,
    )
    for name, g in out["goals"].items():
        verdict = {True: "met", False: "NOT met", None: "n/a"}[g["met"]]
        print(f"  goal {name}: {g['value']} (goal {g['goal']}): {verdict}", file=file)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m coaa_offboard.bench.soak_bench _app`` (the app process)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["_app"]:
        return _app_main(argv[1:])
    print("usage: coaa-bench soak [--minutes M] [--json]", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
