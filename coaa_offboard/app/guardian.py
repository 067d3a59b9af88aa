"""The guardian: a separate process that stops the vehicle when ``coaa-fly`` dies or freezes.

The app's command watchdog (:mod:`.watchdog`) is a thread of the app: it covers a frozen
asyncio loop, but not a process that is killed, stopped (SIGSTOP) or stuck holding the GIL
(MAVSDK's C++ thread then re-sends the last setpoint forever). Nor can the setpoint stream
be shaped so that its last command stops the vehicle within 4 m at 5 m/s: PX4's position
loop ``v_sp = v_ff + MPC_XY_P (p_sp - p)`` puts the rest point of any setpoint that cruises
at ``v`` about ``v / MPC_XY_P`` (5.3 m at 5 m/s) ahead. The guardian is the last line:

1. The app starts it before arming (:meth:`Guardian.start`) and, every control tick,
   writes a heartbeat into shared memory (:meth:`HeartbeatWriter.beat`, a seqlock'd fixed
   record: monotonic time, the NED position and velocity estimate and its sample time, yaw,
   the altitude setpoint, a "commanding in OFFBOARD" flag). Before it awaits a mode change
   it asked for, it calls :meth:`HeartbeatWriter.switching` (a longer deadline until the
   next beat); when it hands the vehicle to HOLD/LAND itself, or the pilot takes it,
   :meth:`HeartbeatWriter.release`.
2. The guardian watches a pipe whose write end only the app holds (end of file: the app
   is gone, seen within a millisecond or so) and the heartbeat's age. While the app is
   commanding and it is gone, or its heartbeat is older than ``deadline_s`` (0.3 s, longer
   than the watchdog thread's 0.15 s so that the thread acts first when it can), the
   guardian takes over: it streams a position hold without feed-forward at the predicted
   current position (last position + velocity x its age) at 20 Hz, with the app's target
   system/component; once the vehicle is at rest (or after ``hold_max_s``) it sends
   ``MAV_CMD_DO_SET_MODE`` AUTO LOITER (HOLD), confirms it by heartbeat and exits.
3. A frozen app that is still alive may still be re-sending its last (moving) setpoint
   through MAVSDK's own thread; the guardian stops it (SIGSTOP) for the takeover and lets it
   go on (SIGCONT) afterwards, when the vehicle is in HOLD: the app then sees the mode
   change and stops commanding. If the app comes back before the guardian sent anything,
   it stands down; once it took over it never gives back.

How it reaches the autopilot (docs/guardian.md): PX4 takes MAVLink from any source
address on its UDP port, so the guardian sends from a socket of its own to the autopilot's
port; PX4 keeps streaming to the first client it heard (the app), so for telemetry (at
rest, HOLD confirmed) the guardian binds the app's own port once the app is dead and the
port is free. A frozen app keeps its port: the guardian then works blind (holds for
``hold_max_s``, sends HOLD a few times, unconfirmed).

The guardian process imports pymavlink and the standard library only (no MAVSDK, numba or
Zenoh): ``python -m coaa_offboard.app.guardian`` is ready about 0.25 s after it is started
on an idle machine (0.6-0.7 s with PX4 SITL on the other core).
"""

from __future__ import annotations

import argparse
import contextlib
import enum
import errno
import json
import math
import mmap
import os
import select
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Protocol

from coaa_offboard.errors import ConfigError, FlightError

# seq (odd while written), beat time, position sample time [s, monotonic], position NED
# [m], velocity NED [m/s], yaw [deg], altitude setpoint (down) [m], flags (bit 0
# commanding; bits 8-15 and 16-23 the autopilot's system and component id, 0 unknown).
_RECORD = struct.Struct("<Q d d 3d 3d d d Q")
_SEQ = struct.Struct("<Q")
_BODY_OFFSET = _SEQ.size
_BODY = struct.Struct("<d d 3d 3d d d Q")
RECORD_SIZE = _RECORD.size
FLAG_COMMANDING = 1
FLAG_SWITCHING = 2  # the app awaits a mode change it asked for: the longer deadline holds

# PX4 custom modes (PX4_FACTS.md): main mode << 16 | sub mode << 24.
PX4_MAIN_AUTO, PX4_SUB_LOITER = 4, 3
PX4_MAIN_OFFBOARD = 6
CUSTOM_MODE_HOLD = (PX4_SUB_LOITER << 24) | (PX4_MAIN_AUTO << 16)
CUSTOM_MODE_OFFBOARD = PX4_MAIN_OFFBOARD << 16
MAV_CMD_DO_SET_MODE = 176
MAV_MODE_FLAG_CUSTOM = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_FRAME_LOCAL_NED = 1
# Position + yaw; velocity, acceleration and yaw rate ignored (POSITION_TARGET_TYPEMASK).
TYPE_MASK_POSITION_YAW = 8 | 16 | 32 | 64 | 128 | 256 | 2048
MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID = 6, 8
# MAVSDK as a ground station (the app's ids); the guardian speaks as the same GCS.
GCS_SYSTEM_ID, GCS_COMPONENT_ID = 245, 190


class GuardianError(FlightError):
    """The guardian could not be started (or its connection URL is not one it can use)."""


