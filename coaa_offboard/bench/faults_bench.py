"""``coaa-bench faults [--px4-dir DIR] [--json] [--only NAMES] [--jobs N]``: the fault matrix.

Each row flies a straight 110 m leg at 5 m/s cruise (or a mission built for the fault) with
coaa-fly against the mock PX4 and the simulated rangefinder, really networked (MAVSDK over
UDP, scans over Zenoh), injects one fault once the vehicle flies FOLLOW at cruise speed, and
judges what happened from the mock's ground truth and the flight's own records:

``fault``, ``injected_at_s`` (after the app started), ``speed_at_injection_m_s`` (truth),
``detected`` / ``detection_s`` (the app's first alarm event in flight.jsonl after the
injection, or its abort; for a killed app, PX4 leaving OFFBOARD), ``response`` (the app's
exit and the PX4 modes after the injection), ``stale_travel_m`` (truth: farthest horizontal
distance from the injection point until the vehicle was at rest; None when the app kept
commanding and the mission went on), ``final_mode``, ``collisions`` and
``min_clearance_m`` (truth against the world, moving obstacle included), ``log_complete``
(flight.jsonl and summary.json written and parseable). Rows that cannot run get
``skipped`` with the reason.

Rows run in worker processes, at most ``--jobs`` (2) at a time. Most rows run coaa-fly in the
worker (``run_flight``); the app SIGKILL and SIGINT rows run ``coaa-fly --connect`` as a child
process against the worker's mock, which outlives it. ``--px4-dir`` runs the rows that make
sense on PX4 SITL instead (:mod:`coaa_offboard.bench.faults_sitl`).
"""

from __future__ import annotations

import argparse
import asyncio
import concurrent.futures
import json
import math
import multiprocessing
import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
import traceback
from collections.abc import Awaitable, Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.sim.world import World

CRUISE_M_S = 5.0
TRIGGER_M_S = 4.5
"""Faults are injected once the true horizontal speed reaches this in FOLLOW [m/s]."""
REST_M_S = 0.3
"""Below this true horizontal speed the vehicle is at rest [m/s]."""
DETECT_WINDOW_S = 15.0
"""An alarm later than this after the injection is not its detection (it is listed as
``late_alarm``), and a vehicle still moving this long after it flew on [s]."""
OBSERVE_AFTER_S = 6.0
"""The mock keeps flying this long after the app exits (what PX4 does next) [s]."""
BENIGN_EVENTS = frozenset(
    {
        "astar", "planner", "home", "takeoff_short", "px4_failsafe_params", "at_rest",
        "jit_warmup", "not_at_rest",
    }
)  # fmt: skip
"""flight.jsonl events that are not an alarm (everything else after an injection is)."""


# -- worlds and missions ----------------------------------------------------------------------


OBSTACLE_NE_M = (70.0, 0.5, 1.5)
"""A disc (north, east, radius) [m] on the route, 70 m out: a frozen or lost sensor must not
fly into it."""


def open_world(north_m: float = 130.0, east_m: float = 30.0, posts: bool = False) -> World:
    """A flat world from (-15, -15) [m], 0.25 m cells, with the disc :data:`OBSTACLE_NE_M`;
    ``posts``: and two rows of 0.3 m posts 5 m either side of the route, every 8 m (an
    estate's trunks: the rangefinder always has returns)."""
    res = 0.25
    spec = GridSpec(-15.0, -15.0, res, int((north_m + 30) / res), int((east_m + 30) / res))
    ii, jj = np.meshgrid(np.arange(spec.n_rows), np.arange(spec.n_cols), indexing="ij")
    n, e = spec.cell_to_world(ii, jj)
    dn, de, r = OBSTACLE_NE_M
    blocked = np.hypot(n - dn, e - de) <= r
    if posts:
        for pn in np.arange(6.0, north_m - 20.0, 8.0):
            for pe in (-5.0, 5.0):
                blocked |= np.hypot(n - pn, e - pe) <= 0.3
    name = "faults-posts" if posts else "faults-open"
    return World(name, spec, blocked, (0.0, 0.0), (north_m - 10.0, 0.0))


FENCE_NE_M = (
    (-5.0, -10.0), (60.0, -10.0), (60.0, 10.0), (30.0, 10.0),
    (30.0, -3.0), (20.0, -3.0), (20.0, 10.0), (-5.0, 10.0),
)  # fmt: skip
"""A C-shaped geofence: the waypoint (50, 0) is inside, the straight route from the take-off
point crosses the notch (north 20-30 m, east -3 to 10 m) that is outside it."""


