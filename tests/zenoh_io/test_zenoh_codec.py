"""Scan/telemetry/map codecs: exact round trips, rejections, and a decoder fuzz."""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.core.scan import Scan
from coaa_offboard.errors import PayloadError
from coaa_offboard.zenoh_io import codec
from coaa_offboard.zenoh_io.codec import (
    MAX_BEAMS,
    check_scan_encoding,
    decode_json,
    decode_map,
    decode_scan,
    decode_scan_checked,
    encode_json,
    encode_map,
    encode_scan,
)

ScanFactory = Callable[..., Scan]


def _assert_same(a: Scan, b: Scan) -> None:
    for name in (
        "timestamp_s",
        "angle_min_rad",
        "angle_increment_rad",
        "range_min_m",
        "range_max_m",
        "mount_forward_m",
        "mount_right_m",
        "frame_id",
    ):
        assert getattr(a, name) == getattr(b, name), name
    np.testing.assert_array_equal(
        np.asarray(a.ranges_m, dtype=np.float32), np.asarray(b.ranges_m, dtype=np.float32)
    )


def _patch(data: bytes, fmt: str, offset: int, value: Any) -> bytes:
    buf = bytearray(data)
    struct.pack_into(fmt, buf, offset, value)
    return bytes(buf)


# --- round trips --------------------------------------------------------------------------


def test_round_trip_exact(make_scan: ScanFactory) -> None:
    scan = make_scan(n=360, seed=3)
    data = encode_scan(scan)
    assert data[:4] == b"COAS"
    assert len(data) == 84 + 4 * 360  # 72 fixed + 1 + 8 "body_frd" + 3 pad
    out = decode_scan(data)
    _assert_same(scan, out)
    assert out.ranges_m.dtype == np.float32


def test_header_is_little_endian(make_scan: ScanFactory) -> None:
    data = encode_scan(make_scan(n=5))
    assert struct.unpack_from("<HHI", data, 4) == (1, 84, 5)
    assert struct.unpack_from("<d", data, 16)[0] == 12.5


def test_float64_ranges_and_inf_round_trip(make_scan: ScanFactory) -> None:
    base = make_scan(n=4)
    scan = Scan(**{**base.__dict__, "ranges_m": np.array([1.0, np.inf, 29.5, 100.0])})
    out = decode_scan(encode_scan(scan))
    np.testing.assert_array_equal(out.ranges_m, np.array([1.0, np.inf, 29.5, 100.0], np.float32))


@given(
    n=st.integers(1, MAX_BEAMS),
    t_s=st.floats(0.0, 1e10),
    frame=st.from_regex(r"[A-Za-z0-9_./-]{1,64}", fullmatch=True),
    seed=st.integers(0, 2**32 - 1),
)
@settings(max_examples=60, deadline=None)
def test_round_trip_property(n: int, t_s: float, frame: str, seed: int) -> None:
    rng = np.random.default_rng(seed)
    scan = Scan(
        timestamp_s=t_s,
        angle_min_rad=float(rng.uniform(-math.pi, math.pi)),
        angle_increment_rad=2 * math.pi / n if n > 1 else 0.0,
        range_min_m=0.1,
        range_max_m=float(rng.uniform(1.0, 100.0)),
        ranges_m=rng.uniform(0.0, 120.0, n).astype(np.float32),
        mount_forward_m=float(rng.uniform(-1, 1)),
        frame_id=frame,
    )
    decoded = decode_scan_checked(encode_scan(scan))
    assert decoded.n_invalidated == 0
    _assert_same(scan, decoded.scan)


# --- sanitising ranges ---------------------------------------------------------------------


def test_nan_and_negative_ranges_become_invalid_beams(make_scan: ScanFactory) -> None:
    base = make_scan(n=5)
    ranges = np.array([2.0, np.nan, -1.0, -np.inf, 3.0], np.float32)
    decoded = decode_scan_checked(encode_scan(Scan(**{**base.__dict__, "ranges_m": ranges})))
    assert decoded.n_invalidated == 3
    out = decoded.scan.ranges_m
    assert out[0] == 2.0 and out[4] == 3.0
    assert np.isnan(out[1:4]).all()  # invalid, never an obstacle at 0 m or below


