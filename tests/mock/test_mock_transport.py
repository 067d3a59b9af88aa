"""MockAutopilot's UDP links and link faults, seen by a raw pymavlink peer on 127.0.0.1."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pytest
from _mock_support import command
from pymavlink.dialects.v20 import common as mavlink

from coaa_offboard.mock import Fault, FaultKind, LinkConfig, MockAutopilot, MockConfig, Px4Mode
from coaa_offboard.mock.cli import build_parser, config_from_args
from coaa_offboard.px4_safety import RECOMMENDED_PX4_PARAMS

pytestmark = pytest.mark.timeout(60)


class Peer:
    """A MAVLink endpoint listening on a local UDP port, like MAVSDK's ``udpin``."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port: int = self.sock.getsockname()[1]
        self.parser = mavlink.MAVLink(None)
        self.encoder = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        self.sender: tuple[str, int] | None = None

    def close(self) -> None:
        self.sock.close()

    def recv(self, timeout_s: float) -> list[Any]:
        """Every message received within ``timeout_s``."""
        out: list[Any] = []
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            self.sender = addr
            out.extend(self.parser.parse_buffer(data) or [])
        return out

    def wait_for(self, kind: str, timeout_s: float) -> tuple[float, Any] | None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            self.sender = addr
            for msg in self.parser.parse_buffer(data) or []:
                if msg.get_type() == kind:
                    return time.monotonic(), msg
        return None

    def send(self, msg: Any, port: int) -> float:
        buf = msg.pack(self.encoder)
        self.encoder.seq = (self.encoder.seq + 1) % 256
        self.sock.sendto(buf, ("127.0.0.1", port))
        return time.monotonic()


@contextmanager
def mock_with_peers(gcs: bool = False, **config: Any) -> Iterator[tuple[MockAutopilot, Peer, Peer]]:
    onboard, ground = Peer(), Peer()
    try:
        cfg = MockConfig(
            onboard=LinkConfig(remote_port=onboard.port),
            gcs=LinkConfig(remote_port=ground.port) if gcs else None,
            ready_after_s=0.5,
            **config,
        )
        with MockAutopilot(cfg) as px4:
            yield px4, onboard, ground
    finally:
        onboard.close()
        ground.close()


def test_streams_come_from_the_local_port_as_sysid_1() -> None:
    with mock_with_peers() as (px4, peer, _):
        got = peer.wait_for("HEARTBEAT", 3.0)
        assert got is not None
        hb = got[1]
        assert (hb.get_srcSystem(), hb.get_srcComponent(), hb.type, hb.autopilot) == (1, 1, 2, 12)
        assert peer.sender == ("127.0.0.1", px4.local_port("onboard"))
        kinds = {m.get_type() for m in peer.recv(1.5)}
        assert {"SYS_STATUS", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "ATTITUDE"} <= kinds


def test_thread_wakes_for_streams_not_at_the_physics_rate() -> None:
    """The thread sleeps until the next stream tick with a message due (or a datagram
    comes): the streams keep their rates, the model keeps its 100 Hz sub-steps, and it
    wakes at the 50 Hz of the ticks, not at the physics rate; the true state is advanced to
    the time it is read."""
    with mock_with_peers() as (px4, peer, _):
        assert peer.wait_for("LOCAL_POSITION_NED", 3.0) is not None
        w0, t0 = px4.wakeups, time.monotonic()
        msgs = peer.recv(2.0)
        per_s = (px4.wakeups - w0) / (time.monotonic() - t0)
        counts = {
            k: sum(1 for m in msgs if m.get_type() == k) for k in ("ATTITUDE", "LOCAL_POSITION_NED")
        }
        t_read = time.monotonic()
        state = px4.vehicle_state
    # Every stream on the 50 Hz ticks: 50 wake-ups a second, and a few for datagrams.
    assert per_s < 60.0, per_s
    assert 0.9 * 100 <= counts["ATTITUDE"] <= 1.1 * 100, counts
    assert 0.9 * 60 <= counts["LOCAL_POSITION_NED"] <= 1.1 * 60, counts
    assert t_read <= state.t_s <= time.monotonic()


def test_command_is_acked_on_the_link_it_came_from() -> None:
    with mock_with_peers(gcs=True) as (px4, onboard, ground):
        assert ground.wait_for("HEARTBEAT", 3.0) is not None
        onboard.recv(0.2)
        ground.send(command(31010), px4.local_port("gcs"))
        got = ground.wait_for("COMMAND_ACK", 2.0)
        assert got is not None and (got[1].command, got[1].result) == (31010, 3)
        assert all(m.get_type() != "COMMAND_ACK" for m in onboard.recv(0.5))


def test_latency_fault_delays_replies() -> None:
    with mock_with_peers() as (px4, peer, _):
        assert peer.wait_for("HEARTBEAT", 3.0) is not None
        px4.set_latency(0.3)
        peer.recv(0.7)  # drain what was already under way
        sent = peer.send(command(31010), px4.local_port())
        got = peer.wait_for("COMMAND_ACK", 3.0)
        assert got is not None
        assert got[0] - sent >= 0.6  # 0.3 s each way


