"""Helpers for flights through real MAVSDK against the mock PX4 (SimStack)."""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from coaa_offboard.app.cli import FlightOutcome, FlyOptions, run_flight
from coaa_offboard.app.executor import Executor
from coaa_offboard.app.sim_stack import SimStack
from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.loopback import free_udp_port
from coaa_offboard.mission.schema import Mission
from coaa_offboard.mock import Px4Mode
from coaa_offboard.sim.world import World


def open_world(
    north_m: float = 130.0, east_m: float = 30.0, discs: tuple[tuple[float, float, float], ...] = ()
) -> World:
    """A flat world from (-15, -15); optional disc obstacles (north, east, radius) [m]."""
    res = 0.25
    spec = GridSpec(-15.0, -15.0, res, int((north_m + 30) / res), int((east_m + 30) / res))
    ii, jj = np.meshgrid(np.arange(spec.n_rows), np.arange(spec.n_cols), indexing="ij")
    n, e = spec.cell_to_world(ii, jj)
    blocked = np.zeros(spec.shape, dtype=bool)
    for dn, de, r in discs:
        blocked |= np.hypot(n - dn, e - de) <= r
    return World("test-open", spec, blocked, (0.0, 0.0), (north_m - 10.0, 0.0))


@dataclass
class Truth:
    """Mock ground truth sampled at ~100 Hz on a thread of its own: time [s, monotonic], NED
    position, speed, PX4 mode."""

    t: list[float] = field(default_factory=list)
    p: list[tuple[float, float, float]] = field(default_factory=list)
    speed: list[float] = field(default_factory=list)
    mode: list[Px4Mode] = field(default_factory=list)

    def first(self, mode: Px4Mode, after_s: float) -> float | None:
        """When the vehicle was first seen in ``mode`` after ``after_s`` [s]."""
        for t, m in zip(self.t, self.mode, strict=True):
            if t >= after_s and m is mode:
                return t
        return None

    def at(self, t_s: float) -> np.ndarray[Any, np.dtype[np.float64]]:
        k = int(np.searchsorted(np.asarray(self.t), t_s))
        return np.asarray(self.p[min(k, len(self.p) - 1)])

    def max_distance_from(self, p0: np.ndarray[Any, Any], t0: float, t1: float) -> float:
        t = np.asarray(self.t)
        p = np.asarray(self.p)
        sel = (t >= t0) & (t <= t1)
        return float(np.max(np.hypot(p[sel, 0] - p0[0], p[sel, 1] - p0[1])))


During = Callable[[Executor, SimStack], Awaitable[None]]


def fly_sim(
    mission: Mission,
    log_dir: Path,
    *,
    world: World | None = None,
    overrides: dict[str, Any] | None = None,
    wrap_planner: Any = None,
    during: During | None = None,
    before: Callable[[SimStack], None] | None = None,
    timeout_s: float = 90.0,
    exact_estimate: bool = False,
) -> tuple[FlightOutcome, Truth, SimStack, Executor]:
    truth = Truth()
    box: dict[str, Executor] = {}
    extra: dict[str, Any] = {"estimator_error": None} if exact_estimate else {}
    with SimStack(
        mission,
        world=world or open_world(),
        mavlink_port=free_udp_port(),
        ready_after_s=1.0,
        **extra,
    ) as stack:
        assert stack.mock is not None
        mock = stack.mock
        stop = threading.Event()

        def sample() -> None:
            while not stop.wait(0.01):
                s = mock.vehicle_state
                truth.t.append(time.monotonic())
                truth.p.append(tuple(float(v) for v in s.position_ned_m))  # type: ignore[arg-type]
                truth.speed.append(float(np.hypot(*s.velocity_ned_m_s[:2])))
                truth.mode.append(mock.mode)

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        if before is not None:
            before(stack)
        opts = FlyOptions(log_dir=log_dir, progress=False, overrides=dict(overrides or {}))

        async def main() -> FlightOutcome:
            async with asyncio.TaskGroup() as tg:
                flight = tg.create_task(
                    run_flight(
                        mission,
                        opts,
                        sim_stack=stack,
                        wrap_planner=wrap_planner,
                        on_executor=lambda ex: box.__setitem__("ex", ex),
                    )
                )
                if during is not None:

                    async def run_during() -> None:
                        for _ in range(2000):
                            if "ex" in box:
                                break
                            await asyncio.sleep(0.01)
                        await during(box["ex"], stack)

                    tg.create_task(run_during())
                return await flight

        try:
            outcome = asyncio.run(asyncio.wait_for(main(), timeout_s))
        finally:
            stop.set()
            sampler.join(1.0)
    return outcome, truth, stack, box["ex"]


async def until(predicate: Callable[[], bool], timeout_s: float = 60.0) -> None:
    for _ in range(int(timeout_s / 0.02)):
        if predicate():
            return
        await asyncio.sleep(0.02)
    raise AssertionError("condition not reached in time")