def mission_yaml(*, north_m: float = 110.0, geofence: bool = False) -> str:
    """One straight leg north at :data:`CRUISE_M_S`, 2.5 m up, landing at the end."""
    fence = ""
    if geofence:
        fence = "geofence:\n" + "".join(
            f"  - {{north_m: {n}, east_m: {e}}}\n" for n, e in FENCE_NE_M
        )
    text = textwrap.dedent(
        f"""\
        version: 1
        name: faults_leg
        frame: local_ned
        altitude_m: 2.5
        cruise_speed_m_s: {CRUISE_M_S}
        v_max_m_s: {CRUISE_M_S}
        acceptance_radius_m: 1.0
        end_action: land
        waypoints:
          - {{north_m: {north_m}, east_m: 0.0}}
        failsafe: {{on_sensor_loss: hold, on_link_loss: rtl, on_signal: hold}}
        """
    )
    return text + fence


# -- what was seen ----------------------------------------------------------------------------


@dataclass
class Track:
    """Ground truth sampled at ~100 Hz: monotonic time [s], NED position [m], horizontal
    speed [m/s], altitude above the take-off point [m], PX4 mode name."""

    t: list[float] = field(default_factory=list)
    p: list[tuple[float, float, float]] = field(default_factory=list)
    speed: list[float] = field(default_factory=list)
    alt: list[float] = field(default_factory=list)
    mode: list[str] = field(default_factory=list)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def add(self, t_s: float, p: Any, v: Any, alt_m: float, mode: str) -> None:
        with self._lock:
            self.t.append(t_s)
            self.p.append((float(p[0]), float(p[1]), float(p[2])))
            self.speed.append(float(math.hypot(float(v[0]), float(v[1]))))
            self.alt.append(float(alt_m))
            self.mode.append(mode)

    def arrays(self) -> tuple[np.ndarray[Any, Any], ...]:
        with self._lock:
            return (
                np.asarray(self.t, dtype=float),
                np.asarray(self.p, dtype=float).reshape(-1, 3),
                np.asarray(self.speed, dtype=float),
                np.asarray(self.alt, dtype=float),
                np.asarray(self.mode, dtype=object),
            )

    def latest_speed(self) -> float:
        with self._lock:
            return self.speed[-1] if self.speed else 0.0


class Sampler:
    """A thread feeding a :class:`Track` from ``read() -> (p, v, alt, mode) | None``."""

    def __init__(self, read: Callable[[], tuple[Any, Any, float, str] | None]) -> None:
        self.track = Track()
        self._read = read
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="faults-truth", daemon=True)

    def start(self) -> Sampler:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)

    def _run(self) -> None:
        while not self._stop.wait(0.01):
            try:
                got = self._read()
            except RuntimeError:
                return
            if got is not None:
                self.track.add(time.monotonic(), *got)


@dataclass
class Marks:
    """Times (monotonic [s]) and facts a row's injection noted."""

    app_start_s: float = math.nan
    inject_s: float = math.nan
    speed_m_s: float = math.nan
    notes: list[str] = field(default_factory=list)
    detected_by_px4: bool = False
    fence: bool = False
    mover: Any = None
    world_offset_ne_m: tuple[float, float] = (0.0, 0.0)


@dataclass
class FaultRow:
    """One row of the matrix (see the module docstring)."""

    fault: str
    injected_at_s: float | None = None
    speed_at_injection_m_s: float | None = None
    detected: bool | None = None
    detection_s: float | None = None
    response: str = ""
    stale_travel_m: float | None = None
    final_mode: str | None = None
    collisions: int | None = None
    min_clearance_m: float | None = None
    log_complete: bool | None = None
    exit_reason: str | None = None
    exit_code: int | None = None
    target: str = "mock"
    extra: dict[str, Any] = field(default_factory=dict)
    skipped: str | None = None
    error: str | None = None

    def as_json(self) -> dict[str, Any]:
        out = asdict(self)
        if out["skipped"] is None:
            del out["skipped"]
        if out["error"] is None:
            del out["error"]
        return out


