"""coaa-sitl's refusals (exit 2, naming what is wrong), against made-up PX4 folders.

No PX4 here: a folder with a ``bin/px4`` shell script stands in for a build. Instance 9's
ports are used (PX4 binds 14589, 18579, 14289, 13039, 19459; coaa-fly and the launcher
listen on 14549 and 19419).
"""

from __future__ import annotations

import os
import re
import socket
import stat
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from coaa_offboard.sitl.cli import main, zenoh_config_text
from coaa_offboard.sitl.px4 import Px4Ports, param_env

REPO = Path(__file__).resolve().parents[2]
MISSION = str(REPO / "missions" / "factory_floor.yaml")
INSTANCE = "9"


def fake_px4(root: Path, script: str | None, *, gcs_env: bool = True) -> Path:
    """A PX4-Autopilot folder; with ``script``, a "built" one whose bin/px4 runs it."""
    src = root / "PX4-Autopilot"
    (src / "ROMFS").mkdir(parents=True)
    if script is None:
        return src
    build = src / "build" / "px4_sitl_default"
    (build / "bin").mkdir(parents=True)
    (build / "etc" / "init.d-posix").mkdir(parents=True)
    rc = "udp_gcs_port_remote=${PX4_GCS_REMOTE_PORT:-14550}\n" if gcs_env else "14550\n"
    (build / "etc" / "init.d-posix" / "px4-rc.mavlink").write_text(rc)
    px4 = build / "bin" / "px4"
    px4.write_text("#!/bin/sh\n" + script)
    px4.chmod(px4.stat().st_mode | stat.S_IXUSR)
    return src


def run(capsys: pytest.CaptureFixture[str], tmp_path: Path, *args: str) -> tuple[int, str]:
    code = main([MISSION, "--instance", INSTANCE, "--log-dir", str(tmp_path / "log"),
                 "--work-dir", str(tmp_path / "work"), *args])  # fmt: skip
    return code, capsys.readouterr().err


