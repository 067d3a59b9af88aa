"""Real MAVSDK 4.1 (asyncio API) flights against the mock over UDP loopback.

Each test boots its own MockAutopilot sending to a free port on 127.0.0.1, where MAVSDK
listens (``udpin://``), as it would for PX4 SITL on 14540. Assertions use both what
MAVSDK reports and the mock's ground truth.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass

import numpy as np
import pytest
from _mock_support import free_udp_port
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError, ActionResult
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync

from coaa_offboard.mock import LinkConfig, MockAutopilot, MockConfig, Px4Mode, geodetic_to_ned
from coaa_offboard.mock.geo import GeoPoint

pytestmark = pytest.mark.timeout(90)


@dataclass
class Flight:
    px4: MockAutopilot
    action: ActionAsync
    telemetry: TelemetryAsync
    offboard: OffboardAsync
    param: ParamAsync


@asynccontextmanager
async def connected(**config: object) -> AsyncIterator[Flight]:
    """A mock autopilot and a MAVSDK ground station connected to it, health all OK."""
    port = free_udp_port()
    cfg = MockConfig(onboard=LinkConfig(remote_port=port), gcs=None, ready_after_s=1.0, **config)  # type: ignore[arg-type]
    with MockAutopilot(cfg) as px4:
        mavsdk_config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(mavsdk_config) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await sdk.first_autopilot(timeout_s=10.0)
            assert system is not None
            flight = Flight(
                px4,
                ActionAsync(system),
                TelemetryAsync(system),
                OffboardAsync(system),
                ParamAsync(system),
            )
            async with asyncio.timeout(15.0):
                async for health in flight.telemetry.subscribe_health():
                    if (
                        health.is_gyrometer_calibration_ok
                        and health.is_accelerometer_calibration_ok
                        and health.is_magnetometer_calibration_ok
                        and health.is_local_position_ok
                        and health.is_global_position_ok
                        and health.is_home_position_ok
                        and health.is_armable
                    ):
                        break
            yield flight


async def wait_mode(flight: Flight, mode: FlightMode, timeout_s: float) -> None:
    async with asyncio.timeout(timeout_s):
        async for current in flight.telemetry.subscribe_flight_mode():
            if current == mode:
                return


def _poll(predicate: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


async def wait_true(predicate: Callable[[], bool], timeout_s: float) -> None:
    """Wait for a condition on the mock's ground truth (polled off the event loop)."""
    assert await asyncio.to_thread(_poll, predicate, timeout_s), "condition not met in time"


async def take_off(flight: Flight) -> None:
    await flight.action.arm()
    await flight.action.takeoff()
    await wait_mode(flight, FlightMode.HOLD, 25.0)
    assert flight.px4.in_air and await flight.telemetry.in_air()
    # As PX4, TAKEOFF hands over to HOLD NAV_MC_ALT_RAD (0.8 m) low; HOLD climbs the rest.
    alt = await flight.action.get_takeoff_altitude()
    await wait_true(lambda: flight.px4.altitude_m > alt - 0.2, 10.0)


async def start_offboard(flight: Flight, north_m_s: float) -> None:
    await flight.offboard.set_velocity_ned(VelocityNedYaw(north_m_s, 0.0, 0.0, 0.0))
    await flight.offboard.start()
    await wait_mode(flight, FlightMode.OFFBOARD, 3.0)


def test_full_flight_arm_takeoff_offboard_land() -> None:
    async def scenario() -> None:
        async with connected() as f:
            assert await f.action.get_takeoff_altitude() == pytest.approx(2.5)
            assert await f.param.get_param_float("COM_OF_LOSS_T") == pytest.approx(1.0)
            assert await f.param.get_param_int("NAV_RCL_ACT") == 2
            await take_off(f)
            assert f.px4.altitude_m == pytest.approx(2.5, abs=0.35)
            home = await f.telemetry.home()
            assert home.latitude_deg == pytest.approx(47.3977428, abs=1e-7)

            await start_offboard(f, 3.0)
            assert await f.offboard.is_active()
            assert f.px4.mode is Px4Mode.OFFBOARD
            await asyncio.sleep(4.0)

            truth = f.px4.vehicle_state
            pv = await f.telemetry.position_velocity_ned()
            assert truth.velocity_ned_m_s[0] == pytest.approx(3.0, abs=0.5)
            assert pv.velocity.north_m_s == pytest.approx(truth.velocity_ned_m_s[0], abs=0.3)
            assert pv.position.north_m == pytest.approx(truth.position_ned_m[0], abs=0.5)
            assert pv.position.down_m == pytest.approx(truth.position_ned_m[2], abs=0.2)
            pos = await f.telemetry.position()
            ned = geodetic_to_ned(
                f.px4.config.home,
                GeoPoint(pos.latitude_deg, pos.longitude_deg, pos.absolute_altitude_m),
            )
            assert np.allclose(ned, f.px4.position_ned_m, atol=0.5)
            assert pos.relative_altitude_m == pytest.approx(f.px4.altitude_m, abs=0.2)
            attitude = await f.telemetry.attitude_euler()
            assert abs(attitude.pitch_deg) < 30.0

            await f.offboard.stop()
            await wait_mode(f, FlightMode.HOLD, 3.0)
            stopped_at = f.px4.position_ned_m
            await asyncio.sleep(3.0)
            assert np.linalg.norm(f.px4.velocity_ned_m_s) < 0.3
            assert np.linalg.norm(f.px4.position_ned_m - stopped_at) < 6.0

            await f.action.land()
            await wait_mode(f, FlightMode.LAND, 3.0)
            async with asyncio.timeout(30.0):
                async for armed in f.telemetry.subscribe_armed():
                    if not armed:
                        break
            assert not f.px4.armed and f.px4.altitude_m == 0.0
            async with asyncio.timeout(3.0):
                async for state in f.telemetry.subscribe_landed_state():
                    if state == LandedState.ON_GROUND:
                        break
            assert f.px4.position_ned_m[0] > 10.0
            texts = [s.text for s in f.px4.statustexts]
            assert texts[-2:] == ["Landing detected", "Disarmed by landing"]

    asyncio.run(scenario())


