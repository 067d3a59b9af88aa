"""``coaa-bench fleet`` end to end with one vehicle: router, mock PX4, rangefinder, coaa-fly.

Loopback only (tcp/127.0.0.1, multicast scouting off; MAVLink on 127.0.0.1). Figures are
printed by the bench, not asserted here; the test checks the JSON shape, that the app really
flew (setpoints were sent and latencies could be matched), and that no child is left.
"""

from __future__ import annotations

import argparse
import json
import os
import threading
import time
from importlib import metadata
from pathlib import Path

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st
from procs import children_of

from coaa_offboard.bench import fleet_bench

_BEFORE: set[int] = set()


@pytest.fixture(autouse=True)
def _children_before() -> None:
    """This process's children before the test: helpers other tests leave running for the
    session (multiprocessing's resource tracker after a spawned pool) are not this test's."""
    _BEFORE.clear()
    _BEFORE.update(children_of(os.getpid()))


def _new_children() -> list[int]:
    return sorted(set(children_of(os.getpid())) - _BEFORE)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_scan_to_setpoint_matches_the_pipelined_tick() -> None:
    # Ticks every 50 ms; planner output collected at 0.00, 0.05, 0.10, 0.15 s, each tick's
    # command right after. The step starting at 0.05 s takes the newest scan (0.02 s; the
    # 0.01 s one is superseded) and its command goes out at the 0.10 s tick; the 0.08 s scan
    # goes into the 0.10 s step, sent at 0.15 s.
    planner = [0.0, 0.05, 0.10, 0.15]
    command = [t + 0.0001 for t in planner]
    lat, superseded = fleet_bench.scan_to_setpoint_ms(
        [0.01, 0.02, 0.08], planner, command, 0.0, (0.0, 1.0)
    )
    assert superseded == 1  # 0.02 arrived before the 0.05 step too: 0.01 was never used
    assert lat == pytest.approx([100.1 - 20.0, 150.1 - 80.0])


DEADLINE_S = 0.1


def test_a_miss_explained_by_a_stall_is_the_host_s() -> None:
    # Gap 1.020-1.100 s (80 ms, +5 ms each side): 90 ms of the 130 ms interval are stalled.
    ((cause, stalled),) = fleet_bench.classify_misses([(1.000, 1.130)], [(1.02, 1.10)], DEADLINE_S)
    assert cause == "host" and stalled == pytest.approx(0.090)


def test_a_miss_without_a_stall_is_the_app_s() -> None:
    got = fleet_bench.classify_misses([(2.0, 2.15)], [(1.02, 1.10), (2.5, 2.6)], DEADLINE_S)
    assert got == [("app", 0.0)]


def test_a_miss_that_only_touches_a_short_stall_is_still_the_app_s() -> None:
    # 250 ms interval with a 30 ms gap inside: 250 - 40 = 210 ms > 100 ms without the stall.
    ((cause, stalled),) = fleet_bench.classify_misses([(3.0, 3.25)], [(3.1, 3.13)], DEADLINE_S)
    assert cause == "app" and stalled == pytest.approx(0.040)


def test_the_tolerance_reaches_just_past_a_gap_and_no_further() -> None:
    gaps = [(1.0, 1.09)]  # widened: 0.995-1.095
    # 150 ms starting 1 ms before the widened end: 1 ms stalled, 149 ms left -> app.
    # 105 ms ending 2 ms after the widened start: 2 ms stalled, 103 ms left -> app.
    # 105 ms ending 6 ms after it: 6 ms stalled, 99 ms left -> host.
    misses = [(1.094, 1.244), (0.892, 0.997), (0.896, 1.001)]
    got = fleet_bench.classify_misses(misses, gaps, DEADLINE_S)
    assert [c for c, _ in got] == ["app", "app", "host"]
    assert [s for _, s in got] == pytest.approx([0.001, 0.002, 0.006])
    # A miss that ends before the widened gap starts is not touched at all.
    assert fleet_bench.classify_misses([(0.8, 0.99)], gaps, DEADLINE_S) == [("app", 0.0)]


