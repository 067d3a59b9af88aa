"""MovingAI grid benchmark files: ``.map`` grids and ``.scen`` scenario lists.

Format: N. Sturtevant, "Benchmarks for Grid-Based Pathfinding", IEEE TCIAIG 4(2), 2012
(https://movingai.com/benchmarks/formats.html). A ``.map`` file is::

    type octile
    height H
    width W
    map
    <H rows of W characters>

where ``.``, ``G`` and ``S`` are passable and every other character (``@``, ``O``, ``T``,
``W``, ...) is blocked. MovingAI coordinates are ``(x, y)`` with ``x`` the column and ``y``
the row, both 0-based, so ``(x, y)`` is our cell ``(i, j) = (y, x)``. A ``.scen`` file starts
with ``version 1`` and has one tab-separated problem per line::

    bucket  map  width  height  start_x  start_y  goal_x  goal_y  optimal_length

Malformed files raise :class:`~coaa_offboard.errors.ConfigError` naming the file, the line
and what was expected. The benchmark files shipped with the package live in
:func:`packaged_map_dir` (see the ``SOURCES.md`` there for provenance and licence).
"""

from __future__ import annotations

import importlib.resources
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from coaa_offboard.errors import ConfigError

PASSABLE = frozenset(".GS")
_SCEN_FIELDS = "bucket map width height start_x start_y goal_x goal_y optimal_length"


@dataclass(frozen=True)
class MovingAIMap:
    """A parsed ``.map`` file.

    Parameters
    ----------
    name
        File name of the map (as referenced by ``.scen`` files), e.g. ``"Berlin_1_256.map"``.
    blocked
        Shape (height, width) bool, True = impassable; ``blocked[y, x]``.
    """

    name: str
    blocked: NDArray[np.bool_]

    @property
    def height(self) -> int:
        return int(self.blocked.shape[0])

    @property
    def width(self) -> int:
        return int(self.blocked.shape[1])

    @staticmethod
    def cell(x: int, y: int) -> tuple[int, int]:
        """Our grid cell ``(i, j)`` for MovingAI coordinates ``(x, y)``: ``(y, x)``."""
        return (y, x)


@dataclass(frozen=True)
class Scenario:
    """One problem of a ``.scen`` file (coordinates in MovingAI ``(x, y)``).

    ``line`` is the 1-based line number in the file, for error messages.
    """

    bucket: int
    map_name: str
    width: int
    height: int
    start_x: int
    start_y: int
    goal_x: int
    goal_y: int
    optimal_length: float
    line: int = 0

    @property
    def start_cell(self) -> tuple[int, int]:
        return (self.start_y, self.start_x)

    @property
    def goal_cell(self) -> tuple[int, int]:
        return (self.goal_y, self.goal_x)


def packaged_map_dir() -> Path:
    """Directory of the MovingAI maps and scenarios shipped in ``coaa_offboard/data/movingai``."""
    return Path(str(importlib.resources.files("coaa_offboard") / "data" / "movingai"))


def _read_text(path: Path, what: str) -> str:
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read {what} file: {exc.strerror or exc}") from exc
    try:
        return raw.decode("ascii")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise ConfigError(
            f"{path}:{line}: expected ASCII text in a {what} file, found byte "
            f"0x{raw[exc.start]:02x}"
        ) from exc


def _header_int(path: Path, lines: Sequence[str], index: int, key: str) -> int:
    lineno = index + 1
    if index >= len(lines):
        raise ConfigError(f"{path}:{lineno}: expected '{key} <positive integer>', file ended")
    parts = lines[index].split()
    if len(parts) != 2 or parts[0] != key or not parts[1].isdigit() or int(parts[1]) <= 0:
        raise ConfigError(
            f"{path}:{lineno}: expected '{key} <positive integer>', got {lines[index]!r}"
        )
    return int(parts[1])


