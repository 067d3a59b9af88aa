"""Zenoh key expressions of the COAA* data plane (see docs/zenoh.md).

Every key lives under ``coaa/<vehicle>/``; ``<vehicle>`` is a chunk of letters, digits,
``_`` and ``-``. A subscriber for the whole fleet uses ``*`` in its place.
"""

from __future__ import annotations

import re

ROOT = "coaa"
ALL_VEHICLES = "*"

SCAN = "sensor/scan"
STATE = "telemetry/state"
COMMAND = "telemetry/command"
PLANNER = "telemetry/planner"
EVENTS = "events"
STATUS = "status"
MAP = "map"

#: Topics published as JSON telemetry samples (pub/sub, not queryables).
TELEMETRY_TOPICS: tuple[str, ...] = (STATE, COMMAND, PLANNER, EVENTS)
#: Topics answered by a queryable (``z_get``).
QUERY_TOPICS: tuple[str, ...] = (STATUS, MAP)

_VEHICLE_RE = re.compile(r"[A-Za-z0-9_-]{1,64}")


def check_vehicle_id(vehicle_id: str, *, allow_wildcard: bool = False) -> str:
    """Return ``vehicle_id`` if it is a valid vehicle chunk, else raise ``ValueError``."""
    if allow_wildcard and vehicle_id == ALL_VEHICLES:
        return vehicle_id
    if not _VEHICLE_RE.fullmatch(vehicle_id):
        raise ValueError(f"vehicle id {vehicle_id!r} is invalid: expected 1-64 of [A-Za-z0-9_-]")
    return vehicle_id


def key(vehicle_id: str, topic: str) -> str:
    """Key expression ``coaa/<vehicle>/<topic>``; ``vehicle_id`` may be ``*``."""
    return f"{ROOT}/{check_vehicle_id(vehicle_id, allow_wildcard=True)}/{topic}"


def scan_key(vehicle_id: str) -> str:
    return key(vehicle_id, SCAN)


def state_key(vehicle_id: str) -> str:
    return key(vehicle_id, STATE)


def command_key(vehicle_id: str) -> str:
    return key(vehicle_id, COMMAND)


def planner_key(vehicle_id: str) -> str:
    return key(vehicle_id, PLANNER)


def events_key(vehicle_id: str) -> str:
    return key(vehicle_id, EVENTS)


def status_key(vehicle_id: str) -> str:
    return key(vehicle_id, STATUS)


def map_key(vehicle_id: str) -> str:
    return key(vehicle_id, MAP)


def parse_key(key_expr: str) -> tuple[str, str] | None:
    """Split ``coaa/<vehicle>/<topic>`` into ``(vehicle, topic)``; None if not ours."""
    parts = key_expr.split("/", 2)
    if len(parts) != 3 or parts[0] != ROOT or not _VEHICLE_RE.fullmatch(parts[1]):
        return None
    return parts[1], parts[2]
