"""Whole flights through real MAVSDK against the mock PX4, scans over real Zenoh.

Every assertion about what the vehicle did reads the mock's ground truth.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from app_missions import make_mission
from simflight import fly_sim, open_world, until

from coaa_offboard.app.executor import Executor, State, make_mission_planner
from coaa_offboard.app.sim_stack import SimStack
from coaa_offboard.bench.faults_bench import HangingPlanner
from coaa_offboard.mock import Px4Mode

FAST = "  - {north_m: 110.0, east_m: 0.0}"


def _min_speed(truth: Any, t0: float, t1: float) -> float:
    t = np.asarray(truth.t)
    v = np.asarray(truth.speed)
    return float(v[(t >= t0) & (t <= t1)].min())


def _speed(stack: SimStack) -> float:
    assert stack.mock is not None
    return float(np.hypot(*stack.mock.velocity_ned_m_s[:2]))


def test_short_mission_flies_to_the_end_around_an_obstacle(tmp_path: Path) -> None:
    mission = make_mission(
        waypoints="  - {north_m: 8.0, east_m: 3.0}\n  - {north_m: 20.0, east_m: 0.0}",
        v_max=4.0,
    )
    world = open_world(40.0, 20.0, discs=((14.0, 0.5, 1.5),))
    out, truth, stack, _ = fly_sim(mission, tmp_path / "f1", world=world)
    s = out.summary
    assert out.result.ok, out.result.message
    assert out.exit_code == 0
    assert s["exit_reason"] == "mission_complete"
    assert (s["waypoints_reached"], s["waypoints_total"]) == (2, 2)
    assert s["collisions"] == 0 and s["min_clearance_m"] > 0.4
    # The stream's median is the loop's rate; its tail belongs to the machine (a shared CI
    # box stalls a process for 150 ms and more), so tails are measured by benchmarks
    # (coaa-bench fleet) and the test holds only what safety needs: no gap PX4 would act on
    # (COM_OF_LOSS_T, 1 s).
    nominal_ms = 1000.0 / 20.0
    assert s["setpoint_interval"]["p50_ms"] < 1.2 * nominal_ms
    assert s["setpoint_interval"]["max_ms"] < 1000.0
    # Truth: it ended on the ground near the target, disarmed.
    end = np.asarray(truth.p[-1])
    assert np.hypot(end[0] - 20.0, end[1]) < 1.5 and end[2] > -0.2
    assert stack.mock is not None and not stack.mock.armed
    # The products exist; the learned map saw the obstacle and serves a second flight.
    for name in ("summary.json", "flight.jsonl", "learned_map.png", "learned_map.yaml"):
        assert (tmp_path / "f1" / name).is_file()
    assert json.loads((tmp_path / "f1" / "summary.json").read_text()) == s
    second = make_mission_planner(mission, 20.0, prior_map=tmp_path / "f1" / "learned_map.yaml")
    spec = second.grid.spec
    i, j = np.nonzero(second.grid.occupied)
    n, e = spec.cell_to_world(i, j)
    assert i.size > 0
    assert np.min(np.hypot(n - 14.0, e - 0.5)) < 2.0  # the disc, where it is


def test_arming_denied(tmp_path: Path) -> None:
    mission = make_mission()

    def deny(stack: SimStack) -> None:
        assert stack.mock is not None
        stack.mock.deny_arming()

    out, truth, stack, _ = fly_sim(mission, tmp_path, before=deny)
    assert out.result.exit_reason == "arming_denied"
    assert out.exit_code == 1
    assert "arming denied" in out.result.message.lower()
    assert stack.mock is not None and not stack.mock.armed
    assert max(-p[2] for p in truth.p) < 0.05  # never left the ground


def test_offboard_rejected(tmp_path: Path) -> None:
    mission = make_mission()

    def reject(stack: SimStack) -> None:
        assert stack.mock is not None
        stack.mock.reject_offboard()

    out, truth, stack, _ = fly_sim(mission, tmp_path, before=reject)
    assert out.result.exit_reason == "offboard_rejected"
    assert "not available" in out.result.message
    assert stack.mock is not None and stack.mock.mode is not Px4Mode.OFFBOARD
    assert max(np.hypot(p[0], p[1]) for p in truth.p) < 1.0  # no horizontal flight


@pytest.mark.parametrize(
    ("exact_estimate", "past_m", "back_m", "lost_m"),
    [
        (True, 3.0, 0.5, 0.3),  # the app's stop: PX4 SITL did 2.31-2.75 / 0.14-0.42 / 0.02-0.52
        (False, 3.7, 1.0, 0.9),  # + the mock's PX4-like estimate error (up to 0.85 m, 0.9 m up)
    ],
)
def test_stop_at_5_m_s_brakes_to_rest_without_swinging_back(
    tmp_path: Path, exact_estimate: bool, past_m: float, back_m: float, lost_m: float
) -> None:
    """Issue goals: at rest within 3 m past the signal point, no reversal over 0.5 m, no
    height loss over 0.3 m, by the truth; HOLD only once at rest. With the estimate's error
    the truth is off the controlled estimate by that error, so the bounds grow by it."""
    mission = make_mission(waypoints=FAST, v_max=5.0, cruise=5.0)
    marks: dict[str, Any] = {}

    async def stop(ex: Executor, stack: SimStack) -> None:
        await until(lambda: ex.state is State.FOLLOW and _speed(stack) >= 4.5)
        marks["stop"] = time.monotonic()
        marks["v"] = _speed(stack)
        ex.request_stop("SIGINT")  # what the SIGINT handler calls

    out, truth, _, _ = fly_sim(mission, tmp_path, during=stop, exact_estimate=exact_estimate)
    assert out.result.exit_reason == "interrupted" and out.exit_code == 130
    assert "SIGINT" in out.result.message
    t0 = marks["stop"]
    hold = truth.first(Px4Mode.HOLD, t0)
    assert hold is not None
    # The stop is the app's until HOLD begins; after that the wander is HOLD's own (PX4
    # holding a drifting estimate, as on SITL).
    t, p = np.asarray(truth.t), np.asarray(truth.p)
    sel = (t >= t0) & (t <= hold)
    p0 = truth.at(t0)
    u = truth.at(t0 + 0.05)[:2] - truth.at(t0 - 0.05)[:2]
    u = u / np.hypot(*u)
    along = (p[sel, :2] - p0[:2]) @ u
    reversal = float(np.max(np.maximum.accumulate(along) - along))
    height_loss = float(-p0[2] - np.min(-p[sel, 2]))
    speed_at_hold = float(np.asarray(truth.speed)[np.searchsorted(t, hold)])
    print(
        f"stop at {marks['v']:.2f} m/s: {along.max():.2f} m past, {reversal:.2f} m back, "
        f"height loss {height_loss:.2f} m, HOLD after {hold - t0:.2f} s at {speed_at_hold:.2f} m/s"
    )
    assert marks["v"] >= 4.5
    assert along.max() <= past_m
    assert reversal <= back_m
    assert height_loss <= lost_m
    # At rest when HOLD began. With the estimate's error the truth moves by the error's rate
    # (0.24 m/s sigma), and stillness of the estimate can take up to settle_timeout_s (15 s).
    assert speed_at_hold < (0.35 if exact_estimate else 0.8)
    assert hold - t0 < (8.0 if exact_estimate else 16.0)


def test_planner_freeze_at_5_m_s_stops_within_4_m(tmp_path: Path) -> None:
    mission = make_mission(waypoints=FAST, v_max=5.0, cruise=5.0)
    box: dict[str, Any] = {}

    def wrap(p: Any) -> Any:
        box["p"] = HangingPlanner(p)
        return box["p"]

    async def freeze(ex: Executor, stack: SimStack) -> None:
        await until(lambda: ex.state is State.FOLLOW and _speed(stack) >= 4.5)
        box["t"] = time.monotonic()
        box["v"] = _speed(stack)
        box["p"].hang.set()

    try:
        out, truth, _, _ = fly_sim(mission, tmp_path, wrap_planner=wrap, during=freeze)
    finally:
        box["p"].release.set()
    assert out.result.exit_reason == "planner_stalled"
    t0 = box["t"]
    p0 = truth.at(t0)
    d = truth.max_distance_from(p0, t0, truth.t[-1])
    print(f"planner freeze at {box['v']:.2f} m/s: max distance {d:.2f} m")
    assert box["v"] >= 4.5
    assert d <= 4.0
    assert _min_speed(truth, t0 + 0.5, truth.t[-1]) < 0.3  # came to rest


def test_event_loop_freeze_at_5_m_s_stops_within_4_m(tmp_path: Path) -> None:
    mission = make_mission(waypoints=FAST, v_max=5.0, cruise=5.0)
    box: dict[str, Any] = {}

    async def freeze(ex: Executor, stack: SimStack) -> None:
        await until(lambda: ex.state is State.FOLLOW and _speed(stack) >= 4.5)
        box["v"] = _speed(stack)
        time.sleep(3.0)  # noqa: ASYNC251 - the point: the whole loop freezes

    out, truth, _, ex = fly_sim(mission, tmp_path, during=freeze)
    assert out.result.exit_reason == "loop_frozen"
    assert ex.watchdog is not None
    trip = next(t for t in ex.watchdog.trips if t.frozen_s > 2.0)
    t0 = trip.last_fresh_s
    p0 = truth.at(t0)
    d = truth.max_distance_from(p0, t0, t0 + 3.0)
    print(
        f"loop freeze at {box['v']:.2f} m/s: hold after {trip.tripped_s - t0:.3f} s, "
        f"max distance {d:.2f} m"
    )
    assert box["v"] >= 4.5
    assert d <= 4.0
    assert _min_speed(truth, t0 + 0.5, t0 + 2.9) < 0.3  # at rest before the loop woke up
