"""scan_bench.measure: the figures it returns (no speed is asserted)."""

from __future__ import annotations

import zenoh

from coaa_offboard.zenoh_io.scan_bench import ScanBenchResult, measure


def test_measure_returns_every_scan_of_a_paced_run_and_a_burst_count(
    peer_pair: tuple[zenoh.Session, zenoh.Session],
) -> None:
    a, b = peer_pair
    res = measure(a, b, n_beams=360, count=40, rate_hz=100.0, burst=200)
    assert (res.beams, res.payload_bytes, res.rate_hz) == (360, 1524, 100.0)
    assert len(res.latency_s) == 40  # one at a time on loopback: none is lost
    assert all(0.0 < x < 1.0 for x in res.latency_s)
    assert res.burst_sent == 200 and 0 < res.burst_received <= 200
    assert res.burst_elapsed_s > 0.0 and res.burst_send_s > 0.0
    d = res.as_dict()
    assert d["latency_us"]["count"] == 40
    assert d["latency_us"]["p50"] <= d["latency_us"]["p99"] <= d["latency_us"]["max"]
    assert d["throughput"]["received"] == res.burst_received
    rate = res.burst_received / res.burst_elapsed_s
    assert d["throughput"]["scans_per_s"] == round(rate)
    assert d["throughput"]["mb_per_s"] == round(rate * 1524 / 1e6, 1)


def test_figures_of_a_run_where_nothing_arrived() -> None:
    res = ScanBenchResult(72, 372, 10.0, (), 100, 0, 0.01, 0.0)
    d = res.as_dict()
    assert d["latency_us"] == {"p50": None, "p99": None, "max": None, "count": 0, "rate_hz": 10.0}
    assert (d["throughput"]["scans_per_s"], d["throughput"]["mb_per_s"]) == (None, None)