def _with_ranges(data: bytes, ranges: np.ndarray) -> bytes:
    """``data`` (an encoded scan) with its range bytes replaced (same beam count)."""
    header_len = struct.unpack_from("<H", data, 6)[0]
    return data[:header_len] + np.asarray(ranges, "<f4").tobytes()


def test_scan_with_no_usable_beam_is_rejected(make_scan: ScanFactory) -> None:
    """All NaN or negative is a broken driver, not "no returns": the decoder refuses it
    (kind no_valid_range) and the encoder will not write it."""
    base = make_scan(n=3)
    ranges = np.array([np.nan, -1.0, np.nan], np.float32)
    data = _with_ranges(encode_scan(base), ranges)
    with pytest.raises(codec.BadScan, match="no usable beam") as err:
        decode_scan(data)
    assert err.value.kind is codec.BadScanKind.NO_VALID_RANGE
    for bad in (ranges, np.full(3, np.nan, np.float32), np.full(3, -np.inf, np.float32)):
        with pytest.raises(ValueError, match="all 3 ranges are NaN or negative"):
            encode_scan(Scan(**{**base.__dict__, "ranges_m": bad}))


def test_scan_with_no_return_at_all_is_valid(make_scan: ScanFactory) -> None:
    """Every beam +inf (or at range_max_m): open space all round, a good scan."""
    base = make_scan(n=4)
    for ranges in (np.full(4, np.inf), np.full(4, base.range_max_m)):
        got = decode_scan_checked(encode_scan(Scan(**{**base.__dict__, "ranges_m": ranges})))
        assert got.n_invalidated == 0
        np.testing.assert_array_equal(got.scan.ranges_m, ranges.astype(np.float32))


def _kind_cases(good: bytes) -> list[tuple[object, str, str]]:
    """(payload, declared encoding, expected kind)."""
    enc = codec.SCAN_ENCODING
    return [
        ("text", enc, "garbage"),
        (b"", enc, "garbage"),
        (b"\xde\xad\xbe\xef not a scan " * 4, enc, "garbage"),
        (good[:73] + b"body\xfffrd" + good[81:], enc, "garbage"),
        (good, "application/json", "encoding"),
        (good, "application/octet-stream;coaa.scan.v2", "encoding"),
        (_patch(good, "<H", 4, 2), enc, "version"),
        (good[:-4], enc, "size"),
        (good + b"\0\0\0\0", enc, "size"),
        (_patch(good, "<I", 8, 1_000_000), enc, "size"),
        (_patch(good, "<H", 6, 82), enc, "size"),
        (_patch(good, "<d", 16, math.nan), enc, "field"),
        (_patch(good, "<d", 48, 0.1), enc, "field"),
        (_with_ranges(good, np.full(8, np.nan)), enc, "no_valid_range"),
    ]


def test_every_refusal_has_its_kind(make_scan: ScanFactory) -> None:
    for payload, encoding, kind in _kind_cases(encode_scan(make_scan(n=8))):
        with pytest.raises(codec.BadScan) as err:
            check_scan_encoding(encoding)
            decode_scan(payload)
        assert err.value.kind.value == kind, (payload, encoding)
        assert isinstance(err.value, PayloadError)


# --- rejections ----------------------------------------------------------------------------


@pytest.mark.parametrize("payload", ["text", 42, None, [1, 2], {"a": 1}])
def test_wrong_type(payload: object) -> None:
    with pytest.raises(PayloadError, match="must be bytes"):
        decode_scan(payload)


def test_truncated_everywhere(make_scan: ScanFactory) -> None:
    data = encode_scan(make_scan(n=8))
    for cut in range(len(data)):
        with pytest.raises(PayloadError):
            decode_scan(data[:cut])


def test_trailing_bytes(make_scan: ScanFactory) -> None:
    with pytest.raises(PayloadError, match="trailing"):
        decode_scan(encode_scan(make_scan(n=8)) + b"\0\0\0\0")


def test_bad_magic(make_scan: ScanFactory) -> None:
    with pytest.raises(PayloadError, match="magic"):
        decode_scan(b"XXXX" + encode_scan(make_scan())[4:])


@pytest.mark.parametrize("version", [0, 2, 65535])
def test_wrong_version(make_scan: ScanFactory, version: int) -> None:
    data = _patch(encode_scan(make_scan()), "<H", 4, version)
    with pytest.raises(PayloadError, match=f"unsupported scan version {version}"):
        decode_scan(data)


