"""PX4's mission protocol for missions, geofence and rally points, with a small dataman.

:class:`MissionManager` answers a ground station's MISSION_* messages as PX4's MAVLink
mission manager does (recorded from PX4 SITL in tests/data/px4_traces/gcs_protocol.jsonl):

- Upload: MISSION_COUNT -> MISSION_REQUEST_INT for each item (MISSION_REQUEST after a
  legacy MISSION_ITEM or MISSION_REQUEST switched PX4 to float mode: the mode sticks), then
  MISSION_ACK with the CRC-32 of the items as ``opaque_id``. Requests are repeated every
  250 ms while an item is missing; 5 s without a message ends the transfer with
  "Operation timeout". An item PX4 did not ask for is ignored.
- Download: MISSION_REQUEST_LIST -> MISSION_COUNT (with ``opaque_id``), MISSION_ITEM_INT for
  each request, the GCS's MISSION_ACK ends it. PX4 stays in the download until that ACK (an
  empty list included), so an upload in between is refused as busy.
- Items come back as PX4 stores them, not as they were sent: yaw in [0, 360), parameters
  PX4 does not keep are 0, fence items lose their relative-altitude frame and autocontinue,
  ``current`` marks the mission's current item in every list.
- MISSION_CLEAR_ALL, MISSION_COUNT 0, MISSION_SET_CURRENT; errors as PX4 answers them
  (result codes and STATUSTEXTs in ``_Texts``).

Nothing here changes what the vehicle flies: the mock flies offboard and its modes only.
``mission_current()`` builds the MISSION_CURRENT message the core streams.
"""

from __future__ import annotations

import enum
import math
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from coaa_offboard.mock.modes import Px4Mode

# MAV_MISSION_TYPE
MISSION, FENCE, RALLY, ALL = 0, 1, 2, 255
# MAV_MISSION_RESULT
ACCEPTED, ERROR, UNSUPPORTED_FRAME, UNSUPPORTED, NO_SPACE, INVALID = 0, 1, 2, 3, 4, 5
INVALID_PARAM1, OPERATION_CANCELLED = 6, 15
# Capacity per type (PX4 SITL: CONFIG_NUM_MISSION_ITMES_SUPPORTED, dataman's fence and
# safe-point sizes).
MAX_COUNT = {MISSION: 10000, FENCE: 64, RALLY: 32}
RETRY_S = 0.25  # MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT
TIMEOUT_S = 5.0  # MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT
# PX4 SITL said "Operation timeout" 5.04-5.07 s after the last message that counts (its
# mission manager runs from the MAVLink main loop): the mock waits the same.
TIMEOUT_DETECT_S = 0.05
# After an upload PX4's navigator reports the new current item (0) this much later, and the
# mission manager then sends MISSION_CURRENT at once (recorded: 0.13 and 0.20 s).
NAVIGATOR_LATENCY_S = 0.15
SEVERITY_CRITICAL, SEVERITY_INFO = 2, 6

FRAME_GLOBAL, FRAME_MISSION, FRAME_GLOBAL_RELATIVE_ALT = 0, 2, 3
FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT = 5, 6

