"""Ground-truth clearance accounting (coaa_offboard.sim.clearance)."""

from __future__ import annotations

import math
import time

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.sim.clearance import ClearanceTally, TruthWatcher
from coaa_offboard.sim.world import World


def wall_world() -> World:
    """20 x 20 m from the origin, a wall of cells north 10-11 m across the whole width."""
    spec = GridSpec(0.0, 0.0, 0.5, 40, 40)
    blocked = np.zeros(spec.shape, dtype=bool)
    blocked[20:22, :] = True
    return World("wall", spec, blocked, (2.0, 5.0), (18.0, 5.0))


def test_clearance_and_contacts_counted_once_per_entry() -> None:
    world = wall_world()
    tally = ClearanceTally(world, (2.0, 5.0), 0.4)
    # NED origin at the world's (2, 5): north 0 is world north 2, 8 m south of the wall.
    for n in (0.0, 4.0, 7.5, 7.8, 7.9, 7.0, 7.9):
        tally.add(n, 0.0, 3.0)
    t = tally.truth
    assert t.samples == 7
    assert math.isclose(t.min_clearance_m, 0.1, abs_tol=1e-9)
    # 7.8 enters contact (0.2 m), 7.9 stays in it, 7.0 leaves, 7.9 enters again.
    assert t.collisions == 2


def test_ground_samples_do_not_count_and_do_not_end_a_contact() -> None:
    tally = ClearanceTally(wall_world(), (2.0, 5.0), 0.4)
    tally.add(7.9, 0.0, 1.0)  # contact
    tally.add(7.9, 0.0, 0.3)  # at the airborne threshold: ignored
    tally.add(20.0, 0.0, 0.0)  # on the ground, inside the wall: ignored
    tally.add(7.9, 0.0, 1.0)  # still the same contact
    assert tally.truth.samples == 2 and tally.truth.collisions == 1


def test_nothing_airborne_leaves_the_defaults() -> None:
    tally = ClearanceTally(wall_world(), (0.0, 0.0), 0.4)
    tally.add_many([1.0, 2.0], [1.0, 2.0], [0.0, 0.2])
    assert tally.truth.samples == 0 and tally.truth.collisions == 0
    assert tally.truth.min_clearance_m == math.inf


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(-5.0, 25.0), st.floats(-5.0, 25.0), st.sampled_from([0.0, 0.5, 3.0])),
        min_size=1,
        max_size=40,
    ),
    st.integers(1, 5),
)
def test_add_many_equals_add_one_by_one(
    samples: list[tuple[float, float, float]], chunks: int
) -> None:
    world = wall_world()
    one = ClearanceTally(world, (1.0, -2.0), 0.4)
    for n, e, a in samples:
        one.add(n, e, a)
    many = ClearanceTally(world, (1.0, -2.0), 0.4)
    arr = np.asarray(samples)
    for part in np.array_split(arr, chunks):
        many.add_many(part[:, 0], part[:, 1], part[:, 2])
    assert many.truth == one.truth


def test_add_many_rejects_unequal_arrays() -> None:
    tally = ClearanceTally(wall_world(), (0.0, 0.0), 0.4)
    try:
        tally.add_many([1.0, 2.0], [1.0], [1.0, 1.0])
    except ValueError as exc:
        assert "equal 1-D arrays" in str(exc)
    else:
        raise AssertionError("expected ValueError")


class FakeVehicle:
    def __init__(self) -> None:
        self.p = (7.9, 0.0, -2.0)
        self.stopped = False

    @property
    def position_ned_m(self) -> tuple[float, float, float]:
        if self.stopped:
            raise RuntimeError("stopped")
        return self.p

    @property
    def altitude_m(self) -> float:
        return -self.p[2]


def test_watcher_polls_until_the_source_stops() -> None:
    vehicle = FakeVehicle()
    watcher = TruthWatcher(vehicle, ClearanceTally(wall_world(), (2.0, 5.0), 0.4)).start()
    deadline = time.monotonic() + 5.0
    while watcher.truth.samples < 5 and time.monotonic() < deadline:
        time.sleep(0.01)
    vehicle.stopped = True
    time.sleep(0.1)
    n = watcher.truth.samples
    watcher.stop()
    assert n >= 5 and watcher.truth.samples == n
    assert watcher.truth.collisions == 1
    assert math.isclose(watcher.truth.min_clearance_m, 0.1, abs_tol=1e-9)