def test_million_beams_rejected_before_reading_ranges(make_scan: ScanFactory) -> None:
    data = _patch(encode_scan(make_scan(n=8)), "<I", 8, 1_000_000)
    with pytest.raises(PayloadError, match="1000000 beams"):
        decode_scan(data)


def test_beam_limit_is_inclusive(make_scan: ScanFactory) -> None:
    assert decode_scan(encode_scan(make_scan(n=MAX_BEAMS))).n_beams == MAX_BEAMS
    with pytest.raises(PayloadError, match="beams"):
        decode_scan(encode_scan(make_scan(n=100)), max_beams=99)


# (struct offset, bad value, message fragment)
BAD_FIELDS = [
    (16, math.nan, "timestamp_s"),
    (16, -1.0, "timestamp_s"),
    (16, 2e11, "timestamp_s"),  # past 1e11 s: neither UNIX time nor a boot clock
    (24, math.inf, "angle_min_rad"),
    (24, 100.0, "angle_min_rad"),
    (32, math.nan, "angle_increment_rad"),
    (32, 0.0, "angle_increment_rad=0"),
    (32, 1.0, "spans"),
    (40, -0.5, "range_min_m"),
    (40, math.nan, "range_min_m"),
    (48, math.nan, "range_max_m"),
    (48, 1e9, "range_max_m"),
    (48, 0.1, "must exceed"),
    (56, 1e6, "mount_forward_m"),
    (64, math.nan, "mount_right_m"),
]


@pytest.mark.parametrize(("offset", "value", "msg"), BAD_FIELDS)
def test_absurd_parameters(make_scan: ScanFactory, offset: int, value: float, msg: str) -> None:
    data = _patch(encode_scan(make_scan(n=72)), "<d", offset, value)
    with pytest.raises(PayloadError, match=msg):
        decode_scan(data)


def test_bad_frame_id_and_header_len(make_scan: ScanFactory) -> None:
    data = encode_scan(make_scan())
    with pytest.raises(PayloadError, match="frame_id"):
        decode_scan(data[:73] + b"body\xfffrd" + data[81:])
    with pytest.raises(PayloadError, match="header_len"):
        decode_scan(_patch(data, "<H", 6, 82))  # not a multiple of 4


def test_newer_minor_header_fields_are_skipped(make_scan: ScanFactory) -> None:
    """A v1 sender may append header fields; header_len tells the reader where ranges are."""
    scan = make_scan(n=6)
    data = encode_scan(scan)
    extended = _patch(data[:84], "<H", 6, 92) + b"\x07" * 8 + data[84:]
    _assert_same(scan, decode_scan(extended))


def test_encoder_refuses_invalid_scan(make_scan: ScanFactory) -> None:
    base = make_scan(n=4)
    with pytest.raises(ValueError, match="range_max_m"):
        encode_scan(Scan(**{**base.__dict__, "range_max_m": math.nan}))
    with pytest.raises(ValueError, match="beams"):
        encode_scan(Scan(**{**base.__dict__, "ranges_m": np.ones(MAX_BEAMS + 1)}))


def test_encoding_check() -> None:
    check_scan_encoding(codec.SCAN_ENCODING)
    check_scan_encoding("zenoh/bytes")
    check_scan_encoding("application/octet-stream")
    with pytest.raises(PayloadError, match=r"coaa\.scan\.v2"):
        check_scan_encoding("application/octet-stream;coaa.scan.v2")
    with pytest.raises(PayloadError, match="application/json"):
        check_scan_encoding("application/json")


# --- fuzz ----------------------------------------------------------------------------------


def _only_scan_or_payload_error(data: bytes) -> None:
    try:
        scan = decode_scan(data)
    except PayloadError:
        return
    assert isinstance(scan, Scan)
    assert 1 <= scan.n_beams <= MAX_BEAMS
    assert scan.range_max_m > scan.range_min_m >= 0.0
    r = scan.ranges_m
    assert not (r < 0).any()  # NaN compares False: only invalid beams or real ranges remain
    assert np.isfinite(r).any() or np.isinf(r).any()


@given(st.binary(max_size=2048))
@settings(max_examples=400, deadline=None)
def test_fuzz_random_bytes(data: bytes) -> None:
    _only_scan_or_payload_error(data)