def test_overlapping_gaps_are_not_counted_twice() -> None:
    # Two gaps whose widened spans overlap (1.00-1.06 and 1.05-1.10): one 1.00-1.10 stall,
    # 100 ms of the 210 ms interval: 110 ms left -> app. Counted twice it would be host.
    got = fleet_bench.classify_misses([(0.95, 1.16)], [(1.005, 1.055), (1.055, 1.095)], DEADLINE_S)
    assert got[0][0] == "app" and got[0][1] == pytest.approx(0.100)


@given(
    misses=st.lists(
        st.tuples(st.floats(0.0, 10.0), st.floats(0.101, 0.5)).map(lambda t: (t[0], t[0] + t[1])),
        max_size=20,
    ),
    gaps=st.lists(
        st.tuples(st.floats(0.0, 10.0), st.floats(0.0, 0.2)).map(lambda t: (t[0], t[0] + t[1])),
        max_size=20,
    ),
    extra=st.tuples(st.floats(0.0, 10.0), st.floats(0.0, 0.2)).map(lambda t: (t[0], t[0] + t[1])),
)
def test_more_stall_never_turns_a_host_miss_into_an_app_miss(
    misses: list[tuple[float, float]],
    gaps: list[tuple[float, float]],
    extra: tuple[float, float],
) -> None:
    before = fleet_bench.classify_misses(misses, gaps, DEADLINE_S)
    after = fleet_bench.classify_misses(misses, [*gaps, extra], DEADLINE_S)
    assert len(before) == len(after) == len(misses)
    for (a, b), (c0, s0), (c1, s1) in zip(misses, before, after, strict=True):
        assert 0.0 <= s0 <= s1 + 1e-12 and s1 <= (b - a) + 1e-12
        assert not (c0 == "host" and c1 == "app")
    assert all(c == "app" for c, _ in fleet_bench.classify_misses(misses, [], DEADLINE_S))


def test_a_miss_is_the_host_s_when_stalls_on_two_cpus_together_explain_it() -> None:
    # 160 ms interval. CPU 0 stalls 1.020-1.050, CPU 1 1.050-1.080; widened by 5 ms:
    # 1.015-1.055 and 1.045-1.085, 40 ms each, 70 ms on either CPU, 10 ms on both at once.
    misses = [(1.000, 1.160)]
    gaps = {0: [(1.02, 1.05)], 1: [(1.05, 1.08)]}
    (got,) = fleet_bench.classify_misses_by_cpu(misses, gaps, DEADLINE_S)
    assert got.cause == "host" and got.stalled_s == pytest.approx(0.070)  # 90 ms left
    assert got.stalled_s_by_cpu == pytest.approx({0: 0.040, 1: 0.040})
    # Neither CPU's canary alone explains it (120 ms left), nor the time both were stalled.
    for one in ({0: gaps[0]}, {1: gaps[1]}):
        assert fleet_bench.classify_misses_by_cpu(misses, one, DEADLINE_S)[0].cause == "app"
    assert got.cause_all_cpus == "app" and got.stalled_all_cpus_s == pytest.approx(0.010)


def test_a_stall_on_one_cpu_is_the_host_s_but_not_by_the_all_cpus_rule() -> None:
    # CPU 1 stalls 80 ms inside a 130 ms interval; CPU 0 does not stall.
    misses = [(2.0, 2.13)]
    (got,) = fleet_bench.classify_misses_by_cpu(misses, {0: [], 1: [(2.02, 2.1)]}, DEADLINE_S)
    assert (got.cause, got.cause_all_cpus) == ("host", "app")
    assert got.stalled_s_by_cpu == pytest.approx({0: 0.0, 1: 0.090})
    assert got.stalled_all_cpus_s == 0.0
    # The same stall on both CPUs is the host's by both rules.
    both = {0: [(2.02, 2.1)], 1: [(2.03, 2.1)]}
    (got,) = fleet_bench.classify_misses_by_cpu(misses, both, DEADLINE_S)
    assert (got.cause, got.cause_all_cpus) == ("host", "host")
    assert got.stalled_all_cpus_s == pytest.approx(0.080)  # 2.025-2.105


