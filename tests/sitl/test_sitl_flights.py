"""Flights on real PX4 SITL through coaa-sitl, judged by the SIH ground truth in the ULog.

Run when ``COAA_PX4_DIR`` names a PX4-Autopilot folder with a SITL build (docs/sitl.md);
``COAA_PX4_INSTANCE`` picks the instance (default 0), ``COAA_PX4_GCS_PORT`` where its GCS
link sends (default 14550). Each flight starts PX4 fresh and takes a few minutes::

    COAA_PX4_DIR=~/px4-sitl/PX4-Autopilot pytest -m sitl tests/sitl
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
PX4_DIR = os.environ.get("COAA_PX4_DIR")
INSTANCE = os.environ.get("COAA_PX4_INSTANCE", "0")
GCS_PORT = os.environ.get("COAA_PX4_GCS_PORT")

pytestmark = [
    pytest.mark.sitl,
    pytest.mark.skipif(not PX4_DIR, reason="COAA_PX4_DIR is not set (no PX4 SITL build)"),
]
FLIGHT_TIMEOUT_S = 600.0


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def coaa_sitl(mission: str, log_dir: Path, *extra: str) -> list[str]:
    cmd = [
        sys.executable, "-m", "coaa_offboard.sitl.cli", str(REPO / "missions" / mission),
        "--px4-dir", str(PX4_DIR), "--instance", INSTANCE, "--fresh", "--log-dir", str(log_dir),
        *extra,
    ]  # fmt: skip
    if GCS_PORT:
        cmd += ["--gcs-port", GCS_PORT]
    return cmd


def summary(log_dir: Path) -> dict[str, Any]:
    out: dict[str, Any] = json.loads((log_dir / "summary.json").read_text())
    return out


def assert_clean_flight(s: dict[str, Any]) -> None:
    assert s["exit_reason"] == "mission_complete", s["message"]
    assert s["waypoints_reached"] == s["waypoints_total"]
    assert s["truth_source"].startswith("ULog vehicle_local_position_groundtruth")
    assert s["truth_samples"] > 1000
    assert s["collisions"] == 0
    assert s["min_clearance_m"] >= s["truth"]["vehicle_radius_m"]


@pytest.mark.timeout(FLIGHT_TIMEOUT_S)
@pytest.mark.parametrize("mission", ["estate_inventory.yaml", "factory_floor.yaml"])
def test_mission_on_px4(mission: str, tmp_path: Path) -> None:
    res = subprocess.run(coaa_sitl(mission, tmp_path), timeout=FLIGHT_TIMEOUT_S - 30, check=False)
    assert res.returncode == 0
    s = summary(tmp_path)
    assert_clean_flight(s)
    (interval,) = s["truth"]["intervals"]
    assert interval["landing_s"] is not None  # landed and disarmed
    assert list((tmp_path / "px4-ulog").glob("*.ulg"))
    assert "Ready for takeoff!" in (tmp_path / "px4-console.log").read_text()


@pytest.mark.timeout(FLIGHT_TIMEOUT_S)
def test_two_flights_in_a_row_on_one_px4(tmp_path: Path) -> None:
    """Issue 12: after landing from OFFBOARD, PX4 stays in OFFBOARD disarmed and refuses to
    arm again; the second flight must complete too."""
    res = subprocess.run(
        coaa_sitl("factory_floor.yaml", tmp_path, "--flights", "2"),
        timeout=FLIGHT_TIMEOUT_S - 30,
        check=False,
    )
    firsts = [summary(tmp_path / f"flight-{k}") for k in (1, 2)]
    for s in firsts:
        assert_clean_flight(s)
    assert res.returncode == 0


def _watch_speed(endpoint: str, fast: threading.Event, speed_m_s: float) -> Any:
    """A Zenoh session on coaa-sitl's sensor endpoint; sets ``fast`` once the app reports
    FOLLOW at ``speed_m_s`` or more."""
    import zenoh

    from coaa_offboard.zenoh_io.config import loopback_config

    # Listening too, so the app's session (which listens nowhere) can link to this one.
    session = zenoh.open(loopback_config(listen=("tcp/127.0.0.1:0",), connect=(endpoint,)))

    def on_state(sample: Any) -> None:
        msg = json.loads(bytes(sample.payload.to_bytes()))
        v = msg.get("velocity_ned_m_s") or [None, None]
        moving = None not in v[:2] and math.hypot(v[0], v[1]) >= speed_m_s
        if msg.get("state") == "FOLLOW" and moving:
            fast.set()

    sub = session.declare_subscriber("coaa/*/telemetry/state", on_state)
    return session, sub


def _open_when_fast(port: int, speed_m_s: float) -> Any:
    """A session watching coaa-sitl's sensor endpoint (retried while coaa-sitl starts),
    returned once the app reports FOLLOW at ``speed_m_s`` or more; close it."""
    fast = threading.Event()
    session = None
    deadline = time.monotonic() + 60.0
    while session is None and time.monotonic() < deadline:
        try:
            session, _sub = _watch_speed(f"tcp/127.0.0.1:{port}", fast, speed_m_s)
        except Exception:
            time.sleep(1.0)
    assert session is not None, "coaa-sitl's Zenoh session never opened"
    if not fast.wait(300.0):
        session.close()
        raise AssertionError(f"the app never flew at {speed_m_s} m/s in FOLLOW")
    return session


@pytest.mark.timeout(FLIGHT_TIMEOUT_S)
def test_stop_at_speed(tmp_path: Path) -> None:
    """SIGINT at about 5 m/s (the estate's legs, FOLLOW at 4.5 m/s or more by the estimate):
    at rest within 3 m past the signal point, no reversal over 0.5 m, no height loss over
    0.3 m, by the ground truth (issue 12's goals)."""
    port = free_tcp_port()
    proc = subprocess.Popen(coaa_sitl("estate_inventory.yaml", tmp_path, "--zenoh-port", str(port)))
    session = None
    try:
        session = _open_when_fast(port, 4.5)
        proc.send_signal(signal.SIGINT)
        code = proc.wait(FLIGHT_TIMEOUT_S - 360)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if session is not None:
            session.close()
    assert code == 130
    s = summary(tmp_path)
    assert s["exit_reason"] == "interrupted"
    assert s["collisions"] == 0
    stop = s["stop"]
    assert stop["speed_m_s"] >= 4.0
    assert stop["rest_after_s"] is not None, stop
    assert stop["rest_distance_m"] <= 3.0, stop
    assert stop["reversal_m"] <= 0.5, stop
    assert stop["height_loss_m"] <= 0.3, stop


def _children(pid: int) -> list[int]:
    """Processes whose parent is ``pid`` (from /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


@pytest.mark.timeout(FLIGHT_TIMEOUT_S)
def test_app_killed_at_speed_px4_holds_then_lands_in_place(tmp_path: Path) -> None:
    """coaa-fly SIGKILLed in FOLLOW at 3 m/s or more (no hold, no goodbye): with the
    recommended parameters PX4 flies the last (anchored) setpoint for COM_OF_LOSS_T, then
    HOLDs, and lands there once the app's heartbeat has been gone for COM_DL_LOSS_T
    (NAV_DLL_ACT Land): no climb to a return altitude, no flight home. By the ULog's truth."""
    from coaa_offboard.sitl.ulog_truth import NAV_HOLD, NAV_LAND, NAV_OFFBOARD, load_track

    port = free_tcp_port()
    proc = subprocess.Popen(
        coaa_sitl("factory_floor.yaml", tmp_path, "--zenoh-port", str(port), "--settle", "40")
    )
    session = None
    try:
        session = _open_when_fast(port, 3.0)
        apps = [
            c for c in _children(proc.pid)
            if b"coaa_offboard.app.cli" in Path(f"/proc/{c}/cmdline").read_bytes()
        ]  # fmt: skip
        assert len(apps) == 1, apps
        os.kill(apps[0], signal.SIGKILL)
        code = proc.wait(FLIGHT_TIMEOUT_S - 360)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if session is not None:
            session.close()
    assert code == 128 + signal.SIGKILL
    track = load_track(sorted((tmp_path / "px4-ulog").glob("*.ulg")))
    nav = track.nav_state
    changes = [k for k in range(1, nav.size) if nav[k] != nav[k - 1]]
    after = [k for k in changes if nav[k - 1] == NAV_OFFBOARD]
    assert after, "PX4 never left OFFBOARD"
    k = after[-1]
    assert nav[k] == NAV_HOLD, f"offboard loss went to nav_state {nav[k]}, not HOLD"
    t_fs = float(track.status_t_s[k])
    landed = [j for j in changes if j > k and nav[j] == NAV_LAND]
    assert landed, "PX4 never landed after the offboard loss"
    t_land = float(track.status_t_s[landed[0]])
    t_kill = t_fs - 1.0  # COM_OF_LOSS_T: the last setpoint arrived about then
    win = track.window(t_kill, t_land)
    p0 = win.ned_m[0]
    dist = float(np.max(np.hypot(*(win.ned_m[:, :2] - p0[:2]).T)))
    climb = float(np.max(win.altitude_m) - -p0[2])
    print(
        f"\nkilled at {float(np.hypot(*win.vel_ned_m_s[0, :2])):.2f} m/s: HOLD after "
        f"COM_OF_LOSS_T, at most {dist:.2f} m from the kill point, {climb:.2f} m higher, "
        f"LAND {t_land - t_fs:.1f} s after HOLD"
    )
    # The anchored last setpoint's bound (docs/flight.md): 1 m + v / MPC_XY_P, plus HOLD's
    # own stop and its wander on a drifting estimate.
    assert dist <= 8.0
    assert climb <= 1.5  # the estimate's altitude wander, not a 30 m return altitude
    assert t_land - t_fs <= 40.0