# --------------------------------------------------------------------------- the record
@dataclass(frozen=True)
class Heartbeat:
    """One heartbeat of the app, as the guardian reads it.

    ``beat_s``: when it was written; ``position_s``: time of the position sample [s,
    ``time.monotonic``]; ``position_ned_m`` [m], ``velocity_ned_m_s`` [m/s] (PX4's local
    NED), ``yaw_deg`` [deg], ``down_setpoint_m``: the altitude setpoint [m, down].
    """

    seq: int
    beat_s: float
    position_s: float
    position_ned_m: tuple[float, float, float]
    velocity_ned_m_s: tuple[float, float, float]
    yaw_deg: float
    down_setpoint_m: float
    commanding: bool
    target: tuple[int, int] = (0, 0)
    switching: bool = False


class HeartbeatWriter:
    """The app's side of the heartbeat record: one :meth:`beat` per control tick.

    A seqlock: the sequence number is odd while the record is written, so that the reader
    never takes a half-written record. A beat costs a few microseconds (two ``pack_into``
    calls on an mmap; ``bench`` figures in docs/guardian.md).
    """

    def __init__(self, buf: mmap.mmap, clock: Callable[[], float] = time.monotonic) -> None:
        self._buf = buf
        self._clock = clock
        self._seq = 0
        self._released = False
        self._closed = False
        self.commanding = False  # the last beat's flag
        self._target_bits = 0
        self._last: tuple[float, Sequence[float], Sequence[float], float, float, int] | None = None

    def set_target(self, system_id: int, component_id: int = 1) -> None:
        """The autopilot's MAVLink ids as the app found them (once, after connecting;
        MAVSDK's ``System.get_system_id()``); the guardian addresses its commands there."""
        if not (0 < system_id < 256 and 0 < component_id < 256):
            raise ValueError(f"MAVLink ids must be 1-255, got {system_id}/{component_id}")
        self._target_bits = (system_id << 8) | (component_id << 16)

    def beat(
        self,
        position_ned_m: Sequence[float],
        velocity_ned_m_s: Sequence[float],
        *,
        position_s: float | None,
        yaw_deg: float,
        down_setpoint_m: float,
        commanding: bool = True,
    ) -> None:
        """Record the tick: the newest estimate (sampled at ``position_s`` [s, monotonic];
        None: now) and whether the app is commanding in OFFBOARD. A beat after
        :meth:`release` keeps the flag cleared (once released, always released)."""
        now = self._clock()
        flags = (FLAG_COMMANDING if commanding and not self._released else 0) | self._target_bits
        t_pos = now if position_s is None else position_s
        self.commanding = bool(flags & FLAG_COMMANDING)
        self._last = (t_pos, position_ned_m, velocity_ned_m_s, yaw_deg, down_setpoint_m, flags)
        self._write(now, t_pos, position_ned_m, velocity_ned_m_s, yaw_deg, down_setpoint_m, flags)

    def switching(self) -> None:
        """The app is about to await a mode change it asked for (HOLD, LAND): no command is
        sent meanwhile, so the guardian allows ``switch_deadline_s`` instead of
        ``deadline_s`` until the next beat (or :meth:`release`). A death still counts at
        once."""
        if self._last is None or self._released:
            return
        t_pos, p, v, yaw_deg, down_m, flags = self._last
        self._write(self._clock(), t_pos, p, v, yaw_deg, down_m, flags | FLAG_SWITCHING)

    def release(self) -> None:
        """The app handed the vehicle over (HOLD/LAND, or the pilot took it): from now on
        the guardian does nothing, whatever happens to the app."""
        self._released = True
        self.commanding = False
        now = self._clock()
        nan3 = (math.nan, math.nan, math.nan)
        self._write(now, now, nan3, nan3, math.nan, math.nan, self._target_bits)

    @property
    def released(self) -> bool:
        return self._released

    def close(self) -> None:
        """No more beats (the guardian was stopped): later calls do nothing."""
        self._closed = True

    def _write(
        self,
        beat_s: float,
        position_s: float,
        p: Sequence[float],
        v: Sequence[float],
        yaw_deg: float,
        down_m: float,
        flags: int,
    ) -> None:
        if self._closed:
            return  # a beat after Guardian.stop() must not raise into the control loop
        buf = self._buf
        seq = self._seq
        _SEQ.pack_into(buf, 0, seq + 1)
        _BODY.pack_into(
            buf, _BODY_OFFSET, beat_s, position_s, p[0], p[1], p[2], v[0], v[1], v[2],
            yaw_deg, down_m, flags,
        )  # fmt: skip
        self._seq = seq + 2
        _SEQ.pack_into(buf, 0, seq + 2)


