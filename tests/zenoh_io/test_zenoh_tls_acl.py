"""The TLS + mutual-auth and access-control Zenoh configs of ``configs/zenoh/``, on loopback.

A test PKI is made at test time by ``configs/zenoh/make_certs.sh`` (openssl): our CA, the
router's certificate for 127.0.0.1, clients ``coaa-app``, ``coaa-sensor``, ``coaa-ground``,
and a ``coaa-app`` signed by another CA. The example files are loaded as they are; only the
port and the certificate paths are replaced. Nothing here leaves 127.0.0.1.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh

from coaa_offboard.loopback import free_tcp_port

CONFIGS = Path(__file__).resolve().parents[2] / "configs" / "zenoh"
SCAN = "coaa/uav1/sensor/scan"
STATE = "coaa/uav1/telemetry/state"

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl")


@dataclass(frozen=True)
class Pki:
    ours: Path
    rogue: Path


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Pki:
    base = tmp_path_factory.mktemp("pki")
    script = CONFIGS / "make_certs.sh"
    subprocess.run(["sh", str(script), str(base / "ours")], check=True, timeout=60)
    subprocess.run(["sh", str(script), str(base / "rogue"), "coaa-app"], check=True, timeout=60)
    return Pki(base / "ours", base / "rogue")


def _load(name: str, port: int, **tls: str | bool | None) -> zenoh.Config:
    """``configs/zenoh/<name>``, its endpoint moved to ``port`` and TLS fields replaced
    (``None`` removes one)."""
    text = (CONFIGS / name).read_text()
    assert "tls/127.0.0.1:7448" in text
    conf = zenoh.Config.from_json5(text.replace("tls/127.0.0.1:7448", f"tls/127.0.0.1:{port}"))
    current = json.loads(conf.get_json("transport/link/tls"))
    for key, value in tls.items():
        if value is None:
            current.pop(key, None)
        else:
            current[key] = value
    conf.insert_json5("transport/link/tls", json.dumps(current))
    return conf


def router(pki: Pki, port: int, name: str = "router-mtls.json5") -> zenoh.Config:
    d = pki.ours
    return _load(
        name,
        port,
        root_ca_certificate=str(d / "ca.pem"),
        listen_private_key=str(d / "router.key"),
        listen_certificate=str(d / "router.pem"),
    )


def client(
    pki: Pki, port: int, cn: str | None, *, rogue: bool = False, mode: str = "client"
) -> zenoh.Config:
    """A client config from ``client-mtls.json5`` with ``cn``'s certificate (None: no client
    certificate at all; ``rogue``: one of that name signed by another CA)."""
    d = pki.rogue if rogue else pki.ours
    if cn is None:
        conf = _load(
            "client-mtls.json5",
            port,
            root_ca_certificate=str(pki.ours / "ca.pem"),
            connect_private_key=None,
            connect_certificate=None,
        )
    else:
        conf = _load(
            "client-mtls.json5",
            port,
            root_ca_certificate=str(pki.ours / "ca.pem"),
            connect_private_key=str(d / f"{cn}.key"),
            connect_certificate=str(d / f"{cn}.pem"),
        )
    conf.insert_json5("mode", json.dumps(mode))
    return conf


class Inbox:
    """Keys and payloads of the samples a subscriber got (thread-safe)."""

    def __init__(self) -> None:
        self.keys: list[str] = []
        self.payloads: list[bytes] = []
        self._lock = threading.Lock()

    def __call__(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.keys.append(str(sample.key_expr))
            self.payloads.append(sample.payload.to_bytes())

    def count(self, key: str) -> int:
        with self._lock:
            return self.keys.count(key)


def _until(cond: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def _put_until(pub: Callable[[], None], cond: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    """Publish every 50 ms until ``cond`` holds (subscriptions propagate asynchronously)."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            return False
        pub()
        time.sleep(0.05)
    return True


@pytest.fixture
def port() -> int:
    return free_tcp_port()


@pytest.fixture
def mtls_router(pki: Pki, port: int) -> Iterator[zenoh.Session]:
    with zenoh.open(router(pki, port)) as r:
        yield r


# --- TLS + mutual authentication -----------------------------------------------------------


def test_a_client_with_our_certificate_subscribes_and_receives(
    pki: Pki, port: int, mtls_router: zenoh.Session
) -> None:
    inbox = Inbox()
    with zenoh.open(client(pki, port, "coaa-ground")) as c:
        assert c.info.routers_zid() == [mtls_router.zid()]
        links = c.info.links()
        assert links and all(str(link.dst).startswith("tls/127.0.0.1:") for link in links)
        c.declare_subscriber("coaa/**", inbox)
        assert _put_until(lambda: mtls_router.put(STATE, b"{}"), lambda: inbox.count(STATE) > 0)


