"""The files in sitl/ agree with what coaa-sitl and coaa-fly use."""

from __future__ import annotations

from pathlib import Path

import pytest

from coaa_offboard.errors import ConfigError
from coaa_offboard.px4_safety import RECOMMENDED_PX4_PARAMS
from coaa_offboard.sitl.cli import zenoh_config_text
from coaa_offboard.sitl.params import flight_params, read_params_file, recommended_params

SITL = Path(__file__).resolve().parents[2] / "sitl"


def test_params_file_is_the_recommended_set() -> None:
    assert read_params_file(SITL / "coaa-px4.params") == {
        k: float(v) for k, v in RECOMMENDED_PX4_PARAMS.items()
    }


def test_coaa_sitl_sets_the_recommended_set_and_the_sih_origin(tmp_path: Path) -> None:
    from coaa_offboard.mission import load_mission

    text = (SITL.parent / "missions" / "factory_floor.yaml").read_text()
    path = tmp_path / "factory_in_johor.yaml"
    path.write_text(text + "  home: {lat_deg: 1.4927, lon_deg: 103.7414, alt_m: 32.0}\n")
    mission = load_mission(path)
    params = flight_params(mission)
    home = mission.sim_home
    assert params == {
        **recommended_params(),
        "SIH_LOC_LAT0": home.lat_deg,
        "SIH_LOC_LON0": home.lon_deg,
        **({} if home.alt_m is None else {"SIH_LOC_H0": home.alt_m}),
    }
    assert (home.lat_deg, home.lon_deg, home.alt_m) == (1.4927, 103.7414, 32.0)


def test_params_file_types() -> None:
    """QGroundControl's columns: sysid compid NAME VALUE TYPE (6 INT32, 9 REAL32)."""
    rows = [
        line.split("\t")
        for line in (SITL / "coaa-px4.params").read_text().splitlines()
        if line and not line.startswith("#")
    ]
    types = {r[2]: r[4] for r in rows}
    assert types == {
        "COM_OBL_RC_ACT": "6", "COM_OF_LOSS_T": "9", "GF_ACTION": "6", "NAV_DLL_ACT": "6",
        "NAV_RCL_ACT": "6",
    }  # fmt: skip
    assert all(r[:2] == ["1", "1"] for r in rows)


def test_a_malformed_params_file_names_the_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.params"
    bad.write_text("# header\n1\t1\tCOM_OBL_RC_ACT\tfive\t6\n")
    with pytest.raises(ConfigError, match=r"bad.params:2: VALUE 'five' is not a number"):
        read_params_file(bad)
    bad.write_text("COM_OBL_RC_ACT 5\n")
    with pytest.raises(ConfigError, match=r"bad.params:1: expected 'SYSID COMPID NAME VALUE"):
        read_params_file(bad)


@pytest.mark.parametrize("role", ["sensor", "app"])
def test_zenoh_files_are_what_coaa_sitl_writes(role: str) -> None:
    import zenoh

    path = SITL / "zenoh" / f"{role}.json5"
    assert path.read_text() == zenoh_config_text(role, 7448)
    conf = zenoh.Config.from_file(str(path))
    assert conf.get_json("scouting/multicast/enabled") == "false"
    listen = conf.get_json("listen/endpoints")
    connect = conf.get_json("connect/endpoints")
    want = '["tcp/127.0.0.1:7448"]'
    assert (listen, connect) == ((want, "[]") if role == "sensor" else ("[]", want))