def read_heartbeat(buf: mmap.mmap | bytes | bytearray) -> Heartbeat | None:
    """The newest complete heartbeat in ``buf``, or None before the first one."""
    for _ in range(1000):
        (seq1,) = _SEQ.unpack_from(buf, 0)
        if seq1 == 0:
            return None
        if seq1 & 1:
            continue
        body = _BODY.unpack_from(buf, _BODY_OFFSET)
        (seq2,) = _SEQ.unpack_from(buf, 0)
        if seq1 == seq2:
            return Heartbeat(
                seq=seq1,
                beat_s=body[0],
                position_s=body[1],
                position_ned_m=(body[2], body[3], body[4]),
                velocity_ned_m_s=(body[5], body[6], body[7]),
                yaw_deg=body[8],
                down_setpoint_m=body[9],
                commanding=bool(body[10] & FLAG_COMMANDING),
                target=((body[10] >> 8) & 0xFF, (body[10] >> 16) & 0xFF),
                switching=bool(body[10] & FLAG_SWITCHING),
            )
    return None  # a writer that never finishes a record is a frozen writer


# --------------------------------------------------------------------------- decisions
class Verdict(enum.Enum):
    WAIT = "wait"  # the app is alive and beating (or not commanding): keep watching
    TAKE_OVER = "take_over"
    EXIT = "exit"  # nothing to guard any more (released, or gone while not commanding)


@dataclass(frozen=True)
class GuardianConfig:
    """How the guardian judges the app and holds the vehicle.

    Parameters
    ----------
    deadline_s
        Heartbeat age at which a commanding app counts as frozen [s] (longer than the
        command watchdog's 0.15 s, so that the app's own thread acts first when it can).
    switch_deadline_s
        Heartbeat age allowed while the app awaits a mode change it asked for
        (:meth:`HeartbeatWriter.switching`; the executor gives the switch 3 s) [s].
    rate_hz
        Hold setpoint rate [Hz].
    rest_speed_m_s
        Horizontal speed below which the vehicle is at rest [m/s].
    settle_s
        How long it must stay below ``rest_speed_m_s`` before the switch to HOLD [s]: PX4's
        HOLD starts its jerk-limited trajectory from the vehicle's acceleration, so a switch
        while the vehicle still brakes hard (its speed through zero) flies it back.
    hold_max_s
        Longest hold before the switch to HOLD when rest is not seen (no telemetry) [s].
    confirm_s
        How long to wait for a heartbeat showing HOLD [s]; the command is repeated every
        ``resend_s`` meanwhile.
    resend_s
        DO_SET_MODE repeat interval [s].
    max_prediction_s
        Longest extrapolation of the last position by its velocity [s].
    blind_decel_m_s2
        Without telemetry (a frozen app keeps its port), the hold moves to where a stop at
        this deceleration ends (``v^2 / 2a`` along the last velocity) once it should have
        ended (``v / a`` + 0.1 s), instead of the position loop flying the vehicle back
        to the first hold point [m/s^2]. None (the default): stay at the first hold point,
        over ground the vehicle has just flown. On PX4 SITL 5.0 did worse (4.46 m past the
        freeze point at 4.6 m/s, against 3.26 m at 4.5 m/s without it): the first hold point
        is a prediction, and the stop did not end where ``v^2 / 2a`` from it said.
    pause_frozen_app
        Stop (SIGSTOP) a frozen but living app during the takeover, so that MAVSDK's thread
        cannot keep re-sending its last setpoint, and continue it (SIGCONT) afterwards.
    """

    deadline_s: float = 0.3
    switch_deadline_s: float = 3.5
    rate_hz: float = 20.0
    rest_speed_m_s: float = 0.3
    settle_s: float = 0.5
    hold_max_s: float = 5.0
    confirm_s: float = 3.0
    resend_s: float = 0.5
    max_prediction_s: float = 1.0
    blind_decel_m_s2: float | None = None
    pause_frozen_app: bool = True

    def __post_init__(self) -> None:
        if self.blind_decel_m_s2 is not None and not self.blind_decel_m_s2 > 0.0:
            raise ConfigError(f"guardian: blind_decel_m_s2 must be positive or None, got "
                              f"{self.blind_decel_m_s2}")  # fmt: skip
        for name in (
            "deadline_s",
            "switch_deadline_s",
            "rate_hz",
            "settle_s",
            "hold_max_s",
            "confirm_s",
            "resend_s",
        ):
            if not getattr(self, name) > 0.0:
                raise ConfigError(f"guardian: {name} must be positive, got {getattr(self, name)}")


def judge(
    hb: Heartbeat | None,
    now_s: float,
    app_alive: bool,
    deadline_s: float,
    switch_deadline_s: float | None = None,
) -> Verdict:
    """What to do about the app (pure: the takeover rule)."""
    commanding = hb is not None and hb.commanding
    if not commanding:
        return Verdict.WAIT if app_alive else Verdict.EXIT
    assert hb is not None
    if hb.switching and switch_deadline_s is not None:
        deadline_s = switch_deadline_s
    if not app_alive or now_s - hb.beat_s > deadline_s:
        return Verdict.TAKE_OVER
    return Verdict.WAIT


def predicted_hold(hb: Heartbeat, now_s: float, max_prediction_s: float) -> tuple[float, float]:
    """Where the vehicle is now by the last estimate: position + velocity x age [m]."""
    age_s = min(max(now_s - hb.position_s, 0.0), max_prediction_s)
    n, e, _ = hb.position_ned_m
    vn, ve, _ = hb.velocity_ned_m_s
    if not (math.isfinite(vn) and math.isfinite(ve)):
        return n, e
    return n + vn * age_s, e + ve * age_s