@pytest.fixture
def no_env(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    monkeypatch.delenv("COAA_PX4_DIR", raising=False)
    yield


def test_no_px4_folder_given(
    no_env: None, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    code, err = run(capsys, tmp_path)
    assert code == 2
    assert "no PX4 folder: give --px4-dir DIR or set COAA_PX4_DIR" in err


def test_missing_folder(no_env: None, capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    missing = tmp_path / "nowhere"
    code, err = run(capsys, tmp_path, "--px4-dir", str(missing))
    assert code == 2
    assert f"--px4-dir {missing}: no such folder" in err


def test_folder_from_the_environment(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    monkeypatch.setenv("COAA_PX4_DIR", str(tmp_path / "elsewhere"))
    code, err = run(capsys, tmp_path)
    assert code == 2 and f"--px4-dir {tmp_path / 'elsewhere'}: no such folder" in err


def test_not_a_px4_folder(no_env: None, capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, err = run(capsys, tmp_path, "--px4-dir", str(tmp_path))
    assert code == 2 and "not a PX4-Autopilot source folder" in err


def test_unbuilt_folder(no_env: None, capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    src = fake_px4(tmp_path, None)
    code, err = run(capsys, tmp_path, "--px4-dir", str(src))
    assert code == 2
    assert "PX4 SITL is not built" in err
    assert str(src / "build" / "px4_sitl_default" / "bin" / "px4") in err
    assert f"cd {src} && make px4_sitl_default" in err


@pytest.mark.parametrize("port", [14589, 19459, 14549, 19419])
def test_busy_port_is_named(
    no_env: None, capsys: pytest.CaptureFixture[str], tmp_path: Path, port: int
) -> None:
    src = fake_px4(tmp_path, "exit 0\n")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", port))
        code, err = run(capsys, tmp_path, "--px4-dir", str(src))
    assert code == 2
    assert re.search(rf"ports in use: UDP {port} ", err), err
    assert "--instance" in err


def test_busy_zenoh_port(no_env: None, capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    src = fake_px4(tmp_path, "exit 0\n")
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        code, err = run(capsys, tmp_path, "--px4-dir", str(src), "--zenoh-port", str(port))
    assert code == 2 and f"ports in use: TCP {port} (--zenoh-port)" in err


def test_gcs_port_needs_a_build_that_reads_it(
    no_env: None, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    src = fake_px4(tmp_path, "exit 0\n", gcs_env=False)
    code, err = run(capsys, tmp_path, "--px4-dir", str(src), "--gcs-port", "14651")
    assert code == 2 and "does not read PX4_GCS_REMOTE_PORT" in err


def test_mission_without_a_world(
    no_env: None, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    text = Path(MISSION).read_text()
    mission = tmp_path / "no_world.yaml"
    mission.write_text(text[: text.index("\nsim:")] + "\n")
    src = fake_px4(tmp_path, "exit 0\n")
    code = main([str(mission), "--px4-dir", str(src), "--instance", INSTANCE])
    err = capsys.readouterr().err
    assert code == 2 and "coaa-sitl needs a sim section with the world" in err


def _started_pid(err: str) -> int:
    m = re.search(r"started \(pid (\d+)\)", err)
    assert m is not None, err
    return int(m.group(1))


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def test_px4_never_ready_names_the_log_and_is_stopped(
    no_env: None, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    src = fake_px4(
        tmp_path, 'echo "fake px4 $*"; echo "$PX4_PARAM_COM_OBL_RC_ACT"; exec sleep 60\n'
    )
    t0 = time.monotonic()
    code, err = run(capsys, tmp_path, "--px4-dir", str(src), "--ready-timeout", "1")
    assert code == 2
    log = tmp_path / "log" / "px4-console.log"
    assert f"PX4 not ready after 1 s (no 'Ready for takeoff!'); see {log}" in err
    assert time.monotonic() - t0 < 20.0
    pid = _started_pid(err)
    assert _gone(pid)
    console = log.read_text().splitlines()
    # Started as upstream's SIH SITL: -d -i N -w WORKDIR BUILD/etc, parameters in its env.
    assert console[0] == (
        f"fake px4 -d -i 9 -w {tmp_path / 'work'} {src / 'build' / 'px4_sitl_default' / 'etc'}"
    )
    assert console[1] == "5"


def test_px4_exiting_at_start_up(
    no_env: None, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    src = fake_px4(tmp_path, 'echo "ERROR [init] no such airframe"; exit 3\n')
    code, err = run(capsys, tmp_path, "--px4-dir", str(src))
    assert code == 2
    assert "PX4 exited during start-up (code 3)" in err
    assert "ERROR [init] no such airframe" in err
    assert str(tmp_path / "log" / "px4-console.log") in err


def test_fresh_wipes_parameters_and_dataman(
    no_env: None, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    src = fake_px4(tmp_path, "exit 1\n")
    work = tmp_path / "work"
    work.mkdir()
    for name in ("parameters.bson", "dataman", "keep.txt"):
        (work / name).write_text("x")
    run(capsys, tmp_path, "--px4-dir", str(src))
    assert (work / "parameters.bson").exists()
    run(capsys, tmp_path, "--px4-dir", str(src), "--fresh")
    assert sorted(p.name for p in work.iterdir()) == ["keep.txt"]


def test_ports_and_parameter_environment() -> None:
    p = Px4Ports(2, 14650)
    assert p.px4_binds == (14582, 18572, 14282, 13032, 19452)
    assert p.we_bind == (14542, 19412)
    assert param_env({"COM_OBL_RC_ACT": 5.0, "COM_OF_LOSS_T": 1.5, "SIH_LOC_LAT0": 47.397742}) == {
        "PX4_PARAM_COM_OBL_RC_ACT": "5",
        "PX4_PARAM_COM_OF_LOSS_T": "1.5",
        "PX4_PARAM_SIH_LOC_LAT0": "47.397742",
    }


def test_zenoh_configs_are_loopback_only() -> None:
    import zenoh

    for role in ("sensor", "app"):
        text = zenoh_config_text(role, 17449)
        assert "tcp/127.0.0.1:17449" in text
        assert "multicast: { enabled: false }" in text
        conf = zenoh.Config.from_json5(text)
        assert conf.get_json("scouting/multicast/enabled") == "false"
