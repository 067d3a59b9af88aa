"""Read and write occupancy maps in the ROS ``map_server`` format (YAML + PGM).

Format (ROS wiki ``map_server``): a YAML file with ``image`` (path relative to the YAML),
``resolution`` [m/pixel], ``origin`` ``[x, y, yaw]`` (pose of the lower-left pixel), ``negate``,
``occupied_thresh``, ``free_thresh`` and ``mode`` (``trinary`` by default, ``scale`` or ``raw``).
The image here is a PGM, binary (P5, 8 or 16 bit) or ASCII (P2).

Frames: ROS map ``x`` is east and ``y`` is north (ENU); image row 0 is the top, i.e. the
highest north. Our arrays are ``[i = north, j = east]`` with row 0 the lowest north
(see ``gridspec.py``), so ``image = flipud(array)`` and ``origin = [origin_e_m, origin_n_m, 0]``.

Occupancy arrays use the ROS ``OccupancyGrid`` values: -1 unknown, 0 free, 100 occupied.
Written images use the ``map_saver`` trinary values: occupied 0, free 254, unknown 205.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.errors import ConfigError

UNKNOWN = -1
FREE = 0
OCCUPIED = 100

PIXEL_OCCUPIED = 0
PIXEL_FREE = 254
PIXEL_UNKNOWN = 205

# map_saver's defaults: with these, 205 reads back as unknown (p = 50/255 = 0.19608).
OCCUPIED_THRESH = 0.65
FREE_THRESH = 0.196

_MODES = ("trinary", "scale", "raw")


def save_map_server(path_yaml: str | Path, occupancy: NDArray[np.int8], spec: GridSpec) -> None:
    """Write ``occupancy`` as ``path_yaml`` plus a P5 PGM beside it (same stem, ``.pgm``).

    Parameters
    ----------
    path_yaml
        Output YAML path; the image is written next to it.
    occupancy
        ``[i = north, j = east]`` array of -1 (unknown) or 0..100 (occupancy percent); cells
        ``>= 65`` are written occupied, ``<= 19`` free, the rest unknown (as ``map_saver``).
    spec
        Geometry of the grid; ``spec.shape`` must equal ``occupancy.shape``.
    """
    occ = np.asarray(occupancy)
    if occ.ndim != 2 or occ.shape != spec.shape:
        raise ValueError(f"occupancy shape {occ.shape} does not match spec {spec.shape}")
    if np.any((occ < -1) | (occ > 100)):
        raise ValueError("occupancy values must be -1 or in 0..100")
    path_yaml = Path(path_yaml)
    path_pgm = path_yaml.with_suffix(".pgm")

    pixels = np.full(occ.shape, PIXEL_UNKNOWN, dtype=np.uint8)
    pixels[occ >= round(OCCUPIED_THRESH * 100)] = PIXEL_OCCUPIED
    pixels[(occ >= 0) & (occ <= math.floor(FREE_THRESH * 100))] = PIXEL_FREE
    image = np.ascontiguousarray(np.flipud(pixels))
    header = f"P5\n# CREATOR: coaa_offboard.core.mapio\n{spec.n_cols} {spec.n_rows}\n255\n"
    path_pgm.write_bytes(header.encode("ascii") + image.tobytes())

    meta = {
        "image": path_pgm.name,
        "mode": "trinary",
        "resolution": float(spec.resolution_m),
        "origin": [float(spec.origin_e_m), float(spec.origin_n_m), 0.0],
        "negate": 0,
        "occupied_thresh": OCCUPIED_THRESH,
        "free_thresh": FREE_THRESH,
    }
    path_yaml.write_text(yaml.safe_dump(meta, sort_keys=False), encoding="utf-8")


def load_map_server(path_yaml: str | Path) -> tuple[NDArray[np.int8], GridSpec]:
    """Read a ``map_server`` YAML and its PGM image.

    Returns
    -------
    occupancy, spec
        ``[i = north, j = east]`` int8 array of -1 / 0 / 100 (``scale`` mode also gives
        1..99) and its grid geometry.

    Raises
    ------
    ConfigError
        The YAML or image is missing or malformed; the message names the file and field.
    """
    path_yaml = Path(path_yaml)
    meta = _read_yaml(path_yaml)
    image_name = meta.get("image")
    if not isinstance(image_name, str) or not image_name:
        raise ConfigError(f"{path_yaml}: field 'image' must be a file name, got {image_name!r}")
    resolution = _number(meta, "resolution", path_yaml)
    if not (resolution > 0.0 and math.isfinite(resolution)):
        raise ConfigError(f"{path_yaml}: field 'resolution' must be > 0, got {resolution}")
    origin = meta.get("origin")
    if (
        not isinstance(origin, list)
        or len(origin) != 3
        or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in origin)
    ):
        raise ConfigError(f"{path_yaml}: field 'origin' must be [x, y, yaw], got {origin!r}")
    if abs(float(origin[2])) > 1e-9:
        raise ConfigError(
            f"{path_yaml}: field 'origin' has yaw {origin[2]}; only yaw 0 is supported"
        )
    negate = meta.get("negate", 0)
    if negate not in (0, 1) or isinstance(negate, float):
        raise ConfigError(f"{path_yaml}: field 'negate' must be 0 or 1, got {negate!r}")
    occ_t = _number(meta, "occupied_thresh", path_yaml, default=OCCUPIED_THRESH)
    free_t = _number(meta, "free_thresh", path_yaml, default=FREE_THRESH)
    if not (0.0 <= free_t <= occ_t <= 1.0):
        raise ConfigError(
            f"{path_yaml}: fields 'free_thresh' ({free_t}) and 'occupied_thresh' ({occ_t}) "
            "must satisfy 0 <= free_thresh <= occupied_thresh <= 1"
        )
    mode = meta.get("mode", "trinary")
    if mode not in _MODES:
        raise ConfigError(f"{path_yaml}: field 'mode' must be one of {_MODES}, got {mode!r}")

    image_path = Path(image_name)
    if not image_path.is_absolute():
        image_path = path_yaml.parent / image_path
    if image_path.suffix.lower() not in (".pgm", ".pnm"):
        raise ConfigError(
            f"{path_yaml}: field 'image' is {image_name!r}; only PGM images are supported"
        )
    pixels = _read_pgm(image_path)  # float64 in 0..255, row 0 = top

    if mode == "raw":
        occ = np.where(pixels <= 100, np.rint(pixels), UNKNOWN)
    else:
        p = pixels / 255.0 if negate else (255.0 - pixels) / 255.0
        occ = np.full(pixels.shape, UNKNOWN, dtype=np.float64)
        occ[p > occ_t] = OCCUPIED
        occ[p < free_t] = FREE
        if mode == "scale" and occ_t > free_t:
            mid = (p >= free_t) & (p <= occ_t)
            occ[mid] = np.clip(np.rint(99.0 * (p[mid] - free_t) / (occ_t - free_t)), 1, 99)
    occupancy = np.ascontiguousarray(np.flipud(occ)).astype(np.int8)
    spec = GridSpec(
        origin_n_m=float(origin[1]),
        origin_e_m=float(origin[0]),
        resolution_m=resolution,
        n_rows=int(occupancy.shape[0]),
        n_cols=int(occupancy.shape[1]),
    )
    return occupancy, spec


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read map YAML ({exc.strerror or exc})") from exc
    try:
        meta = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})") from exc
    if not isinstance(meta, dict):
        raise ConfigError(f"{path}: expected a YAML mapping with 'image', 'resolution', 'origin'")
    return meta


def _number(meta: dict[str, Any], key: str, path: Path, default: float | None = None) -> float:
    value = meta.get(key, default)
    if value is None:
        raise ConfigError(f"{path}: missing field '{key}'")
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{path}: field '{key}' must be a number, got {value!r}")
    return float(value)


def _read_pgm(path: Path) -> NDArray[np.float64]:
    """Pixels of a P5 or P2 PGM as float64 scaled to 0..255, row 0 at the top."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read map image ({exc.strerror or exc})") from exc
    magic = data[:2]
    if magic not in (b"P5", b"P2"):
        raise ConfigError(f"{path}: not a PGM image (magic {magic!r}, expected b'P5' or b'P2')")
    # Header: magic, width, height, maxval, separated by whitespace, '#' comments to EOL.
    fields: list[int] = []
    pos = 2
    while len(fields) < 3:
        while pos < len(data) and data[pos : pos + 1].isspace():
            pos += 1
        if pos < len(data) and data[pos : pos + 1] == b"#":
            while pos < len(data) and data[pos : pos + 1] not in (b"\n", b"\r"):
                pos += 1
            continue
        start = pos
        while pos < len(data) and data[pos : pos + 1].isdigit():
            pos += 1
        if start == pos:
            raise ConfigError(f"{path}: truncated or malformed PGM header")
        fields.append(int(data[start:pos]))
    width, height, maxval = fields
    if width <= 0 or height <= 0 or not (0 < maxval < 65536):
        raise ConfigError(
            f"{path}: bad PGM header (width {width}, height {height}, maxval {maxval})"
        )
    n = width * height
    if magic == b"P5":
        pos += 1  # exactly one whitespace byte ends the header
        dtype = np.dtype(np.uint8) if maxval < 256 else np.dtype(">u2")
        raw = data[pos : pos + n * dtype.itemsize]
        if len(raw) != n * dtype.itemsize:
            raise ConfigError(
                f"{path}: PGM pixel data too short ({len(raw)} bytes, expected "
                f"{n * dtype.itemsize} for {width}x{height})"
            )
        values = np.frombuffer(raw, dtype=dtype).astype(np.float64)
    else:
        try:
            values = np.array(data[pos:].split(), dtype=np.float64)
        except ValueError as exc:
            raise ConfigError(f"{path}: non-numeric pixel in ASCII PGM") from exc
        if values.size != n:
            raise ConfigError(
                f"{path}: ASCII PGM has {values.size} pixels, expected {n} for {width}x{height}"
            )
    if np.any(values > maxval):
        raise ConfigError(f"{path}: pixel value above maxval {maxval}")
    return (values * (255.0 / maxval)).reshape(height, width)
