"""The fault matrix on PX4 SITL (``coaa-bench faults --px4-dir DIR``).

Each row starts PX4 SITL (SIH quadrotor) fresh on its instance with the project's parameter
set (:mod:`coaa_offboard.sitl`), runs the simulated rangefinder in this process fed with the
SIH's ground-truth pose, and flies ``coaa-fly --connect`` as a child process through a UDP
impairment proxy (:class:`UdpProxy`) between the app and PX4's API link, so link loss,
packet loss and latency are injected on the wire. The ground truth (SIH, from
HIL_STATE_QUATERNION) and PX4's mode (HEARTBEAT on the GCS link) are sampled live.

Rows that need hooks inside the app or a fault PX4 SITL cannot simulate are reported with
``skipped`` and why. Rows run one at a time (one PX4 instance).
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from coaa_offboard.bench.faults_bench import (
    SCENARIOS,
    TRIGGER_M_S,
    FaultRow,
    Marks,
    Sampler,
    judge,
    mission_yaml,
    open_world,
    read_log,
    rebuilt_summary,
    zenoh_app_config,
)
from coaa_offboard.errors import ConfigError

SKIPPED_ON_SITL = {
    "arming-denied": "PX4 SITL has no switch to fail its pre-arm checks on demand",
    "offboard-rejected": "PX4 SITL accepts OFFBOARD whenever its estimate is good",
    "position-lost": "SIH's estimator cannot be made to lose its position on demand",
    "gps-lost": "SIH ignores 'failure gps off' (only the MAVLink simulator's GPS takes it)",
    "planner-freeze": "needs a hook inside the app (the app is a child process on SITL)",
    "event-loop-freeze": "needs a hook inside the app (the app is a child process on SITL)",
}
MODE_NAMES = {
    (1, 0): "MANUAL", (2, 0): "ALTCTL", (3, 0): "POSCTL", (4, 2): "TAKEOFF", (4, 3): "HOLD",
    (4, 4): "MISSION", (4, 5): "RTL", (4, 6): "LAND", (6, 0): "OFFBOARD", (4, 1): "READY",
}  # fmt: skip
"""PX4 custom_mode (main, sub) -> name, as the mock names its modes."""
MAV_CMD_DO_SET_MODE = 176


class UdpProxy:
    """A UDP relay between PX4's API link and the app, with link loss, packet loss and
    latency injected in both directions.

    PX4 sends to ``px4_side_port`` (where MAVSDK would listen); the relay forwards to the
    app's ``udpin`` port from a socket of its own, and relays the app's replies back to the
    address PX4 sent from.
    """

    def __init__(self, px4_side_port: int, app_port: int, seed: int = 0) -> None:
        self._a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._a.bind(("127.0.0.1", px4_side_port))
        self._b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._b.bind(("127.0.0.1", 0))
        self._app = ("127.0.0.1", app_port)
        self._px4: tuple[str, int] | None = None
        self._rng = random.Random(seed)
        self.down_until_s = -1.0
        self.loss_fraction = 0.0
        self.latency_s = 0.0
        self._queue: list[tuple[float, socket.socket, bytes, Any]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="udp-proxy", daemon=True)
        self._thread.start()

    def _offer(self, sock: socket.socket, data: bytes, to: Any, now: float) -> None:
        if now < self.down_until_s:
            return
        if self.loss_fraction and self._rng.random() < self.loss_fraction:
            return
        if self.latency_s <= 0.0 and not self._queue:
            sock.sendto(data, to)
            return
        self._queue.append((now + self.latency_s, sock, data, to))

    def _run(self) -> None:
        while not self._stop.is_set():
            timeout = 0.005 if self._queue else 0.1
            ready, _, _ = select.select([self._a, self._b], [], [], timeout)
            now = time.monotonic()
            for sock in ready:
                try:
                    data, addr = sock.recvfrom(65535)
                except OSError:
                    continue
                if sock is self._a:
                    self._px4 = addr
                    self._offer(self._b, data, self._app, now)
                elif self._px4 is not None:
                    self._offer(self._a, data, self._px4, now)
            while self._queue and self._queue[0][0] <= now:
                _, sock, data, to = self._queue.pop(0)
                with contextlib.suppress(OSError):
                    sock.sendto(data, to)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self._a.close()
        self._b.close()


class GcsLink:
    """PX4's GCS link (pymavlink): its mode from HEARTBEAT, and commands a ground station
    would send."""

    def __init__(self, port: int, target_system: int) -> None:
        from pymavlink import mavutil

        self._conn: Any = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
        )
        self.target_system = target_system
        self.mode = "?"
        self.texts: list[tuple[float, str]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="gcs-link", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        # No heartbeat of our own: a GCS heartbeat would keep PX4's data-link-loss
        # failsafe (NAV_DLL_ACT) from firing when the app dies.
        while not self._stop.is_set():
            try:
                msg = self._conn.recv_match(
                    type=["HEARTBEAT", "STATUSTEXT"], blocking=True, timeout=0.2
                )
            except OSError:
                return
            if msg is None:
                continue
            if msg.get_type() == "STATUSTEXT":
                self.texts.append((time.monotonic(), str(msg.text)))
            elif msg.get_srcSystem() == self.target_system and msg.get_srcComponent() == 1:
                main = (msg.custom_mode >> 16) & 0xFF
                sub = (msg.custom_mode >> 24) & 0xFF
                self.mode = MODE_NAMES.get((main, sub if main == 4 else 0), f"{main}/{sub}")

    def set_mode(self, main: int, sub: int) -> None:
        """MAV_CMD_DO_SET_MODE with a PX4 custom mode, as QGroundControl sends it."""
        self._conn.mav.command_long_send(
            self.target_system, 1, MAV_CMD_DO_SET_MODE, 0, 1, main, sub, 0, 0, 0, 0
        )

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self._conn.close()


def _sih_sampler(link: Any, gcs: GcsLink) -> Sampler:
    """Truth from the SIH link; velocity by differencing positions over >= 50 ms."""
    last: dict[str, Any] = {}

    def read() -> tuple[Any, Any, float, str] | None:
        p = link.position_ned_m()
        if p is None:
            return None
        now = time.monotonic()
        v = last.get("v", (0.0, 0.0, 0.0))
        if "p" in last and now - last["t"] >= 0.05:
            dt = now - last["t"]
            v = tuple((a - b) / dt for a, b in zip(p, last["p"], strict=True))
            last.update(p=p, t=now, v=v)
        elif "p" not in last:
            last.update(p=p, t=now, v=v)
        return p, v, -float(p[2]), gcs.mode  # down is below the SIH origin, its ground

    return Sampler(read).start()


def run_sitl_matrix(
    names: list[str], out_dir: Path, px4_dir: Path, instance: int, gcs_port: int | None
) -> list[FaultRow]:
    """Each row on a fresh PX4 SITL, one at a time."""
    from coaa_offboard.sitl.px4 import Px4Build, Px4Ports, check_ports

    if not 0 <= instance <= 9:
        raise ConfigError(f"--instance {instance}: expected 0-9")
    build = Px4Build.locate(px4_dir)
    ports = Px4Ports(instance, gcs_port if gcs_port is not None else 14650 + instance)
    check_ports(ports)
    version = subprocess.run(
        ["git", "-C", str(px4_dir), "rev-parse", "--short=10", "HEAD"],
        capture_output=True, text=True, check=False,
    ).stdout.strip()  # fmt: skip
    rows = []
    for name in names:
        if name in SKIPPED_ON_SITL:
            rows.append(FaultRow(name, target="px4-sitl", skipped=SKIPPED_ON_SITL[name]))
            continue
        try:
            rows.append(run_sitl_row(name, out_dir / name, build, ports))
            rows[-1].extra["px4_version"] = version or None
        except Exception as exc:
            import traceback

            rows.append(
                FaultRow(
                    name,
                    target="px4-sitl",
                    error=f"{type(exc).__name__}: {exc}",
                    response=traceback.format_exc()[-600:],
                )
            )
        print(f"coaa-bench faults: {name} done", file=sys.stderr, flush=True)
    return rows


def _wait(pred: Callable[[], bool], timeout_s: float, alive: Callable[[], bool]) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and alive():
        if pred():
            return True
        time.sleep(0.02)
    return False


def run_sitl_row(name: str, log_dir: Path, build: Any, ports: Any) -> FaultRow:
    """One row on a fresh PX4 SITL."""
    from coaa_offboard.loopback import free_tcp_port, free_udp_port
    from coaa_offboard.mission import parse_mission_yaml
    from coaa_offboard.sim.rangefinder import RangefinderParams
    from coaa_offboard.sim.rangefinder_node import MovingDisc, RangefinderNode
    from coaa_offboard.sitl.cli import AFTER_READY, default_work_dir, verify_params
    from coaa_offboard.sitl.params import flight_params
    from coaa_offboard.sitl.px4 import Px4Sitl, copy_if_exists
    from coaa_offboard.sitl.sih_link import SihLink
    from coaa_offboard.zenoh_io.bridge import ScanPublisher
    from coaa_offboard.zenoh_io.config import ZenohSettings, open_session

    sc = SCENARIOS[name]
    log_dir.mkdir(parents=True, exist_ok=True)
    text = mission_yaml(north_m=sc.north_m, geofence=sc.geofence)
    (log_dir / "mission.yaml").write_text(text)
    mission = parse_mission_yaml(text, "faults.yaml")
    world = open_world(posts=sc.posts)
    params = flight_params(mission)
    if name == "battery-emergency":
        params["SYS_FAILURE_EN"] = 1.0
    boot = {k: v for k, v in params.items() if k not in AFTER_READY}
    px4 = Px4Sitl(
        build, ports.instance, default_work_dir(ports.instance), log_dir / "px4-console.log",
        gcs_port=ports.gcs_port, params=boot, fresh=True,
    )  # fmt: skip
    marks = Marks(detected_by_px4=name == "app-sigkill")
    link: Any = None
    gcs: GcsLink | None = None
    proxy: UdpProxy | None = None
    session: Any = None
    publisher: Any = None
    node: Any = None
    sampler: Sampler | None = None
    child: subprocess.Popen[bytes] | None = None
    code: int | None = None
    app_dir = log_dir / "app"
    try:
        px4.start()
        px4.wait_ready(120.0)
        link = SihLink(ports.sih_display_remote, ports.instance + 1)
        verify_params(link, px4, params)
        origin = [link.read_param(n) for n in ("SIH_LOC_LAT0", "SIH_LOC_LON0", "SIH_LOC_H0")]
        if None in origin:
            raise RuntimeError("PX4 did not answer for SIH_LOC_LAT0/LON0/H0")
        link.set_origin(*[float(x) for x in origin if x is not None])
        if not link.wait_pose(10.0):
            raise RuntimeError("no HIL_STATE_QUATERNION from PX4")
        gcs = GcsLink(ports.gcs_port, ports.instance + 1)
        app_port = free_udp_port()
        proxy = UdpProxy(ports.offboard_remote, app_port)
        zport = free_tcp_port()
        endpoint = f"tcp/127.0.0.1:{zport}"
        session = open_session(ZenohSettings(listen=(endpoint,)))
        publisher = ScanPublisher(session, mission.sensor.vehicle_id, key=mission.sensor.key)
        node = RangefinderNode(
            world, link, publisher, RangefinderParams(range_max_m=mission.planner.r_obs_m)
        ).start()
        sampler = _sih_sampler(link, gcs)
        cfg = log_dir / "zenoh-app.json5"
        cfg.write_text(zenoh_app_config(endpoint))
        cmd = [
            sys.executable, "-m", "coaa_offboard.app.cli", str(log_dir / "mission.yaml"),
            "--connect", f"udpin://127.0.0.1:{app_port}", "--zenoh-config", str(cfg),
            "--log-dir", str(app_dir), "--no-progress",
        ]  # fmt: skip
        marks.app_start_s = time.monotonic()
        with open(log_dir / "coaa-fly.stderr", "wb") as err:
            child = subprocess.Popen(cmd, stdout=err, stderr=err, start_new_session=True)
        proc = child

        def alive() -> bool:
            return proc.poll() is None

        def fast() -> bool:
            return (
                gcs is not None
                and gcs.mode == "OFFBOARD"
                and (sampler is not None and sampler.track.latest_speed() >= TRIGGER_M_S)
            )

        if name == "waypoint-towards-fence":
            ok = _wait(lambda: gcs is not None and gcs.mode == "OFFBOARD", 120.0, alive)
            marks.fence = True
        else:
            ok = _wait(fast, 150.0, alive)
        if not ok:
            marks.notes.append(f"never reached {TRIGGER_M_S} m/s in OFFBOARD; injected anyway")
        marks.speed_m_s = sampler.track.latest_speed()
        marks.inject_s = time.monotonic()
        _inject_sitl(name, child, proxy, gcs, node, px4, link, marks, MovingDisc)
        with contextlib.suppress(subprocess.TimeoutExpired):
            code = child.wait(120.0)
        if child.poll() is None:
            child.kill()
            code = child.wait()
        code = code if code is None or code >= 0 else 128 - code
        # What PX4 does next.
        watch_s = 25.0 if name == "app-sigkill" else 8.0
        end = time.monotonic() + watch_s
        while time.monotonic() < end and (link.armed or time.monotonic() < marks.inject_s + 3):
            time.sleep(0.1)
    finally:
        if child is not None and child.poll() is None:
            child.kill()
            child.wait()
        for thing in (sampler,):
            if thing is not None:
                thing.stop()
        if node is not None:
            node.stop()
        if publisher is not None:
            publisher.close()
        if session is not None:
            session.close()
        closables: tuple[Any, ...] = (proxy, gcs, link)
        for closable in closables:
            if closable is not None:
                with contextlib.suppress(Exception):
                    closable.close()
        px4.stop()
        for ulog in px4.ulogs():
            with contextlib.suppress(OSError):
                if ulog.stat().st_mtime >= px4.started_wall_s:
                    copy_if_exists(ulog, log_dir / "px4-ulog" / ulog.name)
    assert sampler is not None
    _, summary, _ = read_log(app_dir)
    reason = summary.get("exit_reason") if summary else None
    message = str(summary.get("message", "")) if summary else "no summary.json"
    static = _static_truth(sampler, world, node)
    row = judge(
        name, marks, sampler.track, app_dir, world=world, static_truth=static,
        exit_reason=reason, exit_code=code, message=message,
    )  # fmt: skip
    row.target = "px4-sitl"
    row.extra["px4_statustext_after"] = [
        txt for t, txt in (gcs.texts if gcs is not None else []) if t >= marks.inject_s
    ][:12]
    if name == "app-sigkill":
        t, _, _, _, modes = sampler.track.arrays()
        records, _, _ = read_log(app_dir)
        if records:
            row.extra["log_lost_s"] = round(marks.inject_s - float(records[-1]["t_s"]), 3)
        row.extra["summary_rebuilt"] = rebuilt_summary(app_dir)
        for m in ("HOLD", "LAND", "RTL"):
            k = np.nonzero((t >= marks.inject_s) & (modes == m))[0]
            if k.size:
                row.extra[f"px4_{m.lower()}_after_s"] = round(float(t[k[0]] - marks.inject_s), 2)
    (log_dir / "row.json").write_text(json.dumps(row.as_json(), indent=2) + "\n")
    return row


def _static_truth(sampler: Sampler, world: Any, node: Any) -> tuple[int, float]:
    from coaa_offboard.sim.clearance import ClearanceTally
    from coaa_offboard.sim.vehicle import VehicleParams

    _, p, _, alt, _ = sampler.track.arrays()
    off = node.offset_ne_m if node is not None else world.start
    tally = ClearanceTally(world, off, VehicleParams().radius_m)
    if p.size:
        tally.add_many(p[:, 0], p[:, 1], alt)
    return tally.truth.collisions, tally.truth.min_clearance_m


def _inject_sitl(
    name: str, child: Any, proxy: UdpProxy, gcs: GcsLink, node: Any, px4: Any, link: Any,
    marks: Marks, mover: Any,
) -> None:  # fmt: skip
    if name == "link-loss-3s":
        proxy.down_until_s = time.monotonic() + 3.0
    elif name == "packet-loss-30pct":
        proxy.loss_fraction = 0.3
    elif name == "latency-300ms":
        proxy.latency_s = 0.3
        marks.notes.append("0.3 s added each way (UDP proxy)")
    elif name == "pilot-takeover":
        gcs.set_mode(4, 3)  # AUTO.LOITER (HOLD), as QGroundControl's mode menu sends it
        marks.notes.append("DO_SET_MODE HOLD from the GCS link")
    elif name == "app-sigkill":
        os.kill(child.pid, signal.SIGKILL)
    elif name == "app-sigint":
        os.kill(child.pid, signal.SIGINT)
    elif name == "rangefinder-silent":
        node.pause()
    elif name in ("rangefinder-garbage", "rangefinder-frozen"):
        node.set_fault(name.split("-")[1])
    elif name in ("low-battery", "critical-battery"):
        # The SIH battery drains to SIM_BAT_MIN_PCT in SIM_BAT_DRAIN s: 1 s, to 14 % (below
        # BAT_LOW_THR 15 %) or 6 % (below BAT_CRIT_THR 7 %), as the mock's rows set it.
        pct = "14" if name == "low-battery" else "6"
        px4.shell("param", "set", "SIM_BAT_MIN_PCT", pct)
        px4.shell("param", "set", "SIM_BAT_DRAIN", "1")
        marks.notes.append(f"SIM_BAT_MIN_PCT {pct}, SIM_BAT_DRAIN 1 s: battery to {pct} % in ~1 s")
    elif name == "battery-emergency":
        out = px4.shell("failure", "battery", "off")
        marks.notes.append(f"'failure battery off' (battery empty): {out.strip()[-120:]}")
    elif name == "moving-obstacle-1.5ms":
        pose = link.pose()
        n, e = (pose[0], pose[1]) if pose is not None else (0.0, 0.0)
        off = node.offset_ne_m
        marks.world_offset_ne_m = off
        disc = mover(
            (n + off[0] + 25.0, e + off[1] + 7.5), (0.0, -1.5), 0.5, time.monotonic(), 10.0
        )
        node.add_mover(disc)
        marks.mover = disc
        marks.notes.append("disc r 0.5 m, 25 m ahead, 7.5 m east, walking west at 1.5 m/s")
    elif name == "waypoint-towards-fence":
        marks.notes.append("C-shaped geofence; the straight route to (50, 0) crosses its notch")
