"""MovingAI .map / .scen parsing and its error messages."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from coaa_offboard.core.movingai import (
    MovingAIMap,
    check_scenarios,
    load_map,
    load_scenarios,
    packaged_map_dir,
)
from coaa_offboard.errors import ConfigError

GOOD_MAP = "type octile\nheight 3\nwidth 4\nmap\n.@T.\nGS..\n.WO.\n"
GOOD_SCEN = "version 1\n0\tm.map\t4\t3\t0\t0\t3\t2\t3.41421356\n1\tm.map\t4\t3\t3\t0\t0\t2\t4.5\n"


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="ascii")
    return p


def test_parse_map_chars_and_orientation(tmp_path: Path) -> None:
    m = load_map(write(tmp_path, "m.map", GOOD_MAP))
    assert m.name == "m.map" and (m.height, m.width) == (3, 4)
    expected = np.array(
        [[False, True, True, False], [False, False, False, False], [False, True, True, False]]
    )
    np.testing.assert_array_equal(m.blocked, expected)
    # MovingAI (x, y) = (1, 0) is the '@' in row 0, column 1.
    assert MovingAIMap.cell(1, 0) == (0, 1) and m.blocked[MovingAIMap.cell(1, 0)]


def test_map_without_trailing_newline_and_crlf(tmp_path: Path) -> None:
    a = load_map(write(tmp_path, "a.map", GOOD_MAP.rstrip("\n")))
    b = load_map(write(tmp_path, "b.map", GOOD_MAP.replace("\n", "\r\n")))
    np.testing.assert_array_equal(a.blocked, b.blocked)


def test_packaged_maps_load() -> None:
    d = packaged_map_dir()
    assert (d / "SOURCES.md").is_file()
    berlin = load_map(d / "Berlin_1_256.map")  # no trailing newline in this file
    assert berlin.blocked.shape == (256, 256)
    warehouse = load_map(d / "warehouse-10-20-10-2-1.map")
    assert (warehouse.height, warehouse.width) == (63, 161)
    maps = sorted(d.glob("*.map"))
    assert len(maps) >= 8
    for path in maps:
        m = load_map(path)
        assert m.name == path.name and 0.0 < m.blocked.mean() < 1.0


def test_parse_scen(tmp_path: Path) -> None:
    sc = load_scenarios(write(tmp_path, "m.scen", GOOD_SCEN))
    assert len(sc) == 2
    s = sc[0]
    assert (s.bucket, s.map_name, s.width, s.height) == (0, "m.map", 4, 3)
    assert s.start_cell == (0, 0) and s.goal_cell == (2, 3)
    assert s.optimal_length == pytest.approx(3.41421356) and s.line == 2
    assert sc[1].start_cell == (0, 3) and sc[1].line == 3


def test_packaged_scen_counts() -> None:
    d = packaged_map_dir()
    assert len(load_scenarios(d / "Boston_2_256.map.scen")) == 860
    assert len(load_scenarios(d / "maze-32-32-2-even-1.scen")) == 230


@pytest.mark.parametrize(
    ("text", "line", "expected"),
    [
        ("", 1, "type octile"),
        ("type hex\nheight 3\nwidth 4\nmap\n", 1, "type octile"),
        ("type octile\nheight x\nwidth 4\nmap\n", 2, "height <positive integer>"),
        ("type octile\nheight 3\nwide 4\nmap\n", 3, "width <positive integer>"),
        ("type octile\nheight 3\nwidth 4\nmab\n", 4, "'map'"),
        ("type octile\nheight 3\nwidth 4\nmap\n....\n....\n", 7, "3 map rows"),
        ("type octile\nheight 3\nwidth 4\nmap\n....\n...\n....\n", 6, "row of 4 characters"),
        ("type octile\nheight 1\nwidth 4\nmap\n....\n....\n", 6, "end of file"),
    ],
)
def test_map_errors_name_file_and_line(tmp_path: Path, text: str, line: int, expected: str) -> None:
    p = write(tmp_path, "bad.map", text)
    with pytest.raises(ConfigError) as info:
        load_map(p)
    msg = str(info.value)
    assert msg.startswith(f"{p}:{line}: expected"), msg
    assert expected in msg


@pytest.mark.parametrize(
    ("text", "line", "expected"),
    [
        ("", 1, "version 1"),
        ("version 2\n", 1, "version 1"),
        ("version 1\n0\tm.map\t4\t3\t0\t0\t3\n", 2, "9 tab-separated fields"),
        ("version 1\n\n0\tm.map\t4\t3\t0\tx\t3\t2\t1.0\n", 3, "integer for start_y"),
        ("version 1\n0\tm.map\t4\t3\t0\t0\t3\t2\tabc\n", 2, "number for optimal_length"),
        ("version 1\n0\tm.map\t4\t3\t-1\t0\t3\t2\t1.0\n", 2, "start_x >= 0"),
    ],
)
def test_scen_errors_name_file_and_line(
    tmp_path: Path, text: str, line: int, expected: str
) -> None:
    p = write(tmp_path, "bad.scen", text)
    with pytest.raises(ConfigError) as info:
        load_scenarios(p)
    msg = str(info.value)
    assert msg.startswith(f"{p}:{line}: expected"), msg
    assert expected in msg


def test_missing_and_non_ascii_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_map(tmp_path / "nope.map")
    p = tmp_path / "u.scen"
    p.write_bytes("version 1\n0\tm\xe9.map\n".encode())
    with pytest.raises(ConfigError, match=r"u\.scen:2: expected ASCII"):
        load_scenarios(p)


def test_check_scenarios(tmp_path: Path) -> None:
    m = load_map(write(tmp_path, "m.map", GOOD_MAP))
    scen = write(tmp_path, "m.scen", GOOD_SCEN)
    check_scenarios(m, load_scenarios(scen), scen)  # fits: no error
    wrong_size = write(tmp_path, "w.scen", GOOD_SCEN.replace("\t4\t3\t3\t0", "\t5\t3\t3\t0"))
    with pytest.raises(ConfigError, match=r"w\.scen:3: expected map size 4x3"):
        check_scenarios(m, load_scenarios(wrong_size), wrong_size)
    outside = write(tmp_path, "o.scen", GOOD_SCEN.replace("\t3\t2\t3.41", "\t4\t2\t3.41"))
    with pytest.raises(ConfigError, match=r"o\.scen:2: expected goal"):
        check_scenarios(m, load_scenarios(outside), outside)
