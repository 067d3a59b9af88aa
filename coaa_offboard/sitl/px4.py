"""Start and stop a headless PX4 SITL with the SIH quadrotor, by its pid.

What upstream's ``make px4_sitl sihsim_quadx`` runs, without make: ``bin/px4 -d -i N -w
WORKDIR BUILD/etc`` with ``PX4_SIM_MODEL=sihsim_quadx PX4_SIMULATOR=sihsim
PX4_SYS_AUTOSTART=10040``, in a session of its own (a Ctrl-C in the caller's terminal does
not reach it), its console to a log file; ready when the console says "Ready for takeoff!".
Parameters go in as ``PX4_PARAM_<NAME>=<VALUE>``: PX4's ``rcS`` sets them after the airframe
defaults and before any module starts (so the SIH's origin is where it boots), and saves
them with the others in ``WORKDIR/parameters.bson``.

Ports of instance N (upstream's ``px4-rc.mavlink``; every socket on 127.0.0.1 in the
recipe's build): PX4 binds 14580+N (offboard link, sends to 14540+N), 18570+N (GCS link,
sends to ``PX4_GCS_REMOTE_PORT``, default 14550), 14280+N, 13030+N and 19450+N (the SIH
display link, which sends HIL_STATE_QUATERNION, the SIH's ground truth, to 19410+N).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from coaa_offboard.errors import ConfigError, FlightError
from coaa_offboard.loopback import udp_port_busy

READY_TEXT = "Ready for takeoff!"
BUILD_COMMAND = "make px4_sitl_default"


class Px4NotReady(FlightError):
    """PX4 exited during start-up, or never said it was ready."""


@dataclass(frozen=True)
class Px4Build:
    """A PX4-Autopilot source folder with a built SITL.

    Parameters
    ----------
    source_dir
        The PX4-Autopilot folder.
    """

    source_dir: Path

    @property
    def build_dir(self) -> Path:
        return self.source_dir / "build" / "px4_sitl_default"

    @property
    def binary(self) -> Path:
        return self.build_dir / "bin" / "px4"

    @property
    def etc_dir(self) -> Path:
        return self.build_dir / "etc"

    def tool(self, name: str) -> Path:
        """A PX4 shell command, e.g. ``tool("param")`` is ``bin/px4-param``."""
        return self.build_dir / "bin" / f"px4-{name}"

    @classmethod
    def locate(cls, source_dir: Path | str) -> Px4Build:
        """Check that ``source_dir`` is a PX4 folder with a SITL build (ConfigError if not)."""
        src = Path(source_dir).expanduser()
        if not src.is_dir():
            raise ConfigError(
                f"--px4-dir {src}: no such folder (expected the PX4-Autopilot source folder; "
                "see docs/sitl.md to fetch and build it)"
            )
        build = cls(src.resolve())
        if not (src / "ROMFS").is_dir() and not (src / "Tools").is_dir():
            raise ConfigError(
                f"--px4-dir {src}: not a PX4-Autopilot source folder (no ROMFS/ or Tools/)"
            )
        if not os.access(build.binary, os.X_OK) or not (build.etc_dir / "init.d-posix").is_dir():
            raise ConfigError(
                f"--px4-dir {src}: PX4 SITL is not built: no {build.binary} (build it with "
                f"'cd {src} && {BUILD_COMMAND}', docs/sitl.md)"
            )
        return build

    def gcs_port_configurable(self) -> bool:
        """True if this build's ``px4-rc.mavlink`` reads ``PX4_GCS_REMOTE_PORT``."""
        rc = self.etc_dir / "init.d-posix" / "px4-rc.mavlink"
        try:
            return "PX4_GCS_REMOTE_PORT" in rc.read_text(errors="replace")
        except OSError:
            return False


@dataclass(frozen=True)
class Px4Ports:
    """The UDP ports of PX4 SITL instance ``instance``."""

    instance: int
    gcs_port: int = 14550

    @property
    def offboard_local(self) -> int:
        return 14580 + self.instance

    @property
    def offboard_remote(self) -> int:
        """Where coaa-fly (MAVSDK) listens."""
        return 14540 + self.instance

    @property
    def sih_display_remote(self) -> int:
        """Where the SIH display link sends HIL_STATE_QUATERNION (the launcher listens)."""
        return 19410 + self.instance

    @property
    def px4_binds(self) -> tuple[int, ...]:
        """The ports PX4 itself binds."""
        n = self.instance
        return (14580 + n, 18570 + n, 14280 + n, 13030 + n, 19450 + n)

    @property
    def we_bind(self) -> tuple[int, ...]:
        """The ports the launcher (sensor) and coaa-fly bind, where PX4 sends."""
        return (self.offboard_remote, self.sih_display_remote)


def busy_ports(ports: Iterable[int]) -> list[int]:
    return [p for p in ports if udp_port_busy(p)]