# --------------------------------------------------------------------------- the link
@dataclass
class LinkState:
    """What the guardian heard from the autopilot (None: nothing yet)."""

    custom_mode: int | None = None
    armed: bool | None = None
    speed_m_s: float | None = None
    position_ned_m: tuple[float, float, float] | None = None
    heartbeat_s: float | None = None
    # Autopilot boot time on this clock: min(arrival - time_boot_ms) over LOCAL_POSITION_NED
    # [s] (maps the autopilot's log times to the guardian's).
    boot_s: float | None = None
    acks: list[tuple[int, int]] = field(default_factory=list)


class Link(Protocol):
    """The guardian's MAVLink link (a fake in the tests)."""

    state: LinkState

    def send_hold(self, north_m: float, east_m: float, down_m: float, yaw_rad: float) -> None: ...

    def send_set_mode_hold(self, armed: bool) -> None: ...

    def send_heartbeat(self) -> None: ...

    def poll(self) -> None:
        """Read what arrived (non-blocking) into :attr:`state`; try to get telemetry."""

    def close(self) -> None: ...


def parse_connect_url(url: str) -> tuple[str, str, int]:
    """``udpin://HOST:PORT`` / ``udpout://HOST:PORT`` (MAVSDK's URLs) -> (kind, host, port)."""
    for kind in ("udpin", "udpout"):
        prefix = f"{kind}://"
        if url.startswith(prefix):
            host, sep, port = url[len(prefix) :].rpartition(":")
            if sep and port.isdigit() and 0 < int(port) < 65536:
                return kind, host or "127.0.0.1", int(port)
    raise GuardianError(
        f"guardian: connection URL {url!r} is not udpin://HOST:PORT or udpout://HOST:PORT "
        "(a serial link cannot be shared with the app: put a MAVLink router in front)"
    )


def default_autopilot_address(url: str) -> tuple[str, int]:
    """The autopilot's own address for ``url``: a udpout URL names it; for a udpin URL on
    PX4 SITL's API ports (14540+N, PX4 listening on 14580+N) it is 14580+N."""
    kind, host, port = parse_connect_url(url)
    if kind == "udpout":
        return host, port
    if 14540 <= port < 14580:
        return ("127.0.0.1" if host in ("0.0.0.0", "") else host), port + 40
    raise GuardianError(
        f"guardian: cannot tell the autopilot's address from {url!r}; give it "
        "(autopilot_address=HOST:PORT)"
    )


