"""Tests of the ROS map_server reader/writer."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.core.mapio import load_map_server, save_map_server
from coaa_offboard.errors import ConfigError


def _random_occupancy(seed: int, shape: tuple[int, int]) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.choice(np.array([-1, 0, 100], dtype=np.int8), size=shape)


def test_round_trip_preserves_values_and_geometry(tmp_path: Path) -> None:
    occ = _random_occupancy(1, (7, 11))
    spec = GridSpec(origin_n_m=-3.5, origin_e_m=12.25, resolution_m=0.05, n_rows=7, n_cols=11)
    save_map_server(tmp_path / "m.yaml", occ, spec)
    back, spec_back = load_map_server(tmp_path / "m.yaml")
    assert back.dtype == np.int8
    np.testing.assert_array_equal(back, occ)
    assert spec_back == spec


def test_written_files_follow_ros_convention(tmp_path: Path) -> None:
    # One occupied cell at the low-north, high-east corner: image bottom row, last column.
    occ = np.zeros((3, 4), dtype=np.int8)
    occ[0, 3] = 100
    occ[2, 0] = -1
    spec = GridSpec(origin_n_m=2.0, origin_e_m=5.0, resolution_m=0.5, n_rows=3, n_cols=4)
    save_map_server(tmp_path / "map.yaml", occ, spec)
    meta = yaml.safe_load((tmp_path / "map.yaml").read_text())
    assert meta["image"] == "map.pgm"
    assert meta["origin"] == [5.0, 2.0, 0.0]  # [x = east, y = north, yaw]
    assert meta["resolution"] == 0.5
    assert meta["mode"] == "trinary"
    data = (tmp_path / "map.pgm").read_bytes()
    assert data.startswith(b"P5")
    pixels = np.frombuffer(data[-12:], dtype=np.uint8).reshape(3, 4)
    expected = np.array([[205, 254, 254, 254], [254, 254, 254, 254], [254, 254, 254, 0]])
    np.testing.assert_array_equal(pixels, expected)


def test_reads_ascii_pgm_with_comments_and_negate(tmp_path: Path) -> None:
    (tmp_path / "a.pgm").write_text("P2\n# a comment\n3 2\n# another\n255\n0 254 205\n255 0 1\n")
    (tmp_path / "a.yaml").write_text(
        "image: a.pgm\nresolution: 1.0\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    occ, spec = load_map_server(tmp_path / "a.yaml")
    assert spec.shape == (2, 3)
    # Image top row is the highest north -> array row 1.
    np.testing.assert_array_equal(occ, [[0, 100, 100], [100, 0, -1]])

    (tmp_path / "n.yaml").write_text(
        "image: a.pgm\nresolution: 1.0\norigin: [0, 0, 0]\nnegate: 1\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    occ_n, _ = load_map_server(tmp_path / "n.yaml")
    # negate: p = value / 255, so 205 -> 0.80 is occupied.
    np.testing.assert_array_equal(occ_n, [[100, 0, 0], [0, 100, 100]])


def test_reads_16_bit_p5(tmp_path: Path) -> None:
    pixels = np.array([[0, 65535], [65535, 0]], dtype=">u2")
    (tmp_path / "w.pgm").write_bytes(b"P5\n2 2\n65535\n" + pixels.tobytes())
    (tmp_path / "w.yaml").write_text(
        "image: w.pgm\nresolution: 0.1\norigin: [1, 2, 0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.2\n"
    )
    occ, spec = load_map_server(tmp_path / "w.yaml")
    np.testing.assert_array_equal(occ, [[0, 100], [100, 0]])
    assert (spec.origin_e_m, spec.origin_n_m) == (1.0, 2.0)


def _write(tmp_path: Path, yaml_text: str, pgm: bytes | None = b"P5\n2 1\n255\n\x00\xfe") -> Path:
    if pgm is not None:
        (tmp_path / "m.pgm").write_bytes(pgm)
    path = tmp_path / "m.yaml"
    path.write_text(yaml_text)
    return path


GOOD = "image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\nnegate: 0\n"


def test_good_minimal_file_loads(tmp_path: Path) -> None:
    occ, _ = load_map_server(_write(tmp_path, GOOD))
    np.testing.assert_array_equal(occ, [[100, 0]])


@pytest.mark.parametrize(
    ("yaml_text", "pgm", "needle"),
    [
        ("resolution: 0.1\norigin: [0, 0, 0]\n", b"P5\n1 1\n255\n\x00", "'image'"),
        ("image: m.pgm\norigin: [0, 0, 0]\n", b"P5\n1 1\n255\n\x00", "'resolution'"),
        ("image: m.pgm\nresolution: -1\norigin: [0, 0, 0]\n", b"P5\n1 1\n255\n\x00", "> 0"),
        ("image: m.pgm\nresolution: 0.1\norigin: [0, 0]\n", b"P5\n1 1\n255\n\x00", "'origin'"),
        ("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0.5]\n", b"P5\n1 1\n255\n\x00", "yaw"),
        (GOOD + "mode: fancy\n", b"P5\n1 1\n255\n\x00", "'mode'"),
        (GOOD + "negate: 2\n", b"P5\n1 1\n255\n\x00", "'negate'"),
        (GOOD + "free_thresh: 0.9\n", b"P5\n1 1\n255\n\x00", "free_thresh"),
        (GOOD, b"P6\n1 1\n255\n\x00\x00\x00", "not a PGM"),
        (GOOD, b"P5\n4 4\n255\n\x00", "too short"),
        (GOOD, b"P5\n4", "header"),
        (GOOD, b"P2\n2 2\n255\n0 0 0\n", "pixels"),
        (GOOD, b"P2\n1 1\n100\n200\n", "maxval"),
        (GOOD, None, "cannot read map image"),
        ("- just\n- a list\n", None, "mapping"),
        ("image: [unclosed\n", None, "not valid YAML"),
        ("image: m.png\nresolution: 0.1\norigin: [0, 0, 0]\n", None, "only PGM"),
    ],
)
def test_bad_files_raise_config_error_naming_file(
    tmp_path: Path, yaml_text: str, pgm: bytes | None, needle: str
) -> None:
    path = _write(tmp_path, yaml_text, pgm)
    with pytest.raises(ConfigError) as info:
        load_map_server(path)
    assert str(tmp_path) in str(info.value)
    assert needle in str(info.value)


def test_missing_yaml_raises_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read map YAML"):
        load_map_server(tmp_path / "nope.yaml")


def test_save_rejects_shape_mismatch(tmp_path: Path) -> None:
    spec = GridSpec(0.0, 0.0, 1.0, 2, 2)
    with pytest.raises(ValueError, match="shape"):
        save_map_server(tmp_path / "x.yaml", np.zeros((3, 2), dtype=np.int8), spec)
