"""coaa-fly's command line: bad input exits 2 with nothing sent; a real SIGINT mid-flight."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from app_missions import mission_yaml

from coaa_offboard.app.cli import main


def _udp_listener() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.5)
    return s


def test_bad_mission_file_exits_2_naming_file_and_field(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(mission_yaml().replace("altitude_m: 2.5", "altitude_m: high"))
    listener = _udp_listener()  # a "vehicle": must receive nothing
    port = listener.getsockname()[1]
    try:
        code = main([str(bad), "--connect", f"udpout://127.0.0.1:{port}", "--no-progress"])
        err = capsys.readouterr().err
        with pytest.raises(TimeoutError):
            listener.recvfrom(2048)
    finally:
        listener.close()
    assert code == 2
    assert "bad.yaml" in err and "altitude_m" in err


def test_missing_file_and_bad_rate_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([str(tmp_path / "nope.yaml")]) == 2
    assert "nope.yaml" in capsys.readouterr().err
    good = tmp_path / "ok.yaml"
    good.write_text(mission_yaml())
    assert main([str(good), "--rate-hz", "80"]) == 2
    assert "--rate-hz" in capsys.readouterr().err
    assert main([str(good), "--sim"]) == 2  # no sim section
    assert "sim" in capsys.readouterr().err


def test_sigint_mid_flight_exits_130_with_a_message(tmp_path: Path) -> None:
    mission = tmp_path / "m.yaml"
    extra = """\
    sim:
      world: {type: random, kind: scattered, seed: 1}
    """
    mission.write_text(mission_yaml("  - {north_m: 40.0, east_m: 40.0}", extra=extra))
    log_dir = tmp_path / "log"
    proc = subprocess.Popen(
        [sys.executable, "-m", "coaa_offboard.app.cli", str(mission), "--sim",
         "--log-dir", str(log_dir), "--no-progress"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 90.0
        flying = False
        while time.monotonic() < deadline and not flying:
            time.sleep(0.5)
            log = log_dir / "flight.jsonl"
            if log.is_file():
                flying = '"state": "follow"' in log.read_text()
        assert flying, "the flight never reached FOLLOW"
        time.sleep(2.0)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "SIGINT" in err and "HOLD" in err
    summary = json.loads((log_dir / "summary.json").read_text())
    assert summary["exit_reason"] == "interrupted"
    events = [json.loads(x) for x in (log_dir / "flight.jsonl").read_text().splitlines()]
    names = [e["name"] for e in events if e["type"] == "event"]
    assert "stop_requested" in names and "stop_switched" in names


def test_signals_after_the_flight_do_not_cut_its_outputs_short(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A SIGINT while the finished flight writes its outputs, and another while the sim
    stops: the mission's exit code, every output written, nothing raised."""
    from coaa_offboard.app.flightlog import FlightLog
    from coaa_offboard.app.sim_stack import SimStack

    mission = tmp_path / "m.yaml"
    extra = """\
    sim:
      world: {type: random, kind: scattered, seed: 1}
    """
    mission.write_text(mission_yaml("  - {north_m: 4.0, east_m: 0.0}", extra=extra))
    sent: list[str] = []
    write_outputs, stop = FlightLog.write_outputs, SimStack.stop

    def interrupted_write(self: FlightLog, *args: object, **kwargs: object) -> object:
        os.kill(os.getpid(), signal.SIGINT)
        sent.append("outputs")
        return write_outputs(self, *args, **kwargs)  # type: ignore[arg-type]

    def interrupted_stop(self: SimStack) -> None:
        os.kill(os.getpid(), signal.SIGINT)
        sent.append("stop")
        stop(self)

    monkeypatch.setattr(FlightLog, "write_outputs", interrupted_write)
    monkeypatch.setattr(SimStack, "stop", interrupted_stop)
    log_dir = tmp_path / "log"
    code = main([str(mission), "--sim", "--log-dir", str(log_dir), "--no-progress"])
    err = capsys.readouterr().err
    assert sent == ["outputs", "stop"]
    assert code == 0, err
    assert "SIGINT after the flight" in err
    summary = json.loads((log_dir / "summary.json").read_text())
    assert summary["exit_reason"] == "mission_complete"
    for name in ("flight.jsonl", "learned_map.png", "learned_map.yaml"):
        assert (log_dir / name).is_file()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_second_late_signal_stops_at_once() -> None:
    from coaa_offboard.app.cli import LateSignals

    late = LateSignals()
    late.install()
    try:
        os.kill(os.getpid(), signal.SIGTERM)
        assert late.received == ["SIGTERM"]
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    finally:
        late.restore()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