_C = mavlink
_FENCE_VERTEX = (
    _C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
    _C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
)
_FENCE_CIRCLE = (_C.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, _C.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION)
_NOT_IN_MISSION = (*_FENCE_VERTEX, *_FENCE_CIRCLE, _C.MAV_CMD_NAV_RALLY_POINT)
# Commands without coordinates (MAV_FRAME_MISSION) PX4 accepts; their parameters are kept.
_MISSION_FRAME_COMMANDS = frozenset(
    (
        _C.MAV_CMD_DO_JUMP,
        _C.MAV_CMD_NAV_ROI,
        _C.MAV_CMD_DO_SET_ROI,
        _C.MAV_CMD_DO_WINCH,
        _C.MAV_CMD_DO_GRIPPER,
        _C.MAV_CMD_DO_CHANGE_SPEED,
        _C.MAV_CMD_DO_SET_HOME,
        _C.MAV_CMD_DO_LAND_START,
        _C.MAV_CMD_DO_TRIGGER_CONTROL,
        _C.MAV_CMD_DO_DIGICAM_CONTROL,
        _C.MAV_CMD_DO_MOUNT_CONFIGURE,
        _C.MAV_CMD_DO_MOUNT_CONTROL,
        _C.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
        _C.MAV_CMD_SET_CAMERA_FOCUS,
        _C.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
        _C.MAV_CMD_IMAGE_START_CAPTURE,
        _C.MAV_CMD_IMAGE_STOP_CAPTURE,
        _C.MAV_CMD_VIDEO_START_CAPTURE,
        _C.MAV_CMD_VIDEO_STOP_CAPTURE,
        _C.MAV_CMD_DO_CONTROL_VIDEO,
        _C.MAV_CMD_DO_SET_CAM_TRIGG_DIST,
        _C.MAV_CMD_OBLIQUE_SURVEY,
        _C.MAV_CMD_DO_SET_CAM_TRIGG_INTERVAL,
        _C.MAV_CMD_SET_CAMERA_MODE,
        _C.MAV_CMD_SET_CAMERA_SOURCE,
        _C.MAV_CMD_DO_VTOL_TRANSITION,
        _C.MAV_CMD_NAV_DELAY,
        _C.MAV_CMD_NAV_RETURN_TO_LAUNCH,
        _C.MAV_CMD_DO_SET_ROI_WPNEXT_OFFSET,
        _C.MAV_CMD_DO_SET_ROI_NONE,
        _C.MAV_CMD_CONDITION_DELAY,
        _C.MAV_CMD_CONDITION_DISTANCE,
        _C.MAV_CMD_DO_SET_ACTUATOR,
        _C.MAV_CMD_DO_AUTOTUNE_ENABLE,
        _C.MAV_CMD_COMPONENT_ARM_DISARM,
    )
)
# Modes in which PX4's MISSION_CURRENT says mission_mode 1 (the navigator's auto modes).
_MISSION_MODE_ACTIVE = (Px4Mode.MISSION, Px4Mode.TAKEOFF, Px4Mode.LAND)


class _Texts:
    BUSY_COUNT = "WPM: IGN MISSION_COUNT: Busy"
    BUSY_GETLIST = "WPM: REJ. CMD: Busy"
    UNEXPECTED = "WPM: REJ. CMD: Req. WP was unexpected"
    INVALID_ITEM = "IGN MISSION_ITEM: Invalid item"
    NO_TRANSFER = "IGN MISSION_ITEM: No transfer"
    ITEM_BUSY = "IGN MISSION_ITEM: Busy"
    CLEAR_BUSY = "WPM: IGN CLEAR CMD: Busy"
    DOWNLOAD_BUSY = "Mission download request ignored, already active"
    NOT_IN_LIST = "WPM: WP CURR CMD: Not in list"
    SET_CURRENT_BUSY = "WPM: IGN WP CURR CMD: Busy"
    TIMEOUT = "Operation timeout"
    PARTNER_MISMATCH = "WPM: REJ. CMD: partner id mismatch"
    ITEM_PARTNER_MISMATCH = "REJ. MIS ITEM: partner id mismatch"
    ACK_PARTNER_MISMATCH = "REJ. WP CMD: partner id mismatch"


class _State(enum.Enum):
    IDLE = 0
    SENDLIST = 1  # a ground station downloads
    GETLIST = 2  # a ground station uploads


@dataclass(frozen=True)
class StoredItem:
    """One item as PX4 keeps it, in the form a download returns.

    ``x``/``y`` are latitude/longitude [deg] for items with coordinates, or PX4's
    ``params[4]``/``params[5]`` for MAV_FRAME_MISSION items.
    """

    command: int
    global_frame: bool
    relative_alt: bool
    params: tuple[float, float, float, float]
    x: float
    y: float
    z: float
    autocontinue: int


def _yaw_deg(value: float) -> float:
    """PX4 stores yaw as wrap_2pi(radians(p4)) and returns it in degrees."""
    if not math.isfinite(value):
        return value
    return math.degrees(math.radians(value) % (2.0 * math.pi))


