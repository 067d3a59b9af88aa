"""``coaa-fly --sim --zenoh-config FILE --vehicle ID`` joins a Zenoh router as a client: the
simulated rangefinder's scans and the app's telemetry both cross the router (loopback,
multicast off), and a third client sees the vehicle under the overridden id."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

from coaa_offboard.loopback import free_tcp_port
from coaa_offboard.zenoh_io.bridge import undeclare

VEHICLE = "uav7"

# random_blocks' world; a short first stretch of the route the full mission flies.
MISSION = textwrap.dedent(
    """\
    version: 1
    name: router_flight
    frame: local_ned
    altitude_m: 3.0
    end_action: land
    waypoints:
      - {north_m: 4.0, east_m: 6.0}
    sensor:
      vehicle_id: uav0
    sim:
      world: {type: random, kind: blocks, seed: 1}
    """
)


def _conf(mode: str, endpoint: str) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    where = "listen/endpoints" if mode == "router" else "connect/endpoints"
    conf.insert_json5(where, json.dumps([endpoint]))
    if mode == "router":
        conf.insert_json5("connect/endpoints", "[]")
    return conf


def test_sim_flight_as_a_client_of_a_router_under_another_vehicle_id(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    client_file = tmp_path / "client.json5"
    client = {
        "mode": "client",
        "connect": {"endpoints": [endpoint]},
        "listen": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}},
    }
    client_file.write_text(json.dumps(client))  # JSON is JSON5
    mission = tmp_path / "m.yaml"
    mission.write_text(MISSION)
    seen: dict[str, list[dict[str, Any]]] = {}
    scans: list[str] = []
    lock = threading.Lock()

    def on_json(sample: zenoh.Sample) -> None:
        with lock:
            seen.setdefault(str(sample.key_expr), []).append(json.loads(sample.payload.to_bytes()))

    def on_scan(sample: zenoh.Sample) -> None:
        with lock:
            scans.append(str(sample.key_expr))

    statuses: list[dict[str, Any]] = []
    with (
        zenoh.open(_conf("router", endpoint)),
        zenoh.open(_conf("client", endpoint)) as watcher,
    ):
        subs = [
            watcher.declare_subscriber("coaa/*/telemetry/*", on_json),
            watcher.declare_subscriber("coaa/*/events", on_json),
            watcher.declare_subscriber("coaa/*/sensor/scan", on_scan),
        ]
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        cmd = [
            sys.executable, "-m", "coaa_offboard.app.cli", str(mission), "--sim",
            "--zenoh-config", str(client_file), "--vehicle", VEHICLE, "--no-progress",
            "--log-dir", str(tmp_path / "log"),
        ]  # fmt: skip
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        try:
            deadline = time.monotonic() + 90.0
            while proc.poll() is None and time.monotonic() < deadline:
                with lock:
                    following = any(
                        m.get("state") == "FOLLOW"
                        for m in seen.get(f"coaa/{VEHICLE}/telemetry/state", [])
                    )
                if following and not statuses:
                    for reply in watcher.get(f"coaa/{VEHICLE}/status", timeout=5.0):
                        if reply.ok is not None:
                            statuses.append(json.loads(reply.ok.payload.to_bytes()))
                time.sleep(0.1)
            _, err = proc.communicate(timeout=30.0)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        for sub in subs:
            undeclare(sub)
    assert proc.returncode == 0, err.decode()[-2000:]
    summary = json.loads((tmp_path / "log" / "summary.json").read_text())
    assert summary["vehicle"] == VEHICLE and summary["exit_reason"] == "mission_complete"
    # Everything is under the overridden id, nothing under the mission's own.
    assert {k.split("/")[1] for k in seen} == {VEHICLE}
    assert set(scans) == {f"coaa/{VEHICLE}/sensor/scan"}
    assert set(seen) == {
        f"coaa/{VEHICLE}/telemetry/state",
        f"coaa/{VEHICLE}/telemetry/command",
        f"coaa/{VEHICLE}/telemetry/planner",
        f"coaa/{VEHICLE}/events",
    }
    cmds = seen[f"coaa/{VEHICLE}/telemetry/command"]
    assert len(cmds) >= 0.9 * (summary["setpoint_interval"]["count"] + 1)
    # Every planned command carries its scan (braking to rest at the end, "done", has none).
    assert all(c["scan_seq"] is not None for c in cmds[5:] if c["hold"] != "done")
    assert statuses and statuses[0]["state"] == "FOLLOW" and statuses[0]["vehicle"] == VEHICLE
    events = [e["event"] for e in seen[f"coaa/{VEHICLE}/events"]]
    assert "waypoint_reached" in events and "mission_complete" in events
