"""The mission's geofence on real PX4 SITL: uploaded through MAVSDK, read back, kept across
a reboot, cleared.

Run as tests/sitl/test_sitl_flights.py is (``COAA_PX4_DIR``, ``COAA_PX4_INSTANCE``,
``COAA_PX4_GCS_PORT``); PX4 is started fresh for the test and stopped after it::

    COAA_PX4_DIR=~/px4-sitl/PX4-Autopilot pytest -m sitl tests/sitl/test_sitl_geofence.py
"""

from __future__ import annotations

import asyncio
import os
from pathlib import Path

import pytest

from coaa_offboard.app.autopilot import MavsdkAutopilot
from coaa_offboard.app.geofence import (
    GeofenceUpload,
    differences,
    from_mavsdk,
    geofence_from_ned,
)
from coaa_offboard.sitl.px4 import Px4Build, Px4Ports, Px4Sitl

PX4_DIR = os.environ.get("COAA_PX4_DIR")
INSTANCE = int(os.environ.get("COAA_PX4_INSTANCE", "0"))
GCS_PORT = int(os.environ.get("COAA_PX4_GCS_PORT", "14550"))

pytestmark = [
    pytest.mark.sitl,
    pytest.mark.skipif(not PX4_DIR, reason="COAA_PX4_DIR is not set (no PX4 SITL build)"),
    pytest.mark.timeout(300),
]


def _px4(work_dir: Path, fresh: bool) -> Px4Sitl:
    assert PX4_DIR is not None
    px4 = Px4Sitl(
        Px4Build.locate(PX4_DIR),
        INSTANCE,
        work_dir,
        work_dir / f"console-{'fresh' if fresh else 'again'}.log",
        gcs_port=GCS_PORT,
        fresh=fresh,
    )
    px4.start()
    px4.wait_ready(120.0)
    return px4


async def _session(url: str, fence: GeofenceUpload | None) -> GeofenceUpload:
    """Connect; upload ``fence`` (None: leave PX4's as it is); PX4's geofence then."""
    ap = MavsdkAutopilot()
    await ap.connect(url, timeout_s=30.0)
    try:
        if fence is not None:
            done = await ap.upload_geofence(fence)
            assert done.verified, done
            assert done.action == ("cleared" if fence.empty else "uploaded")
            assert done.items == fence.item_count
        from mavsdk.asyncio.plugins.geofence import GeofenceAsync

        held = await GeofenceAsync(ap._system).download_geofence()
        return from_mavsdk(held)
    finally:
        await ap.close()


def test_geofence_upload_read_back_reboot_and_clear_on_px4(tmp_path: Path) -> None:
    """Every kind of shape (inclusion and exclusion polygons and circles) round-trips
    through PX4's dataman to 1e-7 deg; PX4 still holds it after a restart (which is why a
    mission without a fence clears it); the clear leaves nothing."""
    url = f"udpin://127.0.0.1:{Px4Ports(INSTANCE).offboard_remote}"
    px4 = _px4(tmp_path, fresh=True)
    try:

        async def first() -> tuple[GeofenceUpload, GeofenceUpload]:
            ap = MavsdkAutopilot()
            await ap.connect(url, timeout_s=30.0)
            try:
                home = await ap.home_position(30.0)
            finally:
                await ap.close()
            fence = geofence_from_ned(
                home,
                inclusion_polygons=[[(20.0, -20.0), (20.0, 20.0), (-20.0, 20.0), (-20.0, -20.0)]],
                exclusion_polygons=[[(5.0, 5.0), (5.0, 8.0), (8.0, 8.0)]],
                inclusion_circles=[(0.0, 0.0, 40.0)],
                exclusion_circles=[(-10.0, -10.0, 2.5)],
            )
            return fence, await _session(url, fence)

        fence, held = asyncio.run(first())
        assert differences(fence, held) == []
    finally:
        px4.stop()
    px4 = _px4(tmp_path, fresh=False)
    try:
        assert differences(fence, asyncio.run(_session(url, None))) == []
        assert asyncio.run(_session(url, GeofenceUpload())).empty
    finally:
        px4.stop()