def _flag(value: float) -> float:
    return 1.0 if value > 0 else 0.0


def _u16(value: float) -> float:
    return float(int(value) & 0xFFFF) if math.isfinite(value) else 0.0


def parse_item(msg: Any, int_mode: bool, mission_type: int) -> StoredItem | int:
    """The item PX4 would store for a MISSION_ITEM(_INT), or the MAV_MISSION_RESULT that
    refuses it."""
    frame, cmd = msg.frame, msg.command
    p = (float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4))
    global_frames = (FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT) + (
        (FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT) if int_mode else ()
    )
    if frame in global_frames:
        lat = msg.x * 1e-7 if int_mode else float(msg.x)
        lon = msg.y * 1e-7 if int_mode else float(msg.y)
        relative = frame in (FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT)
        kept = _global_params(cmd, p)
        if isinstance(kept, int):
            return kept
        if cmd in (_C.MAV_CMD_NAV_ROI, _C.MAV_CMD_DO_SET_ROI):
            cmd = _C.MAV_CMD_DO_SET_ROI
        autocontinue = msg.autocontinue
        if mission_type == FENCE:
            # PX4's fence storage keeps no frame flag nor autocontinue.
            relative, autocontinue = False, 0
        return StoredItem(cmd, True, relative, kept, lat, lon, float(msg.z), autocontinue)
    if frame == FRAME_MISSION:
        if cmd not in _MISSION_FRAME_COMMANDS:
            return UNSUPPORTED
        if cmd in (_C.MAV_CMD_NAV_ROI, _C.MAV_CMD_DO_SET_ROI):
            if int(p[0]) not in (0, 1, 2):  # ROI_NONE, WPNEXT, WPINDEX
                return INVALID_PARAM1
            cmd = _C.MAV_CMD_DO_SET_ROI
        if cmd == _C.MAV_CMD_DO_JUMP:
            p = (_u16(p[0]), _u16(p[1]), p[2], p[3])
        return StoredItem(
            cmd, False, False, p, float(msg.x), float(msg.y), float(msg.z), msg.autocontinue
        )
    return UNSUPPORTED_FRAME


def _global_params(cmd: int, p: tuple[float, float, float, float]) -> Any:
    """The parameters a download returns for a command with coordinates, or a refusal."""
    zero = (0.0, 0.0, 0.0, 0.0)
    if cmd == _C.MAV_CMD_NAV_WAYPOINT:
        return (p[0], p[1], 0.0, _yaw_deg(p[3]))
    if cmd == _C.MAV_CMD_NAV_LOITER_UNLIM:
        return (0.0, 0.0, p[2], _yaw_deg(p[3]))
    if cmd == _C.MAV_CMD_NAV_LOITER_TIME:
        return (p[0], _flag(p[1]), p[2], _flag(p[3]))
    if cmd == _C.MAV_CMD_NAV_LAND:
        return (0.0, float(int(p[1]) & 0xFF) if math.isfinite(p[1]) else 0.0, 0.0, _yaw_deg(p[3]))
    if cmd in (_C.MAV_CMD_NAV_TAKEOFF, _C.MAV_CMD_NAV_VTOL_TAKEOFF, _C.MAV_CMD_NAV_VTOL_LAND):
        return (0.0, 0.0, 0.0, _yaw_deg(p[3]))
    if cmd == _C.MAV_CMD_NAV_LOITER_TO_ALT:
        return (_flag(p[0]), p[1], 0.0, _flag(p[3]))
    if cmd in (_C.MAV_CMD_NAV_ROI, _C.MAV_CMD_DO_SET_ROI):
        return zero if int(p[0]) in (0, 3) else INVALID_PARAM1  # ROI_NONE, ROI_LOCATION
    if cmd in _FENCE_VERTEX:
        return (float(int(p[0] + 0.5) & 0xFFFF) if math.isfinite(p[0]) else 0.0, 0.0, 0.0, 0.0)
    if cmd in _FENCE_CIRCLE:
        return (p[0], 0.0, 0.0, 0.0)
    if cmd in (
        _C.MAV_CMD_DO_SET_ROI_LOCATION,
        _C.MAV_CMD_CONDITION_GATE,
        _C.MAV_CMD_NAV_FENCE_RETURN_POINT,
        _C.MAV_CMD_NAV_RALLY_POINT,
        _C.MAV_CMD_COMPONENT_ARM_DISARM,
        _C.MAV_CMD_DO_AUTOTUNE_ENABLE,
    ):
        return zero
    return UNSUPPORTED


