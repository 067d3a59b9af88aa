"""End-to-end helpers on top of ``tests/app/simflight.py`` (imported, not copied).

:func:`simflight.fly_sim` flies a mission through real MAVSDK and real Zenoh against the
mock PX4 and samples its true position at 100 Hz. What the e2e tests add:

- :class:`MockWitness`: the mock's own view, sampled from its thread-safe accessors (mode,
  armed, failsafe, altitude) plus every command and setpoint that reached the autopilot
  core (a spy on ``AutopilotCore.receive``, after the link's fault injection).
- :func:`fly_mission_file`: a shipped mission in its own ``sim.world``.
- :func:`path_report`: waypoints reached and clearance computed from the truth samples
  against the world, independently of the app's and SimStack's bookkeeping.
"""

from __future__ import annotations

import math
import sys
import textwrap
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "app"))

from simflight import During, Truth, fly_sim, open_world, until

from coaa_offboard.app.cli import FlightOutcome
from coaa_offboard.app.executor import Executor
from coaa_offboard.app.sim_stack import SimStack
from coaa_offboard.mission import load_mission, parse_mission_yaml
from coaa_offboard.mission.schema import Mission
from coaa_offboard.mock import MockAutopilot, Px4Mode
from coaa_offboard.sim.vehicle import VehicleParams
from coaa_offboard.sim.world import World
from coaa_offboard.sim.worlds import build_world

__all__ = [
    "MISSIONS",
    "During",
    "Flight",
    "MockWitness",
    "Truth",
    "fly",
    "fly_mission_file",
    "open_world",
    "path_report",
    "short_mission",
    "until",
]

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
VELOCITY_IGNORED = 0b111000  # type_mask bits 3-5: the setpoint carries no velocity


@dataclass
class Sample:
    t_s: float
    mode: Px4Mode
    armed: bool
    failsafe: bool
    altitude_m: float


@dataclass
class Received:
    """A message that reached the autopilot core (monotonic time)."""

    t_s: float
    name: str
    command: int = 0
    position_only: bool = False


@dataclass
class MockWitness:
    """Mode/armed/failsafe at 50 Hz and every command and setpoint the mock received."""

    samples: list[Sample] = field(default_factory=list)
    received: list[Received] = field(default_factory=list)
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def attach(self, mock: MockAutopilot) -> None:
        core = mock.core
        inner = core.receive

        def spy(msg: Any, now_s: float, link: int | None = None) -> None:
            name = msg.get_type()
            if name in ("COMMAND_LONG", "COMMAND_INT"):
                item = Received(time.monotonic(), name, command=int(msg.command))
            elif name == "SET_POSITION_TARGET_LOCAL_NED":
                only = (msg.type_mask & VELOCITY_IGNORED) == VELOCITY_IGNORED
                item = Received(time.monotonic(), name, position_only=only)
            else:
                item = None
            if item is not None:
                with self._lock:
                    self.received.append(item)
            inner(msg, now_s, link)

        core.receive = spy  # type: ignore[method-assign]

        def sample() -> None:
            while not self._stop.wait(0.02):
                try:
                    s = Sample(
                        time.monotonic(), mock.mode, mock.armed, mock.failsafe_active,
                        mock.altitude_m,
                    )  # fmt: skip
                except RuntimeError:
                    return
                self.samples.append(s)

        self._thread = threading.Thread(target=sample, name="e2e-witness", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(1.0)

    def commands_after(self, t_s: float) -> list[int]:
        with self._lock:
            return [
                r.command for r in self.received if r.name.startswith("COMMAND") and r.t_s > t_s
            ]

    def setpoints(self) -> list[Received]:
        with self._lock:
            return [r for r in self.received if r.name == "SET_POSITION_TARGET_LOCAL_NED"]

    def max_setpoint_gap_s(self, t0: float, t1: float) -> float:
        t = np.array([r.t_s for r in self.setpoints() if t0 <= r.t_s <= t1])
        return float(np.max(np.diff(t))) if t.size >= 2 else math.inf

    def first(self, predicate: Callable[[Sample], bool], after_s: float = 0.0) -> Sample | None:
        return next((s for s in self.samples if s.t_s >= after_s and predicate(s)), None)

    def between(self, t0: float, t1: float) -> list[Sample]:
        return [s for s in self.samples if t0 <= s.t_s <= t1]


@dataclass
class Flight:
    outcome: FlightOutcome
    truth: Truth
    stack: SimStack
    executor: Executor
    witness: MockWitness
    wall_s: float

    @property
    def summary(self) -> dict[str, Any]:
        return self.outcome.summary


def fly(
    mission: Mission,
    log_dir: Path,
    *,
    world: World | None = None,
    during: During | None = None,
    timeout_s: float = 90.0,
) -> Flight:
    """:func:`simflight.fly_sim` with a :class:`MockWitness` attached before the flight."""
    witness = MockWitness()

    def before(stack: SimStack) -> None:
        assert stack.mock is not None
        witness.attach(stack.mock)

    t0 = time.monotonic()
    try:
        outcome, truth, stack, ex = fly_sim(
            mission, log_dir, world=world, during=during, before=before, timeout_s=timeout_s
        )
    finally:
        witness.stop()
    return Flight(outcome, truth, stack, ex, witness, time.monotonic() - t0)


def fly_mission_file(name: str, log_dir: Path, *, timeout_s: float) -> tuple[Mission, Flight]:
    """Fly ``missions/<name>`` in the world of its ``sim`` section."""
    mission = load_mission(MISSIONS / name)
    assert mission.sim is not None
    world = build_world(mission.sim.world.spec())
    return mission, fly(mission, log_dir, world=world, timeout_s=timeout_s)


def short_mission(north_m: float = 60.0, cruise_m_s: float = 3.0) -> Mission:
    """One straight leg north in :func:`simflight.open_world` at 2.5 m."""
    text = textwrap.dedent(
        f"""\
        version: 1
        name: e2e_leg
        frame: local_ned
        altitude_m: 2.5
        cruise_speed_m_s: {cruise_m_s}
        v_max_m_s: {cruise_m_s + 1.0}
        acceptance_radius_m: 1.0
        end_action: land
        waypoints:
          - {{north_m: {north_m}, east_m: 0.0}}
        failsafe: {{on_sensor_loss: hold, on_link_loss: rtl, on_signal: hold}}
        """
    )
    return parse_mission_yaml(text, "e2e_leg.yaml")


@dataclass
class PathReport:
    closest_to_waypoint_m: list[float]
    min_clearance_m: float
    collisions: int
    radius_m: float


def path_report(mission: Mission, world: World, truth: Truth) -> PathReport:
    """From the 100 Hz truth samples: closest approach to each waypoint (mission NED), and
    clearance of the airborne path to the world (vehicle NED + world.start)."""
    p = np.asarray(truth.p)
    closest = [
        float(np.min(np.hypot(p[:, 0] - w.north_m, p[:, 1] - w.east_m)))
        for w in mission.resolved_waypoints()
    ]
    airborne = p[-p[:, 2] > 0.3]
    clear = np.array(
        [world.clearance_m(n + world.start[0], e + world.start[1]) for n, e, _ in airborne]
    )
    radius = VehicleParams().radius_m
    inside = clear < radius
    entries = int(np.count_nonzero(inside[1:] & ~inside[:-1]) + (1 if inside[:1].any() else 0))
    return PathReport(closest, float(clear.min()), entries, radius)
