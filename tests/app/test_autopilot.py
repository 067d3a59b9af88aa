"""MavsdkAutopilot's telemetry snapshot, through real MAVSDK against the mock PX4."""

from __future__ import annotations

import asyncio
import time

import pytest

from coaa_offboard.app.autopilot import MavsdkAutopilot, Mode
from coaa_offboard.loopback import free_udp_port
from coaa_offboard.mock import LinkConfig, MockAutopilot, MockConfig

pytestmark = pytest.mark.timeout(60)


async def _until(predicate: object, timeout_s: float) -> None:
    async with asyncio.timeout(timeout_s):
        while not predicate():  # type: ignore[operator]  # noqa: ASYNC110
            await asyncio.sleep(0.02)


def _block_the_loop(seconds: float) -> None:
    """Called from the loop on purpose: nothing else on it runs meanwhile."""
    time.sleep(seconds)


def test_position_and_heading_stay_fresh_while_the_loop_is_blocked() -> None:
    """Position, velocity and heading are stored on MAVSDK's callback thread with their
    arrival time, so the snapshot keeps up (and the link check sees the link, not the
    loop) even while the event loop does not run."""
    port = free_udp_port()
    config = MockConfig(
        onboard=LinkConfig(remote_port=port),
        gcs=None,
        ready_after_s=1.0,
        initial_position_ned_m=(3.0, -2.0, 0.0),
        initial_yaw_deg=40.0,
    )

    async def scenario(px4: MockAutopilot) -> None:
        ap = MavsdkAutopilot()
        await ap.connect(f"udpin://127.0.0.1:{port}", timeout_s=10.0)
        try:
            task = asyncio.create_task(ap.run_telemetry())
            await _until(lambda: ap.telemetry().updated_s is not None, 15.0)
            await _until(lambda: abs(ap.telemetry().yaw_deg - 40.0) < 0.5, 5.0)
            await _until(lambda: ap.telemetry().mode is Mode.HOLD, 5.0)
            tel = ap.telemetry()
            # connect() asked for ATTITUDE at the telemetry state's rate (the mock's own
            # default is 50 Hz, PX4's 100 Hz).
            assert px4.core.stream_rate_hz("ATTITUDE") == pytest.approx(10.0)
            assert px4.core.stream_rate_hz("GLOBAL_POSITION_INT") == pytest.approx(50.0)
            assert tel.position_ned_m[:2] == pytest.approx((3.0, -2.0), abs=0.01)
            assert tel.velocity_ned_m_s == pytest.approx((0.0, 0.0, 0.0), abs=0.01)
            t_block = time.monotonic()
            _block_the_loop(0.5)
            updated = ap.telemetry().updated_s
            assert updated is not None and updated > t_block + 0.3
            task.cancel()
            with pytest.raises(asyncio.CancelledError):
                await task
            # Unsubscribed: no more samples once the task has ended.
            after = ap.telemetry().updated_s
            _block_the_loop(0.2)
            assert ap.telemetry().updated_s == after
        finally:
            await ap.close()

    with MockAutopilot(config) as px4:
        asyncio.run(scenario(px4))