def item_crc32(msg: Any, int_mode: bool, previous: int) -> int:
    """PX4's running CRC-32 of uploaded items (``opaque_id``): frame, command, autocontinue
    and the seven parameters as they arrived (x/y as the int32 bits in int mode); the
    table-driven update without PX4's (absent) initial and final inversion."""
    p = (msg.param1, msg.param2, msg.param3, msg.param4)
    head = struct.pack("<BHB4f", msg.frame, msg.command, msg.autocontinue, *p)
    tail = struct.pack("<iif" if int_mode else "<fff", msg.x, msg.y, msg.z)
    return zlib.crc32(head + tail, previous ^ 0xFFFFFFFF) ^ 0xFFFFFFFF


def with_extension(msg: Any, fmt: str, *values: Any) -> Any:
    """``msg`` packed with MAVLink 2 extension fields that pymavlink's definitions lack
    (MISSION_ACK/MISSION_COUNT ``opaque_id``, MISSION_CURRENT's ids); a receiver with the
    older definitions ignores them."""
    extra = struct.pack(fmt, *values)
    base = msg.unpacker.pack(*(getattr(msg, name) for name in msg.ordered_fieldnames))

    def pack(mav: Any, force_mavlink1: bool = False) -> bytes:
        data: bytes = msg._pack(mav, msg.crc_extra, base + extra, force_mavlink1=force_mavlink1)
        return data

    msg.pack = pack
    return msg


