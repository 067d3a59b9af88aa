"""Flat-earth conversion, fault parsing and the link impairment model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coaa_offboard.mock.faults import Fault, FaultKind, LinkImpairment, parse_fault
from coaa_offboard.mock.geo import GeoPoint, geodetic_to_ned, ned_to_geodetic
from coaa_offboard.mock.modes import Px4Mode, base_mode
from coaa_offboard.mock.params import ParamTable, decode_value, encode_value

ZURICH = GeoPoint(47.3977428, 8.5455967, 488.0)


def test_ned_geodetic_round_trip() -> None:
    rng = np.random.default_rng(7)
    for n, e, d in rng.uniform(-2000.0, 2000.0, size=(50, 3)):
        point = ned_to_geodetic(ZURICH, n, e, d)
        assert geodetic_to_ned(ZURICH, point) == pytest.approx((n, e, d), abs=1e-6)


def test_flat_earth_scale_near_zurich() -> None:
    north = ned_to_geodetic(ZURICH, 1000.0, 0.0, 0.0)
    east = ned_to_geodetic(ZURICH, 0.0, 1000.0, -10.0)
    # WGS-84 at 47.4 deg: 111.2 km per degree of latitude, 75.4 km per degree of longitude.
    assert (north.lat_deg - ZURICH.lat_deg) * 111_200.0 == pytest.approx(1000.0, rel=1e-3)
    assert (east.lon_deg - ZURICH.lon_deg) * 75_430.0 == pytest.approx(1000.0, rel=2e-3)
    assert east.alt_m == 498.0 and north.lon_deg == ZURICH.lon_deg


def test_geopoint_validates() -> None:
    with pytest.raises(ValueError, match="lat_deg"):
        GeoPoint(95.0, 0.0, 0.0)


def test_parse_fault_forms() -> None:
    assert parse_fault("link-loss=5@20") == Fault(FaultKind.LINK_LOSS, "5", 20.0)
    assert parse_fault("packet-loss") == Fault(FaultKind.PACKET_LOSS, "10", 0.0)
    assert parse_fault("pilot-override=hold@3") == Fault(FaultKind.PILOT_OVERRIDE, "HOLD", 3.0)
    assert parse_fault("position-lost@30").number() is None
    for bad, match in (
        ("meteor", "unknown fault"),
        ("latency=fast", "must be a number"),
        ("packet-loss=150", "percentage"),
        ("link-loss=1@soon", "seconds"),
        ("pilot-override=ACRO", "POSCTL or HOLD"),
    ):
        with pytest.raises(ValueError, match=match):
            parse_fault(bad)


def test_link_impairment_is_seeded_and_delays() -> None:
    def delivered(seed: int) -> list[bytes]:
        link = LinkImpairment(seed)
        link.loss_fraction = 0.3
        for i in range(1000):
            link.offer(i.to_bytes(2, "little"), 0.0)
        return link.due(0.0)

    first = delivered(3)
    assert first == delivered(3)
    assert 630 <= len(first) <= 770
    link = LinkImpairment()
    link.latency_s = 0.2
    link.offer(b"a", 1.0)
    assert link.due(1.1) == [] and link.next_release_s() == pytest.approx(1.2)
    assert link.due(1.2) == [b"a"]
    link.down_until_s = 5.0
    link.offer(b"b", 4.9)
    assert link.due(10.0) == []


def test_mode_encoding_matches_px4_tables() -> None:
    assert {m.name: m.custom_mode for m in Px4Mode} == {
        "POSCTL": 196608,
        "READY": 17039360,
        "TAKEOFF": 33816576,
        "HOLD": 50593792,
        "MISSION": 67371008,
        "RTL": 84148224,
        "LAND": 100925440,
        "OFFBOARD": 393216,
    }
    assert base_mode(Px4Mode.HOLD, armed=False) == 0x1D
    assert base_mode(Px4Mode.LAND, armed=True) == 0x9D
    assert base_mode(Px4Mode.OFFBOARD, armed=True) == 0x91
    assert base_mode(Px4Mode.OFFBOARD, armed=False) == 0x11
    assert Px4Mode.from_custom_mode(84148224) is Px4Mode.RTL


def test_params_bytewise_encoding_and_overrides() -> None:
    assert encode_value(2.0, 6) == pytest.approx(2.802596928649634e-45, rel=1e-6)
    assert decode_value(encode_value(10040.0, 6), 6) == 10040.0
    assert decode_value(2.5, 9) == 2.5
    table = ParamTable({"MIS_TAKEOFF_ALT": 5.0, "NAV_RCL_ACT": 3})
    assert table["MIS_TAKEOFF_ALT"] == 5.0 and table.param_type("NAV_RCL_ACT") == 6
    assert table.name_at(table.index("RTL_RETURN_ALT")) == "RTL_RETURN_ALT"
    table.set("NAV_RCL_ACT", 1.4)
    assert table["NAV_RCL_ACT"] == 1.0
    assert math.isfinite(table.wire_value("COM_OF_LOSS_T"))
