"""The mock PX4 on UDP: :class:`AutopilotCore` driven by a thread at the physics rate.

Usage (tests and the app's ``--sim``)::

    config = MockConfig(onboard=LinkConfig(remote_port=port), gcs=None, ready_after_s=1.0)
    with MockAutopilot(config) as px4:
        ...  # MAVSDK connects with udpin://127.0.0.1:<port>
        print(px4.position_ned_m, px4.mode, px4.armed)

All traffic is unicast on 127.0.0.1: each link sends from its local port to
``127.0.0.1:remote_port`` (PX4 SITL: 14580 -> 14540 onboard, 18570 -> 14550 ground station)
and receives on its local port.
"""

from __future__ import annotations

import selectors
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, TypeVar

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from coaa_offboard.mock.config import LinkConfig, MockConfig
from coaa_offboard.mock.core import AutopilotCore, StatusText
from coaa_offboard.mock.faults import Fault, FaultKind, LinkImpairment
from coaa_offboard.mock.geo import GeoPoint
from coaa_offboard.mock.modes import LandedState, Px4Mode
from coaa_offboard.sim.vehicle import VehicleState

LOOPBACK = "127.0.0.1"
T = TypeVar("T")
# Longest sleep of the thread: the mode logic's messages (STATUSTEXT, a failsafe) wait at
# most this long for the next wake-up; the default streams wake it every 20 ms anyway.
MAX_SLEEP_S = 0.02


@dataclass
class _Link:
    index: int
    config: LinkConfig
    sock: socket.socket
    encoder: Any
    parser: Any
    inbound: LinkImpairment
    outbound: LinkImpairment
    datagrams_in: int = 0
    datagrams_out: int = 0
    remote: tuple[str, int] = field(default=(LOOPBACK, 0))