_spans = st.lists(
    st.tuples(st.floats(0.0, 10.0), st.floats(0.0, 0.2)).map(lambda t: (t[0], t[0] + t[1])),
    max_size=12,
)


@given(
    misses=st.lists(
        st.tuples(st.floats(0.0, 10.0), st.floats(0.101, 0.5)).map(lambda t: (t[0], t[0] + t[1])),
        max_size=12,
    ),
    cpu0=_spans,
    cpu1=_spans,
)
def test_per_cpu_classification_lies_between_the_all_cpus_and_the_flat_rules(
    misses: list[tuple[float, float]],
    cpu0: list[tuple[float, float]],
    cpu1: list[tuple[float, float]],
) -> None:
    got = fleet_bench.classify_misses_by_cpu(misses, {0: cpu0, 1: cpu1}, DEADLINE_S)
    flat = fleet_bench.classify_misses(misses, [*cpu0, *cpu1], DEADLINE_S)
    assert [(g.cause, g.stalled_s) for g in got] == flat  # the union is the flat rule
    for (a, b), g in zip(misses, got, strict=True):
        by_cpu = g.stalled_s_by_cpu
        assert g.stalled_all_cpus_s <= min(by_cpu.values()) + 1e-12
        assert max(by_cpu.values()) <= g.stalled_s + 1e-12 <= sum(by_cpu.values()) + 2e-12
        assert g.stalled_s <= (b - a) + 1e-12
        assert not (g.cause_all_cpus == "host" and g.cause == "app")


def test_canary_figures_count_only_gaps_in_the_window() -> None:
    gaps = [(0.5, 0.6), (0.99, 1.03), (2.0, 2.05), (2.04, 2.1), (4.95, 5.2), (6.0, 6.1)]
    got = fleet_bench.canary_figures(gaps, (1.0, 5.0))
    # The two overlapping gaps (e.g. from two CPUs' canaries) are one stall of 100 ms.
    assert got["gaps"] == 3 and got["max_ms"] == pytest.approx(250.0)
    # 30 + 100 (the two overlapping gaps merged) + 50 ms inside the 4 s window.
    assert got["stalled_ms"] == pytest.approx(180.0) and got["stalled_pct"] == pytest.approx(4.5)
    assert fleet_bench.canary_figures([], (1.0, 5.0))["max_ms"] is None


def test_canary_process_starts_samples_and_stops(tmp_path: Path) -> None:
    out = tmp_path / "canary.jsonl"
    canary = fleet_bench.Canary.start(out, max_s=30.0)
    try:
        assert canary.proc.poll() is None and _alive(canary.proc.pid)
        time.sleep(0.3)
        t_mid = time.monotonic()
    finally:
        canary.stop()
    assert canary.proc.returncode == 0  # SIGTERM ends the loop; the end line is written
    got = canary.read()
    start, end = got["start"], got["end"]
    assert start["clock"] == "CLOCK_MONOTONIC" and start["threshold_s"] == pytest.approx(0.02)
    # Its clock is this process's time.monotonic(): the start lies before, the end after.
    assert start["t_s"] < t_mid < end["t_s"]
    assert end["samples"] > 50  # ~1 ms sleeps over 0.3 s, even on a loaded machine
    for a, b in got["gaps"]:
        assert start["t_s"] <= a < b <= end["t_s"] and b - a > start["threshold_s"]
    assert not _alive(canary.proc.pid)
    assert _new_children() == []


def _cpus_allowed(pid: int) -> str:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("Cpus_allowed_list:"):
            return line.split(":", 1)[1].strip()
    raise AssertionError(f"no Cpus_allowed_list for {pid}")


