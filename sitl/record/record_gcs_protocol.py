#!/usr/bin/env python3
"""Record what real PX4 SITL answers a ground station: missions, fence, rally points,
parameter errors, MAVLink FTP, message intervals, SET_MODE, a takeoff with an altitude.

Runs a fixed script of ground-station exchanges on PX4's GCS link and writes every message
both ways as JSON lines (``t`` seconds since the recorder started, ``dir`` ``gcs->px4`` or
``px4->gcs``, ``type``, ``sysid``, ``compid``, ``f`` the fields, NaN as the string "nan"),
plus ``step`` records naming each part of the script and ``STREAM_RATES`` summaries.
Telemetry streams are kept at one message per type per second (their rates are in the
summaries); every protocol message is kept.

Start a fresh PX4 first (it must not have been flown: the script arms and takes off)::

    PX4_HOME=/work/px4-sitl /work/shared/px4-sitl/start_px4.sh --fresh --instance 2 \\
        --gcs-port 14652
    .venv/bin/python sitl/record/record_gcs_protocol.py --gcs-port 14652 \\
        --onboard-port 14542 --out tests/data/px4_traces/gcs_protocol.jsonl
    PX4_HOME=/work/px4-sitl /work/shared/px4-sitl/stop_px4.sh --instance 2

PX4's GCS link (``mavlink start -u 18570+N -o P``) sends to 127.0.0.1:P from boot and
answers whoever last sent to it, so the recorder listens on P (``udpin``) and replies to
the address the datagrams come from. The offboard link (to 14540+N) is only listened to,
for its stream rates. Everything stays on 127.0.0.1.
"""

from __future__ import annotations

import argparse
import json
import math
import select
import socket
import struct
import sys
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import development as mavlink

LOOPBACK = "127.0.0.1"
GCS_SYSID, GCS_COMPID = 255, 190  # QGroundControl's ids
NAN = float("nan")

# Kept in full; every other type PX4 sends is a stream, sampled at 1 Hz per type.
KEEP_ALL = {
    "HEARTBEAT",
    "COMMAND_ACK",
    "STATUSTEXT",
    "PARAM_VALUE",
    "PARAM_ERROR",
    "MISSION_COUNT",
    "MISSION_REQUEST",
    "MISSION_REQUEST_INT",
    "MISSION_ITEM",
    "MISSION_ITEM_INT",
    "MISSION_ACK",
    "MISSION_CURRENT",
    "MISSION_ITEM_REACHED",
    "FILE_TRANSFER_PROTOCOL",
    "MESSAGE_INTERVAL",
    "AUTOPILOT_VERSION",
    "PROTOCOL_VERSION",
    "HOME_POSITION",
    "GPS_GLOBAL_ORIGIN",
    "CURRENT_MODE",
    "AVAILABLE_MODES",
    "AVAILABLE_MODES_MONITOR",
    "COMPONENT_INFORMATION",
    "COMPONENT_METADATA",
    "EXTENDED_SYS_STATE",
    "COMMAND_LONG",
    "EVENT",
    "CURRENT_EVENT_SEQUENCE",
}

# Streams are kept one message per type per 5 s, these more often [s].
SAMPLE_PERIOD_S = {"GLOBAL_POSITION_INT": 1.0, "VFR_HUD": 1.0, "SYS_STATUS": 1.0}

# Extension fields pymavlink 2.4.50 does not know: (struct format of the whole payload in
# wire order, the names of the fields it ends with).
EXTENSIONS = {
    "MISSION_ACK": (
        "<BBBBI",
        ("target_system", "target_component", "type", "mission_type", "opaque_id"),
    ),
    "MISSION_COUNT": (
        "<HBBBI",
        ("count", "target_system", "target_component", "mission_type", "opaque_id"),
    ),
    "MISSION_CURRENT": (
        "<HHBBIII",
        (
            "seq",
            "total",
            "mission_state",
            "mission_mode",
            "mission_id",
            "fence_id",
            "rally_points_id",
        ),
    ),
}

# FTP opcodes and NAK codes (MAVLink FTP spec).
FTP_TERMINATE, FTP_RESET, FTP_LIST, FTP_OPEN_RO, FTP_READ = 1, 2, 3, 4, 5
FTP_CREATE, FTP_CRC32, FTP_BURST = 6, 14, 15
FTP_ACK, FTP_NAK = 128, 129