def test_link_loss_fault_silences_the_link_then_recovers() -> None:
    with mock_with_peers() as (px4, peer, _):
        assert peer.wait_for("HEARTBEAT", 3.0) is not None
        px4.lose_link(1.5)
        peer.recv(0.1)
        assert peer.recv(1.0) == []
        assert peer.wait_for("HEARTBEAT", 3.0) is not None


def test_full_packet_loss_drops_everything_and_zero_restores() -> None:
    with mock_with_peers() as (px4, peer, _):
        assert peer.wait_for("HEARTBEAT", 3.0) is not None
        px4.set_packet_loss(100.0)
        peer.recv(0.1)
        peer.send(command(31010), px4.local_port())
        assert peer.recv(1.0) == []
        px4.set_packet_loss(0.0)
        assert peer.wait_for("SYS_STATUS", 2.0) is not None


def test_partial_packet_loss_drops_about_that_share() -> None:
    with mock_with_peers(stream_rates_hz={"GLOBAL_POSITION_INT": 100.0}) as (px4, peer, _):
        assert peer.wait_for("HEARTBEAT", 3.0) is not None
        px4.set_packet_loss(50.0)
        peer.recv(0.1)
        n = sum(m.get_type() == "GLOBAL_POSITION_INT" for m in peer.recv(2.0))
        assert 50 <= n <= 150  # of about 200 sent


def test_scheduled_faults_from_config() -> None:
    faults = (
        Fault(FaultKind.PILOT_OVERRIDE, "HOLD", at_s=0.0),
        Fault(FaultKind.LOW_BATTERY, "12", at_s=0.0),
    )
    with mock_with_peers(faults=faults) as (px4, peer, _):
        assert px4.wait_for(lambda p: p.core.battery_remaining == pytest.approx(0.12), 3.0)
        assert px4.mode is Px4Mode.HOLD
        texts = [s.text for s in px4.statustexts]
        assert "Low battery level! Return advised" in texts
        got = peer.wait_for("BATTERY_STATUS", 4.0)
        assert got is not None and got[1].battery_remaining == 12


def test_cli_options_build_the_config() -> None:
    args = build_parser().parse_args(
        [
            "--home",
            "52.5,13.4,34",
            "--onboard-port",
            "24540",
            "--no-gcs",
            "--ready-after",
            "1.5",
            "--rate",
            "ATTITUDE=100",
            "--param",
            "MIS_TAKEOFF_ALT=5",
            "--fault",
            "link-loss=3@20",
            "--fault",
            "arming-denied",
        ]
    )
    config = config_from_args(args)
    assert (config.home.lat_deg, config.home.lon_deg, config.home.alt_m) == (52.5, 13.4, 34.0)
    assert config.onboard == LinkConfig(remote_port=24540, local_port=14580)
    assert config.gcs is None and config.ready_after_s == 1.5
    assert config.stream_rates_hz["ATTITUDE"] == 100.0
    assert config.stream_rates_hz["HEARTBEAT"] == 1.0
    # The failsafe set coaa-fly expects, then --param on top.
    assert config.params == {**RECOMMENDED_PX4_PARAMS, "MIS_TAKEOFF_ALT": 5.0}
    stock = config_from_args(build_parser().parse_args(["--px4-defaults", "--param", "X=1"]))
    assert stock.params == {"X": 1.0}
    assert config.faults == (
        Fault(FaultKind.LINK_LOSS, "3", 20.0),
        Fault(FaultKind.ARMING_DENIED, "1", 0.0),
    )


def test_cli_rejects_bad_options() -> None:
    parser = build_parser()
    for bad in (["--home", "52.5,13.4"], ["--fault", "meteor"], ["--rate", "ATTITUDE"]):
        with pytest.raises(SystemExit) as err:
            parser.parse_args(bad)
        assert err.value.code == 2


def test_two_vehicles_side_by_side() -> None:
    peer1, peer2 = Peer(), Peer()
    try:
        c1 = MockConfig(sysid=1, onboard=LinkConfig(remote_port=peer1.port), gcs=None)
        c2 = MockConfig(sysid=2, onboard=LinkConfig(remote_port=peer2.port), gcs=None)
        with MockAutopilot(c1) as a, MockAutopilot(c2) as b:
            got1, got2 = peer1.wait_for("HEARTBEAT", 3.0), peer2.wait_for("HEARTBEAT", 3.0)
            assert got1 is not None and got2 is not None
            assert (got1[1].get_srcSystem(), got2[1].get_srcSystem()) == (1, 2)
            assert a.param("MAV_SYS_ID") == 1 and b.param("MAV_SYS_ID") == 2
            assert a.local_port() != b.local_port()
    finally:
        peer1.close()
        peer2.close()
