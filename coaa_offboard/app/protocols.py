"""The planner as the app's modules see it: a Protocol below both the executor and the
mission placement (:mod:`.home`), so neither imports the other."""

from __future__ import annotations

from typing import Protocol

from coaa_offboard.core.grid import OccupancyGrid
from coaa_offboard.core.planner import (
    PlannerMode,
    PlannerOutput,
    PlanResult,
    VehicleState2D,
    Waypoint,
)
from coaa_offboard.core.scan import Scan


class PlannerLike(Protocol):
    grid: OccupancyGrid
    mission: list[Waypoint]
    mission_index: int
    mode: PlannerMode

    @property
    def done(self) -> bool: ...

    def step(
        self,
        state: VehicleState2D,
        scan: Scan | None,
        now_s: float,
        scan_pose: tuple[float, float, float] | None = None,
    ) -> PlannerOutput: ...

    def accept_plan(self, plan: PlanResult) -> None: ...