# MISSION_TYPE
MISSION, FENCE, RALLY, ALL = 0, 1, 2, 255
FRAME_LOCAL_NED, FRAME_MISSION, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT = 1, 2, 5, 6


def jsonable(value: Any) -> Any:
    """Field values as JSON: non-finite floats as strings, bytes as text."""
    if isinstance(value, float):
        return value if math.isfinite(value) else str(value)
    if isinstance(value, bytes | bytearray):
        return bytes(value).decode("utf-8", "replace")
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    return value


def payload_bytes(msg: Any) -> bytes:
    """The payload of a received MAVLink 2 message as it was on the wire (zeros trimmed)."""
    buf = bytes(msg.get_msgbuf())
    if buf[0] != 0xFD:
        return buf[6 : 6 + buf[1]]
    return buf[10 : 10 + buf[1]]


def ftp_payload(
    seq: int, opcode: int, session: int = 0, offset: int = 0, data: bytes = b"", size: int = -1
) -> list[int]:
    """The 251-byte FILE_TRANSFER_PROTOCOL payload of a request."""
    n = len(data) if size < 0 else size
    head = struct.pack("<HBBBBBBI", seq, session, opcode, n, 0, 0, 0, offset)
    raw = head + data
    return list(raw + bytes(251 - len(raw)))


def ftp_decode(payload: list[int]) -> dict[str, Any]:
    raw = bytes(payload)
    seq, session, opcode, size, req_opcode, burst_complete, _pad, offset = struct.unpack_from(
        "<HBBBBBBI", raw
    )
    return {
        "seq": seq,
        "session": session,
        "opcode": opcode,
        "size": size,
        "req_opcode": req_opcode,
        "burst_complete": burst_complete,
        "offset": offset,
        "data": raw[12 : 12 + size].hex(),
    }