def read_log(log_dir: Path) -> tuple[list[dict[str, Any]], dict[str, Any] | None, bool]:
    """flight.jsonl records, summary.json (None if absent or unreadable), and whether both
    were written and parse (every line of flight.jsonl)."""
    records: list[dict[str, Any]] = []
    complete = True
    try:
        lines = (log_dir / "flight.jsonl").read_text(encoding="utf-8").splitlines()
    except OSError:
        lines, complete = [], False
    for line in lines:
        try:
            records.append(json.loads(line))
        except ValueError:
            complete = False
    summary: dict[str, Any] | None
    try:
        summary = json.loads((log_dir / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        summary, complete = None, False
    return records, summary, complete and bool(records)


def rebuilt_summary(log_dir: Path) -> dict[str, Any]:
    """What ``coaa-summary`` rebuilds from a flight.jsonl without a summary (nothing is
    written): its exit reason and message, or the error."""
    try:
        from coaa_offboard.app.flightlog import rebuild_summary

        s = rebuild_summary(log_dir / "flight.jsonl")
    except (ImportError, OSError, ValueError) as exc:
        return {"error": f"{type(exc).__name__}: {exc}"}
    return {"exit_reason": s.get("exit_reason"), "message": s.get("message")}


def first_alarm(
    records: list[dict[str, Any]], after_s: float, *, names: frozenset[str] | None = None
) -> dict[str, Any] | None:
    """The first flight.jsonl event at or after ``after_s`` that is not benign (or, with
    ``names``, whose name is one of them)."""
    for r in records:
        if r.get("type") != "event" or r.get("t_s", -math.inf) < after_s:
            continue
        name = r.get("name")
        if (name in names) if names is not None else (name not in BENIGN_EVENTS):
            return r
    return None


def replan_event(records: list[dict[str, Any]], after_s: float) -> dict[str, Any] | None:
    """The first planner replan (a blocked leg or path) at or after ``after_s``."""
    for r in records:
        what = str(r.get("what", ""))
        if r.get("name") == "planner" and what.startswith("replan") and r["t_s"] >= after_s:
            return r
    return None


def _event_name(r: dict[str, Any]) -> str:
    return str(r.get("name", r.get("event", "?")))


def mode_sequence(modes: np.ndarray[Any, Any]) -> list[str]:
    """Modes in order of appearance, repeats collapsed."""
    out: list[str] = []
    for m in modes:
        if not out or out[-1] != m:
            out.append(str(m))
    return out


def point_in_polygon(n: float, e: float, poly: tuple[tuple[float, float], ...]) -> bool:
    inside = False
    k = len(poly) - 1
    for i in range(len(poly)):
        (ni, ei), (nk, ek) = poly[i], poly[k]
        if (ei > e) != (ek > e) and n < (nk - ni) * (e - ei) / (ek - ei) + ni:
            inside = not inside
        k = i
    return inside


def distance_outside_m(n: float, e: float, poly: tuple[tuple[float, float], ...]) -> float:
    """How far a point lies outside the polygon [m] (0 inside)."""
    if point_in_polygon(n, e, poly):
        return 0.0
    best = math.inf
    for i in range(len(poly)):
        a, b = np.asarray(poly[i - 1]), np.asarray(poly[i])
        ab = b - a
        u = float(np.clip(np.dot(np.array([n, e]) - a, ab) / float(np.dot(ab, ab)), 0.0, 1.0))
        best = min(best, float(np.hypot(*(np.array([n, e]) - (a + u * ab)))))
    return best


def judge(
    name: str,
    marks: Marks,
    track: Track,
    log_dir: Path,
    *,
    world: World | None,
    static_truth: tuple[int, float] | None,
    exit_reason: str | None,
    exit_code: int | None,
    message: str,
    preflight: bool = False,
) -> FaultRow:
    """A :class:`FaultRow` from what the row saw."""
    records, summary, complete = read_log(log_dir)
    row = FaultRow(name, exit_reason=exit_reason, exit_code=exit_code, log_complete=complete)
    t, p, speed, alt, modes = track.arrays()
    t_inj = marks.inject_s
    if not math.isfinite(t_inj) or t.size == 0:
        row.error = "the fault was never injected" if t.size else "no ground truth sampled"
        row.response = message
        return row
    row.injected_at_s = round(t_inj - marks.app_start_s, 2)
    row.speed_at_injection_m_s = round(marks.speed_m_s, 2)
    k0 = min(int(np.searchsorted(t, t_inj)), t.size - 1)
    after = t >= t_inj
    seq = mode_sequence(modes[after])
    row.final_mode = str(modes[-1])
    # Detection.
    if preflight:
        alarm = first_alarm(records, t_inj, names=frozenset({"abort"}))
    elif marks.mover is not None:
        alarm = replan_event(records, t_inj)
    elif marks.fence:
        # The fence is known before the flight: the planner routing around it (an A* plan
        # after FOLLOW began) or any fence event is its detection.
        fence_events = {_event_name(r) for r in records if "fence" in _event_name(r)}
        alarm = first_alarm(records, t_inj, names=frozenset({"astar", *fence_events}))
    else:
        alarm = first_alarm(records, t_inj)
    if alarm is not None and float(alarm["t_s"]) - t_inj > DETECT_WINDOW_S:
        row.extra["late_alarm"] = {
            "after_s": round(float(alarm["t_s"]) - t_inj, 2), "name": _event_name(alarm),
        }  # fmt: skip
        alarm = None
    if marks.detected_by_px4:
        left = np.nonzero(after & (modes != "OFFBOARD"))[0]
        row.detected = left.size > 0
        row.detection_s = round(float(t[left[0]] - t_inj), 3) if left.size else None
    elif marks.mover is not None and alarm is None:
        # The vector field swerves without a replan: the first time the vehicle left the
        # route (its east at the injection) by more than 1 m.
        swerve = np.nonzero(after & (np.abs(p[:, 1] - p[k0, 1]) > 1.0))[0]
        row.detected = swerve.size > 0
        row.detection_s = round(float(t[swerve[0]] - t_inj), 3) if swerve.size else None
        row.extra["alarm"] = "left the route by > 1 m (avoidance)" if swerve.size else None
    elif alarm is not None:
        row.detected = True
        row.detection_s = round(float(alarm["t_s"]) - t_inj, 3)
        row.extra["alarm"] = _event_name(alarm) + (
            f" ({alarm['what']})" if alarm.get("what") else ""
        )
    else:
        row.detected = False
    row.extra["events_after"] = sorted(
        {_event_name(r) for r in records if r.get("type") == "event" and r["t_s"] >= t_inj}
    )
    # Travel after the fault until at rest (a stop is the expected response).
    if exit_reason != "mission_complete" and not preflight:
        rest = np.nonzero((t >= t_inj + 0.3) & (speed < REST_M_S))[0]
        k1 = int(rest[0]) if rest.size else t.size - 1
        d = np.hypot(p[k0 : k1 + 1, 0] - p[k0, 0], p[k0 : k1 + 1, 1] - p[k0, 1])
        row.extra["at_rest_after_s"] = round(float(t[k1] - t_inj), 2) if rest.size else None
        if rest.size and t[k1] - t_inj <= DETECT_WINDOW_S and d.size:
            row.stale_travel_m = round(float(d.max()), 2)
        else:
            row.extra["flew_on"] = True  # not stopped by the fault: no stale travel
        if row.detection_s is not None:
            kd = min(int(np.searchsorted(t, t_inj + row.detection_s)), k1)
            dd = np.hypot(p[kd : k1 + 1, 0] - p[kd, 0], p[kd : k1 + 1, 1] - p[kd, 1])
            row.extra["travel_after_detection_m"] = round(float(dd.max()), 2) if dd.size else None
        later = np.hypot(p[k0:, 0] - p[k0, 0], p[k0:, 1] - p[k0, 1])
        row.extra["max_distance_to_end_m"] = round(float(later.max()), 2)
        row.extra["climb_m"] = round(float(alt[k0:].max() - alt[k0]), 2)
    elif preflight:
        row.extra["max_horizontal_m"] = round(float(np.hypot(p[:, 0], p[:, 1]).max()), 2)
        row.extra["max_altitude_m"] = round(float(alt.max()), 2)
    # Clearance: the static world (the stack's truth watcher) and any moving obstacle.
    collisions, clearance = static_truth if static_truth is not None else (0, math.inf)
    if marks.mover is not None:
        off = marks.world_offset_ne_m
        air = alt > 0.3
        c = np.array(
            [
                marks.mover.clearance_m(n + off[0], e + off[1], ts)
                for (n, e, _), ts in zip(p[air], t[air], strict=True)
            ]
        )
        if c.size:
            from coaa_offboard.sim.vehicle import VehicleParams

            radius = VehicleParams().radius_m
            inside = c < radius
            collisions += int(np.count_nonzero(inside[1:] & ~inside[:-1]) + int(inside[0]))
            clearance = min(clearance, float(c.min()))
            row.extra["moving_obstacle_clearance_m"] = round(float(c.min()), 3)
    row.collisions = collisions
    row.min_clearance_m = round(clearance, 3) if math.isfinite(clearance) else None
    if marks.fence:
        out = [distance_outside_m(n, e, FENCE_NE_M) for n, e, _ in p[alt > 0.3]]
        row.extra["fence_breach_m"] = round(max(out), 2) if out else 0.0
    if summary is not None:
        row.extra["summary_exit_reason"] = summary.get("exit_reason")
    np.savez_compressed(
        log_dir / "truth.npz", t_s=t - t_inj, ned_m=p, speed_m_s=speed, alt_m=alt,
        mode=modes.astype(str),
    )  # fmt: skip
    if records:
        row.extra["log_last_t_s"] = round(float(records[-1].get("t_s", math.nan)) - t_inj, 3)
    row.extra["modes_after"] = seq
    row.extra["notes"] = marks.notes
    what = f"{exit_reason} (exit {exit_code})" if exit_reason else f"exit {exit_code}"
    row.response = f"{what}: {message}"[:300] + f" | PX4 {' > '.join(seq)}"
    return row


# -- the rows ---------------------------------------------------------------------------------

Inject = Callable[[Any, Any, Marks], Awaitable[None]]
"""``(executor, stack, marks)`` -> None: waits for cruise, injects, notes the time."""


async def _until(pred: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        await asyncio.sleep(0.02)
    return False


def _speed(mock: Any) -> float:
    v = mock.velocity_ned_m_s
    return float(math.hypot(float(v[0]), float(v[1])))


async def _at_cruise(ex: Any, stack: Any, marks: Marks) -> None:
    from coaa_offboard.app.executor import State

    mock = stack.mock
    ok = await _until(lambda: ex.state is State.FOLLOW and _speed(mock) >= TRIGGER_M_S, 60.0)
    if not ok:
        marks.notes.append(f"never reached {TRIGGER_M_S} m/s in FOLLOW; injected anyway")
    marks.speed_m_s = _speed(mock)
    marks.inject_s = time.monotonic()


def _mid_flight(act: Callable[[Any, Any, Marks], None]) -> Inject:
    async def inject(ex: Any, stack: Any, marks: Marks) -> None:
        await _at_cruise(ex, stack, marks)
        act(ex, stack, marks)

    return inject


async def _link_loss(ex: Any, stack: Any, marks: Marks) -> None:
    await _at_cruise(ex, stack, marks)
    stack.mock.lose_link(3.0)


async def _packet_loss(ex: Any, stack: Any, marks: Marks) -> None:
    await _at_cruise(ex, stack, marks)
    stack.mock.set_packet_loss(30.0)


async def _latency(ex: Any, stack: Any, marks: Marks) -> None:
    await _at_cruise(ex, stack, marks)
    stack.mock.set_latency(0.3)
    marks.notes.append("0.3 s added each way")


async def _gps_lost(ex: Any, stack: Any, marks: Marks) -> None:
    """PX4's EKF2 dead-reckons for EKF2_NOAID_TOUT (5 s) after the last GPS fusion, then
    declares the horizontal solution invalid (the position-lost failsafe)."""
    await _at_cruise(ex, stack, marks)
    marks.notes.append(
        "modelled: estimate kept EKF2_NOAID_TOUT 5 s (dead reckoning, no drift modelled), "
        "then position lost"
    )
    await asyncio.sleep(5.0)
    stack.mock.lose_position()


async def _rangefinder(fault: str, ex: Any, stack: Any, marks: Marks) -> None:
    await _at_cruise(ex, stack, marks)
    if fault == "silent":
        stack.node.pause()
    else:
        stack.node.set_fault(fault)


async def _planner_freeze(ex: Any, stack: Any, marks: Marks) -> None:
    await _at_cruise(ex, stack, marks)
    ex.planner.hang.set()


async def _loop_freeze(ex: Any, stack: Any, marks: Marks) -> None:
    await _at_cruise(ex, stack, marks)
    time.sleep(3.0)  # noqa: ASYNC251 - the point: the whole loop freezes


async def _moving_obstacle(ex: Any, stack: Any, marks: Marks) -> None:
    from coaa_offboard.sim.rangefinder_node import MovingDisc

    await _at_cruise(ex, stack, marks)
    n, e, _ = stack.mock.position_ned_m
    off = stack.node.offset_ne_m
    marks.world_offset_ne_m = off
    # 25 m ahead and 7.5 m to the side, walking across at 1.5 m/s: it is on the route
    # (within 1 m of it) after ~4.3 s, when the vehicle at cruise would be ~3.5 m short of it.
    disc = MovingDisc(
        (n + off[0] + 25.0, e + off[1] + 7.5), (0.0, -1.5), 0.5, time.monotonic(), 10.0
    )
    stack.node.add_mover(disc)
    marks.mover = disc
    marks.notes.append("disc r 0.5 m, 25 m ahead, 7.5 m east, walking west at 1.5 m/s")


async def _pilot_takeover(ex: Any, stack: Any, marks: Marks) -> None:
    from coaa_offboard.mock import Px4Mode

    await _at_cruise(ex, stack, marks)
    stack.mock.pilot_override(Px4Mode.HOLD)
    marks.notes.append("mock: the mode switched to HOLD by the user (a GCS mode change)")


async def _battery(percent: float, ex: Any, stack: Any, marks: Marks) -> None:
    await _at_cruise(ex, stack, marks)
    stack.mock.set_battery(percent)
    marks.notes.append(f"battery set to {percent:g} %")


async def _fence(ex: Any, stack: Any, marks: Marks) -> None:
    from coaa_offboard.app.executor import State

    await _until(lambda: ex.state is State.FOLLOW, 60.0)
    marks.inject_s = time.monotonic()
    marks.speed_m_s = _speed(stack.mock)
    marks.fence = True
    marks.notes.append("C-shaped geofence; the straight route to (50, 0) crosses its notch")


@dataclass(frozen=True)
class Scenario:
    """How a row flies: an in-process injection, a PX4 pre-flight refusal, or a signal to
    coaa-fly as a child process."""

    name: str
    inject: Inject | None = None
    before: Callable[[Any], None] | None = None
    signal_name: str | None = None
    hang_planner: bool = False
    geofence: bool = False
    north_m: float = 110.0
    posts: bool = False
    """Fly between rows of posts (:func:`open_world`)."""


def _deny(stack: Any) -> None:
    stack.mock.deny_arming()


def _reject(stack: Any) -> None:
    stack.mock.reject_offboard()


def _bind(fn: Callable[..., Awaitable[None]], arg: Any) -> Inject:
    async def inject(ex: Any, stack: Any, marks: Marks) -> None:
        await fn(arg, ex, stack, marks)

    return inject


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario("link-loss-3s", _link_loss),
        Scenario("packet-loss-30pct", _packet_loss),
        Scenario("latency-300ms", _latency),
        Scenario("arming-denied", before=_deny),
        Scenario("offboard-rejected", before=_reject),
        Scenario("pilot-takeover", _pilot_takeover),
        Scenario("position-lost", _mid_flight(lambda ex, st, m: st.mock.lose_position())),
        Scenario("gps-lost", _gps_lost),
        Scenario("rangefinder-silent", _bind(_rangefinder, "silent")),
        Scenario("rangefinder-garbage", _bind(_rangefinder, "garbage")),
        # Frozen in open ground, a scan with no return looks the same from anywhere: between
        # posts, as in an estate, the repeat is told by its content.
        Scenario("rangefinder-frozen", _bind(_rangefinder, "frozen"), posts=True),
        Scenario("planner-freeze", _planner_freeze, hang_planner=True),
        Scenario("event-loop-freeze", _loop_freeze),
        Scenario("app-sigkill", signal_name="SIGKILL"),
        Scenario("app-sigint", signal_name="SIGINT"),
        Scenario("low-battery", _bind(_battery, 14.0)),
        Scenario("critical-battery", _bind(_battery, 6.0)),
        Scenario("battery-emergency", _bind(_battery, 4.0)),
        Scenario("waypoint-towards-fence", _fence, geofence=True, north_m=50.0),
        Scenario("moving-obstacle-1.5ms", _moving_obstacle),
    )
}
MOCK_ROWS = tuple(SCENARIOS)


class HangingPlanner:
    """A planner whose ``step`` blocks while ``hang`` is set (the planner-freeze row)."""

    def __init__(self, inner: Any) -> None:
        self._inner = inner
        self.hang = threading.Event()
        self.release = threading.Event()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)

    @property
    def done(self) -> bool:
        return bool(self._inner.done)

    def step(self, state: Any, scan: Any, now_s: float, scan_pose: Any = None) -> Any:
        if self.hang.is_set():
            self.release.wait(30.0)
        return self._inner.step(state, scan, now_s, scan_pose)


