"""OBSTACLE_DISTANCE / DISTANCE_SENSOR (real pymavlink messages) -> scans."""

from __future__ import annotations

import math
from importlib.metadata import entry_points
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from coaa_offboard.zenoh_io import mavlink_bridge
from coaa_offboard.zenoh_io.codec import decode_scan, encode_scan
from coaa_offboard.zenoh_io.mavlink_bridge import (
    MAV_FRAME_BODY_FRD,
    MAV_FRAME_LOCAL_NED,
    UINT16_MAX,
    DistanceSensorAggregator,
    obstacle_distance_to_scan,
)


def _obstacle(distances: list[int], **kw: float) -> mav.MAVLink_obstacle_distance_message:
    args: dict[str, float] = {"increment": 5, "min_distance": 20, "max_distance": 1000}
    args.update(kw)
    return mav.MAVLink_obstacle_distance_message(
        time_usec=2_500_000, sensor_type=0, distances=distances, **args
    )


def test_obstacle_distance_body_frame() -> None:
    distances = [UINT16_MAX] * 72
    distances[0], distances[1], distances[2], distances[71] = 150, 1001, 0, 999
    scan = obstacle_distance_to_scan(
        _obstacle(distances, angle_offset=-90.0, frame=MAV_FRAME_BODY_FRD)
    )
    assert scan is not None
    assert scan.n_beams == 72 and scan.timestamp_s == 2.5
    assert math.isclose(scan.angle_min_rad, -math.pi / 2)
    assert math.isclose(scan.angle_increment_rad, math.radians(5))
    assert (scan.range_min_m, scan.range_max_m) == (0.2, 10.0)
    r = scan.ranges_m
    assert r[0] == np.float32(1.5)
    assert r[1] == np.inf  # max_distance + 1: no obstacle
    assert r[2] == 0.0  # touching (below range_min: the planner ignores it)
    assert r[71] == np.float32(9.99)
    assert np.isnan(r[3:71]).all()  # UINT16_MAX: unknown, never an obstacle
    out = decode_scan(encode_scan(scan))  # what goes on the wire decodes the same
    np.testing.assert_array_equal(out.ranges_m, r)


def test_obstacle_distance_earth_frame_rotated_by_yaw_and_coarse_increment() -> None:
    scan = obstacle_distance_to_scan(
        _obstacle([300] * 72, increment=10, frame=MAV_FRAME_LOCAL_NED), yaw_rad=math.pi / 2
    )
    assert scan is not None
    assert scan.n_beams == 36  # 36 x 10 deg: one turn, the rest of the array is unused
    assert math.isclose(scan.angle_min_rad, -math.pi / 2)  # north is to the left at yaw 90


def test_obstacle_distance_unusable_messages() -> None:
    assert obstacle_distance_to_scan(_obstacle([100] * 72, increment=0)) is None
    assert obstacle_distance_to_scan(_obstacle([100] * 72, frame=8)) is None
    assert (
        obstacle_distance_to_scan(_obstacle([100] * 72, min_distance=500, max_distance=100)) is None
    )


def _ds(
    orientation: int, cm: int, t_ms: int = 0, max_cm: int = 800
) -> mav.MAVLink_distance_sensor_message:
    return mav.MAVLink_distance_sensor_message(
        time_boot_ms=0, min_distance=10, max_distance=max_cm, current_distance=cm,
        type=0, id=orientation, orientation=orientation, covariance=0,
    )  # fmt: skip


def test_distance_sensors_gathered_into_eight_sectors() -> None:
    agg = DistanceSensorAggregator(max_age_s=0.5)
    agg.update(_ds(0, 250), now_s=10.0)
    agg.update(_ds(2, 800), now_s=10.1)  # at max range: no obstacle
    scan = agg.update(_ds(6, 120, max_cm=600), now_s=10.2)
    assert scan is not None
    assert scan.n_beams == 8 and math.isclose(scan.angle_increment_rad, math.pi / 4)
    assert (scan.range_min_m, scan.range_max_m) == (0.1, 6.0)
    r = scan.ranges_m
    assert r[0] == np.float32(2.5) and r[2] == np.inf and r[6] == np.float32(1.2)
    assert np.isnan(r[[1, 3, 4, 5, 7]]).all()
    later = agg.update(_ds(6, 130, max_cm=600), now_s=10.55)
    assert later is not None
    assert np.isnan(later.ranges_m[0])  # forward sensor went quiet > 0.5 s: invalid
    assert later.ranges_m[2] == np.inf and later.ranges_m[6] == np.float32(1.3)
    decode_scan(encode_scan(later))


def test_vertical_distance_sensor_ignored() -> None:
    assert DistanceSensorAggregator().update(_ds(25, 300), now_s=0.0) is None


# -- the coaa-mavlink-bridge command ---------------------------------------------------------
def test_console_script_help(capsys: pytest.CaptureFixture[str]) -> None:
    (ep,) = entry_points(group="console_scripts", name="coaa-mavlink-bridge")
    entry = ep.load()
    assert entry is mavlink_bridge.main
    with pytest.raises(SystemExit) as exc:
        entry(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: coaa-mavlink-bridge")
    for option in ("--mavlink URL", "--vehicle ID", "--zenoh-config FILE", "--connect ENDPOINT"):
        assert option in out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--vehicle", "a/b"], "vehicle id 'a/b' is invalid"),
        (["--connect", "tcp/0.0.0.0:7447"], "tcp/0.0.0.0:7447"),
        (["--mavlink", "udpin:127.0.0.1:notaport"], "--mavlink 'udpin:127.0.0.1:notaport'"),
    ],
)
def test_bad_arguments_exit_2_with_a_clear_message(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert mavlink_bridge.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("coaa-mavlink-bridge: ") and message in err


def test_missing_zenoh_config_fails_before_opening_mavlink(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "missing.json5"
    assert (
        mavlink_bridge.main(
            ["--mavlink", "udpin:127.0.0.1:notaport", "--zenoh-config", str(missing)]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert f"{missing}: Zenoh config file not found" in err


def test_zenoh_config_and_connect_are_exclusive(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        mavlink_bridge.main(["--zenoh-config", "z.json5", "--connect", "tcp/127.0.0.1:7447"])
    assert exc.value.code == 2
    assert "not allowed with argument" in capsys.readouterr().err