def test_pinned_canaries_run_each_on_its_cpu(tmp_path: Path) -> None:
    cpus = list(range(os.cpu_count() or 1))
    canaries = fleet_bench.start_canaries(tmp_path, 30.0, cpus)
    try:
        assert [c.cpu for c in canaries] == cpus
        time.sleep(0.3)
        for c in canaries:
            assert c.proc.poll() is None and _cpus_allowed(c.proc.pid) == str(c.cpu)
    finally:
        for c in canaries:
            c.stop()
    for cpu, c in zip(cpus, canaries, strict=True):
        assert c.proc.returncode == 0 and c.out == tmp_path / f"canary-cpu{cpu}.jsonl"
        got = c.read()
        assert got["start"]["cpu"] == cpu and got["start"]["affinity"] == [cpu]
        assert got["end"]["ran_on_cpus"] == [cpu]  # sampled every 250 wake-ups
        assert got["end"]["samples"] > 50
        for a, b in got["gaps"]:
            assert got["start"]["t_s"] <= a < b <= got["end"]["t_s"]
    assert _new_children() == []


def test_a_canary_that_cannot_be_pinned_stops_them_all(tmp_path: Path) -> None:
    bad = (os.cpu_count() or 1) + 1000  # no such CPU: sched_setaffinity fails
    with pytest.raises(RuntimeError, match=f"CPU {bad}.*cannot pin"):
        fleet_bench.start_canaries(tmp_path, 30.0, [0, bad])
    assert _new_children() == []


def test_machine_cpu_counts_steal_as_busy_and_reports_it() -> None:
    tick = 1.0 / os.sysconf("SC_CLK_TCK")
    busy, total, steal = fleet_bench.machine_cpu_s("cpu  100 0 50 800 10 0 5 35 0 0\ncpu0 1\n")
    assert busy == pytest.approx(190 * tick)  # all but idle and iowait
    assert total == pytest.approx(1000 * tick)
    assert steal == pytest.approx(35 * tick)


def test_ours_counts_the_sim_worker_of_a_vehicle_whose_app_exited_early() -> None:
    per = [
        {"cpu_pct": {"app": 8.5, "sim": 5.0, "vehicle": 13.5}},
        {"cpu_pct": {"app": None, "sim": 5.5, "vehicle": None}},  # sensor_error before the window
    ]
    assert fleet_bench.ours_cpu_pct(per) == pytest.approx(19.0)


def test_largest_n_stops_at_the_first_size_that_missed() -> None:
    runs = [{"vehicles": n, "ok": ok} for n, ok in ((10, True), (1, True), (4, True), (8, False))]
    assert fleet_bench.largest_n(runs, lambda r: r["ok"]) == 4
    assert fleet_bench.largest_n(runs, lambda r: r["vehicles"] > 1) is None
    assert fleet_bench.largest_n(runs, lambda r: True) == 10


@pytest.mark.parametrize(
    ("text", "nice"),
    [
        ("/autogroup-4 nice 0\n", 0),
        ("/autogroup-17 nice -5\n", -5),
        ("", None),
        ("/autogroup-4\n", None),
    ],
)
def test_autogroup_nice_reads_linux_s_line_and_nothing_else(
    tmp_path: Path, text: str, nice: int | None
) -> None:
    f = tmp_path / "autogroup"
    f.write_text(text)
    assert fleet_bench.autogroup_nice(f) == nice
    assert fleet_bench.autogroup_nice(tmp_path / "missing") is None