def check_ports(ports: Px4Ports) -> None:
    """ConfigError naming every port of this instance that something already holds."""
    px4 = busy_ports(ports.px4_binds)
    ours = busy_ports(ports.we_bind)
    if not px4 and not ours:
        return
    parts = []
    if px4:
        parts.append(
            f"UDP {', '.join(map(str, px4))} (PX4 instance {ports.instance} binds these: "
            "another PX4 or a mock autopilot runs on this instance)"
        )
    if ours:
        parts.append(
            f"UDP {', '.join(map(str, ours))} (coaa-fly and the simulated rangefinder listen "
            "here: another flight on this instance?)"
        )
    raise ConfigError(
        "ports in use: " + "; ".join(parts) + ". Pick another --instance (ss -lunp shows who)"
    )


def param_env(params: Mapping[str, float]) -> dict[str, str]:
    """``PX4_PARAM_<NAME>`` variables for PX4's ``rcS`` (integers without a decimal point)."""
    out = {}
    for name, value in params.items():
        text = str(int(value)) if float(value).is_integer() else repr(float(value))
        out[f"PX4_PARAM_{name}"] = text
    return out


class Px4Sitl:
    """One PX4 SITL process (SIH quadrotor), started and stopped by pid.

    Parameters
    ----------
    build
        The PX4 build.
    instance
        PX4 instance number (ports shift with it).
    work_dir
        PX4's working directory (parameters, dataman, ULogs in ``log/``).
    console_log
        Where PX4's console goes.
    gcs_port
        Remote port of PX4's GCS link.
    params
        Parameters set at boot.
    fresh
        Wipe the saved parameters and dataman first.
    """

    def __init__(
        self,
        build: Px4Build,
        instance: int,
        work_dir: Path,
        console_log: Path,
        *,
        gcs_port: int = 14550,
        params: Mapping[str, float] | None = None,
        fresh: bool = False,
    ) -> None:
        self.build = build
        self.instance = instance
        self.work_dir = work_dir
        self.console_log = console_log
        self.gcs_port = gcs_port
        self.params = dict(params or {})
        self.fresh = fresh
        self.proc: subprocess.Popen[bytes] | None = None
        self.started_wall_s = 0.0

    def start(self) -> Px4Sitl:
        self.work_dir.mkdir(parents=True, exist_ok=True)
        if self.fresh:
            for name in ("parameters.bson", "parameters_backup.bson", "dataman"):
                with contextlib.suppress(FileNotFoundError):
                    (self.work_dir / name).unlink()
        env = {
            **os.environ,
            "PX4_SIM_MODEL": "sihsim_quadx",
            "PX4_SIMULATOR": "sihsim",
            "PX4_SYS_AUTOSTART": "10040",
            "PX4_GCS_REMOTE_PORT": str(self.gcs_port),
            **param_env(self.params),
        }
        self.console_log.parent.mkdir(parents=True, exist_ok=True)
        with self.console_log.open("wb") as out:
            self.started_wall_s = time.time()
            self.proc = subprocess.Popen(
                [str(self.build.binary), "-d", "-i", str(self.instance), "-w",
                 str(self.work_dir), str(self.build.etc_dir)],
                cwd=self.work_dir, env=env, stdin=subprocess.DEVNULL, stdout=out,
                stderr=subprocess.STDOUT, start_new_session=True,
            )  # fmt: skip
        return self

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def console_text(self) -> str:
        try:
            return self.console_log.read_text(errors="replace")
        except OSError:
            return ""

    def wait_ready(self, timeout_s: float = 120.0) -> float:
        """Wait for "Ready for takeoff!"; returns the seconds it took (Px4NotReady if not)."""
        assert self.proc is not None
        t0 = time.monotonic()
        while True:
            if READY_TEXT in self.console_text():
                return time.monotonic() - t0
            if self.proc.poll() is not None:
                raise Px4NotReady(
                    f"PX4 exited during start-up (code {self.proc.returncode}); see "
                    f"{self.console_log}:\n{_tail(self.console_text())}"
                )
            if time.monotonic() - t0 > timeout_s:
                raise Px4NotReady(
                    f"PX4 not ready after {timeout_s:g} s (no '{READY_TEXT}'); see "
                    f"{self.console_log}:\n{_tail(self.console_text())}"
                )
            time.sleep(0.2)

    def shell(self, tool: str, *args: str, timeout_s: float = 10.0) -> str:
        """Run a PX4 shell command on this instance (``px4-<tool> --instance N ...``)."""
        res = subprocess.run(
            [str(self.build.tool(tool)), "--instance", str(self.instance), *args],
            capture_output=True, text=True, timeout=timeout_s, check=False,
        )  # fmt: skip
        return res.stdout + res.stderr

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """SIGTERM to our pid (PX4 closes its ULog), SIGKILL after ``timeout_s``."""
        proc = self.proc
        if proc is None:
            return None
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    proc.kill()
                proc.wait(5.0)
        return proc.returncode

    def ulogs(self) -> list[Path]:
        """PX4's ULog files in its working directory, oldest first."""
        return sorted((self.work_dir / "log").glob("*/*.ulg"))


def _tail(text: str, lines: int = 15) -> str:
    return "\n".join(text.splitlines()[-lines:])


def copy_if_exists(src: Path, dst: Path) -> Path | None:
    if not src.is_file():
        return None
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy2(src, dst)
    return dst
