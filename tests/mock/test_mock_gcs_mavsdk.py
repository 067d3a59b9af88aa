"""A real ground-station client against the mock over UDP loopback: MAVSDK 4.1's raw
mission plugin (missions, geofence, rally points) and its FTP plugin.

The replay in test_mock_gcs_protocol.py checks the messages against PX4 SITL's; this
checks that a client that speaks the whole protocol (retries, ACKs, opaque ids, FTP
sessions and bursts) completes its transfers with the mock.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import pytest
from _mock_support import free_udp_port
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.ftp import FtpAsync
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.plugins.mission_raw import MissionItem

from coaa_offboard.mock import LinkConfig, MockAutopilot, MockConfig

pytestmark = pytest.mark.timeout(60)

LAT0, LON0 = 473977428, 85455967  # the mock's default home [1e-7 deg]


@asynccontextmanager
async def connected() -> AsyncIterator[tuple[MockAutopilot, Any]]:
    port = free_udp_port()
    config = MockConfig(onboard=LinkConfig(remote_port=port), gcs=None, ready_after_s=0.5)
    with MockAutopilot(config) as px4:
        sdk_config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(sdk_config) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await sdk.first_autopilot(timeout_s=10.0)
            assert system is not None
            yield px4, system


def item(
    seq: int,
    command: int,
    north_1e7: int,
    z: float,
    mission_type: int,
    p1: float = 0.0,
    frame: int = 6,
) -> MissionItem:
    # MAVSDK wants exactly one item marked current (the first), as PX4 returns it.
    current = 1 if seq == 0 else 0
    return MissionItem(
        seq, frame, command, current, 1, p1, 0.0, 0.0, 0.0, LAT0 + north_1e7, LON0, z, mission_type
    )


def _plain(items: list[Any]) -> list[tuple[Any, ...]]:
    return [(i.seq, i.frame, i.command, i.param1, i.x, i.y, i.z, i.mission_type) for i in items]


def test_mission_fence_rally_round_trip_through_mavsdk() -> None:
    asyncio.run(_mission_fence_rally())


async def _mission_fence_rally() -> None:
    async with connected() as (px4, system):
        missions = MissionRawAsync(system)
        mission = [
            item(0, 22, 0, 5.0, 0),
            item(1, 16, 1800, 5.0, 0),
            item(2, 16, 3600, 6.0, 0),
            item(3, 21, 0, 0.0, 0),
        ]
        async with asyncio.timeout(20.0):
            await missions.upload_mission(mission)
            got = await missions.download_mission()
        assert _plain(got) == _plain(mission)
        with px4.locked():
            assert len(px4.core.missions.items[0]) == 4
            assert px4.core.missions.crc[0] != 0

        fence = [item(k, 5001, 900 * k, 0.0, 1, p1=4.0) for k in range(4)]
        rally = [item(0, 5100, 2700, 10.0, 2)]
        async with asyncio.timeout(20.0):
            await missions.upload_geofence(fence)
            await missions.upload_rally_points(rally)
            got_fence = await missions.download_geofence()
            got_rally = await missions.download_rallypoints()
        # PX4 keeps no frame flag for fence points: they come back in GLOBAL_INT (5).
        assert [(i.command, i.frame, i.param1, i.x) for i in got_fence] == [
            (5001, 5, 4.0, LAT0 + 900 * k) for k in range(4)
        ]
        assert _plain(got_rally) == _plain(rally)

        async with asyncio.timeout(10.0):
            await missions.clear_mission()
            assert list(await missions.download_mission()) == []
        with px4.locked():
            assert px4.core.missions.items[0] == []
            assert len(px4.core.missions.items[1]) == 4  # the fence stays


def test_ftp_list_and_download_through_mavsdk(tmp_path: Path) -> None:
    asyncio.run(_ftp_list_and_download(tmp_path))


async def _ftp_list_and_download(tmp_path: Path) -> None:
    content = bytes(range(256)) * 5  # 1280 bytes: several burst packets
    async with connected() as (px4, system):
        with px4.locked():
            px4.core.ftp.files["/etc/extras/notes.bin"] = content
        ftp = FtpAsync(system)
        async with asyncio.timeout(20.0):
            listing = await ftp.list_directory("/etc/extras")
            names = [(e.name, e.size_bytes) for e in listing.entries]
            assert ("notes.bin", len(content)) in names
            async for _result, _progress in ftp.download(
                "/etc/extras/notes.bin", str(tmp_path), True
            ):
                pass
        assert (tmp_path / "notes.bin").read_bytes() == content