# -- running a row on the mock ----------------------------------------------------------------


def _mock_sampler(mock: Any) -> Sampler:
    def read() -> tuple[Any, Any, float, str]:
        s = mock.vehicle_state
        return s.position_ned_m, s.velocity_ned_m_s, mock.altitude_m, mock.mode.name

    return Sampler(read).start()


def _stack(mission: Any, world: World) -> Any:
    from coaa_offboard.app.sim_stack import SimStack
    from coaa_offboard.loopback import free_udp_port

    return SimStack(mission, world=world, mavlink_port=free_udp_port(), ready_after_s=1.0)


def run_mock_row(name: str, out_dir: Path) -> FaultRow:
    """Fly one row against the mock; its logs go to ``out_dir/name``."""
    sc = SCENARIOS[name]
    log_dir = out_dir / name
    log_dir.mkdir(parents=True, exist_ok=True)
    try:
        if sc.signal_name is not None:
            return _run_child_row(sc, log_dir)
        return _run_in_process_row(sc, log_dir)
    except Exception as exc:
        return FaultRow(name, error=f"{type(exc).__name__}: {exc}", response=traceback.format_exc())


def _run_in_process_row(sc: Scenario, log_dir: Path) -> FaultRow:
    from coaa_offboard.app.cli import FlyOptions, run_flight
    from coaa_offboard.mission import parse_mission_yaml

    mission = parse_mission_yaml(
        mission_yaml(north_m=sc.north_m, geofence=sc.geofence), "faults.yaml"
    )
    world = open_world(posts=sc.posts)
    marks = Marks()
    box: dict[str, Any] = {}

    def wrap(p: Any) -> Any:
        box["planner"] = HangingPlanner(p)
        return box["planner"]

    with _stack(mission, world) as stack:
        sampler = _mock_sampler(stack.mock)
        if sc.before is not None:
            sc.before(stack)
        opts = FlyOptions(log_dir=log_dir, progress=False)

        async def main() -> Any:
            async with asyncio.TaskGroup() as tg:
                marks.app_start_s = time.monotonic()
                if sc.before is not None:
                    marks.inject_s = marks.app_start_s
                    marks.speed_m_s = 0.0
                flight = tg.create_task(
                    run_flight(
                        mission,
                        opts,
                        sim_stack=stack,
                        wrap_planner=wrap if sc.hang_planner else None,
                        on_executor=lambda ex: box.__setitem__("ex", ex),
                    )
                )
                if sc.inject is not None:
                    inject = sc.inject

                    async def during() -> None:
                        await _until(lambda: "ex" in box, 20.0)
                        await inject(box["ex"], stack, marks)

                    tg.create_task(during())
                out = await flight
                await asyncio.sleep(OBSERVE_AFTER_S)  # the mock flies on: what PX4 does next
                return out

        try:
            outcome = asyncio.run(asyncio.wait_for(main(), 150.0))
        finally:
            if "planner" in box:
                box["planner"].release.set()
            sampler.stop()
        truth = stack.truth()
        static = (truth.collisions, truth.min_clearance_m)
    return judge(
        sc.name, marks, sampler.track, log_dir, world=world, static_truth=static,
        exit_reason=outcome.result.exit_reason, exit_code=outcome.exit_code,
        message=outcome.result.message, preflight=sc.before is not None,
    )  # fmt: skip