def test_link_loss_in_offboard_triggers_rtl_failsafe() -> None:
    async def scenario() -> None:
        async with connected() as f:
            await take_off(f)
            await start_offboard(f, 0.0)
            f.px4.lose_link(2.5)
            await wait_true(lambda: f.px4.mode is Px4Mode.RTL, 2.0)
            assert f.px4.failsafe_active
            text = next(s for s in f.px4.statustexts if s.text == "Failsafe activated")
            assert text.severity == 2
            # When the link is back MAVSDK sees RTL; its offboard stream has given up.
            await wait_mode(f, FlightMode.RETURN_TO_LAUNCH, 4.0)
            # Over home PX4 returns at the current altitude (RTL_CONE_ANG: 2 x distance).
            rtl = next(s.text for s in f.px4.statustexts if s.text.startswith("RTL: start"))
            assert rtl.endswith("(2 m above destination)") or rtl.endswith(
                "(3 m above destination)"
            ), rtl
            await f.offboard.stop()
            await wait_mode(f, FlightMode.HOLD, 3.0)
            assert f.px4.mode is Px4Mode.HOLD and not f.px4.failsafe_active

    asyncio.run(scenario())


def test_arming_denied_fault() -> None:
    async def scenario() -> None:
        async with connected() as f:
            f.px4.deny_arming()
            received: list[str] = []

            async def collect() -> None:
                async for status in f.telemetry.subscribe_status_text():
                    received.append(status.text)

            async with asyncio.TaskGroup() as tasks:
                collector = tasks.create_task(collect())
                await asyncio.sleep(0.2)  # let the subscription start
                with pytest.raises(ActionError) as err:
                    await f.action.arm()
                assert err.value.result == ActionResult.COMMAND_DENIED
                # MAVSDK 4.1 hands over PX4's 50-character chunks one by one.
                await wait_true(lambda: any("Arming denied" in t for t in received), 3.0)
                collector.cancel()
            assert not f.px4.armed and not await f.telemetry.armed()
            f.px4.deny_arming(False)
            await f.action.arm()
            assert f.px4.armed

    asyncio.run(scenario())


def test_auto_disarm_without_takeoff_uses_com_disarm_prflt() -> None:
    async def scenario() -> None:
        async with connected() as f:
            await f.param.set_param_float("COM_DISARM_PRFLT", 2.0)
            assert f.px4.param("COM_DISARM_PRFLT") == 2.0
            await f.action.arm()
            assert f.px4.armed
            async with asyncio.timeout(5.0):
                async for armed in f.telemetry.subscribe_armed():
                    if not armed:
                        break
            assert not f.px4.armed
            assert f.px4.statustexts[-1].text == "Disarmed by auto preflight disarming"

    asyncio.run(scenario())


def test_offboard_rejected_then_pilot_override() -> None:
    async def scenario() -> None:
        async with connected() as f:
            await take_off(f)
            f.px4.reject_offboard()
            await f.offboard.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
            await f.offboard.start()  # MAVSDK takes PX4's first ACK (ACCEPTED)
            await asyncio.sleep(1.5)
            assert f.px4.mode is Px4Mode.HOLD
            assert await f.telemetry.flight_mode() == FlightMode.HOLD
            assert any(
                s.text == "Switching to Offboard is currently not available"
                for s in f.px4.statustexts
            )
            f.px4.reject_offboard(False)
            await f.offboard.stop()
            await start_offboard(f, 1.0)
            f.px4.pilot_override(Px4Mode.POSCTL)
            await wait_mode(f, FlightMode.POSCTL, 2.0)
            assert math.isclose(f.px4.velocity_ned_m_s[2], 0.0, abs_tol=0.5)

    asyncio.run(scenario())
