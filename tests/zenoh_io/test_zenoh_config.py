"""Loopback-only defaults, the rendezvous fallback, and user config files."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh

from coaa_offboard.errors import ConfigError
from coaa_offboard.zenoh_io.config import (
    ZenohSettings,
    check_loopback_endpoint,
    load_config_file,
    loopback_config,
    open_session,
)

Wait = Callable[..., None]


@pytest.mark.parametrize(
    "endpoint", ["tcp/127.0.0.1:7447", "tcp/127.0.0.5:0", "tcp/[::1]:7447", "tcp/localhost:1"]
)
def test_loopback_endpoints_accepted(endpoint: str) -> None:
    assert check_loopback_endpoint(endpoint) == endpoint


@pytest.mark.parametrize(
    "endpoint",
    ["tcp/0.0.0.0:7447", "tcp/[::]:7447", "tcp/10.0.0.1:7447", "udp/127.0.0.1:7447",
     "tcp/127.0.0.1", "tcp/127.0.0.1:99999", "127.0.0.1:7447", "tcp/example.com:7447"],
)  # fmt: skip
def test_non_loopback_endpoints_rejected(endpoint: str) -> None:
    with pytest.raises(ConfigError, match="not loopback"):
        check_loopback_endpoint(endpoint)
    with pytest.raises(ConfigError):
        ZenohSettings(connect=(endpoint,))


def test_loopback_config_has_multicast_off() -> None:
    conf = loopback_config(listen=("tcp/127.0.0.1:0",), connect=("tcp/127.0.0.1:7447",))
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("mode")) == "peer"
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]


def test_rendezvous_first_listens_second_connects(endpoint: str, wait: Wait) -> None:
    settings = ZenohSettings(rendezvous=endpoint)
    with open_session(settings) as first, open_session(settings) as second:
        wait(lambda: len(first.info.peers_zid()) == 1 and len(second.info.peers_zid()) == 1)
        got: list[bytes] = []
        first.declare_subscriber("coaa/t/x", lambda s: got.append(s.payload.to_bytes()))
        wait(lambda: _put_until_seen(second, got))
    assert got[0] == b"hello"


def _put_until_seen(session: zenoh.Session, got: list[bytes]) -> bool:
    session.put("coaa/t/x", b"hello")
    return bool(got)


def test_user_config_file(tmp_path: Path, endpoint: str) -> None:
    good = tmp_path / "client.json5"
    good.write_text(
        "{ // JSON5: comments allowed\n"
        f'  mode: "router", listen: {{ endpoints: ["{endpoint}"] }},\n'
        "  scouting: { multicast: { enabled: false } },\n}\n"
    )
    conf = load_config_file(good)
    assert json.loads(conf.get_json("mode")) == "router"
    with open_session(ZenohSettings(config_file=good)) as session:
        assert not session.is_closed()

    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(ConfigError, match=r"bad\.json5"):
        load_config_file(bad)
    with pytest.raises(ConfigError, match="not found"):
        load_config_file(tmp_path / "missing.json5")


def test_client_without_router_is_a_config_error(endpoint: str) -> None:
    with pytest.raises(ConfigError, match="cannot open"):
        open_session(ZenohSettings(connect=(endpoint,), mode="client"))
