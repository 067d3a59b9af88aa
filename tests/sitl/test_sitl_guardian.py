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
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_sitl_flights import (
    FLIGHT_TIMEOUT_S,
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


def _fly_and_fault(tmp_path: Path, sig: signal.Signals, speed_m_s: float) -> dict[str, Any]:
    """Fly the estate guarded; at ``speed_m_s`` in FOLLOW send ``sig`` to coaa-fly (SIGKILL,
    or SIGSTOP: frozen, then killed once the guardian is done); returns the figures."""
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
        t_fault = time.monotonic()
        os.kill(apps[0], sig)
        if sig is not signal.SIGKILL:
            deadline = time.monotonic() + 30.0
            while time.monotonic() < deadline and '"done"' not in log.read_text():
                time.sleep(0.2)
            os.kill(apps[0], signal.SIGKILL)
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
    assert done["autopilot_boot_s"] is not None, "the guardian heard no LOCAL_POSITION_NED"
    track = load_track(sorted((tmp_path / "px4-ulog").glob("*.ulg")))
    t0 = t_fault - done["autopilot_boot_s"]  # PX4 time of the fault
    win = track.window(t0, t0 + 30.0)
    p0 = win.ned_m[0]
    d = np.hypot(*(win.ned_m[:, :2] - p0[:2]).T)
    k_max = int(np.argmax(d))
    nav = win.nav_state
    changes = [(float(win.status_t_s[k]), int(nav[k])) for k in range(1, nav.size)
               if nav[k] != nav[k - 1]]  # fmt: skip
    out = {
        "speed_m_s": float(np.hypot(*win.vel_ned_m_s[0, :2])),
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
    assert r["speed_m_s"] >= 4.3
    assert r["distance_m"] <= 4.0
    assert r["climb_m"] <= 1.0 and r["drop_m"] <= 1.0
    assert any(n == NAV_HOLD for _t, n in r["nav_changes"])
