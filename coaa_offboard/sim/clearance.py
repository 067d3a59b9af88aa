"""Ground-truth clearance of a flown path against the world: collisions and minimum clearance.

:class:`ClearanceTally` is a pure accumulator fed with true (north, east, altitude) samples
of the vehicle; only airborne samples (altitude above ``airborne_m``) count. A *collision* is
one entry into contact (clearance below the vehicle radius): a path that stays in contact for
many samples counts once, and it counts again after leaving contact and entering again.
``coaa-fly --sim`` and ``coaa-mock-px4 --world`` feed it from the mock's truth through
:class:`TruthWatcher` (a thread polling the vehicle at 50 Hz); ``coaa-sitl`` feeds it the
SIH ground truth from PX4's ULog in one call of :meth:`ClearanceTally.add_many`.

Frames: samples are in the vehicle's true local NED; ``offset_ne_m`` is the world position
of that frame's origin (the world's ``start`` for the missions here).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coaa_offboard.sim.world import World

AIRBORNE_M = 0.3
"""Samples at or below this altitude [m] are on the ground and are not counted."""


@dataclass
class Truth:
    """Ground truth of the flown path against the world."""

    collisions: int = 0
    min_clearance_m: float = math.inf
    samples: int = 0


class ClearanceTally:
    """Collisions and minimum clearance of true positions against ``world``.

    Parameters
    ----------
    world
        Ground truth.
    offset_ne_m
        World position (north, east) of the samples' NED origin [m].
    radius_m
        Vehicle radius [m]: clearance below it is contact.
    airborne_m
        Altitude [m] above which a sample counts.
    """

    def __init__(
        self,
        world: World,
        offset_ne_m: tuple[float, float],
        radius_m: float,
        *,
        airborne_m: float = AIRBORNE_M,
    ) -> None:
        self.world = world
        self.offset_ne_m = offset_ne_m
        self.radius_m = radius_m
        self.airborne_m = airborne_m
        self.truth = Truth()
        self._in_contact = False

    def add(self, north_m: float, east_m: float, altitude_m: float) -> None:
        """One true sample: NED position [m] and altitude above the ground [m]."""
        if not altitude_m > self.airborne_m:
            return
        c = float(
            self.world.clearance_m(north_m + self.offset_ne_m[0], east_m + self.offset_ne_m[1])
        )
        self._count(np.array([c]))

    def add_many(self, north_m: ArrayLike, east_m: ArrayLike, altitude_m: ArrayLike) -> None:
        """Samples in time order (equal-length arrays [m]); same result as :meth:`add` on each."""
        n = np.asarray(north_m, dtype=np.float64)
        e = np.asarray(east_m, dtype=np.float64)
        alt = np.asarray(altitude_m, dtype=np.float64)
        if not n.shape == e.shape == alt.shape or n.ndim != 1:
            raise ValueError(
                f"north, east, altitude: expected equal 1-D arrays, got {n.shape}, {e.shape}, "
                f"{alt.shape}"
            )
        air = alt > self.airborne_m
        if not air.any():
            return
        c = np.asarray(
            self.world.clearance_m(n[air] + self.offset_ne_m[0], e[air] + self.offset_ne_m[1]),
            dtype=np.float64,
        )
        self._count(c)

    def _count(self, clearance_m: NDArray[np.float64]) -> None:
        t = self.truth
        t.samples += int(clearance_m.size)
        t.min_clearance_m = min(t.min_clearance_m, float(np.min(clearance_m)))
        contact = clearance_m < self.radius_m
        before = np.concatenate(([self._in_contact], contact[:-1]))
        t.collisions += int(np.count_nonzero(contact & ~before))
        self._in_contact = bool(contact[-1])


class TruthSource(Protocol):
    """A simulated vehicle's truth (the mock autopilot has these)."""

    @property
    def position_ned_m(self) -> NDArray[np.float64] | Sequence[float]: ...

    @property
    def altitude_m(self) -> float: ...


class TruthWatcher:
    """Feeds a :class:`ClearanceTally` from a running vehicle's truth on a thread (50 Hz).

    The thread ends when the source raises RuntimeError (a stopped mock) or on :meth:`stop`.
    """

    PERIOD_S = 0.02

    def __init__(self, source: TruthSource, tally: ClearanceTally) -> None:
        self._source = source
        self.tally = tally
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sim-truth", daemon=True)

    @property
    def truth(self) -> Truth:
        return self.tally.truth

    def start(self) -> TruthWatcher:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def _run(self) -> None:
        while not self._stop.wait(self.PERIOD_S):
            try:
                p = self._source.position_ned_m
                alt = self._source.altitude_m
            except RuntimeError:
                return
            self.tally.add(float(p[0]), float(p[1]), float(alt))
