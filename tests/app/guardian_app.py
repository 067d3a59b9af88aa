"""A stand-in for coaa-fly that drives the guardian's API the way the executor does, for
tests/app/test_guardian.py: connect (MAVSDK), start the guardian, arm, take off, OFFBOARD,
then fly north at ``SPEED_M_S`` with PX4's kind of setpoint the app sends while cruising (a
position anchor that moves with the vehicle plus the cruise velocity as feed-forward), one
``writer.beat(...)`` after every command sent. Prints ``guardian PID`` once the guardian
runs and ``fast`` once the vehicle flies at 0.9 x the speed; the test then kills it.

``python tests/app/guardian_app.py UDP_PORT AUTOPILOT_PORT GUARDIAN_LOG [--freeze]``
(``AUTOPILOT_PORT`` 0: the guardian is not told where the autopilot is);
``--freeze`` stops beating (the loop keeps sending its last setpoint, as MAVSDK does for an
app stuck holding the GIL) once fast, instead of waiting to be killed.
"""

from __future__ import annotations

import asyncio
import math
import sys
import time

from coaa_offboard.app.autopilot import MavsdkAutopilot, Mode
from coaa_offboard.app.guardian import Guardian
from coaa_offboard.app.setpoints import OffboardSetpoint

SPEED_M_S = 5.0
ALTITUDE_M = 5.0
RATE_HZ = 20.0


def _say(text: str) -> None:
    sys.stdout.write(text + "\n")
    sys.stdout.flush()


async def _until(predicate: object, timeout_s: float) -> None:
    async with asyncio.timeout(timeout_s):
        while not predicate():  # type: ignore[operator]  # noqa: ASYNC110
            await asyncio.sleep(0.02)


async def fly(port: int, autopilot_port: int, log_path: str, freeze: bool) -> None:
    url = f"udpin://127.0.0.1:{port}"
    ap = MavsdkAutopilot()
    await ap.connect(url, timeout_s=10.0)
    asyncio.get_running_loop().create_task(ap.run_telemetry())
    await ap.wait_healthy(30.0)
    # AUTOPILOT_PORT 0: not given, the guardian learns it once it hears the autopilot.
    address = f"127.0.0.1:{autopilot_port}" if autopilot_port else None
    guardian = Guardian.start(url, autopilot_address=address, log_path=log_path)
    _say(f"guardian {guardian.proc.pid}")
    writer = guardian.writer
    writer.set_target(ap._system._system.get_system_id(), 1)
    await ap.set_takeoff_altitude(ALTITUDE_M)
    await ap.arm()
    await ap.takeoff()
    await _until(lambda: -ap.telemetry().position_ned_m[2] > ALTITUDE_M - 0.3, 30.0)
    tel = ap.telemetry()
    n, e, _ = tel.position_ned_m
    down = -ALTITUDE_M
    await ap.send_setpoint(OffboardSetpoint((n, e, down), None, 0.0, hold=True))
    await ap.start_offboard()
    await _until(lambda: ap.telemetry().mode is Mode.OFFBOARD, 10.0)
    period_s = 1.0 / RATE_HZ
    next_s = time.monotonic()
    t0 = next_s
    anchor_n = n
    fast = False
    while True:
        tel = ap.telemetry()
        speed = min(SPEED_M_S, 2.0 * (time.monotonic() - t0))  # a 2 m/s^2 ramp
        # The anchor moves at the commanded speed, never far ahead of the vehicle.
        anchor_n = min(anchor_n + speed * period_s, tel.position_ned_m[0] + 1.0)
        sp = OffboardSetpoint((anchor_n, e, down), (speed, 0.0, 0.0), 0.0)
        ap.send_setpoint_nowait(sp)
        writer.beat(
            tel.position_ned_m,
            tel.velocity_ned_m_s,
            position_s=tel.updated_s,
            yaw_deg=sp.yaw_deg,
            down_setpoint_m=down,
            commanding=True,
        )
        if not fast and math.hypot(*tel.velocity_ned_m_s[:2]) >= 0.9 * SPEED_M_S:
            fast = True
            _say("fast")
            if freeze:
                # Frozen with the GIL held: no beat, MAVSDK's thread re-sends the last
                # setpoint (a moving one) by itself.
                while True:
                    time.sleep(1.0)  # noqa: ASYNC251  (the freeze itself)
        next_s += period_s
        await asyncio.sleep(max(0.0, next_s - time.monotonic()))


def main() -> None:
    port, autopilot_port, log_path = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
    asyncio.run(fly(port, autopilot_port, log_path, "--freeze" in sys.argv[4:]))


if __name__ == "__main__":
    main()
