"""The mock's periodic messages and PX4's message-interval protocol.

The stream table (``STREAM_IDS``: name -> MAVLink id) and ``Stream`` schedule entries the
core sends from, and GET/SET_MESSAGE_INTERVAL answered as PX4 SITL answered them
(tests/data/px4_traces/gcs_protocol.jsonl): MESSAGE_INTERVAL -1 for a message that is not
streamed (disabled, unknown, or not a stream at all: MISSION_CURRENT); SET_MESSAGE_INTERVAL
-1 stops a stream, 0 restores its default, and fails for HEARTBEAT, a message the mock does
not stream, or a non-zero param3 / param4 / param7 (PX4 supports none of them).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink
from pymavlink.dialects.v20 import development as mavlink_dev

RESULT_ACCEPTED, RESULT_FAILED = 0, 4

STREAM_IDS: dict[str, int] = {
    "HEARTBEAT": mavlink.MAVLINK_MSG_ID_HEARTBEAT,
    "SYS_STATUS": mavlink.MAVLINK_MSG_ID_SYS_STATUS,
    "EXTENDED_SYS_STATE": mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    "GLOBAL_POSITION_INT": mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "LOCAL_POSITION_NED": mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "ATTITUDE": mavlink.MAVLINK_MSG_ID_ATTITUDE,
    "ATTITUDE_QUATERNION": mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    "POSITION_TARGET_LOCAL_NED": mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    "GPS_RAW_INT": mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
    "BATTERY_STATUS": mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,
    "HOME_POSITION": mavlink.MAVLINK_MSG_ID_HOME_POSITION,
    "PING": mavlink.MAVLINK_MSG_ID_PING,
    "VFR_HUD": mavlink.MAVLINK_MSG_ID_VFR_HUD,
    "MISSION_CURRENT": mavlink.MAVLINK_MSG_ID_MISSION_CURRENT,
    "CURRENT_MODE": mavlink_dev.MAVLINK_MSG_ID_CURRENT_MODE,
}
STREAM_NAMES = {v: k for k, v in STREAM_IDS.items()}
# PX4 sends MISSION_CURRENT from its mission manager, not as a stream: GET_MESSAGE_INTERVAL
# answers -1, SET_MESSAGE_INTERVAL fails, REQUEST_MESSAGE is denied (as for CURRENT_MODE).
NOT_PX4_STREAMS = frozenset({"MISSION_CURRENT"})
NOT_REQUESTABLE = frozenset({"MISSION_CURRENT", "CURRENT_MODE"})


@dataclass
class Stream:
    """One periodic message's schedule."""

    interval_s: float  # 0: disabled
    next_s: float


def message_interval(streams: Mapping[str, Stream], msg_id: int) -> Any:
    """MESSAGE_INTERVAL as PX4 answers GET_MESSAGE_INTERVAL: the stream's interval [us],
    -1 for a message that is not streamed."""
    name = STREAM_NAMES.get(msg_id)
    interval_us = -1
    if name is not None and name not in NOT_PX4_STREAMS:
        interval_s = streams[name].interval_s
        interval_us = round(interval_s * 1e6) if interval_s > 0.0 else -1
    return mavlink.MAVLink_message_interval_message(msg_id & 0xFFFF, interval_us)


def set_interval(
    streams: Mapping[str, Stream],
    default_rates_hz: Mapping[str, float],
    p: list[float],
    now_s: float,
) -> int:
    """SET_MESSAGE_INTERVAL's MAV_RESULT; on success the stream restarts at ``now_s``."""
    name = STREAM_NAMES.get(int(p[0] + 0.5)) if math.isfinite(p[0]) else None
    if name is None or name == "HEARTBEAT" or name in NOT_PX4_STREAMS:
        return RESULT_FAILED
    if any(math.isfinite(v) and int(v + 0.5) != 0 for v in (p[2], p[3], p[6])):
        return RESULT_FAILED
    stream = streams[name]
    interval_us = p[1] if math.isfinite(p[1]) else 0.0
    if interval_us < -1e-5:
        stream.interval_s = 0.0
    elif interval_us > 1e-5:
        stream.interval_s = interval_us * 1e-6
    else:
        rate = default_rates_hz[name]
        stream.interval_s = 1.0 / rate if rate > 0 else 0.0
    stream.next_s = now_s
    return RESULT_ACCEPTED