def zenoh_app_config(endpoint: str) -> str:
    """A loopback peer config connecting to ``endpoint`` (multicast scouting off)."""
    return (
        "{\n"
        '  mode: "peer",\n'
        "  listen: { endpoints: [] },\n"
        f'  connect: {{ endpoints: ["{endpoint}"] }},\n'
        "  scouting: { multicast: { enabled: false } },\n"
        "}\n"
    )


def _run_child_row(sc: Scenario, log_dir: Path) -> FaultRow:
    """coaa-fly as a child (``--connect``) against this process's mock, which outlives it;
    SIGKILL or SIGINT at cruise speed."""
    from coaa_offboard.mission import parse_mission_yaml
    from coaa_offboard.mock import Px4Mode

    text = mission_yaml(north_m=sc.north_m)
    mission = parse_mission_yaml(text, "faults.yaml")
    (log_dir / "mission.yaml").write_text(text)
    world = open_world(posts=sc.posts)
    marks = Marks(detected_by_px4=sc.signal_name == "SIGKILL")
    app_dir = log_dir / "app"
    with _stack(mission, world) as stack:
        assert stack.zenoh_endpoint is not None
        cfg = log_dir / "zenoh-app.json5"
        cfg.write_text(zenoh_app_config(stack.zenoh_endpoint))
        sampler = _mock_sampler(stack.mock)
        cmd = [
            sys.executable, "-m", "coaa_offboard.app.cli", str(log_dir / "mission.yaml"),
            "--connect", stack.connect_url, "--zenoh-config", str(cfg),
            "--log-dir", str(app_dir), "--no-progress",
        ]  # fmt: skip
        marks.app_start_s = time.monotonic()
        with open(log_dir / "coaa-fly.stderr", "wb") as err:
            child = subprocess.Popen(cmd, stdout=err, stderr=err, start_new_session=True)
        try:
            deadline = time.monotonic() + 90.0
            mock = stack.mock
            while time.monotonic() < deadline and child.poll() is None:
                if mock.mode is Px4Mode.OFFBOARD and _speed(mock) >= TRIGGER_M_S:
                    break
                time.sleep(0.02)
            marks.speed_m_s = _speed(mock)
            marks.inject_s = time.monotonic()
            sig = signal.SIGKILL if sc.signal_name == "SIGKILL" else signal.SIGINT
            os.kill(child.pid, sig)
            code = child.wait(60.0)
        finally:
            if child.poll() is None:
                child.kill()
                child.wait()
        code = code if code >= 0 else 128 - code
        # What PX4 does next: the offboard-loss action, then the data-link-loss one.
        watch_s = 25.0 if sc.signal_name == "SIGKILL" else OBSERVE_AFTER_S
        end = time.monotonic() + watch_s
        while time.monotonic() < end and (mock.armed or time.monotonic() < marks.inject_s + 3):
            time.sleep(0.1)
        sampler.stop()
        truth = stack.truth()
        static = (truth.collisions, truth.min_clearance_m)
    _, summary, _ = read_log(app_dir)
    reason = summary.get("exit_reason") if summary else None
    message = summary.get("message", "") if summary else "no summary.json"
    row = judge(
        sc.name, marks, sampler.track, app_dir, world=world, static_truth=static,
        exit_reason=reason, exit_code=code, message=str(message),
    )  # fmt: skip
    t, _, _, _, modes = sampler.track.arrays()
    if sc.signal_name == "SIGKILL":
        records, _, _ = read_log(app_dir)
        if records:
            row.extra["log_lost_s"] = round(marks.inject_s - float(records[-1]["t_s"]), 3)
        row.extra["summary_rebuilt"] = rebuilt_summary(app_dir)
        for m in ("HOLD", "LAND", "RTL"):
            k = np.nonzero((t >= marks.inject_s) & (modes == m))[0]
            if k.size:
                row.extra[f"px4_{m.lower()}_after_s"] = round(float(t[k[0]] - marks.inject_s), 2)
    return row