class MockAutopilot:
    """A PX4 SITL stand-in that MAVSDK flies like the real one.

    Parameters
    ----------
    config
        Configuration; the default is PX4 SITL's ports, ids and home.
    """

    def __init__(self, config: MockConfig | None = None) -> None:
        self.config = config if config is not None else MockConfig()
        self._lock = threading.RLock()
        self._core: AutopilotCore | None = None
        self._links: list[_Link] = []
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._t0 = 0.0
        self._pending_faults: list[Fault] = []
        self._position_restore_s: float | None = None
        self._error: BaseException | None = None
        self.wakeups = 0  # loop iterations of the thread (a diagnostic)

    # -- lifecycle ------------------------------------------------------------------

    def start(self) -> MockAutopilot:
        """Bind the links and boot the autopilot; returns self."""
        if self._thread is not None:
            raise RuntimeError("MockAutopilot already started")
        self._t0 = time.monotonic()
        self._core = AutopilotCore(self.config, t0_s=self._t0)
        seed = self.config.seed
        for index, link_config in enumerate((self.config.onboard, self.config.gcs)):
            if link_config is None:
                continue
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                sock.bind((LOOPBACK, link_config.local_port))
            except OSError:
                sock.close()
                self._close_links()
                raise
            sock.setblocking(False)
            encoder = mavlink.MAVLink(
                None, srcSystem=self.config.sysid, srcComponent=self.config.compid
            )
            parser = mavlink.MAVLink(None)
            parser.robust_parsing = True
            self._links.append(
                _Link(
                    index,
                    link_config,
                    sock,
                    encoder,
                    parser,
                    LinkImpairment(seed + 2 * index),
                    LinkImpairment(seed + 2 * index + 1),
                    remote=(LOOPBACK, link_config.remote_port),
                )
            )
        self._pending_faults = sorted(self.config.faults, key=lambda f: f.at_s)
        self._stop.clear()
        self._thread = threading.Thread(
            target=self._run, name=f"mock-px4-{self.config.sysid}", daemon=True
        )
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread and close the sockets (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self._close_links()

    def __enter__(self) -> MockAutopilot:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    def _close_links(self) -> None:
        for link in self._links:
            link.sock.close()
        self._links = []

    # -- ports ----------------------------------------------------------------------

    def local_port(self, link: str = "onboard") -> int:
        """The bound local port of the ``"onboard"`` or ``"gcs"`` link."""
        wanted = 0 if link == "onboard" else 1
        for item in self._links:
            if item.index == wanted:
                port: int = item.sock.getsockname()[1]
                return port
        raise KeyError(f"link {link!r} is not configured")

    # -- ground truth ---------------------------------------------------------------

    def _read(self, fn: Callable[[AutopilotCore], T]) -> T:
        if self._error is not None:
            raise RuntimeError("mock autopilot thread failed") from self._error
        with self._lock:
            if self._core is None:
                raise RuntimeError("MockAutopilot not started")
            return fn(self._core)

    @property
    def core(self) -> AutopilotCore:
        """The state machine itself (hold no reference across steps without ``locked``)."""
        return self._read(lambda c: c)

    def locked(self) -> threading.RLock:
        """The lock that guards the core; hold it to read several values consistently."""
        return self._lock

    @property
    def vehicle_state(self) -> VehicleState:
        """True vehicle state now (NED about ``config.home``; ground at z = 0).

        The model is advanced to the current time first, so the state is not as old as the
        thread's last wake-up (up to ``MAX_SLEEP_S``)."""

        def now(core: AutopilotCore) -> VehicleState:
            core.advance(time.monotonic())
            state: VehicleState = core.state
            return state

        return self._read(now)

    @property
    def position_ned_m(self) -> np.ndarray[Any, np.dtype[np.float64]]:
        """True NED position [m] about ``config.home`` (a copy)."""
        return self.vehicle_state.position_ned_m.copy()

    @property
    def velocity_ned_m_s(self) -> np.ndarray[Any, np.dtype[np.float64]]:
        """True NED velocity [m/s] (a copy)."""
        return self.vehicle_state.velocity_ned_m_s.copy()

    @property
    def altitude_m(self) -> float:
        """True height above the ground at home [m]."""
        return -float(self.vehicle_state.position_ned_m[2])

    @property
    def yaw_deg(self) -> float:
        return float(np.degrees(self.vehicle_state.yaw_rad))

    @property
    def mode(self) -> Px4Mode:
        return self._read(lambda c: c.mode)

    @property
    def armed(self) -> bool:
        return self._read(lambda c: c.armed)

    @property
    def in_air(self) -> bool:
        return self._read(lambda c: c.in_air)

    @property
    def landed_state(self) -> LandedState:
        return self._read(lambda c: c.landed_state)

    @property
    def failsafe_active(self) -> bool:
        return self._read(lambda c: c.failsafe_active)

    @property
    def ready(self) -> bool:
        """Pre-arm checks pass (boot finished and no fault blocks arming)."""
        return self._read(lambda c: c.ready)

    @property
    def home(self) -> GeoPoint | None:
        return self._read(lambda c: c.home)

    @property
    def statustexts(self) -> list[StatusText]:
        """Every STATUSTEXT sent so far (a copy)."""
        return self._read(lambda c: list(c.statustexts))

    @property
    def time_since_boot_s(self) -> float:
        return self._read(lambda c: c.boot_s)

    def param(self, name: str) -> float:
        """Current value of a PX4 parameter."""
        return self._read(lambda c: c.params[name])

    def wait_for(
        self, predicate: Callable[[MockAutopilot], bool], timeout_s: float, poll_s: float = 0.02
    ) -> bool:
        """Poll ``predicate(self)`` until true or ``timeout_s`` passes; returns the last value."""
        deadline = time.monotonic() + timeout_s
        while True:
            if predicate(self):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(poll_s)

    # -- fault injection ------------------------------------------------------------

    def inject(self, fault: Fault) -> None:
        """Apply a fault now (its ``at_s`` is ignored)."""
        with self._lock:
            self._apply_fault(fault, time.monotonic())

    def lose_link(self, duration_s: float) -> None:
        """Drop every datagram, in and out, on every link for ``duration_s``."""
        self.inject(Fault(FaultKind.LINK_LOSS, str(duration_s)))

    def set_packet_loss(self, percent: float) -> None:
        """Drop this percentage of datagrams at random, both ways (0 turns it off)."""
        self.inject(Fault(FaultKind.PACKET_LOSS, str(percent)))

    def set_latency(self, latency_s: float) -> None:
        """Delay each datagram by ``latency_s`` each way (0 turns it off)."""
        self.inject(Fault(FaultKind.LATENCY, str(latency_s)))

    def deny_arming(self, denied: bool = True) -> None:
        """Refuse ARM like failing pre-arm checks (result 1 and STATUSTEXT)."""
        self.inject(Fault(FaultKind.ARMING_DENIED, "1" if denied else "0"))

    def reject_offboard(self, rejected: bool = True) -> None:
        """Answer DO_SET_MODE OFFBOARD with ACCEPTED then TEMPORARILY_REJECTED."""
        self.inject(Fault(FaultKind.OFFBOARD_REJECTED, "1" if rejected else "0"))

    def lose_position(self, duration_s: float | None = None) -> None:
        """Lose the position estimate (for ``duration_s``, or until ``restore_position``)."""
        self.inject(Fault(FaultKind.POSITION_LOST, None if duration_s is None else str(duration_s)))

    def restore_position(self) -> None:
        with self._lock:
            self._position_restore_s = None
            self._core_or_raise().set_position_lost(False)

    def pilot_override(self, mode: Px4Mode = Px4Mode.POSCTL) -> None:
        """The pilot takes over on RC: the mode switches to POSCTL (or HOLD)."""
        self.inject(Fault(FaultKind.PILOT_OVERRIDE, mode.name))

    def set_battery(self, remaining_percent: float) -> None:
        """Set the battery's remaining charge [%] (low below 15, landing below 5)."""
        self.inject(Fault(FaultKind.LOW_BATTERY, str(remaining_percent)))

    def _core_or_raise(self) -> AutopilotCore:
        if self._core is None:
            raise RuntimeError("MockAutopilot not started")
        return self._core

    def _apply_fault(self, fault: Fault, now_s: float) -> None:
        core = self._core_or_raise()
        kind, number = (
            fault.kind,
            fault.number() if fault.kind is not FaultKind.PILOT_OVERRIDE else None,
        )
        if kind is FaultKind.LINK_LOSS:
            until = now_s + (number if number is not None else 5.0)
            for link in self._links:
                link.inbound.down_until_s = until
                link.outbound.down_until_s = until
        elif kind is FaultKind.PACKET_LOSS:
            for link in self._links:
                link.inbound.loss_fraction = (number or 0.0) / 100.0
                link.outbound.loss_fraction = (number or 0.0) / 100.0
        elif kind is FaultKind.LATENCY:
            for link in self._links:
                link.inbound.latency_s = number or 0.0
                link.outbound.latency_s = number or 0.0
        elif kind is FaultKind.ARMING_DENIED:
            core.arming_denied = number is None or number != 0.0
        elif kind is FaultKind.OFFBOARD_REJECTED:
            core.offboard_rejected = number is None or number != 0.0
        elif kind is FaultKind.POSITION_LOST:
            core.set_position_lost(True)
            self._position_restore_s = None if not number else now_s + number
        elif kind is FaultKind.PILOT_OVERRIDE:
            core.pilot_override(Px4Mode[(fault.value or "POSCTL").upper()])
        elif kind is FaultKind.LOW_BATTERY:
            core.set_battery_remaining(
                min(max((number if number is not None else 14.0) / 100, 0), 1)
            )

    # -- the thread -----------------------------------------------------------------

    def _run(self) -> None:
        try:
            self._loop()
        except BaseException as exc:  # surfaced to the caller by the next accessor
            self._error = exc
            raise

    def _loop(self) -> None:
        """Wake when a datagram arrives, on a stream tick with a message due
        (``AutopilotCore.next_stream_s``), when a delayed datagram is released, or after
        ``MAX_SLEEP_S``; step the model to now (in physics-rate sub-steps) every time. The
        streams leave on the ticks of PX4's MAVLink main loop rather than each at its own
        time, so that they share wake-ups (50 a second with the default rates, plus one per
        datagram, instead of 200 at the physics rate), and the model's integration step
        stays ``1 / physics_rate_hz``."""
        core = self._core_or_raise()
        selector = selectors.DefaultSelector()
        for link in self._links:
            selector.register(link.sock, selectors.EVENT_READ, link)
        readable = list(self._links)
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                self.wakeups += 1
                with self._lock:
                    self._deliver_inbound(core, now, self._receive(now, readable))
                    self._scheduled_faults(now)
                    core.step(now)
                    self._send(core, now)
                    wake_s = min(core.next_stream_s(), self._next_release(), now + MAX_SLEEP_S)
                events = selector.select(max(0.0, wake_s - time.monotonic()))
                readable = [key.data for key, _mask in events]
        finally:
            selector.close()

    def _receive(self, now: float, links: list[_Link]) -> list[tuple[_Link, bytes]]:
        """Read every datagram waiting on ``links`` (those the selector found readable:
        most wake-ups are for the streams, with nothing to read); those an unimpaired link
        passes at once are returned (the rest go through the link's impairment queue)."""
        direct: list[tuple[_Link, bytes]] = []
        for link in links:
            while True:
                try:
                    data, _addr = link.sock.recvfrom(65536)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break  # e.g. ICMP port unreachable reported on the socket
                if link.inbound.transparent(now):
                    direct.append((link, data))
                else:
                    link.inbound.offer(data, now)
        return direct

    def _deliver_inbound(
        self, core: AutopilotCore, now: float, direct: list[tuple[_Link, bytes]]
    ) -> None:
        for link, data in direct:
            self._parse(core, link, data, now)
        for link in self._links:
            for data in link.inbound.due(now):
                self._parse(core, link, data, now)

    @staticmethod
    def _parse(core: AutopilotCore, link: _Link, data: bytes, now: float) -> None:
        link.datagrams_in += 1
        for msg in link.parser.parse_buffer(data) or ():
            if msg.get_type() == "BAD_DATA":
                continue
            core.receive(msg, now, link.index)

    def _send(self, core: AutopilotCore, now: float) -> None:
        # One MAVLink message per datagram, as PX4's UDP link sends them.
        for out in core.pop_outgoing():
            for link in self._links:
                if out.link is not None and out.link != link.index:
                    continue
                buf = out.msg.pack(link.encoder)
                link.encoder.seq = (link.encoder.seq + 1) % 256
                if link.outbound.transparent(now):
                    self._sendto(link, buf)
                else:
                    link.outbound.offer(buf, now)
        for link in self._links:
            for buf in link.outbound.due(now):
                self._sendto(link, buf)

    @staticmethod
    def _sendto(link: _Link, buf: bytes) -> None:
        try:
            link.sock.sendto(buf, link.remote)
            link.datagrams_out += 1
        except OSError:
            pass  # nobody listening yet: PX4 keeps streaming regardless

    def _next_release(self) -> float:
        pending = [
            imp.next_release_s() for link in self._links for imp in (link.inbound, link.outbound)
        ]
        return min(pending, default=float("inf"))

    def _scheduled_faults(self, now: float) -> None:
        elapsed = now - self._t0
        while self._pending_faults and self._pending_faults[0].at_s <= elapsed:
            self._apply_fault(self._pending_faults.pop(0), now)
        if self._position_restore_s is not None and now >= self._position_restore_s:
            self._position_restore_s = None
            self._core_or_raise().set_position_lost(False)