@pytest.mark.parametrize(
    ("why", "cn", "rogue"),
    [("no client certificate", None, False), ("a certificate of another CA", "coaa-app", True)],
)
def test_a_client_without_our_certificate_cannot_connect(
    pki: Pki, port: int, mtls_router: zenoh.Session, why: str, cn: str | None, rogue: bool
) -> None:
    # Client mode: opening fails, the TLS handshake is refused (mutual TLS).
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(client(pki, port, cn, rogue=rogue))
    # Peer mode opens anyway (a peer does not need its connect endpoint), but it is never
    # linked to the router and its subscriber receives nothing.
    inbox = Inbox()
    with zenoh.open(client(pki, port, cn, rogue=rogue, mode="peer")) as peer:
        peer.declare_subscriber("coaa/**", inbox)
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            mtls_router.put(STATE, b"{}")
            time.sleep(0.05)
        assert inbox.keys == [], why
        assert peer.info.routers_zid() == [] and peer.info.peers_zid() == []


def test_plain_tcp_is_not_accepted(pki: Pki, port: int, mtls_router: zenoh.Session) -> None:
    conf = zenoh.Config.from_json5(
        json.dumps(
            {
                "mode": "client",
                "connect": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
                "scouting": {"multicast": {"enabled": False}},
            }
        )
    )
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(conf)


# --- access control (with mTLS: clients are known by their certificate's common name) -----


@pytest.fixture
def acl_router(pki: Pki, port: int) -> Iterator[zenoh.Session]:
    with zenoh.open(router(pki, port, "router-mtls-acl.json5")) as r:
        yield r


def test_acl_passes_the_app_s_keys(pki: Pki, port: int, acl_router: zenoh.Session) -> None:
    """Sensor -> app scans, app -> ground telemetry, ground -> app status query."""
    scans, telemetry = Inbox(), Inbox()
    with (
        zenoh.open(client(pki, port, "coaa-sensor")) as sensor,
        zenoh.open(client(pki, port, "coaa-app")) as app,
        zenoh.open(client(pki, port, "coaa-ground")) as ground,
    ):
        app.declare_subscriber(SCAN, scans)
        app.declare_queryable("coaa/uav1/status", lambda q: q.reply("coaa/uav1/status", b"{}"))
        ground.declare_subscriber("coaa/*/telemetry/*", telemetry)
        assert _put_until(lambda: sensor.put(SCAN, b"scan"), lambda: scans.count(SCAN) > 0)
        assert _put_until(lambda: app.put(STATE, b"{}"), lambda: telemetry.count(STATE) > 0)

        def status_ok() -> bool:
            replies = list(ground.get("coaa/uav1/status", timeout=1.0))
            return any(r.ok is not None for r in replies)

        assert _until(status_ok)


def test_acl_denies_forbidden_keys_and_other_roles(
    pki: Pki, port: int, acl_router: zenoh.Session
) -> None:
    """A publisher on a key no rule allows reaches no one, not even the router itself; a
    client may not publish on a key of another role (ground station scans, sensor
    telemetry); a ground station may not subscribe to scans."""
    seen_by_router = Inbox()
    acl_router.declare_subscriber("coaa/**", seen_by_router)  # local: not behind the ACL
    scans, ground_scans, telemetry = Inbox(), Inbox(), Inbox()
    forbidden = ["coaa/uav1/command", "coaa/uav1/mission/upload", "coaa/uav1/sensor/scan/x"]
    with (
        zenoh.open(client(pki, port, "coaa-sensor")) as sensor,
        zenoh.open(client(pki, port, "coaa-app")) as app,
        zenoh.open(client(pki, port, "coaa-ground")) as ground,
    ):
        app.declare_subscriber(SCAN, scans)
        ground.declare_subscriber(SCAN, ground_scans)
        ground.declare_subscriber("coaa/*/telemetry/*", telemetry)
        # The allowed path works (so silence below is the ACL, not a dead link) ...
        assert _put_until(lambda: sensor.put(SCAN, b"scan"), lambda: scans.count(SCAN) > 0)
        assert _put_until(lambda: app.put(STATE, b"{}"), lambda: telemetry.count(STATE) > 0)
        time.sleep(0.3)  # the last of those delivered
        n_scans = scans.count(SCAN)
        n_state = telemetry.count(STATE)
        # ... and every one of these is dropped by the router.
        for _ in range(20):
            for key in forbidden:
                sensor.put(key, b"x")
                app.put(key, b"x")
                ground.put(key, b"x")
            ground.put(SCAN, b"fake scan")  # a ground station posing as the sensor
            sensor.put(STATE, b"{}")  # a sensor posing as the app
            time.sleep(0.05)
        time.sleep(0.3)
    for key in forbidden:
        assert seen_by_router.count(key) == 0, key
    assert scans.count(SCAN) == n_scans  # no scan from the ground station
    assert telemetry.count(STATE) == n_state  # no state from the sensor
    # Its subscription to scans was refused: none of the sensor's reached it (its own puts
    # are delivered inside its own session, before any router).
    assert b"scan" not in ground_scans.payloads
    assert seen_by_router.count(SCAN) >= 1 and seen_by_router.count(STATE) >= 1
