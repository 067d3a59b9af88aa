"""Wire formats of the COAA* Zenoh data plane (see docs/zenoh.md).

Scans travel as a little-endian binary record, ``coaa.scan.v1``::

    offset  type      field
    0       4s        magic b"COAS"
    4       uint16    version (1)
    6       uint16    header_len: byte offset of the ranges, a multiple of 4
    8       uint32    n_beams
    12      uint32    flags (reserved; readers ignore unknown bits)
    16      float64   timestamp_s
    24      float64   angle_min_rad
    32      float64   angle_increment_rad
    40      float64   range_min_m
    48      float64   range_max_m
    56      float64   mount_forward_m
    64      float64   mount_right_m
    72      uint8     frame_id length L
    73      L bytes   frame_id, ASCII
    ...     padding   zero bytes up to header_len (room for compatible v1 additions)
    header_len  float32[n_beams]  ranges_m

Telemetry, status and map messages are JSON objects with an integer ``"v"`` field.

Decoding never trusts the sender: anything malformed raises
:class:`~coaa_offboard.errors.PayloadError`; a NaN or negative range inside an otherwise valid
scan becomes NaN (an invalid beam the planner ignores), never an obstacle.
"""

from __future__ import annotations

import base64
import json
import math
import re
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from enum import Enum, StrEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.core.scan import Scan
from coaa_offboard.errors import PayloadError

SCAN_MAGIC = b"COAS"
SCAN_VERSION = 1
SCAN_SCHEMA = f"coaa.scan.v{SCAN_VERSION}"
TELEMETRY_VERSION = 1
MAP_VERSION = 1

#: Encoding strings as declared with ``zenoh.Encoding`` (``type/subtype;schema``).
SCAN_ENCODING = f"application/octet-stream;{SCAN_SCHEMA}"
JSON_ENCODING = "application/json"

# Plausibility limits: a payload outside them is garbage, not a sensor reading.
MAX_BEAMS = 4096
MAX_RANGE_M = 1000.0
MAX_MOUNT_OFFSET_M = 10.0
MAX_TIMESTAMP_S = 1e11
MAX_FRAME_ID_LEN = 64
MAX_HEADER_LEN = 1024
MAX_JSON_BYTES = 4 * 1024 * 1024
_ANGLE_TOL_RAD = 1e-6

_FIXED = struct.Struct("<4sHHII7d")
_FRAME_ID_RE = re.compile(r"[A-Za-z0-9_./-]+")
_RANGE_DTYPE = np.dtype("<f4")


class BadScanKind(StrEnum):
    """Why a scan sample was refused (the bridge counts them by kind; docs/zenoh.md)."""

    ENCODING = "encoding"
    """The declared encoding or schema is not ``coaa.scan.v1``."""
    GARBAGE = "garbage"
    """Not a coaa scan at all: not bytes, shorter than a header, wrong magic, frame_id not
    ASCII."""
    VERSION = "version"
    """A coaa scan of a version this app does not read."""
    SIZE = "size"
    """Wrong sizes: beam count out of range, impossible header length, payload length that
    does not match the beam count (truncated, trailing bytes)."""
    FIELD = "field"
    """A non-finite or implausible parameter (stamp, angles, range limits, mount, frame_id)."""
    NO_VALID_RANGE = "no_valid_range"
    """Every range is NaN or negative: a broken driver, not "no returns" (a rangefinder
    reports a no-return beam as ``+inf`` or ``range_max_m``)."""


class BadScan(PayloadError):
    """A scan payload refused by the decoder, with its :class:`BadScanKind`."""

    def __init__(self, kind: BadScanKind, message: str) -> None:
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class DecodedScan:
    """A decoded scan and how many of its beams were invalidated (NaN/negative -> NaN)."""

    scan: Scan
    n_invalidated: int


def _check_finite(name: str, value: float, lo: float, hi: float) -> None:
    if not (math.isfinite(value) and lo <= value <= hi):
        raise BadScan(
            BadScanKind.FIELD,
            f"scan field {name}={value!r} is out of range: expected [{lo}, {hi}]",
        )