class Recorder:
    """The GCS side of one PX4 link, writing every message it sees or sends."""

    def __init__(self, gcs_port: int, onboard_port: int | None, out: Path) -> None:
        self.t0 = time.monotonic()
        self.gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.gcs.bind((LOOPBACK, gcs_port))
        self.onboard: socket.socket | None = None
        if onboard_port is not None:
            self.onboard = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.onboard.bind((LOOPBACK, onboard_port))
        self.px4_addr: tuple[str, int] | None = None
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.onboard_parser = mavlink.MAVLink(None)
        self.onboard_parser.robust_parsing = True
        self.encoder = mavlink.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
        self.out = out.open("w")
        self.px4_sysid = 0
        self.last_hb_s = -10.0
        self.sampled: dict[str, float] = {}
        self.force_keep: dict[str, float] = {}
        self.counts: dict[str, Counter[str]] = {"gcs": Counter(), "onboard": Counter()}
        self.inbox: list[Any] = []
        self.ftp_seq = 0

    def now(self) -> float:
        return time.monotonic() - self.t0

    def write(self, record: dict[str, Any]) -> None:
        self.out.write(json.dumps(record, separators=(",", ":")) + "\n")

    def step(self, name: str, **info: Any) -> None:
        print(f"{self.now():7.2f} {name}", flush=True)
        self.write({"t": round(self.now(), 4), "dir": "step", "type": name, "f": info})

    def _record(self, direction: str, msg: Any) -> None:
        if msg.get_type().startswith("UNKNOWN_"):
            # A message pymavlink 2.4.50 has no definition for: its payload as hex.
            fields: dict[str, Any] = {"payload_hex": payload_bytes(msg).hex()}
        else:
            fields = {k: jsonable(v) for k, v in msg.to_dict().items() if k != "mavpackettype"}
        record: dict[str, Any] = {
            "t": round(self.now(), 4),
            "dir": direction,
            "type": msg.get_type(),
            "sysid": msg.get_srcSystem(),
            "compid": msg.get_srcComponent(),
            "f": fields,
        }
        if msg.get_type() == "FILE_TRANSFER_PROTOCOL":
            record["ftp"] = ftp_decode(list(msg.payload))
            del fields["payload"]  # decoded in "ftp"
        if msg.get_type() in EXTENSIONS:
            # Extension fields newer than pymavlink's message definitions, read from the
            # payload bytes (MAVLink 2 trims trailing zeros).
            fmt, names = EXTENSIONS[msg.get_type()]
            raw = payload_bytes(msg)
            raw = raw + bytes(max(0, struct.calcsize(fmt) - len(raw)))
            record["ext"] = dict(zip(names, struct.unpack_from(fmt, raw), strict=True))
        self.write(record)

    def send(self, msg: Any) -> None:
        if self.px4_addr is None:
            raise RuntimeError("PX4 not heard from yet")
        buf = msg.pack(self.encoder)
        self.encoder.seq = (self.encoder.seq + 1) % 256
        self.gcs.sendto(buf, self.px4_addr)
        # Decoded from the bytes sent, so the trace holds what went on the wire.
        parsed = mavlink.MAVLink(None).parse_buffer(buf)
        assert parsed is not None
        self._record("gcs->px4", parsed[0])

    def keep(self, msg_type: str, for_s: float = 1.0) -> None:
        """Record every message of a sampled type for a while (a requested message)."""
        self.force_keep[msg_type] = self.now() + for_s

    def pump(self, duration_s: float, until: Callable[[Any], bool] | None = None) -> Any:
        """Receive for ``duration_s`` (or until a message satisfies ``until``); heartbeat
        at 1 Hz as a ground station does. Returns the matching message or None."""
        deadline = self.now() + duration_s
        while True:
            now = self.now()
            if self.px4_addr is not None and now - self.last_hb_s >= 1.0:
                self.last_hb_s = now
                self.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
            if now >= deadline:
                return None
            socks = [self.gcs] + ([self.onboard] if self.onboard else [])
            ready, _, _ = select.select(socks, [], [], min(0.05, deadline - now))
            for sock in ready:
                data, addr = sock.recvfrom(65536)
                if sock is self.onboard:
                    for m in self.onboard_parser.parse_buffer(data) or ():
                        self.counts["onboard"][m.get_type()] += 1
                    continue
                self.px4_addr = addr
                for m in self.parser.parse_buffer(data) or ():
                    if m.get_type() == "BAD_DATA":
                        continue
                    self.px4_sysid = m.get_srcSystem()
                    found = self._incoming(m)
                    if until is not None and until(found):
                        return found

    def _incoming(self, msg: Any) -> Any:
        kind = msg.get_type()
        self.counts["gcs"][kind] += 1
        now = self.now()
        if (
            kind in KEEP_ALL
            or self.force_keep.get(kind, -1.0) >= now
            or now - self.sampled.get(kind, -10.0) >= SAMPLE_PERIOD_S.get(kind, 5.0)
        ):
            self.sampled[kind] = now
            self._record("px4->gcs", msg)
        return msg

    def rates(self, name: str, window_s: float) -> dict[str, dict[str, float]]:
        """Message rates on both links over the next ``window_s`` [Hz], recorded."""
        before = {link: Counter(c) for link, c in self.counts.items()}
        self.pump(window_s)
        out = {
            link: {
                k: round((self.counts[link][k] - before[link][k]) / window_s, 2)
                for k in sorted(self.counts[link])
                if self.counts[link][k] - before[link][k] > 0
            }
            for link in self.counts
        }
        self.write(
            {
                "t": round(self.now(), 4),
                "dir": "summary",
                "type": "STREAM_RATES",
                "f": {"name": name, "window_s": window_s, "rates_hz": out},
            }
        )
        return out

    # -- helpers -------------------------------------------------------------------

    def command(self, cmd: int, *params: float, wait_s: float = 1.5) -> Any:
        values = list(params) + [NAN] * (7 - len(params))
        self.send(mavlink.MAVLink_command_long_message(self.px4_sysid, 1, cmd, 0, *values[:7]))
        ack = self.pump(wait_s, until=lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd)
        self.pump(0.3)  # a second ACK (DO_SET_MODE) or the message itself
        return ack

    def ftp(self, opcode: int, **kw: Any) -> Any:
        self.ftp_seq += 1
        payload = ftp_payload(self.ftp_seq, opcode, **kw)
        self.send(mavlink.MAVLink_file_transfer_protocol_message(0, self.px4_sysid, 1, payload))
        reply = self.pump(1.5, until=lambda m: m.get_type() == "FILE_TRANSFER_PROTOCOL")
        return None if reply is None else ftp_decode(list(reply.payload))

    def item(
        self,
        seq: int,
        command: int,
        frame: int,
        params: tuple[float, float, float, float],
        x: int,
        y: int,
        z: float,
        mission_type: int,
    ) -> Any:
        return mavlink.MAVLink_mission_item_int_message(
            self.px4_sysid, 1, seq, frame, command, 0, 1, *params, x, y, z, mission_type
        )

    def upload(self, items: list[Any], mission_type: int, silent_after: int | None = None) -> Any:
        """Answer PX4's requests with ``items``; stop answering after ``silent_after``."""
        self.send(
            mavlink.MAVLink_mission_count_message(self.px4_sysid, 1, len(items), mission_type)
        )
        answered = 0
        while True:
            m = self.pump(
                2.0,
                until=lambda m: (
                    m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
                ),
            )
            if m is None or m.get_type() == "MISSION_ACK":
                self.pump(0.3)
                return m
            if silent_after is not None and answered >= silent_after:
                continue
            item = items[m.seq]
            if m.get_type() == "MISSION_REQUEST":
                item = float_item(item)
            self.send(item)
            answered += 1

    def download(self, mission_type: int, send_ack: bool = True) -> list[Any]:
        self.send(mavlink.MAVLink_mission_request_list_message(self.px4_sysid, 1, mission_type))
        count = self.pump(1.5, until=lambda m: m.get_type() == "MISSION_COUNT")
        got: list[Any] = []
        if count is None:
            return got
        for seq in range(count.count):
            self.send(
                mavlink.MAVLink_mission_request_int_message(self.px4_sysid, 1, seq, mission_type)
            )
            m = self.pump(1.5, until=lambda m: m.get_type() in ("MISSION_ITEM_INT", "MISSION_ACK"))
            if m is None or m.get_type() == "MISSION_ACK":
                break
            got.append(m)
        if send_ack:
            self.send(mavlink.MAVLink_mission_ack_message(self.px4_sysid, 1, 0, mission_type))
        self.pump(0.3)
        return got


