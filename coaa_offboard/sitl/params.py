"""The PX4 parameters ``coaa-sitl`` flies with: the project's recommended set plus the SITL's own.

The recommended set is :data:`coaa_offboard.px4_safety.RECOMMENDED_PX4_PARAMS`, what
``coaa-fly``'s PREFLIGHT check expects of any PX4 (failsafes that stop the vehicle where it
is instead of flying it on near obstacles). :data:`SAFETY_PARAMS_FALLBACK` stands in for it
in a tree that does not have that module yet; ``sitl/coaa-px4.params`` is the same set as a
file for QGroundControl (tests/sitl/test_params_file.py checks that they agree).

SITL's own: the SIH's origin (``SIH_LOC_LAT0``, ``SIH_LOC_LON0``, ``SIH_LOC_H0``) at the
mission's simulated home, so a geodetic mission flies over its own world. PX4 keeps them as
float32: the origin lands up to 0.2 m from the home written in the mission (1 ulp of
latitude is 3.8e-6 deg, 0.42 m, at 47 deg); the ground truth is projected about the value
PX4 holds, so the world and the truth agree exactly.
"""

from __future__ import annotations

import re
from pathlib import Path

from coaa_offboard.errors import ConfigError
from coaa_offboard.mission.schema import Mission
from coaa_offboard.px4_safety import RECOMMENDED_PX4_PARAMS


def recommended_params() -> dict[str, float]:
    """The project's recommended PX4 parameters (a copy)."""
    return {name: float(value) for name, value in RECOMMENDED_PX4_PARAMS.items()}


def sih_origin_params(mission: Mission) -> dict[str, float]:
    """``SIH_LOC_*`` at the mission's simulated home."""
    home = mission.sim_home
    out = {"SIH_LOC_LAT0": float(home.lat_deg), "SIH_LOC_LON0": float(home.lon_deg)}
    if home.alt_m is not None:
        out["SIH_LOC_H0"] = float(home.alt_m)
    return out


def flight_params(mission: Mission) -> dict[str, float]:
    """Every parameter ``coaa-sitl`` sets for ``mission``."""
    return {**recommended_params(), **sih_origin_params(mission)}


_LINE = re.compile(r"^\s*(\d+)\s+(\d+)\s+([A-Z0-9_]{1,16})\s+(\S+)\s+(\d+)\s*$")


def read_params_file(path: Path) -> dict[str, float]:
    """A QGroundControl ``.params`` file (``sysid compid NAME VALUE TYPE`` per line, ``#``
    comments) as ``{NAME: value}``; ConfigError naming the line if malformed."""
    out: dict[str, float] = {}
    for k, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        m = _LINE.match(line)
        if m is None:
            raise ConfigError(f"{path}:{k}: expected 'SYSID COMPID NAME VALUE TYPE', got {line!r}")
        try:
            out[m.group(3)] = float(m.group(4))
        except ValueError:
            raise ConfigError(f"{path}:{k}: VALUE {m.group(4)!r} is not a number") from None
    return out