@given(st.binary(max_size=64))
@settings(max_examples=200, deadline=None)
def test_fuzz_random_bytes_with_valid_magic(tail: bytes) -> None:
    _only_scan_or_payload_error(b"COAS\x01\x00" + tail)


_VALID = encode_scan(
    Scan(0.5, -1.0, 0.05, 0.1, 20.0, np.linspace(0.5, 25.0, 41).astype(np.float32))
)


@given(
    st.lists(st.tuples(st.integers(0, len(_VALID) - 1), st.integers(0, 255)), max_size=12),
    st.integers(0, len(_VALID)),
    st.binary(max_size=16),
)
@settings(max_examples=500, deadline=None)
def test_fuzz_mutated_valid_payload(flips: list[tuple[int, int]], cut: int, junk: bytes) -> None:
    buf = bytearray(_VALID)
    for pos, byte in flips:
        buf[pos] = byte
    _only_scan_or_payload_error(bytes(buf))
    _only_scan_or_payload_error(bytes(buf[:cut]) + junk)


# --- JSON telemetry --------------------------------------------------------------------------


def test_json_round_trip_and_sanitising() -> None:
    msg = {
        "position_ned_m": np.array([1.0, 2.0, -3.0]),
        "yaw_deg": np.float32(90.0),
        "armed": True,
        "target": (np.nan, 1.5),
        "counters": {"replans": np.int64(3)},
    }
    data = encode_json(msg)
    assert b"NaN" not in data
    out = decode_json(data)
    assert out == {
        "v": 1,
        "position_ned_m": [1.0, 2.0, -3.0],
        "yaw_deg": 90.0,
        "armed": True,
        "target": [None, 1.5],
        "counters": {"replans": 3},
    }


def test_json_keeps_explicit_version() -> None:
    assert decode_json(encode_json({"v": 2, "x": 1})) == {"v": 2, "x": 1}


@pytest.mark.parametrize(
    ("payload", "msg"),
    [
        (b"\xff\xfe", "not JSON"),
        (b"{", "not JSON"),
        (b"[1, 2]", "expected object"),
        (b'{"x": 1}', '"v"'),
        (b'{"v": "1"}', '"v"'),
        (b'{"v": true}', '"v"'),
        (b'{"v": 0}', '"v"'),
        (42, "must be bytes"),
        (b"[" * 100_000, "not JSON"),
    ],
)
def test_json_rejections(payload: object, msg: str) -> None:
    with pytest.raises(PayloadError, match=msg):
        decode_json(payload)


def test_json_refuses_unknown_types() -> None:
    with pytest.raises(TypeError, match="object"):
        encode_json({"x": object()})


@given(st.binary(max_size=256))
@settings(max_examples=200, deadline=None)
def test_fuzz_json(data: bytes) -> None:
    try:
        out = decode_json(data)
    except PayloadError:
        return
    assert isinstance(out, dict) and isinstance(out["v"], int)


# --- map -------------------------------------------------------------------------------------


def test_map_round_trip() -> None:
    spec = GridSpec(-5.0, 2.5, 0.5, 3, 4)
    occ = np.array([[0.0, 1.0, np.nan, 0.5]] * 3)
    msg = encode_map(occ, spec, vehicle="uav1", t_s=3.0)
    json.loads(encode_json(msg))  # plain JSON
    spec2, occ2 = decode_map(decode_json(encode_json(msg)))
    assert spec2 == spec
    np.testing.assert_allclose(occ2, occ, atol=1 / 254 / 2 + 1e-12)
    assert np.isnan(occ2[:, 2]).all()


def test_map_rejections() -> None:
    spec = GridSpec(0.0, 0.0, 1.0, 2, 2)
    msg = encode_map(np.zeros((2, 2)), spec, vehicle="uav1", t_s=0.0)
    with pytest.raises(PayloadError, match="cells"):
        decode_map({**msg, "n_rows": 3})
    with pytest.raises(PayloadError, match="invalid map"):
        decode_map({k: v for k, v in msg.items() if k != "cells"})
    with pytest.raises(PayloadError, match="invalid map"):
        decode_map({**msg, "resolution_m": -1.0})
    with pytest.raises(ValueError, match="shape"):
        encode_map(np.zeros((3, 2)), spec, vehicle="uav1", t_s=0.0)