def _check_scan_fields(
    n_beams: int,
    timestamp_s: float,
    angle_min_rad: float,
    angle_increment_rad: float,
    range_min_m: float,
    range_max_m: float,
    mount_forward_m: float,
    mount_right_m: float,
    frame_id: str,
    max_beams: int,
) -> None:
    if not 1 <= n_beams <= max_beams:
        raise BadScan(BadScanKind.SIZE, f"scan has {n_beams} beams: expected 1 to {max_beams}")
    _check_finite("timestamp_s", timestamp_s, 0.0, MAX_TIMESTAMP_S)
    two_pi = 2.0 * math.pi + _ANGLE_TOL_RAD
    _check_finite("angle_min_rad", angle_min_rad, -two_pi, two_pi)
    _check_finite("angle_increment_rad", angle_increment_rad, -two_pi, two_pi)
    if n_beams > 1 and angle_increment_rad == 0.0:
        raise BadScan(BadScanKind.FIELD, f"scan has {n_beams} beams but angle_increment_rad=0")
    span = abs(angle_increment_rad) * (n_beams - 1)
    if span > two_pi:
        raise BadScan(
            BadScanKind.FIELD,
            f"scan spans {span:.3f} rad ({n_beams} beams x {angle_increment_rad!r}):"
            " expected at most one turn",
        )
    _check_finite("range_min_m", range_min_m, 0.0, MAX_RANGE_M)
    _check_finite("range_max_m", range_max_m, 0.0, MAX_RANGE_M)
    if not range_max_m > range_min_m:
        raise BadScan(
            BadScanKind.FIELD,
            f"scan range_max_m={range_max_m!r} must exceed range_min_m={range_min_m!r}",
        )
    _check_finite("mount_forward_m", mount_forward_m, -MAX_MOUNT_OFFSET_M, MAX_MOUNT_OFFSET_M)
    _check_finite("mount_right_m", mount_right_m, -MAX_MOUNT_OFFSET_M, MAX_MOUNT_OFFSET_M)
    if len(frame_id) > MAX_FRAME_ID_LEN or not _FRAME_ID_RE.fullmatch(frame_id):
        raise BadScan(
            BadScanKind.FIELD,
            f"scan frame_id {frame_id[:80]!r} is invalid: expected 1-{MAX_FRAME_ID_LEN}"
            " of [A-Za-z0-9_./-]",
        )


def encode_scan(scan: Scan) -> bytes:
    """Serialise a scan as ``coaa.scan.v1``.

    Raises
    ------
    ValueError
        If the scan would not pass the decoder's checks (a bug in the sender), including a
        scan whose every range is NaN or negative: the decoder refuses those as a broken
        driver (:attr:`BadScanKind.NO_VALID_RANGE`).
    """
    try:
        _check_scan_fields(
            scan.n_beams,
            scan.timestamp_s,
            scan.angle_min_rad,
            scan.angle_increment_rad,
            scan.range_min_m,
            scan.range_max_m,
            scan.mount_forward_m,
            scan.mount_right_m,
            scan.frame_id,
            MAX_BEAMS,
        )
    except PayloadError as exc:
        raise ValueError(f"cannot encode scan: {exc}") from exc
    ranges_m = np.asarray(scan.ranges_m, dtype=np.float64)
    if not np.any(ranges_m >= 0.0):  # NaN compares False: all NaN or negative
        raise ValueError(
            f"cannot encode scan: all {scan.n_beams} ranges are NaN or negative (a beam with"
            " no return is +inf or range_max_m)"
        )
    frame = scan.frame_id.encode("ascii")
    header_len = (_FIXED.size + 1 + len(frame) + 3) // 4 * 4
    header = _FIXED.pack(
        SCAN_MAGIC,
        SCAN_VERSION,
        header_len,
        scan.n_beams,
        0,
        scan.timestamp_s,
        scan.angle_min_rad,
        scan.angle_increment_rad,
        scan.range_min_m,
        scan.range_max_m,
        scan.mount_forward_m,
        scan.mount_right_m,
    )
    pad = b"\0" * (header_len - _FIXED.size - 1 - len(frame))
    ranges = np.ascontiguousarray(scan.ranges_m, dtype=_RANGE_DTYPE).tobytes()
    return b"".join((header, bytes((len(frame),)), frame, pad, ranges))