# -- the matrix -------------------------------------------------------------------------------


def run_matrix(
    names: list[str],
    out_dir: Path,
    jobs: int,
    runner: Callable[[str, Path], FaultRow] = run_mock_row,
) -> list[FaultRow]:
    """Run ``names`` in worker processes, ``jobs`` at a time; rows in the order given."""
    if jobs <= 1:
        return [runner(n, out_dir) for n in names]
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(jobs, mp_context=ctx) as pool:
        futures = [pool.submit(runner, n, out_dir) for n in names]
        rows = []
        for n, f in zip(names, futures, strict=True):
            try:
                rows.append(f.result())
            except Exception as exc:
                rows.append(FaultRow(n, error=f"{type(exc).__name__}: {exc}"))
        return rows


def _fmt(x: Any, nd: int = 2) -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "NO"
    if isinstance(x, float):
        return f"{x:.{nd}f}"
    return str(x)


def print_table(rows: list[FaultRow], title: str) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    for col in (
        "fault", "at s", "v m/s", "detected", "det s", "stale m", "final", "coll",
        "clear m", "log", "exit",
    ):  # fmt: skip
        table.add_column(col)
    for r in rows:
        if r.skipped:
            table.add_row(r.fault, *["-"] * 9, f"skipped: {r.skipped}")
            continue
        table.add_row(
            r.fault, _fmt(r.injected_at_s, 1), _fmt(r.speed_at_injection_m_s),
            _fmt(r.detected), _fmt(r.detection_s), _fmt(r.stale_travel_m), _fmt(r.final_mode),
            _fmt(r.collisions), _fmt(r.min_clearance_m), _fmt(r.log_complete),
            r.error or _fmt(r.exit_reason),
        )  # fmt: skip
    Console(width=None if sys.stdout.isatty() else 160).print(table)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print the matrix as JSON")
    p.add_argument(
        "--px4-dir", type=Path, default=None, metavar="DIR",
        help="run on PX4 SITL from this PX4-Autopilot folder instead of the mock",
    )  # fmt: skip
    p.add_argument("--instance", type=int, default=3, help="PX4 SITL instance (default 3)")
    p.add_argument(
        "--gcs-port", type=int, default=None, help="PX4's GCS link port (default 14650+N)"
    )
    p.add_argument(
        "--only", default=None, metavar="NAMES",
        help=f"comma-separated rows of: {', '.join(MOCK_ROWS)}",
    )  # fmt: skip
    p.add_argument("--jobs", type=int, default=2, help="rows at a time on the mock (default 2)")
    p.add_argument("--out", type=Path, default=None, help="where the rows' logs go")