class MavlinkLink:
    """The guardian's MAVLink over UDP (pymavlink's encoder and parser, plain sockets).

    It sends from a socket of its own to ``autopilot``; it receives there, and, once it
    can bind it (the app is dead), on the app's ``udpin`` port, where PX4 streams.
    """

    def __init__(
        self,
        autopilot: tuple[str, int] | None,
        app_port: tuple[str, int] | None,
        *,
        guess: tuple[str, int] | None = None,
        target_system: int = 0,
        target_component: int = 1,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        self._mavlink = mavlink
        self.autopilot = autopilot
        # A guess (PX4 SITL's port convention) is used only blind: after 0.1 s with the
        # app's port still held; a wrong guess could be another vehicle's port.
        self._guess = guess
        self._opened_s = clock()
        self._app_port = app_port
        # 0: not known yet; learned from the autopilot's heartbeat (PX4 SITL instance N is
        # system N + 1), meanwhile addressed to all (PX4 takes target_system 0).
        self.target = (target_system, target_component)
        self._clock = clock
        self.state = LinkState()
        self._mav = mavlink.MAVLink(None, srcSystem=GCS_SYSTEM_ID, srcComponent=GCS_COMPONENT_ID)
        self._mav.robust_parsing = True
        self._send_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        local = autopilot is None or autopilot[0].startswith("127.")
        self._send_sock.bind(("127.0.0.1" if local else "", 0))
        self._send_sock.setblocking(False)
        self._listen: socket.socket | None = None
        self.listening_on_app_port = False
        self.datagrams_in = {"app_port": 0, "own_port": 0}
        self.unsent = 0

    def _send(self, msg: Any) -> None:
        buf = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        dest = self.autopilot
        if dest is None and self._listen is None and self._clock() - self._opened_s >= 0.1:
            dest = self._guess
        if dest is None:
            self.unsent += 1  # not learned yet (from the first datagram on the app's port)
            return
        with contextlib.suppress(OSError):  # nobody there yet: keep going
            self._send_sock.sendto(buf, dest)

    def send_hold(self, north_m: float, east_m: float, down_m: float, yaw_rad: float) -> None:
        boot_ms = int(self._clock() * 1000) & 0xFFFFFFFF
        self._send(
            self._mavlink.MAVLink_set_position_target_local_ned_message(
                boot_ms, *self.target, MAV_FRAME_LOCAL_NED, TYPE_MASK_POSITION_YAW,
                north_m, east_m, down_m, 0, 0, 0, 0, 0, 0, yaw_rad, 0,
            )
        )  # fmt: skip

    def send_set_mode_hold(self, armed: bool) -> None:
        base = MAV_MODE_FLAG_CUSTOM | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        self._send(
            self._mavlink.MAVLink_command_long_message(
                *self.target, MAV_CMD_DO_SET_MODE, 0,
                base, PX4_MAIN_AUTO, PX4_SUB_LOITER, 0, 0, 0, 0,
            )
        )  # fmt: skip

    def send_heartbeat(self) -> None:
        self._send(
            self._mavlink.MAVLink_heartbeat_message(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)
        )

    def _try_listen(self) -> None:
        if self._listen is not None or self._app_port is None:
            return
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind(self._app_port)
        except OSError as exc:
            sock.close()
            if exc.errno != errno.EADDRINUSE:
                self._app_port = None  # not ours to take (another host, ...)
            return
        sock.setblocking(False)
        self._listen = sock
        self.listening_on_app_port = True

    def poll(self) -> None:
        self._try_listen()
        for name, sock in (("app_port", self._listen), ("own_port", self._send_sock)):
            if sock is None:
                continue
            while True:
                try:
                    data, addr = sock.recvfrom(65536)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break
                if self.autopilot is None and sock is self._listen:
                    self.autopilot = (str(addr[0]), int(addr[1]))  # PX4 sends from its port
                self.datagrams_in[name] += 1
                for msg in self._mav.parse_buffer(data) or ():
                    self._take(msg)

    def _take(self, msg: Any) -> None:
        name = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        # Not told the vehicle's id: the first message from the autopilot's component (the
        # 30-50 Hz streams, not only the 1 Hz heartbeat) gives it; not a ground station's.
        learn = self.target[0] == 0 and src[1] == self.target[1] and src[0] != GCS_SYSTEM_ID
        if name == "HEARTBEAT" and (
            msg.autopilot == MAV_AUTOPILOT_INVALID or msg.type == MAV_TYPE_GCS
        ):
            learn = False
        if learn:
            self.target = src
        if src != self.target:
            return
        st = self.state
        if name == "HEARTBEAT":
            st.custom_mode = int(msg.custom_mode)
            st.armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
            st.heartbeat_s = self._clock()
        elif name == "LOCAL_POSITION_NED":
            st.speed_m_s = math.hypot(msg.vx, msg.vy)
            st.position_ned_m = (float(msg.x), float(msg.y), float(msg.z))
            boot_s = self._clock() - msg.time_boot_ms / 1000.0
            st.boot_s = boot_s if st.boot_s is None else min(st.boot_s, boot_s)
        elif name == "COMMAND_ACK":
            st.acks.append((int(msg.command), int(msg.result)))

    def close(self) -> None:
        self._send_sock.close()
        if self._listen is not None:
            self._listen.close()


# --------------------------------------------------------------------------- the takeover
@dataclass
class TakeoverReport:
    """What the takeover did [s, monotonic clock]."""

    reason: str
    started_s: float
    heartbeat_age_s: float | None
    hold_ned_m: tuple[float, float, float]
    first_hold_s: float | None = None
    stopped_s: float | None = None  # first slow sample: the hold moved to the vehicle
    stopped_ned_m: tuple[float, float] | None = None
    at_rest_s: float | None = None
    set_mode_s: float | None = None
    hold_confirmed_s: float | None = None
    gave_up_s: float | None = None
    mode_taken_s: float | None = None  # someone else moved the vehicle out of OFFBOARD
    telemetry: bool = False
    holds_sent: int = 0
    set_modes_sent: int = 0

    def as_dict(self) -> dict[str, Any]:
        out = dict(self.__dict__)
        out["hold_ned_m"] = [round(v, 3) for v in self.hold_ned_m]
        if self.stopped_ned_m is not None:
            out["stopped_ned_m"] = [round(v, 3) for v in self.stopped_ned_m]
        return out


def take_over(
    hb: Heartbeat,
    reason: str,
    link: Link,
    config: GuardianConfig,
    *,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> TakeoverReport:
    """Hold the vehicle at the predicted position until at rest (or ``hold_max_s``), then
    switch to HOLD and wait for a heartbeat that shows it (or ``confirm_s``).

    With telemetry, the first sample slower than ``rest_speed_m_s`` (the far end of the
    stop, the speed through zero) moves the hold to where the vehicle is: a position loop
    left on the first hold point would fly it back there (``v_sp = MPC_XY_P (p_sp - p)``).
    Blind, the hold moves to where the stop should end (``blind_decel_m_s2``).

    The hold keeps streaming until the end: if PX4 refuses HOLD it stays in OFFBOARD on the
    hold, and when the stream stops its offboard-loss failsafe takes a vehicle at rest.
    """
    now = clock()
    n, e = predicted_hold(hb, now, config.max_prediction_s)
    down = hb.down_setpoint_m if math.isfinite(hb.down_setpoint_m) else hb.position_ned_m[2]
    yaw = math.radians(hb.yaw_deg) if math.isfinite(hb.yaw_deg) else 0.0
    report = TakeoverReport(reason, now, now - hb.beat_s, (n, e, down))
    period_s = 1.0 / config.rate_hz
    next_s = now
    last_heartbeat_s = -math.inf
    last_mode_s = -math.inf
    slow_since: float | None = None
    st = link.state
    vn, ve = hb.velocity_ned_m_s[0], hb.velocity_ned_m_s[1]
    speed = math.hypot(vn, ve) if math.isfinite(vn) and math.isfinite(ve) else 0.0
    blind_stop_s = speed / config.blind_decel_m_s2 + 0.1 if config.blind_decel_m_s2 else math.inf
    while True:
        now = clock()
        link.poll()
        if st.heartbeat_s is not None:
            report.telemetry = True
        if now - last_heartbeat_s >= 1.0:
            link.send_heartbeat()
            last_heartbeat_s = now
        elapsed = now - report.started_s
        if report.set_mode_s is None:
            if st.custom_mode is not None and st.custom_mode & 0xFFFF0000 != (CUSTOM_MODE_OFFBOARD):
                if st.custom_mode == CUSTOM_MODE_HOLD:
                    report.hold_confirmed_s = now  # PX4's own failsafe got there first
                else:
                    report.mode_taken_s = now  # the pilot (or a failsafe): not ours
                return report
            slow = st.speed_m_s is not None and st.speed_m_s < config.rest_speed_m_s
            if not slow:
                slow_since = None
            elif slow_since is None:
                slow_since = now
            if slow and report.stopped_s is None and st.position_ned_m is not None:
                report.stopped_s = now
                n, e = st.position_ned_m[0], st.position_ned_m[1]
                report.stopped_ned_m = (n, e)
            blind = st.position_ned_m is None
            if blind and report.stopped_s is None and elapsed >= blind_stop_s and speed > 0.0:
                assert config.blind_decel_m_s2 is not None
                reach_m = speed / (2.0 * config.blind_decel_m_s2)  # v^2 / 2a, per unit v
                n, e = n + vn * reach_m, e + ve * reach_m
                report.stopped_s = now
                report.stopped_ned_m = (n, e)
            if slow_since is not None and now - slow_since >= config.settle_s:
                report.at_rest_s = now
            if report.at_rest_s is not None or elapsed >= config.hold_max_s:
                report.set_mode_s = now
        link.send_hold(n, e, down, yaw)
        report.holds_sent += 1
        if report.first_hold_s is None:
            report.first_hold_s = now
        if report.set_mode_s is not None:
            confirmed = st.heartbeat_s is not None and st.heartbeat_s >= report.set_mode_s
            if confirmed and st.custom_mode == CUSTOM_MODE_HOLD:
                report.hold_confirmed_s = now
                return report
            if now - report.set_mode_s >= config.confirm_s:
                report.gave_up_s = now
                return report
            if now - last_mode_s >= config.resend_s:
                link.send_set_mode_hold(st.armed if st.armed is not None else True)
                report.set_modes_sent += 1
                last_mode_s = now
        next_s += period_s
        sleep(max(0.0, next_s - clock()))


# --------------------------------------------------------------------------- the process
class _EventLog:
    def __init__(self, path: str | None) -> None:
        self._file: IO[str] | None = open(path, "a", buffering=1) if path else None  # noqa: SIM115

    def __call__(self, event: str, **fields: Any) -> None:
        if self._file is None:
            return
        self._file.write(json.dumps({"t_s": round(time.monotonic(), 4), "event": event, **fields}))
        self._file.write("\n")

    def close(self) -> None:
        if self._file is not None:
            self._file.close()


def _alive(pid: int) -> bool:
    """``pid`` exists and is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _pause(pid: int, sig: signal.Signals) -> bool:
    try:
        os.kill(pid, sig)
    except OSError:
        return False
    return True


def watch(
    buf: mmap.mmap,
    pipe_fd: int,
    app_pid: int,
    make_link: Callable[[tuple[int, int]], Link],
    config: GuardianConfig,
    log: Callable[..., None],
) -> int:
    """The guardian's main loop; returns its exit code (0 stood down or nothing to do,
    3 took over and HOLD confirmed, 4 took over, HOLD not confirmed)."""
    app_alive = True
    while True:
        hb = read_heartbeat(buf)
        now = time.monotonic()
        if hb is not None and hb.commanding:
            limit_s = config.switch_deadline_s if hb.switching else config.deadline_s
            timeout_s = min(max(hb.beat_s + limit_s - now, 0.0) + 0.002, 0.05)
        else:
            timeout_s = 0.05
        if app_alive:
            readable, _, _ = select.select([pipe_fd], [], [], timeout_s)
            if readable:
                data = os.read(pipe_fd, 64)
                if b"q" in data:
                    log("stand_down", why="asked")
                    return 0
                if not data:
                    app_alive = False
                    log("app_gone", how="pipe closed")
            elif not _alive(app_pid):
                app_alive = False
                log("app_gone", how="pid")
        hb = read_heartbeat(buf)
        now = time.monotonic()
        verdict = judge(hb, now, app_alive, config.deadline_s, config.switch_deadline_s)
        if verdict is Verdict.EXIT:
            log("exit", why="app gone while not commanding")
            return 0
        if verdict is Verdict.WAIT:
            continue
        assert hb is not None
        reason = "app_gone" if not app_alive else "heartbeat_stale"
        link = make_link(hb.target)
        # Stand down if the app came back while the link opened (nothing was sent yet).
        again = read_heartbeat(buf)
        back = app_alive and again is not None and again.seq != hb.seq
        resumed = judge(again, time.monotonic(), True, config.deadline_s, config.switch_deadline_s)
        if back and resumed is Verdict.WAIT:
            link.close()
            log("stand_down", why="heartbeat resumed", age_s=round(now - hb.beat_s, 4))
            continue
        paused = False
        if reason == "heartbeat_stale" and config.pause_frozen_app:
            paused = _pause(app_pid, signal.SIGSTOP)
        log("take_over", reason=reason, age_s=round(now - hb.beat_s, 4), paused=paused)
        try:
            report = take_over(hb, reason, link, config)
        finally:
            if paused:
                _pause(app_pid, signal.SIGCONT)
            link.close()
        extra = {
            "listening_on_app_port": getattr(link, "listening_on_app_port", None),
            "autopilot_boot_s": link.state.boot_s,
            "autopilot": _listed(getattr(link, "autopilot", None)),
            "unsent": getattr(link, "unsent", None),
            "target": list(getattr(link, "target", ())),
            "datagrams_in": getattr(link, "datagrams_in", None),
        }
        log("done", **report.as_dict(), **extra)
        return 3 if report.hold_confirmed_s is not None else 4


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m coaa_offboard.app.guardian`` (started by :meth:`Guardian.start`)."""
    p = argparse.ArgumentParser(prog="coaa-guardian", description=__doc__.split("\n")[0])
    p.add_argument("--record-fd", type=int, required=True)
    p.add_argument("--pipe-fd", type=int, required=True)
    p.add_argument("--app-pid", type=int, required=True)
    p.add_argument("--connect", required=True, help="the app's MAVLink URL")
    p.add_argument(
        "--autopilot", default=None, help="HOST:PORT of the autopilot (default: learned)"
    )
    p.add_argument("--autopilot-guess", default=None, help="HOST:PORT to try when blind")
    p.add_argument("--probe-s", type=float, default=1.0, help="listen on the app's port [s]")
    p.add_argument("--target-system", type=int, default=0, help="0: learn it")
    p.add_argument("--target-component", type=int, default=1)
    p.add_argument("--config", default="{}", help="GuardianConfig fields as JSON")
    p.add_argument("--log", default=None, help="JSON-lines event log")
    args = p.parse_args(argv)
    # Terminal signals are the app's to handle; the guardian must outlive the app.
    for sig in (signal.SIGINT, signal.SIGHUP, signal.SIGTERM, signal.SIGPIPE):
        signal.signal(sig, signal.SIG_IGN)
    config = GuardianConfig(**json.loads(args.config))
    kind, host, port = parse_connect_url(args.connect)
    autopilot = _address(args.autopilot) if args.autopilot else None
    guess = _address(args.autopilot_guess) if args.autopilot_guess else None
    probed = None
    if autopilot is None and kind == "udpin":
        probed = probe_autopilot((host, port), args.probe_s)  # before the app binds it
        autopilot = probed
    app_port = (host, port) if kind == "udpin" else None
    buf = mmap.mmap(args.record_fd, RECORD_SIZE, prot=mmap.PROT_READ)
    log = _EventLog(args.log)

    def make_link(target: tuple[int, int]) -> Link:
        system, component = target if target[0] else (args.target_system, args.target_component)
        return MavlinkLink(
            autopilot, app_port, guess=guess, target_system=system,
            target_component=component or 1,
        )  # fmt: skip

    import pymavlink.dialects.v20.common  # noqa: F401  (imported now: no delay at takeover)

    log("ready", app_pid=args.app_pid, autopilot=_listed(autopilot), probed=probed is not None,
        guess=_listed(guess), config=config.__dict__)  # fmt: skip
    sys.stdout.write("ready\n")
    sys.stdout.flush()
    try:
        return watch(buf, args.pipe_fd, args.app_pid, make_link, config, log)
    finally:
        log.close()


def probe_autopilot(port: tuple[str, int], listen_s: float) -> tuple[str, int] | None:
    """The autopilot's address, from the first datagram it sends to the app's ``udpin``
    port (PX4 streams there before anyone connects), if that port is still free: the
    guardian starts before the app connects. None if taken or silent for ``listen_s``."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            sock.bind(port)
        except OSError:
            return None
        sock.settimeout(listen_s)
        try:
            _data, addr = sock.recvfrom(65536)
        except OSError:
            return None
    return str(addr[0]), int(addr[1])


def _listed(address: tuple[str, int] | None) -> list[Any] | None:
    return None if address is None else list(address)


def _address(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit():
        raise GuardianError(f"guardian: autopilot address {text!r} is not HOST:PORT")
    return host, int(port)


# --------------------------------------------------------------------------- app side
class Guardian:
    """The app's handle on its guardian process: :meth:`start` before arming, beat
    :attr:`writer` every tick, :meth:`stop` after the flight."""

    def __init__(self, proc: subprocess.Popen[bytes], writer: HeartbeatWriter, pipe_w: int,
                 buf: mmap.mmap, record_fd: int, config: GuardianConfig) -> None:  # fmt: skip
        self.proc = proc
        self.config = config
        self.writer = writer
        self._pipe_w: int | None = pipe_w
        self._buf = buf
        self._record_fd = record_fd

    @classmethod
    def start(
        cls,
        connect_url: str,
        *,
        autopilot_address: str | None = None,
        target_system: int = 0,
        target_component: int = 1,
        config: GuardianConfig | None = None,
        log_path: str | Path | None = None,
        ready_timeout_s: float = 10.0,
        probe_s: float = 1.0,
    ) -> Guardian:
        """Start the guardian for the app's link ``connect_url`` (``udpin://...`` or
        ``udpout://...``); returns once it watches. Raises :class:`GuardianError`.

        ``target_system``: the autopilot's MAVLink system id as the app found it (MAVSDK
        ``System.get_system_id()``; PX4 SITL instance N is N + 1); 0 makes the guardian
        learn it from the autopilot's heartbeat once it hears one, addressing its
        commands to all systems (which PX4 takes) until then.

        The autopilot's address: ``autopilot_address`` if given; else, for a ``udpin`` URL
        whose port is still free (start the guardian before the app connects), the
        sender of the first datagram there within ``probe_s``; else the sender of the
        first datagram on the app's port once the app is dead; PX4 SITL's convention
        (14540+N -> 14580+N) only as a guess when blind."""
        parse_connect_url(connect_url)  # bad URLs fail here, in the app
        guess = None
        if autopilot_address is None:
            with contextlib.suppress(GuardianError):  # else learned when the app is gone
                host, port = default_autopilot_address(connect_url)
                guess = f"{host}:{port}"
        else:
            _address(autopilot_address)
        cfg = config if config is not None else GuardianConfig()
        record_fd = _record_fd()
        os.ftruncate(record_fd, RECORD_SIZE)
        buf = mmap.mmap(record_fd, RECORD_SIZE)
        pipe_r, pipe_w = os.pipe()
        cmd = [
            sys.executable, "-m", "coaa_offboard.app.guardian",
            "--record-fd", str(record_fd), "--pipe-fd", str(pipe_r),
            "--app-pid", str(os.getpid()), "--connect", connect_url,
            "--target-system", str(target_system), "--target-component", str(target_component),
            "--config", json.dumps(cfg.__dict__), "--probe-s", str(probe_s),
        ]  # fmt: skip
        if autopilot_address is not None:
            cmd += ["--autopilot", autopilot_address]
        if guess is not None:
            cmd += ["--autopilot-guess", guess]
        if log_path is not None:
            cmd += ["--log", str(log_path)]
        try:
            proc = subprocess.Popen(
                cmd,
                pass_fds=(record_fd, pipe_r),
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                start_new_session=True,  # no terminal signals: it must outlive the app
            )
        except OSError as exc:
            os.close(pipe_r)
            os.close(pipe_w)
            raise GuardianError(f"guardian: cannot start: {exc}") from exc
        os.close(pipe_r)
        guardian = cls(proc, HeartbeatWriter(buf), pipe_w, buf, record_fd, cfg)
        assert proc.stdout is not None
        ready, _, _ = select.select([proc.stdout], [], [], ready_timeout_s)
        line = proc.stdout.readline() if ready else b""
        if line.strip() != b"ready":
            guardian.stop()
            raise GuardianError(
                f"guardian: did not start within {ready_timeout_s} s (exit code {proc.poll()})"
            )
        return guardian

    def stop(self, timeout_s: float | None = None) -> int | None:
        """After the flight. If the app released the vehicle (or never commanded), ask the
        guardian to stand down and wait for it, at most ``timeout_s`` (default: a whole
        takeover, ``hold_max_s + confirm_s + 1`` s: one under way is not cut short);
        returns its exit code (0 stood down, 3 it took over and HOLD was confirmed, 4 not
        confirmed), None if it had to be killed. If the app is still commanding (its own
        hand-over to HOLD failed), the guardian is left to take over, as if the app had
        died (call it after the app's link is closed, so that it can take the app's port);
        returns None at once."""
        if timeout_s is None:
            timeout_s = self.config.hold_max_s + self.config.confirm_s + 1.0
        hand_over = self.writer.commanding
        self.writer.close()
        if self._pipe_w is not None:
            if not hand_over:
                with contextlib.suppress(OSError):
                    os.write(self._pipe_w, b"q")
            os.close(self._pipe_w)
            self._pipe_w = None
        code: int | None = None
        if not hand_over:  # else it runs on by itself (its own session) and exits when done
            try:
                code = self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        with contextlib.suppress(BufferError, ValueError):
            self._buf.close()
        with contextlib.suppress(OSError):
            os.close(self._record_fd)
        return code


def _record_fd() -> int:
    """A file descriptor for the shared record: an anonymous memory file where Linux has
    one, else an unlinked temporary file."""
    memfd = getattr(os, "memfd_create", None)
    if memfd is not None:
        fd: int = memfd("coaa-guardian", 0)  # close-on-exec unless passed
        return fd
    with tempfile.TemporaryFile() as f:
        return os.dup(f.fileno())


if __name__ == "__main__":
    sys.exit(main())
