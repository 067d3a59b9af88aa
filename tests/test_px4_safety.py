"""PX4 failsafe parameters judged at PREFLIGHT (coaa_offboard.px4_safety)."""

from __future__ import annotations

import pytest

from coaa_offboard.mock.params import DEFAULT_PARAMS
from coaa_offboard.px4_safety import (
    FAILSAFE_PARAMS,
    RECOMMENDED_PX4_PARAMS,
    assess,
)

PX4_DEFAULTS = {d.name: d.default for d in DEFAULT_PARAMS}


def _with(**changes: float | None) -> dict[str, float | None]:
    values: dict[str, float | None] = {name: PX4_DEFAULTS.get(name) for name in FAILSAFE_PARAMS}
    values.update(RECOMMENDED_PX4_PARAMS)
    values.update(changes)
    return values


def test_recommended_set_passes_without_notes() -> None:
    result = assess(_with())
    assert result.ok
    assert result.problems == []
    assert result.notes == []


def test_px4_defaults_are_refused_for_the_return_fall_through() -> None:
    # PX4's own defaults: offboard loss -> Position mode, no pilot -> NAV_RCL_ACT 2 (Return).
    values = {name: PX4_DEFAULTS.get(name) for name in FAILSAFE_PARAMS}
    values["GF_ACTION"] = 2.0
    result = assess(values)
    assert not result.ok
    assert len(result.problems) == 1
    text = result.problems[0]
    assert "COM_OBL_RC_ACT = 0 (Position mode)" in text
    assert "NAV_RCL_ACT = 2 (Return)" in text
    assert "param set COM_OBL_RC_ACT 5" in text


@pytest.mark.parametrize(
    ("changes", "needle"),
    [
        ({"COM_OBL_RC_ACT": 3}, "COM_OBL_RC_ACT = 3 (Return)"),
        ({"NAV_DLL_ACT": 2}, "NAV_DLL_ACT = 2 (Return)"),
        ({"COM_OF_LOSS_T": 10.0}, "COM_OF_LOSS_T = 10 s"),
    ],
)
def test_each_flying_setting_is_named(changes: dict[str, float], needle: str) -> None:
    result = assess(_with(**changes))
    assert not result.ok
    assert any(needle in p for p in result.problems), result.problems


@pytest.mark.parametrize("obl", [4, 5, 6, 7])
def test_actions_that_do_not_fly_on_pass(obl: int) -> None:
    assert assess(_with(COM_OBL_RC_ACT=obl)).ok


def test_pilot_modes_pass_with_a_note_when_rc_loss_holds() -> None:
    result = assess(_with(COM_OBL_RC_ACT=0, NAV_RCL_ACT=1, COM_RC_IN_MODE=0))
    assert result.ok
    assert any("pilot must be ready" in n for n in result.notes)


def test_unreadable_parameters_are_noted_not_refused() -> None:
    result = assess(_with(COM_OBL_RC_ACT=None, NAV_DLL_ACT=None))
    assert result.ok
    assert "COM_OBL_RC_ACT could not be read" in result.notes
    assert "NAV_DLL_ACT could not be read" in result.notes
    assert result.event_fields()["values"]["COM_OBL_RC_ACT"] is None  # type: ignore[index]


def test_return_on_geofence_breach_is_a_note() -> None:
    result = assess(_with(GF_ACTION=3))
    assert result.ok
    assert any(n.startswith("GF_ACTION = 3 (Return)") for n in result.notes)


def test_geofence_prediction_and_land_action_are_noted() -> None:
    from coaa_offboard.px4_safety import RECOMMENDED_PX4_PARAMS, assess

    values = {**RECOMMENDED_PX4_PARAMS, "COM_RC_IN_MODE": 1, "GF_PREDICT": 1, "GF_ACTION": 5}
    report = assess(values)
    assert report.ok  # notes, not refusals: the app's own fence holds first
    assert any("GF_PREDICT = 1" in n and "12.6 m" in n for n in report.notes)
    assert any("GF_ACTION = 5 (Land)" in n for n in report.notes)
    assert not assess({**values, "GF_PREDICT": 0, "GF_ACTION": 2, "COM_LOW_BAT_ACT": 0}).notes
    low = assess({**values, "GF_PREDICT": 0, "GF_ACTION": 2, "COM_LOW_BAT_ACT": 3})
    assert low.ok and any("COM_LOW_BAT_ACT = 3" in n for n in low.notes)