def float_item(item: Any) -> Any:
    """The legacy MISSION_ITEM (float lat/lon) for a MISSION_ITEM_INT."""
    global_frame = item.frame in (0, 3, 5, 6)
    x = item.x * 1e-7 if global_frame else float(item.x)
    y = item.y * 1e-7 if global_frame else float(item.y)
    frame = {5: 0, 6: 3}.get(item.frame, item.frame)
    return mavlink.MAVLink_mission_item_message(
        item.target_system,
        item.target_component,
        item.seq,
        frame,
        item.command,
        item.current,
        item.autocontinue,
        item.param1,
        item.param2,
        item.param3,
        item.param4,
        x,
        y,
        item.z,
        item.mission_type,
    )


def offset_deg(lat_e7: int, lon_e7: int, north_m: float, east_m: float) -> tuple[int, int]:
    lat = lat_e7 * 1e-7
    dlat = north_m / 6378137.0
    dlon = east_m / (6378137.0 * math.cos(math.radians(lat)))
    return round(lat_e7 + math.degrees(dlat) * 1e7), round(lon_e7 + math.degrees(dlon) * 1e7)


def run(rec: Recorder) -> None:
    rec.step("wait_for_px4")
    if rec.pump(30.0, until=lambda m: m.get_type() == "HEARTBEAT") is None:
        raise SystemExit("no HEARTBEAT from PX4 on the GCS port in 30 s")
    home = rec.pump(20.0, until=lambda m: m.get_type() == "HOME_POSITION")
    rec.step("header", px4_sysid=rec.px4_sysid)
    rec.pump(2.0)

    rec.step("streams_idle")
    rec.rates("idle_disarmed", 10.0)

    # -- identification and message-interval protocol ------------------------------
    rec.step("identify")
    rec.command(512, 148)  # REQUEST_MESSAGE AUTOPILOT_VERSION
    rec.command(520, 1)  # REQUEST_AUTOPILOT_CAPABILITIES
    rec.command(519, 1)  # REQUEST_PROTOCOL_VERSION
    rec.command(512, 300)  # PROTOCOL_VERSION
    rec.command(512, 395)  # COMPONENT_INFORMATION
    rec.command(512, 397)  # COMPONENT_METADATA (QGroundControl asks on connect)
    rec.command(512, 435, 0)  # AVAILABLE_MODES, all
    rec.command(512, 436)  # CURRENT_MODE

    rec.step("get_message_interval")
    for msg_id in (0, 1, 24, 30, 33, 42, 74, 141, 245, 436, 331, 105, 9999, 60000):
        rec.command(510, msg_id)

    rec.step("request_message")
    for msg_id, name in (
        (74, "VFR_HUD"),
        (242, "HOME_POSITION"),
        (49, "GPS_GLOBAL_ORIGIN"),
        (245, "EXTENDED_SYS_STATE"),
        (42, "MISSION_CURRENT"),
        (141, "ALTITUDE"),
        (9999, ""),
        (60000, ""),
    ):
        if name:
            rec.keep(name)
        rec.command(512, msg_id)
    rec.command(512, 244, 74)  # REQUEST_MESSAGE MESSAGE_INTERVAL of VFR_HUD
    rec.command(410)  # GET_HOME_POSITION
    rec.command(31999)  # no such command

    rec.step("set_message_interval")
    rec.command(511, 74, 200000)  # VFR_HUD at 5 Hz
    rec.command(510, 74)
    rec.rates("vfr_hud_5hz", 3.0)
    rec.command(511, 74, -1)  # disable
    rec.command(510, 74)
    rec.rates("vfr_hud_disabled", 3.0)
    rec.command(511, 74, 0)  # default rate
    rec.command(510, 74)
    rec.rates("vfr_hud_default", 3.0)
    rec.command(511, 141, 500000)  # ALTITUDE (not streamed on this link) at 2 Hz
    rec.command(510, 141)
    rec.rates("altitude_2hz", 3.0)
    rec.command(511, 141, -1)
    rec.command(510, 141)
    rec.command(511, 9999, 100000)  # unknown message
    rec.command(511, 0, 2000000)  # HEARTBEAT
    rec.command(511, 30, 100000, 1)  # param3 set: not supported

    # -- parameters ---------------------------------------------------------------
    rec.step("params")
    read = mavlink.MAVLink_param_request_read_message
    pset = mavlink.MAVLink_param_set_message
    sysid = rec.px4_sysid
    for msg in (
        read(sysid, 1, b"MIS_TAKEOFF_ALT", -1),
        read(sysid, 1, b"NO_SUCH_PARAM", -1),
        read(sysid, 1, b"", 0),
        read(sysid, 1, b"", 30000),
        read(sysid, 1, b"_HASH_CHECK", -1),
        pset(sysid, 1, b"NO_SUCH_PARAM", 1.0, 9),
        pset(sysid, 1, b"MIS_TAKEOFF_ALT", 3.0, 6),  # REAL32 parameter sent as INT32
        pset(sysid, 1, b"NAV_RCL_ACT", 2.0, 9),  # INT32 parameter sent as REAL32
        pset(sysid, 1, b"NAV_RCL_ACT", 2.0, 1),  # UINT8: unsupported type
        pset(sysid, 1, b"MIS_TAKEOFF_ALT", 3.0, 9),  # valid
        read(sysid, 1, b"MIS_TAKEOFF_ALT", -1),
    ):
        rec.send(msg)
        rec.pump(0.6)

    # -- MAVLink FTP --------------------------------------------------------------
    rec.step("ftp")
    rec.ftp(FTP_RESET)
    rec.ftp(FTP_OPEN_RO, data=b"@PARAM/param.pck?withdefaults=1")  # MAVProxy on connect
    rec.ftp(FTP_OPEN_RO, data=b"/no/such/file")
    rec.ftp(FTP_LIST, data=b"/no/such/dir")
    rec.ftp(FTP_READ, session=7, offset=0, size=80)  # no such session
    rec.ftp(FTP_TERMINATE, session=7)
    rec.ftp(FTP_CRC32, data=b"/no/such/file")
    rec.ftp(200)  # unknown opcode
    listing = rec.ftp(FTP_LIST, data=b"/", offset=0)
    rec.step("ftp_listing_root", reply=listing)
    opened = rec.ftp(FTP_OPEN_RO, data=b"/etc/init.d-posix/rcS")
    if opened is not None and opened["opcode"] == FTP_ACK:
        session = opened["session"]
        rec.ftp(FTP_READ, session=session, offset=0, size=64)
        rec.ftp(FTP_READ, session=session, offset=10_000_000, size=64)  # past the end
        rec.ftp(FTP_TERMINATE, session=session)
    # The same request twice (a lost reply): PX4 resends its last reply.
    rec.ftp_seq -= 1
    rec.ftp(FTP_RESET)

    # -- missions, fence, rally ---------------------------------------------------
    lat0, lon0 = home.latitude, home.longitude
    rec.step("mission_empty_no_ack")
    # An empty list (count 0) that the GCS does not acknowledge leaves PX4 sending it: an
    # upload right after is refused as busy until the 5 s protocol timeout.
    rec.download(MISSION, send_ack=False)
    rec.send(mavlink.MAVLink_mission_count_message(sysid, 1, 1, RALLY))
    rec.pump(0.6)
    rec.pump(6.0)
    rec.step("mission_empty")
    for mt in (MISSION, FENCE, RALLY):
        rec.download(mt)

    def pos(n: float, e: float) -> tuple[int, int]:
        return offset_deg(lat0, lon0, n, e)

    mission = [
        rec.item(0, 22, FRAME_GLOBAL_RELATIVE_ALT_INT, (0, 0, 0, NAN), *pos(0, 0), 5.0, MISSION),
        rec.item(1, 16, FRAME_GLOBAL_RELATIVE_ALT_INT, (0, 2, 0, NAN), *pos(20, 0), 5.0, MISSION),
        rec.item(2, 16, FRAME_GLOBAL_RELATIVE_ALT_INT, (1, 0, 0, -90), *pos(20, 15), 6.0, MISSION),
        rec.item(3, 178, FRAME_MISSION, (1, 3, -1, 0), 0, 0, 0.0, MISSION),
        rec.item(4, 21, FRAME_GLOBAL_RELATIVE_ALT_INT, (0, 0, 0, NAN), *pos(0, 0), 0.0, MISSION),
    ]
    rec.step("mission_upload")
    rec.upload(mission, MISSION)
    rec.pump(1.5)  # MISSION_CURRENT with the new totals
    rec.step("mission_download")
    rec.download(MISSION)
    rec.step("mission_upload_again_same")
    rec.upload(mission, MISSION)

    fence = [
        rec.item(0, 5001, FRAME_GLOBAL_RELATIVE_ALT_INT, (4, 0, 0, 0), *pos(-100, -100), 0, FENCE),
        rec.item(1, 5001, FRAME_GLOBAL_RELATIVE_ALT_INT, (4, 0, 0, 0), *pos(100, -100), 0, FENCE),
        rec.item(2, 5001, FRAME_GLOBAL_RELATIVE_ALT_INT, (4, 0, 0, 0), *pos(100, 100), 0, FENCE),
        rec.item(3, 5001, FRAME_GLOBAL_RELATIVE_ALT_INT, (4, 0, 0, 0), *pos(-100, 100), 0, FENCE),
        rec.item(4, 5004, FRAME_GLOBAL_INT, (15, 0, 0, 0), *pos(0, 30), 0, FENCE),
    ]
    rec.step("fence_upload")
    rec.upload(fence, FENCE)
    rec.step("fence_download")
    rec.download(FENCE)

    rally = [
        rec.item(0, 5100, FRAME_GLOBAL_RELATIVE_ALT_INT, (0, 0, 0, 0), *pos(30, 30), 10.0, RALLY),
        rec.item(1, 5100, FRAME_GLOBAL_RELATIVE_ALT_INT, (0, 0, 0, 0), *pos(-30, 30), 12.0, RALLY),
    ]
    rec.step("rally_upload")
    rec.upload(rally, RALLY)
    rec.step("rally_download")
    rec.download(RALLY)
    rec.pump(1.5)  # MISSION_CURRENT with the fence and rally ids

    rec.step("mission_download_float")  # legacy MISSION_REQUEST: PX4 answers MISSION_ITEM
    rec.send(mavlink.MAVLink_mission_request_list_message(sysid, 1, MISSION))
    rec.pump(1.0, until=lambda m: m.get_type() == "MISSION_COUNT")
    for seq in range(len(mission)):
        rec.send(mavlink.MAVLink_mission_request_message(sysid, 1, seq, MISSION))
        rec.pump(1.0, until=lambda m: m.get_type() in ("MISSION_ITEM", "MISSION_ITEM_INT"))
    rec.send(mavlink.MAVLink_mission_ack_message(sysid, 1, 0, MISSION))
    rec.pump(0.3)

    rec.step("mission_upload_float")  # legacy MISSION_ITEM answers
    rec.send(mavlink.MAVLink_mission_count_message(sysid, 1, 2, RALLY))
    for _ in range(2):
        req = rec.pump(
            1.0, until=lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST")
        )
        if req is None:
            break
        rec.send(float_item(rally[req.seq]))
    rec.pump(1.0, until=lambda m: m.get_type() == "MISSION_ACK")
    rec.pump(0.3)

    rec.step("download_errors")
    rec.send(mavlink.MAVLink_mission_request_list_message(sysid, 1, MISSION))
    rec.pump(1.0, until=lambda m: m.get_type() == "MISSION_COUNT")
    for seq in (0, 0, 1, 3):  # 0 again is fine; 3 after 1 is out of order
        rec.send(mavlink.MAVLink_mission_request_int_message(sysid, 1, seq, MISSION))
        rec.pump(0.6)
    rec.send(mavlink.MAVLink_mission_request_int_message(sysid, 1, 0, MISSION))  # no transfer
    rec.pump(0.6)
    rec.send(mavlink.MAVLink_mission_request_list_message(sysid, 1, RALLY))
    rec.pump(1.0, until=lambda m: m.get_type() == "MISSION_COUNT")
    rec.send(mavlink.MAVLink_mission_request_int_message(sysid, 1, 5, RALLY))  # beyond count
    rec.pump(0.6)

    rec.step("upload_errors")
    bad_cmd = rec.item(
        0, 31000, FRAME_GLOBAL_RELATIVE_ALT_INT, (0, 0, 0, 0), *pos(5, 5), 5.0, MISSION
    )
    rec.upload([bad_cmd, mission[1]], MISSION)
    bad_frame = rec.item(0, 16, FRAME_LOCAL_NED, (0, 0, 0, 0), 0, 0, -5.0, MISSION)
    rec.upload([bad_frame], MISSION)
    rally_in_mission = rec.item(
        0, 5100, FRAME_GLOBAL_RELATIVE_ALT_INT, (0, 0, 0, 0), *pos(5, 5), 5.0, MISSION
    )
    rec.upload([rally_in_mission], MISSION)
    two_vertices = [
        rec.item(0, 5001, FRAME_GLOBAL_INT, (2, 0, 0, 0), *pos(-50, 0), 0, FENCE),
        rec.item(1, 5001, FRAME_GLOBAL_INT, (2, 0, 0, 0), *pos(50, 0), 0, FENCE),
    ]
    rec.upload(two_vertices, FENCE)
    for mt, n in ((FENCE, 65), (RALLY, 33), (MISSION, 10001)):
        rec.send(mavlink.MAVLink_mission_count_message(sysid, 1, n, mt))
        rec.pump(0.6)
    # Wrong mission_type in the item, then an item nobody asked for.
    rec.send(mavlink.MAVLink_mission_count_message(sysid, 1, 2, MISSION))
    rec.pump(0.6, until=lambda m: m.get_type() == "MISSION_REQUEST_INT")
    rec.send(rec.item(0, 16, FRAME_GLOBAL_RELATIVE_ALT_INT, (0, 0, 0, 0), *pos(1, 1), 5, RALLY))
    rec.pump(0.6)
    rec.send(rec.item(1, 16, FRAME_GLOBAL_RELATIVE_ALT_INT, (0, 0, 0, 0), *pos(1, 1), 5, MISSION))
    rec.pump(0.6)

    rec.step("upload_out_of_sequence")  # an item PX4 did not ask for is ignored; it re-asks
    rec.send(mavlink.MAVLink_mission_count_message(sysid, 1, 2, MISSION))
    rec.pump(0.1, until=lambda m: m.get_type() == "MISSION_REQUEST_INT")
    rec.send(mission[1])
    rec.pump(0.7)
    rec.send(mission[0])
    rec.pump(0.5, until=lambda m: m.get_type() == "MISSION_REQUEST_INT")
    rec.send(mission[1])
    rec.pump(0.6)

    rec.step("upload_timeout")  # PX4 re-asks every 250 ms, gives up 5 s after the last message
    rec.upload(mission[:3], MISSION, silent_after=1)
    rec.pump(6.0)
    rec.step("download_after_timeout")
    rec.download(MISSION)

    rec.step("mission_set_current")
    rec.send(mavlink.MAVLink_mission_set_current_message(sysid, 1, 1))
    rec.pump(1.5)
    rec.send(mavlink.MAVLink_mission_set_current_message(sysid, 1, 50))
    rec.pump(1.5)

    rec.step("item_without_transfer")
    rec.send(rec.item(3, 16, FRAME_GLOBAL_RELATIVE_ALT_INT, (0, 0, 0, 0), *pos(1, 1), 5, MISSION))
    rec.pump(0.6)

    rec.step("count_zero_clears")
    rec.send(mavlink.MAVLink_mission_count_message(sysid, 1, 0, RALLY))
    rec.pump(0.6)
    rec.download(RALLY)

    rec.step("clear_all")
    for mt in (MISSION, FENCE):
        rec.send(mavlink.MAVLink_mission_clear_all_message(sysid, 1, mt))
        rec.pump(0.6)
        rec.download(mt)
    rec.upload(rally, RALLY)
    rec.upload(mission, MISSION)
    rec.send(mavlink.MAVLink_mission_clear_all_message(sysid, 1, ALL))
    rec.pump(0.6)
    for mt in (MISSION, FENCE, RALLY):
        rec.download(mt)
    rec.pump(1.5)

    # -- SET_MODE (message 11) ----------------------------------------------------
    rec.step("set_mode")
    for base, custom in ((1, 3 << 16), (1, (4 << 16) | (3 << 24)), (1, 99 << 16), (0, 3 << 16)):
        rec.send(mavlink.MAVLink_set_mode_message(sysid, base, custom))
        rec.pump(1.5, until=lambda m: m.get_type() == "COMMAND_ACK")
        rec.pump(1.2)  # the heartbeat with the new mode

    # -- takeoff with an altitude -------------------------------------------------
    rec.step("takeoff_disarmed")
    home_amsl_m = home.altitude / 1000.0
    rec.command(22, NAN, NAN, NAN, NAN, NAN, NAN, home_amsl_m + 4.0)
    rec.pump(1.2)
    rec.send(mavlink.MAVLink_set_mode_message(sysid, 1, (4 << 16) | (3 << 24)))  # back to HOLD
    rec.pump(1.2)
    rec.step("takeoff_with_altitude")
    rec.command(400, 1)
    rec.command(22, NAN, NAN, NAN, NAN, NAN, NAN, home_amsl_m + 4.0)
    rec.send(read(sysid, 1, b"MIS_TAKEOFF_ALT", -1))
    rec.rates("takeoff", 6.0)
    rec.pump(8.0)
    rec.send(read(sysid, 1, b"MIS_TAKEOFF_ALT", -1))
    rec.step("streams_hovering")
    rec.rates("hovering", 5.0)
    rec.step("land")
    rec.command(21)
    rec.pump(40.0, until=lambda m: m.get_type() == "HEARTBEAT" and not (m.base_mode & 0x80))
    rec.pump(2.0)
    rec.send(read(sysid, 1, b"MIS_TAKEOFF_ALT", -1))
    rec.pump(1.0)
    rec.step("end", counts={k: dict(v) for k, v in rec.counts.items()})


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gcs-port", type=int, default=14550, help="PX4's GCS remote port")
    parser.add_argument(
        "--onboard-port", type=int, default=None, help="PX4's offboard remote port (rates only)"
    )
    parser.add_argument("--out", type=Path, required=True, help="JSONL file to write")
    args = parser.parse_args(argv)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    try:
        rec = Recorder(args.gcs_port, args.onboard_port, args.out)
    except OSError as exc:
        print(f"record_gcs_protocol: cannot bind the ports: {exc}", file=sys.stderr)
        return 2
    try:
        run(rec)
    finally:
        rec.out.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