def run(args: argparse.Namespace) -> int:
    names = list(MOCK_ROWS)
    if args.only:
        names = [n.strip() for n in args.only.split(",") if n.strip()]
        unknown = [n for n in names if n not in SCENARIOS]
        if unknown:
            print(
                f"coaa-bench faults: --only: unknown row(s) {', '.join(unknown)}; "
                f"expected some of {', '.join(MOCK_ROWS)}",
                file=sys.stderr,
            )
            return 2
    if not 1 <= args.jobs <= 2:
        print(f"coaa-bench faults: --jobs {args.jobs}: expected 1 or 2", file=sys.stderr)
        return 2
    out_dir = args.out or Path(tempfile.mkdtemp(prefix="coaa-faults-"))
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    if args.px4_dir is not None:
        from coaa_offboard.bench.faults_sitl import run_sitl_matrix
        from coaa_offboard.errors import ConfigError

        try:
            rows = run_sitl_matrix(names, out_dir, args.px4_dir, args.instance, args.gcs_port)
        except ConfigError as exc:
            print(f"coaa-bench faults: {exc}", file=sys.stderr)
            return 2
        target = f"PX4 SITL instance {args.instance}"
    else:
        rows = run_matrix(names, out_dir, args.jobs)
        target = "mock PX4"
    result = {
        "target": target,
        "cruise_speed_m_s": CRUISE_M_S,
        "logs": str(out_dir),
        "wall_s": round(time.monotonic() - t0, 1),
        "faults": [r.as_json() for r in rows],
    }
    (out_dir / "faults.json").write_text(json.dumps(result, indent=2) + "\n")
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print_table(rows, f"coaa-bench faults on the {target} (logs {out_dir})")
    return 0
