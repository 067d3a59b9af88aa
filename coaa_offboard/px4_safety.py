"""PX4's failsafe parameters, checked at PREFLIGHT: what PX4 does when the app stops commanding.

When ``coaa-fly`` dies (or its setpoints stop for any reason), PX4 flies the last setpoint for
``COM_OF_LOSS_T`` and then takes ``COM_OBL_RC_ACT``. Its default, "Position mode", needs a
pilot on the sticks; without one PX4 falls through to the RC-loss action ``NAV_RCL_ACT``,
by default Return, which climbs to ``RTL_RETURN_ALT`` (30 m) and flies a straight line home:
through the canopy of an estate, measured on PX4 SITL. Later, with no heartbeat from the app
for ``COM_DL_LOSS_T``, the data-link-loss action ``NAV_DLL_ACT`` fires too.

:func:`assess` reads these as PX4 reports them and says which settings would leave the vehicle
flying on near obstacles. The executor refuses to arm on any of those unless the operator
passed ``--allow-unsafe-failsafe``; every value is logged either way.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

FAILSAFE_PARAMS: tuple[str, ...] = (
    "COM_OF_LOSS_T",
    "COM_OBL_RC_ACT",
    "NAV_RCL_ACT",
    "NAV_DLL_ACT",
    "COM_RC_IN_MODE",
    "GF_ACTION",
    "GF_PREDICT",
    "COM_LOW_BAT_ACT",
)
"""The parameters read at PREFLIGHT."""

RECOMMENDED_PX4_PARAMS: dict[str, float] = {
    "COM_OBL_RC_ACT": 5,  # offboard loss: Hold, where the last setpoint brought the vehicle
    "COM_OF_LOSS_T": 1.0,  # PX4's default: the last setpoint is flown for 1 s at most
    "NAV_DLL_ACT": 3,  # no heartbeat from the app for COM_DL_LOSS_T: land where it holds
    "NAV_RCL_ACT": 1,  # RC loss (and the offboard-loss fall-through without RC): Hold
    "GF_ACTION": 2,  # geofence breach: Hold (PX4's default)
}
"""The PX4 parameters ``coaa-fly`` is flown with (``sitl/`` applies them to PX4 SITL, ``--sim``
to the mock). No action in it flies anywhere: Hold, then Land when the app stays silent."""

# COM_OBL_RC_ACT values
_OBL_NAMES = {
    0: "Position mode",
    1: "Altitude mode",
    2: "Stabilized",
    3: "Return",
    4: "Land",
    5: "Hold",
    6: "Terminate",
    7: "Disarm",
}
_OBL_NEEDS_PILOT = {0, 1, 2}
_OBL_FLIES_ON = {3}
# NAV_RCL_ACT / NAV_DLL_ACT values
_NAV_NAMES = {0: "Disabled", 1: "Hold", 2: "Return", 3: "Land", 5: "Terminate", 6: "Disarm"}
_NAV_FLIES_ON = {2}
# GF_ACTION values
_GF_NAMES = {0: "None", 1: "Warning", 2: "Hold", 3: "Return", 4: "Terminate", 5: "Land"}
# COM_RC_IN_MODE values under which PX4 takes no RC stick input at all
_RC_NONE = {1, 4}

MAX_OFFBOARD_LOSS_S = 3.0
"""Longest ``COM_OF_LOSS_T`` accepted: PX4 flies the last setpoint that long [s]."""


@dataclass(frozen=True)
class FailsafeAssessment:
    """What PX4 would do if the app stopped commanding, from its parameters.

    Parameters
    ----------
    values
        Every parameter of :data:`FAILSAFE_PARAMS` as read (None when it could not be read).
    problems
        Settings that would leave the vehicle flying on near obstacles, each naming the
        parameter, its value and what to set instead.
    notes
        Settings worth knowing that are not refused (unread parameters, a pilot needed).
    """

    values: dict[str, float | None]
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def event_fields(self) -> dict[str, object]:
        """For the flight log."""
        return {
            "values": {
                k: (None if v is None else (int(v) if float(v).is_integer() else v))
                for k, v in self.values.items()
            },
            "problems": self.problems,
            "notes": self.notes,
        }


def _name(table: Mapping[int, str], value: float) -> str:
    return table.get(int(value), f"value {value:g}")


def _fix(name: str) -> str:
    value = RECOMMENDED_PX4_PARAMS[name]
    return f"set {name} {value:g} (`param set {name} {value:g}`)"


def assess(values: Mapping[str, float | None]) -> FailsafeAssessment:
    """Judge PX4's failsafe parameters (see the module docstring).

    Parameters
    ----------
    values
        Parameter values by name; a missing or None entry was not readable.
    """
    got = {name: values.get(name) for name in FAILSAFE_PARAMS}
    problems: list[str] = []
    notes: list[str] = []
    for name, value in got.items():
        if value is None or not math.isfinite(value):
            notes.append(f"{name} could not be read")

    loss_s = got["COM_OF_LOSS_T"]
    if loss_s is not None and math.isfinite(loss_s) and loss_s > MAX_OFFBOARD_LOSS_S:
        problems.append(
            f"COM_OF_LOSS_T = {loss_s:g} s: PX4 would fly the last setpoint for that long "
            f"after the app stops (at most {MAX_OFFBOARD_LOSS_S:g} s accepted); "
            + _fix("COM_OF_LOSS_T")
        )

    obl = got["COM_OBL_RC_ACT"]
    rcl = got["NAV_RCL_ACT"]
    rc_mode = got["COM_RC_IN_MODE"]
    if obl is not None:
        if int(obl) in _OBL_FLIES_ON:
            problems.append(
                f"COM_OBL_RC_ACT = {int(obl)} ({_name(_OBL_NAMES, obl)}): on offboard loss PX4 "
                "would climb to RTL_RETURN_ALT and fly straight home; " + _fix("COM_OBL_RC_ACT")
            )
        elif int(obl) in _OBL_NEEDS_PILOT:
            no_rc = rc_mode is not None and int(rc_mode) in _RC_NONE
            fall = "" if rcl is None else f" ({_name(_NAV_NAMES, rcl)})"
            if rcl is not None and int(rcl) in _NAV_FLIES_ON:
                problems.append(
                    f"COM_OBL_RC_ACT = {int(obl)} ({_name(_OBL_NAMES, obl)}) needs a pilot on "
                    f"the sticks; without one PX4 falls through to NAV_RCL_ACT = {int(rcl)}"
                    f"{fall}, which climbs and flies straight home; " + _fix("COM_OBL_RC_ACT")
                )
            elif no_rc:
                notes.append(
                    f"COM_OBL_RC_ACT = {int(obl)} ({_name(_OBL_NAMES, obl)}) with "
                    f"COM_RC_IN_MODE = {int(rc_mode or 0)} (no RC): PX4 falls through to "
                    f"NAV_RCL_ACT{fall}"
                )
            else:
                notes.append(
                    f"COM_OBL_RC_ACT = {int(obl)} ({_name(_OBL_NAMES, obl)}): a pilot must be "
                    "ready on the sticks"
                )

    dll = got["NAV_DLL_ACT"]
    if dll is not None and int(dll) in _NAV_FLIES_ON:
        problems.append(
            f"NAV_DLL_ACT = {int(dll)} ({_name(_NAV_NAMES, dll)}): when the app's heartbeat "
            "stops PX4 would climb and fly straight home; " + _fix("NAV_DLL_ACT")
        )

    gf = got["GF_ACTION"]
    if gf is not None and int(gf) == 3:
        notes.append(
            "GF_ACTION = 3 (Return): a geofence breach would climb and fly straight home; "
            + _fix("GF_ACTION")
        )
    if gf is not None and int(gf) == 5:
        notes.append(
            "GF_ACTION = 5 (Land): PX4 holds 5 s, then lands where the breach left the vehicle, "
            "outside the fence (measured on PX4 SITL: 3.9 m outside); Hold (2) keeps it there "
            "in the air"
        )
    low = got["COM_LOW_BAT_ACT"]
    if low is not None and math.isfinite(low) and int(low) == 3:
        notes.append(
            "COM_LOW_BAT_ACT = 3 (Return at the critical level): PX4 would climb to "
            "RTL_RETURN_ALT and fly straight home (PX4 SITL's own startup sets it; measured: "
            "a 14.4 m climb); 2 (Land) lands where the vehicle is"
        )
    predict = got["GF_PREDICT"]
    if predict is not None and math.isfinite(predict) and int(predict) == 1:
        notes.append(
            "GF_PREDICT = 1: PX4 flags a breach where its braking would end outside (measured "
            "on PX4 SITL: 12.6 m before the edge) and its Hold then flies to the edge and 0.7 m "
            "past it; 0 checks the position itself"
        )
    return FailsafeAssessment(got, problems, notes)