class MissionManager:
    """Missions, fence and rally points as a ground station sees them on PX4.

    Parameters
    ----------
    send
        ``send(msg, link)``: queue a message for one link.
    statustext
        ``statustext(severity, text)``: a STATUSTEXT on every link.
    sysid, compid
        The autopilot's ids (requests for other targets are ignored).
    """

    def __init__(
        self,
        send: Callable[[Any, int | None], None],
        statustext: Callable[[int, str], None],
        sysid: int,
        compid: int,
    ) -> None:
        self._send_raw = send
        self._statustext = statustext
        self.sysid, self.compid = sysid, compid
        self.items: dict[int, list[StoredItem]] = {MISSION: [], FENCE: [], RALLY: []}
        self.crc: dict[int, int] = {MISSION: 0, FENCE: 0, RALLY: 0}
        self.current_seq = 0
        self._state = _State.IDLE
        self._int_mode = True
        self._type = MISSION
        self._partner: tuple[int, int] = (0, 0)
        self._link: int | None = None
        self._transfer_seq = 0
        self._transfer_count = 0
        self._transfer_items: list[StoredItem] = []
        self._transfer_crc = 0
        self._transfer_current = -1
        self._last_sent_s = 0.0
        self._last_recv_s = 0.0
        self._announce_at_s: float | None = None

    # -- outputs ---------------------------------------------------------------------

    def _send(self, msg: Any) -> None:
        self._send_raw(msg, self._link)

    def _ack(
        self,
        result: int,
        opaque_id: int = 0,
        to: tuple[int, int] | None = None,
        link: int | None = None,
    ) -> None:
        """MISSION_ACK to the transfer's partner (or ``to``, on ``link``); its
        mission_type is the transfer's, as PX4 sends it even when refusing another."""
        sysid, compid = to or self._partner
        msg = mavlink.MAVLink_mission_ack_message(sysid, compid, result, self._type)
        out = with_extension(msg, "<I", opaque_id)
        self._send_raw(out, self._link if to is None else link)

    def mission_current(self, mode: Px4Mode) -> Any:
        """MISSION_CURRENT as PX4 sends it (1 Hz and when the current item changes)."""
        count = len(self.items[MISSION])
        msg = mavlink.MAVLink_mission_current_message(
            self.current_seq & 0xFFFF,
            count if count > 0 else 0xFFFF,
            2 if count > 0 else 1,  # MISSION_STATE_NOT_STARTED / NO_MISSION
            1 if mode in _MISSION_MODE_ACTIVE else 2,  # MISSION_MODE_ACTIVE / SUSPENDED
        )
        return with_extension(msg, "<III", self.crc[MISSION], self.crc[FENCE], self.crc[RALLY])

    def pop_current_changed(self, now_s: float) -> bool:
        """True once when the navigator has reported a new mission's current item (PX4's
        mission manager then sends MISSION_CURRENT at once, besides its 1 Hz)."""
        if self._announce_at_s is None or now_s < self._announce_at_s:
            return False
        self._announce_at_s = None
        self.current_seq = 0
        return True

    # -- time ------------------------------------------------------------------------

    def step(self, now_s: float) -> None:
        """Re-request a missing item every ``RETRY_S``; end a transfer after ``TIMEOUT_S``
        without a message from the ground station."""
        if self._state is _State.GETLIST and now_s - self._last_sent_s > RETRY_S:
            self._request(self._transfer_seq, now_s)
        elif (
            self._state is not _State.IDLE
            and now_s - self._last_recv_s > TIMEOUT_S + TIMEOUT_DETECT_S
        ):
            self._statustext(SEVERITY_CRITICAL, _Texts.TIMEOUT)
            self._state = _State.IDLE

    # -- receiving -------------------------------------------------------------------

    def handle(self, msg: Any, now_s: float, link: int | None) -> bool:
        """Handle a MISSION_* message; False if it is not one of the protocol's."""
        handler = _HANDLERS.get(msg.get_type())
        if handler is None:
            return False
        # PX4: this system exactly; this component, MAV_COMP_ID_MISSIONPLANNER (190) or all.
        if msg.target_system == self.sysid and msg.target_component in (0, 190, self.compid):
            handler(self, msg, now_s, link)
        return True

    def _is_partner(self, msg: Any) -> bool:
        return (msg.get_srcSystem(), msg.get_srcComponent()) == self._partner

    def _request(self, seq: int, now_s: float) -> None:
        self._last_sent_s = now_s
        sysid, compid = self._partner
        if self._int_mode:
            out = mavlink.MAVLink_mission_request_int_message(sysid, compid, seq, self._type)
        else:
            out = mavlink.MAVLink_mission_request_message(sysid, compid, seq, self._type)
        self._send(out)

    def _on_request_list(self, msg: Any, now_s: float, link: int | None) -> None:
        if self._transfer_seq == len(self.items.get(self._type, [])):
            self._state = _State.IDLE  # everything was sent: a new download may start
        same = self._is_partner(msg) and msg.mission_type == self._type
        if self._state is _State.IDLE or (self._state is _State.SENDLIST and same):
            self._last_recv_s = now_s
            self._state = _State.SENDLIST
            self._type = msg.mission_type
            self._link = link
            self._partner = (msg.get_srcSystem(), msg.get_srcComponent())
            self._transfer_seq = 0
            self._transfer_count = len(self.items.get(self._type, []))
            self._last_sent_s = now_s
            out = mavlink.MAVLink_mission_count_message(
                *self._partner, self._transfer_count, self._type
            )
            self._send(with_extension(out, "<I", self.crc.get(self._type, 0)))
        else:
            self._statustext(SEVERITY_INFO, _Texts.DOWNLOAD_BUSY)

    def _on_request(self, msg: Any, now_s: float, link: int | None) -> None:
        self._int_mode = msg.get_type() == "MISSION_REQUEST_INT"
        if not self._is_partner(msg):
            self._statustext(SEVERITY_CRITICAL, _Texts.PARTNER_MISMATCH)
            return
        if self._state is _State.IDLE:
            return  # PX4 ignores requests outside a transfer (buggy OSDs)
        if self._state is _State.GETLIST:
            self._statustext(SEVERITY_CRITICAL, _Texts.BUSY_GETLIST)
            return
        if msg.mission_type != self._type:
            return
        self._last_recv_s = now_s
        seq = msg.seq
        if seq == self._transfer_seq and seq < self._transfer_count:
            self._transfer_seq += 1
        elif seq != self._transfer_seq - 1 or seq >= len(self.items[self._type]):
            self._state = _State.IDLE
            self._ack(ERROR)
            self._statustext(SEVERITY_CRITICAL, _Texts.UNEXPECTED)
            return
        self._send_item(seq)

    def _send_item(self, seq: int) -> None:
        it = self.items[self._type][seq]
        if it.global_frame:
            frame = (
                (FRAME_GLOBAL_RELATIVE_ALT_INT if self._int_mode else FRAME_GLOBAL_RELATIVE_ALT)
                if it.relative_alt
                else (FRAME_GLOBAL_INT if self._int_mode else FRAME_GLOBAL)
            )
        else:
            frame = FRAME_MISSION
        current = 1 if seq == self.current_seq else 0
        if self._int_mode:
            scale = 1e7 if it.global_frame else 1.0
            x: float = round(it.x * scale)
            y: float = round(it.y * scale)
            cls = mavlink.MAVLink_mission_item_int_message
        else:
            x, y = it.x, it.y
            cls = mavlink.MAVLink_mission_item_message
        self._send(
            cls(
                *self._partner,
                seq,
                frame,
                it.command,
                current,
                it.autocontinue,
                *it.params,
                x,
                y,
                it.z,
                self._type,
            )
        )

    def _on_count(self, msg: Any, now_s: float, link: int | None) -> None:
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        if self._state is _State.GETLIST:
            self._last_recv_s = now_s
            if sender != self._partner:
                self._ack(ERROR, to=sender, link=link)
            elif self._transfer_seq == 0:
                self._request(0, now_s)  # our first request was lost: ask again
            else:
                self._statustext(SEVERITY_CRITICAL, _Texts.BUSY_GETLIST)
                self._ack(ERROR)
            return
        if self._state is not _State.IDLE:
            self._statustext(SEVERITY_CRITICAL, _Texts.BUSY_COUNT)
            self._ack(ERROR, to=sender, link=link)
            return
        self._last_recv_s = now_s
        self._partner, self._link, self._type = sender, link, msg.mission_type
        if msg.count > MAX_COUNT.get(self._type, 0):
            self._ack(NO_SPACE)
            return
        if msg.count == 0:
            if self._type in self.items:
                self._store([], 0, 0, now_s)
            self._ack(ACCEPTED)
            return
        self._state = _State.GETLIST
        self._transfer_seq = 0
        self._transfer_count = msg.count
        self._transfer_items = []
        self._transfer_crc = 0
        self._transfer_current = -1
        self._request(0, now_s)

    def _on_item(self, msg: Any, now_s: float, link: int | None) -> None:
        self._int_mode = msg.get_type() == "MISSION_ITEM_INT"
        if not self._is_partner(msg):
            self._statustext(SEVERITY_CRITICAL, _Texts.ITEM_PARTNER_MISMATCH)
            return
        if msg.mission_type != self._type:
            self._ack(ERROR)
            return
        if self._state is _State.IDLE:
            if self._transfer_seq == msg.seq + 1:
                self._ack(ACCEPTED, self._transfer_crc)  # our last ACK was lost
            else:
                self._statustext(SEVERITY_CRITICAL, _Texts.NO_TRANSFER)
                self._ack(ERROR)
            return
        if self._state is _State.SENDLIST:
            self._statustext(SEVERITY_CRITICAL, _Texts.ITEM_BUSY)
            self._ack(ERROR)
            return
        self._last_recv_s = now_s
        if msg.seq != self._transfer_seq:
            return  # not the item asked for: ignored, the request is repeated
        item = parse_item(msg, self._int_mode, self._type)
        if isinstance(item, int):
            self._statustext(SEVERITY_CRITICAL, _Texts.INVALID_ITEM)
            self._ack(item)
            self._state = _State.IDLE
            return
        self._transfer_crc = item_crc32(msg, self._int_mode, self._transfer_crc)
        refused = (self._type == MISSION and item.command in _NOT_IN_MISSION) or (
            self._type == FENCE and item.command in _FENCE_VERTEX and item.params[0] < 3
        )
        if refused:
            self._ack(ERROR)
            self._state = _State.IDLE
            return
        if msg.current:
            self._transfer_current = msg.seq
        self._transfer_items.append(item)
        self._transfer_seq = msg.seq + 1
        if self._transfer_seq < self._transfer_count:
            self._request(self._transfer_seq, now_s)
            return
        if self._transfer_crc != self.crc[self._type]:
            self._store(self._transfer_items, self._transfer_crc, self._transfer_current, now_s)
        self._state = _State.IDLE
        self._ack(ACCEPTED, self._transfer_crc)

    def _store(self, items: list[StoredItem], crc: int, current: int, now_s: float) -> None:
        """Keep a list; a new mission's current item is the one marked current, else -1
        until the navigator reports 0 (``NAVIGATOR_LATENCY_S`` later)."""
        self.items[self._type] = list(items)
        self.crc[self._type] = crc
        if self._type == MISSION:
            self.current_seq = current
            self._announce_at_s = now_s + NAVIGATOR_LATENCY_S if current < 0 else None

    def _on_clear_all(self, msg: Any, now_s: float, link: int | None) -> None:
        if self._state is not _State.IDLE:
            self._statustext(SEVERITY_CRITICAL, _Texts.CLEAR_BUSY)
            return
        self._last_recv_s = now_s
        self._link, self._type = link, msg.mission_type
        kinds = (MISSION, FENCE, RALLY) if msg.mission_type == ALL else (msg.mission_type,)
        for kind in kinds:
            if kind in self.items:
                self.items[kind] = []
                self.crc[kind] = 0
        if MISSION in kinds:
            self.current_seq = 0
            self._announce_at_s = None
        self._ack(ACCEPTED, to=(msg.get_srcSystem(), msg.get_srcComponent()), link=link)

    def _on_ack(self, msg: Any, now_s: float, link: int | None) -> None:
        if not self._is_partner(msg):
            self._statustext(SEVERITY_CRITICAL, _Texts.ACK_PARTNER_MISMATCH)
            return
        if self._state is _State.SENDLIST and msg.mission_type == self._type:
            self._last_recv_s = now_s
            self._state = _State.IDLE
        elif self._state is _State.GETLIST and msg.type == UNSUPPORTED:
            self._int_mode = not self._int_mode  # the partner wants the other item form
            self._request(self._transfer_seq, now_s)
        elif self._state is _State.GETLIST and msg.type == OPERATION_CANCELLED:
            self._state = _State.IDLE

    def _on_set_current(self, msg: Any, now_s: float, link: int | None) -> None:
        if self._state is not _State.IDLE:
            self._statustext(SEVERITY_CRITICAL, _Texts.SET_CURRENT_BUSY)
            return
        self._last_recv_s = now_s
        if msg.seq < len(self.items[MISSION]):
            self.current_seq = msg.seq
            self._announce_at_s = None
        else:
            self._statustext(SEVERITY_CRITICAL, _Texts.NOT_IN_LIST)


_HANDLERS: dict[str, Callable[[MissionManager, Any, float, int | None], None]] = {
    "MISSION_REQUEST_LIST": MissionManager._on_request_list,
    "MISSION_REQUEST_INT": MissionManager._on_request,
    "MISSION_REQUEST": MissionManager._on_request,
    "MISSION_COUNT": MissionManager._on_count,
    "MISSION_ITEM_INT": MissionManager._on_item,
    "MISSION_ITEM": MissionManager._on_item,
    "MISSION_CLEAR_ALL": MissionManager._on_clear_all,
    "MISSION_ACK": MissionManager._on_ack,
    "MISSION_SET_CURRENT": MissionManager._on_set_current,
}
