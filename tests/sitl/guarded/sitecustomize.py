"""Wires the guardian (coaa_offboard/app/guardian.py) into ``coaa-fly`` for the guardian's
SITL and mock tests, the way the executor and the CLI are to call it, before they do.

Active only when this folder is on ``PYTHONPATH``, ``COAA_GUARDIAN_WRAP=1`` and the process
is ``python -m coaa_offboard.app.cli`` (coaa-sitl's child). ``COAA_GUARDIAN_LOG`` names the
guardian's JSON-lines event log. The wrapping:

- ``Executor.run``: ``Guardian.start(config.connect_url)`` before the flight (before arming),
  ``guardian.stop()`` after it;
- ``Executor._send_now`` (every command sent): once, ``writer.set_target(...)`` with the
  autopilot's system id (MAVSDK's); ``writer.beat(...)`` with the newest
  estimate, the command's yaw and altitude, and whether the app commands in OFFBOARD;
- ``autopilot.hold()`` (the app asks PX4 for HOLD and awaits it, no commands meanwhile, in
  ``_switch`` and ``_end_action``): ``writer.switching()`` first;
- ``Executor._handed_over`` (HOLD/LAND taken, or the pilot took the vehicle):
  ``writer.release()``.
"""

from __future__ import annotations

import os
import sys


def _wrap() -> None:
    import functools
    from typing import Any

    from coaa_offboard.app import executor as ex
    from coaa_offboard.app.guardian import Guardian

    run, send_now, handed_over = ex.Executor.run, ex.Executor._send_now, ex.Executor._handed_over

    @functools.wraps(run)
    async def guarded_run(self: Any) -> Any:
        guardian = Guardian.start(self.config.connect_url, log_path=os.environ.get(
            "COAA_GUARDIAN_LOG"))  # fmt: skip
        self._guardian = guardian
        hold = self.autopilot.hold

        async def marked_hold() -> None:  # every await of a HOLD the app asked for
            guardian.writer.switching()
            await hold()

        self.autopilot.hold = marked_hold
        try:
            return await run(self)
        finally:
            guardian.stop()

    @functools.wraps(send_now)
    def beating_send_now(self: Any, sp: Any) -> None:
        send_now(self, sp)
        guardian = getattr(self, "_guardian", None)
        if guardian is not None:
            if not getattr(self, "_guardian_target_set", False):
                system = getattr(self.autopilot, "_system", None)
                if system is not None:  # MAVSDK's System: its native get_system_id()
                    guardian.writer.set_target(system._system.get_system_id(), 1)
                self._guardian_target_set = True
            tel = self.autopilot.telemetry()
            guardian.writer.beat(
                tel.position_ned_m,
                tel.velocity_ned_m_s,
                position_s=tel.updated_s,
                yaw_deg=sp.yaw_deg,
                down_setpoint_m=sp.position_ned_m[2],
                commanding=self._commanding,
            )

    @functools.wraps(handed_over)
    def releasing_handed_over(self: Any) -> None:
        handed_over(self)
        guardian = getattr(self, "_guardian", None)
        if guardian is not None:
            guardian.writer.release()

    ex.Executor.run = guarded_run  # type: ignore[method-assign]
    ex.Executor._send_now = beating_send_now  # type: ignore[method-assign]
    ex.Executor._handed_over = releasing_handed_over  # type: ignore[method-assign]


if os.environ.get("COAA_GUARDIAN_WRAP") == "1" and "coaa_offboard.app.cli" in sys.orig_argv:
    _wrap()
