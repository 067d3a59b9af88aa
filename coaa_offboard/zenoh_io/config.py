"""Zenoh session configuration: loopback-only defaults, or the user's own JSON5 file.

The default keeps every byte on the machine: peer mode, multicast scouting off, and only
``tcp/127.0.0.1`` endpoints. The first process listens on :data:`DEFAULT_ENDPOINT`
(Zenoh's usual port 7447); later ones find it taken, listen on an ephemeral loopback port and
connect to it, so a stock Zenoh tool pointed at ``tcp/127.0.0.1:7447`` sees the whole
machine. Anything beyond that (client mode to a zenohd router, TLS, access control) is
Zenoh's own JSON5 config, passed with ``--zenoh-config FILE``.
"""

from __future__ import annotations

import ipaddress
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import zenoh

from coaa_offboard.errors import ConfigError

DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"
EPHEMERAL_ENDPOINT = "tcp/127.0.0.1:0"

Mode = Literal["peer", "client", "router"]


def check_loopback_endpoint(endpoint: str) -> str:
    """Return ``endpoint`` if it is ``tcp/<loopback address>:<port>``, else raise ConfigError."""
    proto, sep, rest = endpoint.partition("/")
    host, colon, port = rest.rpartition(":")
    host = host.strip("[]")
    ok = proto == "tcp" and sep == "/" and colon == ":" and port.isdigit() and int(port) < 65536
    if ok:
        try:
            ok = host == "localhost" or ipaddress.ip_address(host).is_loopback
        except ValueError:
            ok = False
    if not ok:
        raise ConfigError(
            f"Zenoh endpoint {endpoint!r} is not loopback: expected tcp/127.0.0.1:PORT"
            " (use --zenoh-config FILE for any other network)"
        )
    return endpoint


def loopback_config(
    *,
    mode: Mode = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
) -> zenoh.Config:
    """A Zenoh config that never leaves the machine.

    Parameters
    ----------
    mode
        ``peer`` (default), ``client`` or ``router``.
    listen, connect
        Endpoints, each ``tcp/127.0.0.1:PORT`` (port 0 = any free port when listening).
    """
    for endpoint in (*listen, *connect):
        check_loopback_endpoint(endpoint)
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return conf


def load_config_file(path: str | Path) -> zenoh.Config:
    """Load the user's Zenoh JSON5 config; a bad file raises ConfigError naming it."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: Zenoh config file not found")
    try:
        return zenoh.Config.from_file(str(p))
    except zenoh.ZError as exc:
        raise ConfigError(f"{p}: invalid Zenoh config: {exc}") from exc


@dataclass(frozen=True)
class ZenohSettings:
    """How a process joins the Zenoh network (built once by the CLI).

    Parameters
    ----------
    config_file
        The user's Zenoh JSON5 config; when given, it is used as is.
    connect
        Loopback endpoints to connect to instead of the default rendezvous.
    listen
        Loopback endpoints to listen on; default: try :data:`DEFAULT_ENDPOINT`.
    mode
        Zenoh mode for the built-in config.
    rendezvous
        The endpoint the first process listens on and the others connect to.
    """

    config_file: Path | None = None
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    mode: Mode = "peer"
    rendezvous: str = DEFAULT_ENDPOINT

    def __post_init__(self) -> None:
        if self.config_file is None:
            for endpoint in (*self.listen, *self.connect, self.rendezvous):
                check_loopback_endpoint(endpoint)


def open_session(settings: ZenohSettings = ZenohSettings()) -> zenoh.Session:
    """Open a Zenoh session for ``settings`` (use it in a ``with`` block).

    With no file, no listen and no connect endpoint: listen on ``settings.rendezvous``
    (:data:`DEFAULT_ENDPOINT`), or if another process holds it, listen on an ephemeral
    loopback port and connect to it. Client mode connects to ``connect`` or the rendezvous.

    Raises
    ------
    ConfigError
        If the config file is invalid or the session cannot be opened.
    """
    if settings.config_file is not None:
        conf = load_config_file(settings.config_file)
        try:
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            raise ConfigError(f"{settings.config_file}: cannot open Zenoh session: {exc}") from exc
    if settings.listen or settings.connect or settings.mode == "client":
        listen = settings.listen
        if settings.mode == "peer" and not listen:
            listen = (EPHEMERAL_ENDPOINT,)
        connect = settings.connect or ((settings.rendezvous,) if not settings.listen else ())
        conf = loopback_config(mode=settings.mode, listen=listen, connect=connect)
        try:
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            raise ConfigError(f"cannot open Zenoh session ({listen}, {connect}): {exc}") from exc
    rendezvous = settings.rendezvous
    try:
        return zenoh.open(loopback_config(mode=settings.mode, listen=(rendezvous,)))
    except zenoh.ZError:
        pass  # the rendezvous port is taken: another coaa process (or zenohd) holds it
    try:
        return zenoh.open(
            loopback_config(mode=settings.mode, listen=(EPHEMERAL_ENDPOINT,), connect=(rendezvous,))
        )
    except zenoh.ZError as exc:
        raise ConfigError(f"cannot open Zenoh session on {rendezvous}: {exc}") from exc