def parse_map(text: str, path: Path) -> MovingAIMap:
    """Parse the text of a ``.map`` file; ``path`` is used for the name and error messages."""
    lines = text.splitlines()
    if not lines or lines[0].split() != ["type", "octile"]:
        got = repr(lines[0]) if lines else "an empty file"
        raise ConfigError(f"{path}:1: expected 'type octile', got {got}")
    height = _header_int(path, lines, 1, "height")
    width = _header_int(path, lines, 2, "width")
    if len(lines) < 4 or lines[3].strip() != "map":
        got = repr(lines[3]) if len(lines) >= 4 else "end of file"
        raise ConfigError(f"{path}:4: expected 'map', got {got}")
    rows = lines[4 : 4 + height]
    if len(rows) < height:
        raise ConfigError(
            f"{path}:{4 + len(rows) + 1}: expected {height} map rows (height {height}), "
            f"file ended after {len(rows)}"
        )
    for k, row in enumerate(rows):
        if len(row) != width:
            raise ConfigError(
                f"{path}:{5 + k}: expected a row of {width} characters (width {width}), "
                f"got {len(row)}"
            )
    for k, extra in enumerate(lines[4 + height :]):
        if extra.strip():
            raise ConfigError(
                f"{path}:{5 + height + k}: expected end of file after {height} map rows, "
                f"got {extra[:40]!r}"
            )
    chars = np.frombuffer("".join(rows).encode("ascii"), dtype=np.uint8).reshape(height, width)
    passable = np.zeros(chars.shape, dtype=np.bool_)
    for c in PASSABLE:
        passable |= chars == ord(c)
    return MovingAIMap(name=path.name, blocked=~passable)


def load_map(path: str | Path) -> MovingAIMap:
    """Read and parse a MovingAI ``.map`` file.

    Raises
    ------
    ConfigError
        If the file cannot be read or is not a valid octile map.
    """
    p = Path(path)
    return parse_map(_read_text(p, "MovingAI .map"), p)


def parse_scenarios(text: str, path: Path) -> list[Scenario]:
    """Parse the text of a ``.scen`` file; ``path`` is used in error messages."""
    lines = text.splitlines()
    header = lines[0].split() if lines else []
    if len(header) != 2 or header[0] != "version" or header[1] not in ("1", "1.0"):
        got = repr(lines[0]) if lines else "an empty file"
        raise ConfigError(f"{path}:1: expected 'version 1', got {got}")
    scenarios: list[Scenario] = []
    for lineno, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        fields = line.split("\t")
        if len(fields) != 9:
            fields = line.split()  # tolerate space-separated files
        if len(fields) != 9:
            raise ConfigError(
                f"{path}:{lineno}: expected 9 tab-separated fields ({_SCEN_FIELDS}), "
                f"got {len(fields)}"
            )
        ints: list[int] = []
        for name, value in zip(_SCEN_FIELDS.split(), fields, strict=True):
            if name in ("map", "optimal_length"):
                continue
            try:
                number = int(value)
            except ValueError:
                raise ConfigError(
                    f"{path}:{lineno}: expected an integer for {name}, got {value!r}"
                ) from None
            if number < 0:
                raise ConfigError(f"{path}:{lineno}: expected {name} >= 0, got {number}")
            ints.append(number)
        try:
            optimal = float(fields[8])
        except ValueError:
            raise ConfigError(
                f"{path}:{lineno}: expected a number for optimal_length, got {fields[8]!r}"
            ) from None
        if not (np.isfinite(optimal) and optimal >= 0.0):
            raise ConfigError(
                f"{path}:{lineno}: expected a finite optimal_length >= 0, got {fields[8]!r}"
            )
        bucket, width, height, sx, sy, gx, gy = ints
        scenarios.append(
            Scenario(bucket, fields[1].strip(), width, height, sx, sy, gx, gy, optimal, lineno)
        )
    return scenarios


def load_scenarios(path: str | Path) -> list[Scenario]:
    """Read and parse a MovingAI ``.scen`` file.

    Raises
    ------
    ConfigError
        If the file cannot be read or a line is malformed.
    """
    p = Path(path)
    return parse_scenarios(_read_text(p, "MovingAI .scen"), p)


def check_scenarios(grid: MovingAIMap, scenarios: Sequence[Scenario], scen_path: Path) -> None:
    """Check that every scenario fits ``grid`` (size and coordinates).

    Raises
    ------
    ConfigError
        Naming the scenario file and line of the first problem that does not fit.
    """
    for s in scenarios:
        if (s.width, s.height) != (grid.width, grid.height):
            raise ConfigError(
                f"{scen_path}:{s.line}: expected map size {grid.width}x{grid.height} "
                f"(width x height of {grid.name}), got {s.width}x{s.height}"
            )
        for what, x, y in (("start", s.start_x, s.start_y), ("goal", s.goal_x, s.goal_y)):
            if not (x < grid.width and y < grid.height):
                raise ConfigError(
                    f"{scen_path}:{s.line}: expected {what} (x, y) inside the "
                    f"{grid.width}x{grid.height} map, got ({x}, {y})"
                )