def test_fleet_one_vehicle(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser()
    fleet_bench.add_arguments(parser)
    args = parser.parse_args(
        [
            *("--vehicles", "1", "--duration-s", "5", "--scan-count", "100", "--json"),
            *("--keep", str(tmp_path / "fleet"), "--sim-nice", "3", "--app-nice", "2"),
        ]
    )
    assert fleet_bench.run(args) == 0
    out = json.loads(capsys.readouterr().out)

    assert set(out) >= {"machine", "scan_bench", "runs", "largest_n_without_misses"}
    assert out["sim_nice"] == 3
    assert "largest_n_without_app_misses" in out
    assert out["n_without_misses"] == ([1] if out["runs"][0]["ok"] else [])
    sb = out["scan_bench"]
    assert sb["bytes"] == 1524 and sb["latency_us"]["count"] > 0
    assert sb["throughput"]["received"] > 0
    (run,) = out["runs"]
    assert run["vehicles"] == 1 and run["vehicles_in_follow"] == 1
    assert run["window_s"] > 4.0
    for key in ("cpu_per_vehicle_pct", "latency_ms", "setpoint_interval_p99_ms"):
        assert key in run
    stalls = run["host_stalls"]
    assert stalls["error"] is None and stalls["clock"] == "CLOCK_MONOTONIC"
    assert stalls["gaps"] >= 0 and stalls["cpu_pct"] is not None
    cpus = list(range(os.cpu_count() or 1))
    assert stalls["cpus"] == cpus and [c["cpu"] for c in stalls["per_cpu"]] == cpus
    for c in stalls["per_cpu"]:
        assert c["affinity"] == [c["cpu"]] and c["ran_on_cpus"] == [c["cpu"]]
    assert stalls["all_cpus"]["stalled_ms"] <= min(c["stalled_ms"] for c in stalls["per_cpu"])
    assert max(c["stalled_ms"] for c in stalls["per_cpu"]) <= stalls["stalled_ms"]
    assert "gaps_by_cpu" not in stalls
    assert run["misses_host"] + run["misses_app"] == run["deadline_misses"]
    assert run["misses_app"] <= run["misses_app_all_cpus"] <= run["deadline_misses"]
    assert run["ok_app"] == (run["misses_app"] == 0)
    (v,) = run["per_vehicle"]
    # The worker ran at the bench's nice value plus 3 (it reports its own), and so did its
    # session's autogroup where the kernel has them.
    assert v["sim_nice"] == os.getpriority(os.PRIO_PROCESS, 0) + 3
    if fleet_bench.autogroup_nice() is not None:
        assert v["sim_autogroup_nice"] == 3
        assert v["app_autogroup_nice"] == 2
    assert v["app_nice"] == os.getpriority(os.PRIO_PROCESS, 0) + 2
    assert out["app_nice"] == 2
    assert run["machine_steal_pct"] >= 0.0
    assert out["versions"]["eclipse-zenoh"] == metadata.version("eclipse-zenoh")
    assert out["versions"]["python"].startswith("3.")
    assert v["setpoints"] > 0 and v["window"]["setpoints"] > 0
    assert len(v["window"]["misses"]) == v["window"]["deadline_misses"]
    assert all(m["cause"] in ("host", "app") for m in v["window"]["misses"])
    for m in v["window"]["misses"]:
        assert set(m["stalled_ms_by_cpu"]) == {str(c) for c in cpus}
        assert m["cause_all_cpus"] in ("host", "app")
    assert v["latency_ms"]["count"] > 0
    assert v["cpu_pct"]["vehicle"] is not None and v["cpu_pct"]["vehicle"] > 0
    exact = v["cpu_exact_pct"]
    assert exact["app"] > 0 and exact["sim"] > 0
    assert exact["vehicle"] == pytest.approx(exact["app"] + exact["sim"], abs=0.11)
    assert run["cpu_per_vehicle_exact_pct"]["mean"] == exact["vehicle"]
    assert v["summary"]["setpoint_interval"]["count"] > 0
    assert v["app_exit_code"] == 130  # stopped by the bench's SIGINT, summary written
    assert v["left_follow_in_window"] is False and run["vehicles_left_follow_in_window"] == 0
    flown = yaml.safe_load((tmp_path / "fleet" / "n1" / "uav0" / "mission.yaml").read_text())
    assert len(flown["waypoints"]) == 3 * (len(_base_waypoints()) + 1)  # --laps 3, out and back
    assert (tmp_path / "fleet" / "n1" / "uav0" / "log" / "summary.json").is_file()

    assert not any(_alive(pid) for pid in v["pids"].values())
    assert _new_children() == []


MISSIONS = Path(__file__).resolve().parents[2] / "missions"


def _base_waypoints() -> list[dict[str, float]]:
    doc = yaml.safe_load((MISSIONS / "random_blocks.yaml").read_text())
    return list(doc["waypoints"])


def test_exact_thread_run_time_counts_this_thread_s_work() -> None:
    before = fleet_bench.proc_exec_s(os.getpid())
    assert before is not None and threading.get_native_id() in before
    t_end = time.thread_time() + 0.05
    while time.thread_time() < t_end:  # 50 ms of CPU on this thread
        pass
    after = fleet_bench.proc_exec_s(os.getpid())
    assert after is not None
    assert fleet_bench.exec_delta_s(before, after) >= 0.045
    assert fleet_bench.exec_delta_s({}, {1: 2.0, 2: 0.5}) == 2.5  # threads born in between
    assert fleet_bench.proc_exec_s(2**22 + 12345) is None


def test_vehicle_mission_repeats_the_route_out_and_back(tmp_path: Path) -> None:
    base = MISSIONS / "random_blocks.yaml"
    out = fleet_bench._vehicle_mission(base, "uav3", tmp_path / "m.yaml", True, laps=2)
    doc = yaml.safe_load(out.read_text())
    lap = [*_base_waypoints(), {"north_m": 0.0, "east_m": 0.0}]
    assert doc["waypoints"] == lap * 2 and doc["sensor"]["vehicle_id"] == "uav3"
    plain = fleet_bench._vehicle_mission(base, "uav3", tmp_path / "p.yaml", False, laps=2)
    assert yaml.safe_load(plain.read_text())["waypoints"] == _base_waypoints()


def test_a_vehicle_that_leaves_follow_inside_the_window_is_flagged(tmp_path: Path) -> None:
    v = fleet_bench._Vehicle("uav0", tmp_path, 0, follow_s=10.0)
    (tmp_path / "log").mkdir()
    lines = [
        {"t_s": 10.0, "type": "state", "state": "follow"},
        {"t_s": 11.0, "type": "command"},
        {"t_s": 12.0, "type": "state", "state": "end_action"},
    ]
    (tmp_path / "log" / "flight.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    inside, _ = fleet_bench._vehicle_figures(v, (10.5, 20.0), 0.0, 50.0, None)
    after, _ = fleet_bench._vehicle_figures(v, (10.5, 11.5), 0.0, 50.0, None)
    assert inside["left_follow_in_window"] is True and after["left_follow_in_window"] is False


def test_numba_warm_up_takes_a_geodetic_mission_without_home() -> None:
    """The warm-up builds the planner about the simulated vehicle's home (sim.home), as the
    app does about the mock's home; without an origin the conversion has no centre."""
    from coaa_offboard.app.executor import mission_waypoints
    from coaa_offboard.mission import load_mission

    path = MISSIONS / "geodetic_no_home.yaml"
    mission = load_mission(path)
    assert mission.home is None and mission.sim is not None
    origin = fleet_bench.sim_origin(mission)
    assert origin == mission.sim.home
    first = mission_waypoints(mission, origin)[0]
    assert (first.north_m, first.east_m) == pytest.approx((24.85, 76.25), abs=0.5)
    assert fleet_bench._warm_main(["--mission", str(path)]) == 0
    assert fleet_bench.sim_origin(load_mission(MISSIONS / "random_blocks.yaml")) is None


def test_a_mission_without_a_sim_world_exits_2_before_starting_anything(
    capsys: pytest.CaptureFixture[str],
) -> None:
    parser = argparse.ArgumentParser()
    fleet_bench.add_arguments(parser)
    args = parser.parse_args(["--mission", str(MISSIONS / "estate_route.plan"), "--vehicles", "1"])
    assert fleet_bench.run(args) == 2
    assert "sim: expected a sim section" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("flags", "says"),
    [(["--sim-nice", "-1"], "--sim-nice -1"), (["--app-nice", "20"], "--app-nice 20")],
)
def test_a_nice_value_out_of_range_exits_2(
    flags: list[str], says: str, capsys: pytest.CaptureFixture[str]
) -> None:
    parser = argparse.ArgumentParser()
    fleet_bench.add_arguments(parser)
    assert fleet_bench.run(parser.parse_args(["--vehicles", "1", *flags])) == 2
    assert says in capsys.readouterr().err
