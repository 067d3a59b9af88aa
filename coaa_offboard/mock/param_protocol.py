"""PX4's parameter protocol on the mock's table: PARAM_VALUE, PARAM_ERROR, ``_HASH_CHECK``.

As recorded from PX4 SITL (tests/data/px4_traces/gcs_protocol.jsonl):

- PARAM_REQUEST_READ of an unknown name or index, and PARAM_SET of an unknown name, get
  PARAM_ERROR ``MAV_PARAM_ERROR_DOES_NOT_EXIST`` (1) at once, instead of silence.
- PARAM_SET with a type other than INT32 (6) or REAL32 (9) gets TYPE_UNSUPPORTED (6); with
  the other of the two types than the parameter's, TYPE_MISMATCH (7); the value is not
  changed. A valid PARAM_SET is answered on its link, then announced on every link (so the
  setter sees PARAM_VALUE twice, as from PX4).
- PARAM_REQUEST_READ of ``_HASH_CHECK`` gets a PARAM_VALUE of type UINT32 (5), index 65535 (-1),
  whose value carries a CRC-32 of every name and value; PARAM_SET of it gets READ_ONLY.

PX4 fills PARAM_ERROR's unused field with whatever was on its stack (the index when the
name identifies the parameter, the name when the index does); the mock sends -1 and an
empty name there, as the message's definition asks.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from coaa_offboard.mock.params import PARAM_TYPE_INT32, PARAM_TYPE_REAL32, ParamTable, decode_value

HASH_PARAM = "_HASH_CHECK"
PARAM_TYPE_UINT32 = 5
# MAV_PARAM_ERROR
ERROR_DOES_NOT_EXIST, ERROR_READ_ONLY = 1, 5
ERROR_TYPE_UNSUPPORTED, ERROR_TYPE_MISMATCH = 6, 7

Send = Callable[[Any, int | None], None]


def param_value(params: ParamTable, name: str) -> Any:
    """PARAM_VALUE for one parameter (integers bytewise, as PX4)."""
    return mavlink.MAVLink_param_value_message(
        name.encode("ascii"),
        params.wire_value(name),
        params.param_type(name),
        len(params),
        params.index(name),
    )


def hash_value(params: ParamTable) -> Any:
    """PARAM_VALUE ``_HASH_CHECK``: a CRC-32 of every name and wire value, as a UINT32."""
    crc = 0
    for name in params:
        crc = zlib.crc32(name.encode("ascii") + struct.pack("<f", params.wire_value(name)), crc)
    wire = struct.unpack("<f", struct.pack("<I", crc))[0]
    return mavlink.MAVLink_param_value_message(
        HASH_PARAM.encode("ascii"), wire, PARAM_TYPE_UINT32, len(params), 0xFFFF
    )


def _error(msg: Any, code: int, name: str = "", index: int = -1) -> Any:
    return mavlink.MAVLink_param_error_message(
        msg.get_srcSystem(), msg.get_srcComponent(), name.encode("ascii"), index, code
    )


def handle_param_message(msg: Any, params: ParamTable, send: Send, link: int | None) -> bool:
    """Answer a PARAM_REQUEST_READ / PARAM_REQUEST_LIST / PARAM_SET already addressed to
    this autopilot; False for any other message. Returns True when the table changed."""
    kind = msg.get_type()
    if kind == "PARAM_REQUEST_READ":
        if msg.param_index >= 0:
            name = params.name_at(msg.param_index)
            if name is None:
                send(_error(msg, ERROR_DOES_NOT_EXIST, index=msg.param_index), link)
                return False
        else:
            name = msg.param_id
            if name == HASH_PARAM:
                send(hash_value(params), link)
                return False
            if name not in params:
                send(_error(msg, ERROR_DOES_NOT_EXIST, name=name), link)
                return False
        send(param_value(params, name), link)
    elif kind == "PARAM_REQUEST_LIST":
        for name in params:
            send(param_value(params, name), link)
    elif kind == "PARAM_SET":
        return _set(msg, params, send, link)
    return False


def _set(msg: Any, params: ParamTable, send: Send, link: int | None) -> bool:
    name = msg.param_id
    if name == HASH_PARAM:
        send(_error(msg, ERROR_READ_ONLY, name=name), link)
        return False
    if name not in params:
        send(_error(msg, ERROR_DOES_NOT_EXIST, name=name), link)
        return False
    if msg.param_type not in (PARAM_TYPE_INT32, PARAM_TYPE_REAL32):
        send(_error(msg, ERROR_TYPE_UNSUPPORTED, name=name), link)
        return False
    if msg.param_type != params.param_type(name):
        send(_error(msg, ERROR_TYPE_MISMATCH, name=name), link)
        return False
    value = decode_value(msg.param_value, msg.param_type)
    changed = False
    if value == value:  # not NaN
        params.set(name, value)
        changed = True
    send(param_value(params, name), link)  # the answer on the setter's link
    send(param_value(params, name), None)  # the change, announced on every link
    return changed
