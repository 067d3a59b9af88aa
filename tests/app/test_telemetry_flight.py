"""coaa-fly on Zenoh: a stock subscriber (loopback, multicast off) watches a whole --sim
flight through real MAVSDK against the mock PX4, and queries status and map mid-flight.

The mission's sensor key is a custom one (``fleet/<vehicle>/lidar/front``), so the flight
also proves the app accepts a key other than ``coaa/<vehicle>/sensor/scan``.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import textwrap
import threading
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from simflight import fly_sim, open_world, until

from coaa_offboard.app.executor import Executor, State
from coaa_offboard.app.sim_stack import SimStack
from coaa_offboard.mission import parse_mission_yaml
from coaa_offboard.zenoh_io.bridge import undeclare
from coaa_offboard.zenoh_io.codec import decode_map, decode_scan

VEHICLE = "uavT"
SCAN_KEY = f"fleet/{VEHICLE}/lidar/front"

MISSION = textwrap.dedent(
    f"""\
    version: 1
    name: telemetry_flight
    frame: local_ned
    altitude_m: 2.5
    cruise_speed_m_s: 3.0
    v_max_m_s: 4.0
    acceptance_radius_m: 1.0
    end_action: land
    waypoints:
      - {{north_m: 6.0, east_m: 0.0}}
      - {{north_m: 24.0, east_m: 0.0}}
    sensor:
      zenoh_key: "fleet/{{vehicle}}/lidar/front"
      vehicle_id: {VEHICLE}
    """
)


# A cup of discs open to the south, across the second leg: the vector field flies into it,
# gets stuck, and A* finds the way round (measured: 3 replans, no collision).
CUP = tuple(
    (14.0 + 3.0 * math.cos(math.radians(a)), 3.0 * math.sin(math.radians(a)), 0.8)
    for a in range(-110, 111, 20)
)


def _peer_config(endpoint: str) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return conf


class Watcher:
    """A stock Zenoh subscriber of one vehicle's telemetry, events and scans."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.samples: dict[str, list[dict[str, Any]]] = {}
        self.encodings: dict[str, set[str]] = {}
        self.scan_stamps: set[float] = set()
        self.session: zenoh.Session | None = None
        self.subs: list[Any] = []
        self.replies: dict[str, list[Any]] = {}

    def open(self, endpoint: str) -> None:
        self.session = zenoh.open(_peer_config(endpoint))
        s = self.session
        self.subs = [
            s.declare_subscriber(f"coaa/{VEHICLE}/telemetry/*", self._json),
            s.declare_subscriber(f"coaa/{VEHICLE}/events", self._json),
            s.declare_subscriber(SCAN_KEY, self._scan),
        ]

    def _json(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr).removeprefix(f"coaa/{VEHICLE}/")
        msg = json.loads(sample.payload.to_bytes())
        with self.lock:
            self.samples.setdefault(key, []).append(msg)
            self.encodings.setdefault(key, set()).add(str(sample.encoding))

    def _scan(self, sample: zenoh.Sample) -> None:
        scan = decode_scan(sample.payload.to_bytes())
        with self.lock:
            self.scan_stamps.add(scan.timestamp_s)

    def query(self, topic: str) -> list[Any]:
        assert self.session is not None
        replies = list(self.session.get(f"coaa/*/{topic}", timeout=5.0))
        out = []
        for r in replies:
            if r.ok is not None:
                out.append((str(r.ok.key_expr), json.loads(r.ok.payload.to_bytes())))
            else:
                assert r.err is not None
                out.append(("error", r.err.payload.to_bytes().decode()))
        self.replies.setdefault(topic, []).extend(out)
        return out

    def close(self) -> None:
        for sub in self.subs:
            undeclare(sub)
        if self.session is not None:
            session: Any = self.session
            session.close()


def _increasing(msgs: list[dict[str, Any]], field: str) -> bool:
    values = [m[field] for m in msgs]
    return all(b > a for a, b in itertools.pairwise(values))


