"""coaa-telemetry against a publishing vehicle on loopback."""

from __future__ import annotations

import io
import json
import threading
from pathlib import Path

import pytest
import zenoh
from rich.console import Console

from coaa_offboard.zenoh_io.config import loopback_config
from coaa_offboard.zenoh_io.telemetry import TelemetryPublisher
from coaa_offboard.zenoh_io.telemetry_cli import VehicleView, build_parser, main, render, run


def _run_cli_while_publishing(endpoint: str, argv: list[str]) -> str:
    out = io.StringIO()
    args = build_parser().parse_args([*argv, "--connect", endpoint, "--duration", "20"])
    done = threading.Event()
    with (
        zenoh.open(loopback_config(listen=(endpoint,))) as app,
        TelemetryPublisher(app, "uav1") as tel1,
        TelemetryPublisher(app, "uav2") as tel2,
    ):

        def target() -> None:
            run(args, out, width=250)
            done.set()

        cli = threading.Thread(target=target)
        cli.start()
        k = 0
        while not done.wait(0.02):  # keep publishing until the CLI has seen enough
            tel1.publish_state({"mode": "OFFBOARD", "armed": True, "k": k})
            tel2.publish_event("stuck", {"k": k})
            k += 1
        cli.join(5.0)
    return out.getvalue()


def test_json_all_vehicles(endpoint: str) -> None:
    lines = _run_cli_while_publishing(endpoint, ["--json", "--count", "6"]).splitlines()
    assert len(lines) == 6
    samples = [json.loads(line) for line in lines]
    keys = {s["key"] for s in samples}
    assert keys <= {"coaa/uav1/telemetry/state", "coaa/uav2/events"}
    for s in samples:
        assert s["encoding"] == "application/json"
        assert s["payload"]["v"] == 1
        assert s["payload"]["vehicle"] in ("uav1", "uav2")


def test_json_one_vehicle(endpoint: str) -> None:
    out = _run_cli_while_publishing(endpoint, ["--json", "--vehicle", "uav2", "--count", "3"])
    samples = [json.loads(line) for line in out.splitlines()]
    assert [s["key"] for s in samples] == ["coaa/uav2/events"] * 3
    assert all(s["payload"]["event"] == "stuck" for s in samples)


def test_live_view_shows_vehicles(endpoint: str) -> None:
    out = _run_cli_while_publishing(endpoint, ["--count", "6"])
    assert "uav1" in out and "OFFBOARD" in out and "uav2" in out and "stuck" in out


def test_render_table() -> None:
    views = {
        "uav1": VehicleView(
            msgs={
                "telemetry/state": {
                    "mode": "OFFBOARD",
                    "armed": True,
                    "position_ned_m": [1.0, 2.0, -10.0],
                    "battery_remaining": 0.5,
                },
                "telemetry/planner": {"mode": "REPLAN", "stuck": True, "target_ned_m": [5, None]},
            },
            last_event="replan",
            received_s=10.0,
        )
    }
    console = Console(file=io.StringIO(), width=250)
    console.print(render(views, now_s=12.0))
    text = console.file.getvalue()  # type: ignore[attr-defined]
    for expected in ("uav1", "OFFBOARD", "1.0 2.0 -10.0", "50%", "REPLAN", "5.0 -", "2.0"):
        assert expected in text


def test_bad_arguments_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--vehicle", "a/b", "--json", "--count", "1"]) == 2
    assert "vehicle id" in capsys.readouterr().err
    assert main(["--connect", "tcp/0.0.0.0:7447"]) == 2
    assert "not loopback" in capsys.readouterr().err
    assert main(["--zenoh-config", str(tmp_path / "missing.json5")]) == 2
    assert "not found" in capsys.readouterr().err
