"""Fault injection for the mock autopilot: what can go wrong, and the link impairments.

Faults are given on the command line (and in ``MockConfig.faults``) as
``NAME[=VALUE][@AT_S]``, e.g. ``link-loss=5@20`` (the link is silent for 5 s, 20 s after
start) or ``packet-loss=10`` (10 % of datagrams dropped, from the start):

=================== ============================== =====================================
name                value                          effect
=================== ============================== =====================================
link-loss           duration [s] (default 5)       no datagram in or out, both links
packet-loss         percent (default 10)           each datagram dropped at random
latency             one-way delay [s] (0.1)        each datagram delivered late
arming-denied       1 / 0 (default 1)              ARM refused, result 1 + STATUSTEXT
offboard-rejected   1 / 0 (default 1)              DO_SET_MODE OFFBOARD: ACCEPTED, then 1
position-lost       duration [s] (default: ever)   no position estimate; in air: LAND
pilot-override      POSCTL or HOLD (POSCTL)        RC takes over: mode switched away
low-battery         remaining percent (14)         battery low; below 5 %: LAND
=================== ============================== =====================================
"""

from __future__ import annotations

import enum
import heapq
import random
from dataclasses import dataclass, field


class FaultKind(enum.Enum):
    LINK_LOSS = "link-loss"
    PACKET_LOSS = "packet-loss"
    LATENCY = "latency"
    ARMING_DENIED = "arming-denied"
    OFFBOARD_REJECTED = "offboard-rejected"
    POSITION_LOST = "position-lost"
    PILOT_OVERRIDE = "pilot-override"
    LOW_BATTERY = "low-battery"


_DEFAULTS: dict[FaultKind, str | None] = {
    FaultKind.LINK_LOSS: "5",
    FaultKind.PACKET_LOSS: "10",
    FaultKind.LATENCY: "0.1",
    FaultKind.ARMING_DENIED: "1",
    FaultKind.OFFBOARD_REJECTED: "1",
    FaultKind.POSITION_LOST: None,
    FaultKind.PILOT_OVERRIDE: "POSCTL",
    FaultKind.LOW_BATTERY: "14",
}


@dataclass(frozen=True)
class Fault:
    """A fault to inject ``at_s`` seconds after the mock started.

    Parameters
    ----------
    kind
        What goes wrong.
    value
        Its argument as text (see the module table); None for "no value".
    at_s
        When, after ``MockAutopilot.start()`` [s].
    """

    kind: FaultKind
    value: str | None = None
    at_s: float = 0.0

    def number(self) -> float | None:
        """``value`` as a float, or None when absent."""
        return None if self.value is None else float(self.value)


def parse_fault(text: str) -> Fault:
    """Parse ``NAME[=VALUE][@AT_S]``; raises ValueError naming what was expected."""
    spec, _, at = text.partition("@")
    name, has_value, value = spec.partition("=")
    try:
        kind = FaultKind(name.strip().lower())
    except ValueError:
        names = ", ".join(k.value for k in FaultKind)
        raise ValueError(
            f"--fault {text!r}: unknown fault {name!r}, expected one of {names}"
        ) from None
    raw = value.strip() if has_value else _DEFAULTS[kind]
    at_s = 0.0
    if at:
        try:
            at_s = float(at)
        except ValueError:
            raise ValueError(
                f"--fault {text!r}: time after '@' must be seconds, got {at!r}"
            ) from None
        if at_s < 0.0:
            raise ValueError(f"--fault {text!r}: time after '@' must be >= 0")
    fault = Fault(kind, raw, at_s)
    if kind is FaultKind.PILOT_OVERRIDE:
        if raw is None or raw.upper() not in ("POSCTL", "HOLD"):
            raise ValueError(f"--fault {text!r}: pilot-override takes POSCTL or HOLD")
        return Fault(kind, raw.upper(), at_s)
    if raw is not None:
        try:
            number = float(raw)
        except ValueError:
            raise ValueError(f"--fault {text!r}: value must be a number, got {raw!r}") from None
        if number < 0.0:
            raise ValueError(f"--fault {text!r}: value must be >= 0")
        if kind is FaultKind.PACKET_LOSS and number > 100.0:
            raise ValueError(f"--fault {text!r}: packet loss is a percentage (0-100)")
    return fault


@dataclass(order=True)
class _Queued:
    release_s: float
    seq: int
    payload: bytes = field(compare=False)


class LinkImpairment:
    """Link loss, random packet loss and latency, applied to datagrams in one direction.

    Parameters
    ----------
    seed
        Seed of the packet-loss draws (runs are repeatable).
    """

    def __init__(self, seed: int = 0) -> None:
        self._rng = random.Random(seed)
        self.down_until_s = -1.0
        self.loss_fraction = 0.0
        self.latency_s = 0.0
        self._queue: list[_Queued] = []
        self._seq = 0

    def link_down(self, now_s: float) -> bool:
        return now_s < self.down_until_s

    def offer(self, payload: bytes, now_s: float) -> None:
        """Hand a datagram to the impaired link; it may be dropped or delayed."""
        if self.link_down(now_s):
            return
        if self.loss_fraction > 0.0 and self._rng.random() < self.loss_fraction:
            return
        self._seq += 1
        heapq.heappush(self._queue, _Queued(now_s + self.latency_s, self._seq, payload))

    def transparent(self, now_s: float) -> bool:
        """No outage, loss or latency and nothing queued: a datagram offered now would be
        due at once, unchanged (the caller may skip the queue)."""
        return (
            not self._queue
            and self.latency_s == 0.0
            and self.loss_fraction == 0.0
            and not self.link_down(now_s)
        )

    def next_release_s(self) -> float:
        """When the next queued datagram is due (inf when none is queued)."""
        return self._queue[0].release_s if self._queue else float("inf")

    def due(self, now_s: float) -> list[bytes]:
        """Datagrams whose delivery time has come, oldest first."""
        out: list[bytes] = []
        while self._queue and self._queue[0].release_s <= now_s:
            out.append(heapq.heappop(self._queue).payload)
        return out