def test_a_stock_subscriber_sees_the_whole_flight(tmp_path: Path) -> None:
    mission = parse_mission_yaml(MISSION, "telemetry.yaml")
    assert mission.sensor.key == SCAN_KEY
    world = open_world(40.0, 20.0, discs=CUP)
    w = Watcher()

    def before(stack: SimStack) -> None:
        assert stack.zenoh_endpoint is not None
        w.open(stack.zenoh_endpoint)

    async def during(ex: Executor, stack: SimStack) -> None:
        await until(lambda: ex.state is State.FOLLOW and ex.astar_calls > 0, 60.0)
        await asyncio.to_thread(w.query, "status")
        await asyncio.to_thread(w.query, "map")

    try:
        out, _, _, ex = fly_sim(mission, tmp_path, world=world, before=before, during=during)
        # The publisher flushed before the session closed; give the subscriber a moment.
        for _ in range(100):
            with w.lock:
                states = list(w.samples.get("telemetry/state", []))
            if states and states[-1]["state"] == "DONE":
                break
            threading.Event().wait(0.02)
    finally:
        w.close()
    assert out.result.ok, out.result.message
    s = w.samples
    assert set(s) == {"telemetry/state", "telemetry/command", "telemetry/planner", "events"}
    assert all(enc == {"application/json"} for enc in w.encodings.values())
    for topic, msgs in s.items():
        assert all(m["v"] == 1 and m["vehicle"] == VEHICLE for m in msgs), topic
        assert _increasing(msgs, "seq"), f"{topic}: seq not increasing"
        assert _increasing(msgs, "t_s") or topic == "events", f"{topic}: t_s not increasing"

    # -- state: 10 Hz from connection to the end -----------------------------------------------
    states = s["telemetry/state"]
    span = states[-1]["t_s"] - states[0]["t_s"]
    assert len(states) >= 4.0 * span  # nominal 10 Hz; latest-value may drop a few
    st = states[len(states) // 2]
    assert len(st["position_ned_m"]) == 3 and len(st["velocity_ned_m_s"]) == 3
    assert len(st["attitude_deg"]) == 3 and st["attitude_deg"][2] == st["yaw_deg"]
    assert {m["mode"] for m in states} >= {"OFFBOARD", "LAND"}
    assert any(m["armed"] for m in states)
    assert all(
        m["battery_remaining"] is None or 0.0 <= m["battery_remaining"] <= 1.0 for m in states
    )
    assert any(m["battery_v"] is not None for m in states)
    assert states[-1]["state"] == "DONE"
    follow = [m for m in states if m["state"] == "FOLLOW"]
    assert follow and min(-m["position_ned_m"][2] for m in follow) > 1.5  # flying at 2.5 m

    # -- command: every tick, with its send time and the scan behind it ------------------------
    cmds = s["telemetry/command"]
    sent = out.summary["setpoint_interval"]["count"] + 1  # fresh commands sent in FOLLOW
    assert len(cmds) >= 0.9 * sent
    assert _increasing(cmds, "tick") and _increasing(cmds, "sent_s")
    assert cmds[-1]["tick"] >= sent
    # Braking to rest at the end ("done") is not shaped from a planner output: no scan.
    planned = [c for c in cmds if c["hold"] != "done"]
    stamped = [c for c in cmds if c["scan_seq"] is not None]
    assert len(stamped) >= len(planned) - 5  # all but the ticks before the first output
    assert sum(c["scan_seq"] is not None for c in cmds if c["hold"] == "done") <= 1
    for c in stamped:
        assert c["scan_timestamp_s"] in w.scan_stamps  # a scan that really was published
        assert c["scan_age_s"] == c["sent_s"] - c["scan_received_s"]
        assert 0.0 < c["scan_age_s"] < 1.0
        assert c["speed_m_s"] == math.hypot(*c["velocity_ned_m_s"][:2])
    moving = [c for c in cmds if c["hold"] is None]
    assert moving and max(c["speed_m_s"] for c in moving) > 1.0
    seqs = [c["scan_seq"] for c in stamped]
    assert all(b >= a for a, b in itertools.pairwise(seqs))  # never an older scan

    # -- planner: status per step, A* path after a replan --------------------------------------
    plans = s["telemetry/planner"]
    assert plans[0]["waypoints_ned_m"] == [[6.0, 0.0], [24.0, 0.0]]
    assert {p["waypoint_index"] for p in plans} == {0, 1}
    assert {"AVOID", "FOLLOW_PATH"} <= {p["mode"] for p in plans}
    for p in plans:
        assert set(p["counters"]) >= {"replans", "scans", "stuck"}
        assert len(p["target_ned_m"]) == 2 and isinstance(p["stuck"], bool)
    replans = [p["counters"]["replans"] for p in plans]
    assert replans == sorted(replans) and replans[-1] == out.summary["astar_calls"] > 0
    with_path = [p for p in plans if p["mode"] == "FOLLOW_PATH"]
    assert with_path and all(p["path_ned_m"] for p in with_path)
    for p in with_path:  # A* paths end exactly on the leg's mission waypoint
        assert p["path_ned_m"][-1] == p["waypoints_ned_m"][p["waypoint_index"]]
    # Every scan published while the planner flew reached it (latest-value may drop a few).
    first = min(c["scan_timestamp_s"] for c in stamped)
    last = max(c["scan_timestamp_s"] for c in stamped)
    flown = [t for t in w.scan_stamps if first <= t <= last]
    assert len(flown) > 50
    assert plans[-1]["counters"]["scans"] >= 0.9 * len(flown) - 2

    # -- events: mode changes, replans, waypoints, completion ----------------------------------
    events = s["events"]
    names = [e["event"] for e in events]
    states_seen = [e["detail"]["state"] for e in events if "state" in e["detail"]]
    assert states_seen[:4] == ["CONNECT", "PREFLIGHT", "ARM", "TAKEOFF"]
    assert "FOLLOW" in states_seen and states_seen[-1] == "DONE"
    assert any("vehicle_mode" in e["detail"] for e in events if e["event"] == "mode_change")
    wps = [e["detail"]["waypoint_index"] for e in events if e["event"] == "waypoint_reached"]
    assert wps == [0, 1]
    assert names.count("mission_complete") == 1
    solved = [e for e in events if e["event"] == "replan" and e["detail"]["phase"] == "solved"]
    assert len(solved) == out.summary["astar_calls"]
    assert all(e["detail"]["status"] in ("FOUND", "NO_PATH") for e in solved)
    assert set(names) <= {
        "stuck", "replan", "failsafe", "waypoint_reached", "mission_complete", "mode_change",
        "sensor_stale",
    }  # fmt: skip

    # -- queryables, asked mid-flight -----------------------------------------------------------
    [(key, status)] = w.replies["status"]
    assert key == f"coaa/{VEHICLE}/status"
    assert status["v"] == 1 and status["vehicle"] == VEHICLE
    assert status["state"] == "FOLLOW" and status["waypoints_total"] == 2
    assert status["waypoint_index"] in (0, 1) and status["distance_to_goal_m"] > 0.0
    [(key, map_msg)] = w.replies["map"]
    assert key == f"coaa/{VEHICLE}/map"
    spec, occupancy = decode_map(map_msg)
    assert spec == ex.planner.grid.spec
    known = np.isfinite(occupancy)
    assert 0 < known.sum() < known.size
    i, j = np.nonzero(occupancy > 0.5)
    n, e = spec.cell_to_world(i, j)
    cup = np.asarray(CUP)
    near = np.min(np.hypot(n[:, None] - cup[:, 0], e[:, None] - cup[:, 1]), axis=1)
    # Obstacles only where the cup is: within its 0.8 m radius, a cell's diagonal and the
    # mock's position-estimate error (scans integrated at the estimate; CI saw 1.54 m).
    assert i.size > 0 and np.all(near < 2.0)
