"""Access: no Zenoh key commands the vehicle.

The whole app stack (``run_flight``: MAVSDK to the mock PX4, the simulated rangefinder,
telemetry and queryables) joins a Zenoh router as a client. While the vehicle flies FOLLOW the
test reads the router's admin space (``@/<router>/router/subscriber/**`` and
``.../queryable/**``: every subscriber and queryable declared anywhere on the network, with
the ids of the sessions that declared them) and checks that the one subscriber on the
network is the app's scan subscription, and that the only queryables are the read-only
``status`` and ``map``. A sample put on any other ``coaa/**`` key (commands a ground station
might try) therefore reaches nothing in the app.
"""

from __future__ import annotations

import asyncio
import json
import textwrap
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from coaa_offboard.app.cli import FlightOutcome, FlyOptions, run_flight
from coaa_offboard.app.executor import Executor, State
from coaa_offboard.app.sim_stack import SimStack
from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.loopback import free_tcp_port, free_udp_port
from coaa_offboard.mission import parse_mission_yaml
from coaa_offboard.sim.world import World
from coaa_offboard.zenoh_io.config import loopback_config

MISSION = textwrap.dedent(
    """\
    version: 1
    name: access
    frame: local_ned
    altitude_m: 2.5
    cruise_speed_m_s: 2.0
    v_max_m_s: 3.0
    acceptance_radius_m: 1.0
    end_action: land
    sensor: {vehicle_id: uav7}
    waypoints:
      - {north_m: 30.0, east_m: 0.0}
    """
)


def _open_world() -> World:
    spec = GridSpec(-15.0, -15.0, 0.5, 120, 60)
    return World("access-open", spec, np.zeros(spec.shape, dtype=bool), (0.0, 0.0), (30.0, 0.0))


def router_config(endpoint: str) -> zenoh.Config:
    """A loopback router whose admin space can be read (not written)."""
    conf = loopback_config(mode="router", listen=(endpoint,))
    conf.insert_json5("adminspace", '{"enabled": true, "permissions": {"read": true}}')
    return conf


def declarations(session: zenoh.Session, kind: str) -> dict[str, list[str]]:
    """``{key: [declaring client zids]}`` of every ``kind`` ("subscriber", "queryable",
    "publisher") the router knows of, read from its admin space."""
    zid = str(session.zid())
    prefix = f"@/{zid}/router/{kind}/"
    out: dict[str, list[str]] = {}
    for reply in session.get(f"{prefix}**", timeout=5.0):
        assert reply.ok is not None, reply.err and reply.err.payload.to_string()
        key = str(reply.ok.key_expr)
        assert key.startswith(prefix), key
        try:
            info = json.loads(reply.ok.payload.to_bytes() or b"{}")
        except ValueError:
            info = {}
        out[key[len(prefix) :]] = sorted(info.get("clients", []) + info.get("peers", []))
    return out


def test_admin_space_lists_what_a_client_declares(tmp_path: Path) -> None:
    """The mechanism itself: a client's subscriber and queryable show up with its zid, and
    go away when undeclared (so an empty answer means there is nothing, not a blind spot)."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    with (
        zenoh.open(router_config(endpoint)) as router,
        zenoh.open(loopback_config(mode="client", connect=(endpoint,))) as client,
    ):
        sub = client.declare_subscriber("coaa/x/cmd", lambda s: None)
        qry = client.declare_queryable("coaa/x/do", lambda q: None)
        me = str(client.zid())
        _until(lambda: "coaa/x/cmd" in declarations(router, "subscriber"))
        _until(lambda: "coaa/x/do" in declarations(router, "queryable"))
        assert declarations(router, "subscriber").get("coaa/x/cmd") == [me]
        assert declarations(router, "queryable").get("coaa/x/do") == [me]
        sub.undeclare()
        qry.undeclare()
        _until(lambda: "coaa/x/cmd" not in declarations(router, "subscriber"))
        _until(lambda: "coaa/x/do" not in declarations(router, "queryable"))


def _until(cond: Callable[[], bool], timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.02)


def test_the_app_subscribes_to_its_scans_only(tmp_path: Path) -> None:
    mission = parse_mission_yaml(MISSION)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    client_conf = tmp_path / "client.json5"
    client_conf.write_text(
        json.dumps(
            {
                "mode": "client",
                "connect": {"endpoints": [endpoint]},
                "listen": {"endpoints": []},
                "scouting": {"multicast": {"enabled": False}},
            }
        )
    )
    seen: dict[str, Any] = {}
    box: dict[str, Executor] = {}
    with (
        zenoh.open(router_config(endpoint)) as router,
        SimStack(
            mission,
            world=_open_world(),
            mavlink_port=free_udp_port(),
            ready_after_s=1.0,
            zenoh_config=client_conf,
        ) as stack,
    ):
        opts = FlyOptions(log_dir=tmp_path / "log", progress=False, zenoh_config=client_conf)

        async def watch() -> None:
            for _ in range(6000):
                ex = box.get("ex")
                if ex is not None and ex.state is State.FOLLOW:
                    break
                await asyncio.sleep(0.01)
            else:
                raise AssertionError("the flight never reached FOLLOW")
            await asyncio.sleep(1.0)  # flying, scans in, telemetry out
            loop = asyncio.get_running_loop()
            for kind in ("subscriber", "queryable", "publisher"):
                seen[kind] = await loop.run_in_executor(None, declarations, router, kind)
            box["ex"].request_stop("SIGINT")

        async def main() -> FlightOutcome:
            async with asyncio.TaskGroup() as tg:
                flight = tg.create_task(
                    run_flight(
                        mission,
                        opts,
                        sim_stack=stack,
                        on_executor=lambda ex: box.__setitem__("ex", ex),
                    )
                )
                tg.create_task(watch())
                return await flight

        outcome = asyncio.run(asyncio.wait_for(main(), 120.0))
    assert outcome.result.exit_reason == "interrupted", outcome.result.message
    subs, queryables, pubs = seen["subscriber"], seen["queryable"], seen["publisher"]
    # The app flew and talked: the sim's scans and the app's telemetry were on the network.
    assert "coaa/uav7/telemetry/state" in pubs and "coaa/uav7/sensor/scan" in pubs
    (app_zid,) = subs["coaa/uav7/sensor/scan"]
    # The only subscriber anywhere is the app's scan subscription ...
    assert subs == {"coaa/uav7/sensor/scan": [app_zid]}
    # ... and the only queryables are its read-only status and map.
    assert queryables == {"coaa/uav7/status": [app_zid], "coaa/uav7/map": [app_zid]}
