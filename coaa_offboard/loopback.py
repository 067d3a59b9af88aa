"""Ports on 127.0.0.1: whether one is taken, and a free one (the mock, the SITL launcher, tests)."""

from __future__ import annotations

import socket


def _busy(kind: int, port: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return True
    return False


def udp_port_busy(port: int) -> bool:
    """True if a UDP socket already holds ``port`` (on 127.0.0.1 or any address)."""
    return _busy(socket.SOCK_DGRAM, port)


def tcp_port_busy(port: int) -> bool:
    """True if a TCP socket already holds ``port`` (on 127.0.0.1 or any address)."""
    return _busy(socket.SOCK_STREAM, port)


def _free(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago."""
    return _free(socket.SOCK_DGRAM)


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    return _free(socket.SOCK_STREAM)