def decode_scan_checked(data: object, *, max_beams: int = MAX_BEAMS) -> DecodedScan:
    """Decode ``coaa.scan.v1`` bytes, reporting how many beams were invalidated.

    Raises
    ------
    PayloadError
        If ``data`` is not bytes-like, is truncated, has another magic or version, carries
        implausible parameters, or has no usable beam at all.
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise BadScan(BadScanKind.GARBAGE, f"scan payload must be bytes, got {type(data).__name__}")
    buf = bytes(data)
    if len(buf) < _FIXED.size + 1:
        raise BadScan(
            BadScanKind.GARBAGE, f"scan payload truncated: {len(buf)} bytes, header needs 73"
        )
    (
        magic,
        version,
        header_len,
        n_beams,
        _flags,
        timestamp_s,
        angle_min_rad,
        angle_increment_rad,
        range_min_m,
        range_max_m,
        mount_forward_m,
        mount_right_m,
    ) = _FIXED.unpack_from(buf)
    if magic != SCAN_MAGIC:
        raise BadScan(
            BadScanKind.GARBAGE, f"not a coaa scan: magic {magic!r}, expected {SCAN_MAGIC!r}"
        )
    if version != SCAN_VERSION:
        raise BadScan(
            BadScanKind.VERSION,
            f"unsupported scan version {version}: this app reads version {SCAN_VERSION}",
        )
    frame_len = buf[_FIXED.size]
    if not (_FIXED.size + 1 + frame_len <= header_len <= MAX_HEADER_LEN and header_len % 4 == 0):
        raise BadScan(
            BadScanKind.SIZE,
            f"scan header_len={header_len} is invalid for frame_id length {frame_len}",
        )
    if not 1 <= n_beams <= max_beams:
        raise BadScan(BadScanKind.SIZE, f"scan has {n_beams} beams: expected 1 to {max_beams}")
    expected = header_len + 4 * n_beams
    if len(buf) != expected:
        what = "truncated" if len(buf) < expected else "has trailing bytes"
        raise BadScan(
            BadScanKind.SIZE,
            f"scan payload {what}: {len(buf)} bytes, {n_beams} beams need {expected}",
        )
    try:
        frame_id = buf[_FIXED.size + 1 : _FIXED.size + 1 + frame_len].decode("ascii")
    except UnicodeDecodeError as exc:
        raise BadScan(BadScanKind.GARBAGE, "scan frame_id is not ASCII") from exc
    _check_scan_fields(
        n_beams,
        timestamp_s,
        angle_min_rad,
        angle_increment_rad,
        range_min_m,
        range_max_m,
        mount_forward_m,
        mount_right_m,
        frame_id,
        max_beams,
    )
    ranges = np.frombuffer(buf, dtype=_RANGE_DTYPE, count=n_beams, offset=header_len).astype(
        np.float32
    )
    # NaN or negative (including -inf): an invalid beam, not an obstacle at 0 m.
    bad = np.isnan(ranges) | (ranges < 0.0)
    n_bad = int(np.count_nonzero(bad))
    if n_bad == n_beams:
        raise BadScan(
            BadScanKind.NO_VALID_RANGE,
            f"scan has no usable beam: all {n_beams} ranges are NaN or negative",
        )
    ranges[bad] = np.nan
    scan = Scan(
        timestamp_s=timestamp_s,
        angle_min_rad=angle_min_rad,
        angle_increment_rad=angle_increment_rad,
        range_min_m=range_min_m,
        range_max_m=range_max_m,
        ranges_m=ranges,
        mount_forward_m=mount_forward_m,
        mount_right_m=mount_right_m,
        frame_id=frame_id,
    )
    return DecodedScan(scan, n_bad)


def decode_scan(data: object, *, max_beams: int = MAX_BEAMS) -> Scan:
    """Decode ``coaa.scan.v1`` bytes into a :class:`Scan` (see :func:`decode_scan_checked`)."""
    return decode_scan_checked(data, max_beams=max_beams).scan


def check_scan_encoding(encoding: str) -> None:
    """Reject a sample whose declared encoding is not a v1 scan.

    ``zenoh/bytes`` and plain ``application/octet-stream`` (tools that declare nothing) are
    accepted and left to the magic/version check of the decoder.
    """
    base, _, schema = encoding.partition(";")
    if base not in ("application/octet-stream", "zenoh/bytes"):
        raise BadScan(
            BadScanKind.ENCODING,
            f"scan sample has encoding {encoding!r}, expected {SCAN_ENCODING!r}",
        )
    if schema and schema != SCAN_SCHEMA:
        raise BadScan(
            BadScanKind.ENCODING,
            f"scan sample has schema {schema!r}, this app reads {SCAN_SCHEMA!r}",
        )


# --- JSON telemetry ---------------------------------------------------------------------


def to_jsonable(obj: Any) -> Any:
    """Turn numpy values, tuples, enums and non-finite floats into plain JSON values.

    Non-finite floats become ``null`` (JSON has no NaN).
    """
    if obj is None or isinstance(obj, bool | int | str):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, Enum):
        return obj.name
    raise TypeError(f"cannot encode {type(obj).__name__} as telemetry JSON")


def encode_json(msg: Mapping[str, Any]) -> bytes:
    """Serialise a telemetry message; adds ``"v": 1`` if the message has no version."""
    body = to_jsonable(msg)
    body.setdefault("v", TELEMETRY_VERSION)
    return json.dumps(body, separators=(",", ":"), allow_nan=False).encode("utf-8")


def decode_json(data: object) -> dict[str, Any]:
    """Parse a telemetry message: a JSON object with an integer ``"v" >= 1``.

    Raises
    ------
    PayloadError
        If the payload is not UTF-8 JSON, not an object, too large, or has no valid ``"v"``.
    """
    if not isinstance(data, bytes | bytearray | memoryview | str):
        raise PayloadError(f"telemetry payload must be bytes, got {type(data).__name__}")
    if len(data) > MAX_JSON_BYTES:
        raise PayloadError(f"telemetry payload is {len(data)} bytes, limit {MAX_JSON_BYTES}")
    try:
        text = data if isinstance(data, str) else bytes(data).decode("utf-8")
        msg = json.loads(text)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise PayloadError(f"telemetry payload is not JSON: {exc}") from exc
    if not isinstance(msg, dict):
        raise PayloadError(f"telemetry payload is a JSON {type(msg).__name__}, expected object")
    v = msg.get("v")
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise PayloadError(f'telemetry payload has "v"={v!r}, expected an integer >= 1')
    return msg


# --- learned map --------------------------------------------------------------------------

_UNKNOWN_CELL = 255


def encode_map(
    occupancy: NDArray[np.floating[Any]] | NDArray[np.bool_],
    spec: GridSpec,
    *,
    vehicle: str,
    t_s: float,
) -> dict[str, Any]:
    """Map message for the ``coaa/<vehicle>/map`` queryable.

    Parameters
    ----------
    occupancy
        ``spec.shape`` array: occupancy probability in [0, 1] (NaN = unknown) or bool.
    spec
        Grid geometry (NED, see coaa_offboard.core.gridspec).
    vehicle, t_s
        Vehicle id and time of the snapshot [s].

    Cells are quantised to uint8, 0 = free .. 254 = occupied, 255 = unknown, row-major
    ``[i_north, j_east]``, base64.
    """
    grid = np.asarray(occupancy, dtype=np.float64)
    if grid.shape != spec.shape:
        raise ValueError(f"occupancy shape {grid.shape} does not match grid {spec.shape}")
    cells = np.full(grid.shape, _UNKNOWN_CELL, dtype=np.uint8)
    known = np.isfinite(grid)
    cells[known] = np.rint(np.clip(grid[known], 0.0, 1.0) * 254.0).astype(np.uint8)
    return {
        "v": MAP_VERSION,
        "vehicle": vehicle,
        "t_s": t_s,
        "origin_n_m": spec.origin_n_m,
        "origin_e_m": spec.origin_e_m,
        "resolution_m": spec.resolution_m,
        "n_rows": spec.n_rows,
        "n_cols": spec.n_cols,
        "cells_encoding": "u8-base64",
        "cells": base64.b64encode(cells.tobytes()).decode("ascii"),
    }


def decode_map(msg: Mapping[str, Any]) -> tuple[GridSpec, NDArray[np.float64]]:
    """Inverse of :func:`encode_map`: the grid and its occupancy (NaN = unknown).

    Raises
    ------
    PayloadError
        If a field is missing or inconsistent.
    """
    try:
        if msg["v"] != MAP_VERSION or msg["cells_encoding"] != "u8-base64":
            raise PayloadError(f"unsupported map version {msg['v']!r}/{msg['cells_encoding']!r}")
        spec = GridSpec(
            float(msg["origin_n_m"]),
            float(msg["origin_e_m"]),
            float(msg["resolution_m"]),
            int(msg["n_rows"]),
            int(msg["n_cols"]),
        )
        raw = base64.b64decode(msg["cells"], validate=True)
    except (KeyError, TypeError, ValueError) as exc:
        raise PayloadError(f"invalid map message: {exc!r}") from exc
    if len(raw) != spec.n_rows * spec.n_cols:
        raise PayloadError(f"map has {len(raw)} cells, expected {spec.n_rows}x{spec.n_cols}")
    cells = np.frombuffer(raw, dtype=np.uint8).reshape(spec.shape)
    grid = cells.astype(np.float64) / 254.0
    grid[cells == _UNKNOWN_CELL] = np.nan
    return spec, grid
