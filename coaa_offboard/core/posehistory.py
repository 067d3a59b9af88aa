"""Where the vehicle was when a scan was taken.

A scan must be integrated into the map at the pose it was taken from, not the pose at the
planner step that happens to use it: in ``coaa-fly`` a scan is up to ~150 ms old by then
(10 Hz sensor, 20 Hz loop, transport), which at 5 m/s puts every obstacle 0.5-0.75 m
further along the direction of flight than it is, so the vehicle believes it has more room
ahead than it has (measured: palm strikes in end-to-end flights). :class:`PoseHistory` keeps
the recent poses and interpolates between them.
"""

from __future__ import annotations

import math
from collections import deque


class PoseHistory:
    """Recent timestamped poses (north, east, yaw), interpolated linearly.

    Parameters
    ----------
    max_samples
        How many poses to keep (at 20-50 Hz, 64 covers more than a second).
    """

    def __init__(self, max_samples: int = 64) -> None:
        if max_samples < 1:
            raise ValueError(f"max_samples must be >= 1, got {max_samples}")
        self._poses: deque[tuple[float, float, float, float]] = deque(maxlen=max_samples)

    def __len__(self) -> int:
        return len(self._poses)

    def add(self, t_s: float, north_m: float, east_m: float, yaw_rad: float) -> None:
        """Record a pose at time ``t_s`` [s]; out-of-order or repeated times are ignored."""
        if self._poses and t_s <= self._poses[-1][0]:
            return
        self._poses.append((t_s, north_m, east_m, yaw_rad))

    def at(self, t_s: float) -> tuple[float, float, float] | None:
        """The pose at ``t_s`` (clamped to the oldest and newest kept), None if empty."""
        if not self._poses:
            return None
        first, last = self._poses[0], self._poses[-1]
        if t_s <= first[0]:
            return first[1:]
        if t_s >= last[0]:
            return last[1:]
        prev = first
        for cur in self._poses:
            if cur[0] >= t_s:
                f = (t_s - prev[0]) / (cur[0] - prev[0])
                dyaw = math.remainder(cur[3] - prev[3], 2.0 * math.pi)
                return (
                    prev[1] + f * (cur[1] - prev[1]),
                    prev[2] + f * (cur[2] - prev[2]),
                    prev[3] + f * dyaw,
                )
            prev = cur
        return last[1:]  # unreachable: t_s < last[0]
