"""The guardian (app/guardian.py) on real PX4 SITL: coaa-fly, with its guardian wired in
(tests/sitl/guarded/sitecustomize.py, the executor's beat/release calls), SIGKILLed at about
5 m/s on the estate mission; judged by the SIH ground truth in the ULog.

Run as tests/sitl/test_sitl_flights.py is (``COAA_PX4_DIR``, ``COAA_PX4_INSTANCE``,
``COAA_PX4_GCS_PORT``)::

    COAA_PX4_DIR=~/px4-sitl/PX4-Autopilot pytest -m sitl tests/sitl/test_sitl_guardian.py -s
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_sitl_flights import (
    FLIGHT_TIMEOUT_S,
    GCS_PORT,
    PX4_DIR,
    _children,
    _open_when_fast,
    coaa_sitl,
    free_tcp_port,
)

REPO = Path(__file__).resolve().parents[2]

pytestmark = [
    pytest.mark.sitl,
    pytest.mark.skipif(not PX4_DIR, reason="COAA_PX4_DIR is not set (no PX4 SITL build)"),
]


def _guarded_env(log: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        [str(REPO / "tests" / "sitl" / "guarded"), *filter(None, [env.get("PYTHONPATH")])]
    )
    env["COAA_GUARDIAN_WRAP"] = "1"
    env["COAA_GUARDIAN_LOG"] = str(log)
    return env


def _boot_on_gcs_link(listen_s: float = 0.3) -> float | None:
    """PX4's boot time on this machine's monotonic clock [s]: min(arrival - time_boot_ms)
    over what PX4's GCS link sends to ``COAA_PX4_GCS_PORT`` for ``listen_s`` (None: no
    port given, or nothing heard)."""
    from pymavlink.dialects.v20 import common as mavlink

    if not GCS_PORT:
        return None
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    best: float | None = None
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", int(GCS_PORT)))
        sock.settimeout(0.05)
        end = time.monotonic() + listen_s
        while time.monotonic() < end:
            try:
                data = sock.recv(65536)
            except TimeoutError:
                continue
            now = time.monotonic()
            for msg in mav.parse_buffer(data) or ():
                t_ms = getattr(msg, "time_boot_ms", None)
                if t_ms is not None:
                    boot = now - t_ms / 1000.0
                    best = boot if best is None else min(best, boot)
    return best


def _fly_and_fault(tmp_path: Path, sig: signal.Signals, speed_m_s: float) -> dict[str, Any]:
    """Fly the estate guarded; at ``speed_m_s`` in FOLLOW send ``sig`` to coaa-fly (SIGKILL,
    or SIGSTOP: frozen; the guardian continues it when it is done); returns the figures."""
    from coaa_offboard.sitl.ulog_truth import load_track

    log = tmp_path / "guardian.jsonl"
    port = free_tcp_port()
    proc = subprocess.Popen(
        coaa_sitl("estate_inventory.yaml", tmp_path, "--zenoh-port", str(port), "--settle", "40"),
        env=_guarded_env(log),
    )
    session = None
    try:
        session = _open_when_fast(port, speed_m_s)
        apps = [
            c for c in _children(proc.pid)
            if b"coaa_offboard.app.cli" in Path(f"/proc/{c}/cmdline").read_bytes()
        ]  # fmt: skip
        assert len(apps) == 1, apps
        boot_gcs_s = _boot_on_gcs_link()
        t_fault = time.monotonic()
        os.kill(apps[0], sig)
        proc.wait(FLIGHT_TIMEOUT_S - 360)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if session is not None:
            session.close()
    events = [json.loads(x) for x in log.read_text().splitlines()]
    done = events[-1]
    assert done["event"] == "done", events
    track = load_track(sorted((tmp_path / "px4-ulog").glob("*.ulg")))
    if done["autopilot_boot_s"] is not None:
        boot_s = done["autopilot_boot_s"]
    else:  # blind: PX4's boot time as the GCS link showed it at the fault
        assert boot_gcs_s is not None, "no PX4 clock (set COAA_PX4_GCS_PORT)"
        boot_s = boot_gcs_s
    t0 = t_fault - boot_s  # PX4 time of the fault
    win = track.window(t0, t0 + 30.0)
    p0 = win.ned_m[0]
    d = np.hypot(*(win.ned_m[:, :2] - p0[:2]).T)
    k_max = int(np.argmax(d))
    nav = win.nav_state
    changes = [(float(win.status_t_s[k]), int(nav[k])) for k in range(1, nav.size)
               if nav[k] != nav[k - 1]]  # fmt: skip
    end_s = done["hold_confirmed_s"] or done["gave_up_s"] or done["set_mode_s"]
    k_end = int(np.searchsorted(win.t_s, end_s - boot_s)) if end_s is not None else d.size
    out = {
        "speed_m_s": float(np.hypot(*win.vel_ned_m_s[0, :2])),
        "stop_m": float(d[: max(k_end, 1)].max()),  # until the guardian's HOLD
        "distance_m": float(d[k_max]),
        "farthest_after_s": float(win.t_s[k_max] - t0),
        "back_m": float(d[k_max] - d[-1]),
        "climb_m": float(np.max(win.altitude_m) - -p0[2]),
        "drop_m": float(-p0[2] - np.min(win.altitude_m[: k_max + 1])),
        "nav_changes": [(round(t - t0, 2), n) for t, n in changes],
        "events": events,
        "first_hold_after_s": done["first_hold_s"] - t_fault,
        "set_mode_after_s": None if done["set_mode_s"] is None else done["set_mode_s"] - t_fault,
        "hold_confirmed_after_s": None
        if done["hold_confirmed_s"] is None
        else done["hold_confirmed_s"] - t_fault,
    }
    summary = tmp_path / "summary.json"
    out["boot_check_s"] = (
        None
        if boot_gcs_s is None or done["autopilot_boot_s"] is None
        else boot_gcs_s - done["autopilot_boot_s"]
    )  # the two clock mappings agree?
    out["app_exit"] = json.loads(summary.read_text())["exit_reason"] if summary.exists() else None
    print(f"\n{sig.name} at {out['speed_m_s']:.2f} m/s: {json.dumps(out, default=str)}")
    return out


@pytest.mark.timeout(FLIGHT_TIMEOUT_S)
def test_app_killed_at_5_m_s_guardian_stops_within_4_m(tmp_path: Path) -> None:
    """SIGKILL at 4.5 m/s or more: the guardian takes over within 50 ms, holds without
    feed-forward, HOLDs once at rest; by the truth within 4 m of the kill point."""
    from coaa_offboard.sitl.ulog_truth import NAV_HOLD

    r = _fly_and_fault(tmp_path, signal.SIGKILL, 4.5)
    kinds = [e["event"] for e in r["events"]]
    assert kinds == ["ready", "app_gone", "take_over", "done"], kinds
    done = r["events"][-1]
    assert r["first_hold_after_s"] <= 0.05
    assert done["listening_on_app_port"] and done["telemetry"]
    assert done["hold_confirmed_s"] is not None
    assert r["speed_m_s"] >= 4.0  # the watcher's 4.5 m/s is the estimate's
    assert r["stop_m"] <= 4.0
    # Then PX4's HOLD on SIH's drifting estimate (0.1-0.35 m/s, up to 1.4 m in height,
    # seen in these runs) until the data-link-loss landing.
    assert r["distance_m"] <= 5.0
    assert r["climb_m"] <= 1.5 and r["drop_m"] <= 1.0
    assert any(n == NAV_HOLD for _t, n in r["nav_changes"])


@pytest.mark.timeout(FLIGHT_TIMEOUT_S)
def test_app_frozen_at_5_m_s_guardian_stops_it(tmp_path: Path) -> None:
    """SIGSTOP at 4.5 m/s or more (the whole app frozen, its port held): 0.3 s later the
    guardian holds blind (no telemetry) for hold_max_s, sends HOLD, and continues the app,
    which finds the vehicle in HOLD and ends its flight."""
    from coaa_offboard.sitl.ulog_truth import NAV_HOLD

    r = _fly_and_fault(tmp_path, signal.SIGSTOP, 4.5)
    kinds = [e["event"] for e in r["events"]]
    assert kinds == ["ready", "take_over", "done"], kinds
    take, done = r["events"][1], r["events"][-1]
    assert take["reason"] == "heartbeat_stale" and take["paused"]
    assert 0.3 <= take["age_s"] < 0.4
    assert not done["listening_on_app_port"]
    assert r["speed_m_s"] >= 4.0
    # 0.3 s of the frozen app's last setpoint (1.3 m), the hold's stop (2 m), then the
    # SIH estimate's creep after the hard brake (~1 m): 3.55 m (at 3.6 m/s) and 4.46 m (at
    # 4.6 m/s) in the runs of docs/guardian.md.
    assert r["stop_m"] <= 5.0
    assert r["distance_m"] <= 5.5
    assert any(n == NAV_HOLD for _t, n in r["nav_changes"])


@pytest.mark.timeout(FLIGHT_TIMEOUT_S)
def test_guarded_mission_ends_with_the_guardian_standing_down(tmp_path: Path) -> None:
    """A whole estate mission with the guardian on: it never takes over (no false alarm on
    this loaded 2-core machine, nor at the end's mode changes), and stands down when the
    app stops it."""
    from test_sitl_flights import assert_clean_flight, summary

    log = tmp_path / "guardian.jsonl"
    res = subprocess.run(
        coaa_sitl("estate_inventory.yaml", tmp_path),
        env=_guarded_env(log),
        timeout=FLIGHT_TIMEOUT_S - 30,
        check=False,
    )
    events = [json.loads(x)["event"] for x in log.read_text().splitlines()]
    assert events == ["ready", "stand_down"], events
    assert res.returncode == 0
    assert_clean_flight(summary(tmp_path))
