"""A MAVLink FTP server (FILE_TRANSFER_PROTOCOL) on a small read-only file tree.

PX4 serves its working directory over MAVLink FTP. The mock answers the same requests
the same way (recorded from PX4 SITL in tests/data/px4_traces/gcs_protocol.jsonl), on an
in-memory tree that is empty unless the caller gives it files, so a ground station's
connect-time requests get their answer at once instead of timing out: MAVProxy's
``@PARAM/param.pck`` and any other missing file get NAK FileNotFound, as on PX4.

- Every reply echoes the request's header with ``seq + 1``, ``opcode`` ACK (128) or NAK
  (129) and ``req_opcode`` the request's opcode; a NAK carries the error code in data[0].
- A request repeating the last one's ``seq`` gets the last reply again when it was small
  (4 data bytes or fewer), as PX4 keeps those for lost-reply recovery.
- One session (id 0): OpenFileRO, ReadFile, BurstReadFile (data packets then NAK EOF),
  TerminateSession, ResetSessions; ListDirectory, CalcFileCRC32.
- Writes (create, write, remove, mkdir, rmdir, truncate, rename) get NAK
  FailFileProtected: the tree is read-only (PX4 would write to its disk).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

# Opcodes.
NONE, TERMINATE, RESET, LIST, OPEN_RO, READ, CREATE, WRITE = 0, 1, 2, 3, 4, 5, 6, 7
REMOVE, MKDIR, RMDIR, OPEN_WO, TRUNCATE, RENAME, CRC32, BURST = 8, 9, 10, 11, 12, 13, 14, 15
ACK, NAK = 128, 129
_WRITES = (CREATE, WRITE, REMOVE, MKDIR, RMDIR, OPEN_WO, TRUNCATE, RENAME)
# Error codes (data[0] of a NAK).
ERR_FAIL, ERR_FAIL_ERRNO, ERR_INVALID_DATA_SIZE, ERR_INVALID_SESSION = 1, 2, 3, 4
ERR_NO_SESSIONS, ERR_EOF, ERR_UNKNOWN_COMMAND, ERR_EXISTS = 5, 6, 7, 8
ERR_PROTECTED, ERR_FILE_NOT_FOUND = 9, 10

MAX_DATA = 239  # payload bytes after the 12-byte header
_HEADER = struct.Struct("<HBBBBBBI")


@dataclass
class FtpPayload:
    """The FTP header and data of one FILE_TRANSFER_PROTOCOL payload."""

    seq: int
    session: int
    opcode: int
    size: int
    req_opcode: int
    burst_complete: int
    offset: int
    data: bytes = field(default=b"")

    @classmethod
    def decode(cls, payload: Any) -> FtpPayload:
        raw = bytes(payload)
        seq, session, opcode, size, req_opcode, burst, _pad, offset = _HEADER.unpack_from(raw)
        return cls(seq, session, opcode, size, req_opcode, burst, offset, raw[12 : 12 + size])

    def encode(self) -> list[int]:
        head = _HEADER.pack(
            self.seq & 0xFFFF,
            self.session,
            self.opcode,
            self.size,
            self.req_opcode,
            self.burst_complete,
            0,
            self.offset,
        )
        raw = head + self.data[: self.size]
        return list(raw + bytes(251 - len(raw)))

    def path(self) -> str:
        return self.data.split(b"\0", 1)[0].decode("utf-8", "replace")


def _normalise(path: str) -> str:
    parts = [p for p in path.split("/") if p not in ("", ".")]
    return "/" + "/".join(parts)


class FtpServer:
    """MAVLink FTP on a read-only tree of ``files`` (path -> contents).

    Parameters
    ----------
    files
        File contents by absolute path (``/etc/x.txt``); directories are implied.
    sysid, compid
        The autopilot's ids: requests for other targets are ignored (0 is everyone).
    """

    def __init__(self, files: Mapping[str, bytes] | None, sysid: int, compid: int) -> None:
        self.files = {_normalise(p): bytes(v) for p, v in (files or {}).items()}
        self.sysid, self.compid = sysid, compid
        self._open: str | None = None
        self._last_reply: Any = None

    def handle(self, msg: Any) -> list[Any]:
        """The replies to one FILE_TRANSFER_PROTOCOL request (empty if not for us)."""
        if msg.target_system not in (0, self.sysid) or msg.target_component not in (
            0,
            self.compid,
        ):
            return []
        req = FtpPayload.decode(msg.payload)
        to = (msg.get_srcSystem(), msg.get_srcComponent())
        last = self._last_reply
        if last is not None and req.seq + 1 == FtpPayload.decode(last.payload).seq:
            return [last]  # the same request again: our reply was lost
        if req.size > MAX_DATA:
            return [self._reply(req, to, error=ERR_INVALID_DATA_SIZE)]
        if req.opcode == BURST:
            return self._burst(req, to)
        error, data = self._work(req)
        return [self._reply(req, to, error=error, data=data)]

    def _work(self, req: FtpPayload) -> tuple[int, bytes | None]:
        """(error code or 0, reply data or None to echo the request's)."""
        op = req.opcode
        if op == NONE:
            return 0, None
        if op == TERMINATE:
            if req.session != 0 or self._open is None:
                return ERR_INVALID_SESSION, None
            self._open = None
            return 0, None
        if op == RESET:
            self._open = None
            return 0, None
        if op == LIST:
            return self._list(_normalise(req.path()), req.offset)
        if op == OPEN_RO:
            if self._open is not None:
                return ERR_NO_SESSIONS, None
            path = _normalise(req.path())
            if path not in self.files:
                return ERR_FILE_NOT_FOUND, None
            self._open = path
            return 0, struct.pack("<I", len(self.files[path]))
        if op == READ:
            if req.session != 0 or self._open is None:
                return ERR_INVALID_SESSION, None
            content = self.files[self._open]
            if req.offset >= len(content):
                return ERR_EOF, None
            return 0, content[req.offset : req.offset + req.size]
        if op == CRC32:
            path = _normalise(req.path())
            if path not in self.files:
                return ERR_FILE_NOT_FOUND, None
            crc = zlib.crc32(self.files[path], 0xFFFFFFFF) ^ 0xFFFFFFFF  # PX4's crc32part
            return 0, struct.pack("<I", crc)
        if op in _WRITES:
            return ERR_PROTECTED, None
        return ERR_UNKNOWN_COMMAND, None

    def _list(self, path: str, offset: int) -> tuple[int, bytes | None]:
        prefix = path.rstrip("/") + "/"
        entries: dict[str, str] = {}
        for name, content in sorted(self.files.items()):
            if not name.startswith(prefix):
                continue
            first, _, rest = name[len(prefix) :].partition("/")
            entries.setdefault(first, "D" + first if rest else f"F{first}\t{len(content)}")
        if path != "/" and not entries:
            return ERR_FILE_NOT_FOUND, None  # no such directory
        out = b""
        for text in list(entries.values())[offset:]:
            raw = text.encode() + b"\0"
            if len(out) + len(raw) > MAX_DATA:
                break
            out += raw
        if not out:
            return ERR_EOF, None
        return 0, out

    def _burst(self, req: FtpPayload, to: tuple[int, int]) -> list[Any]:
        if self._open is None:
            return [self._reply(req, to, error=ERR_INVALID_SESSION)]
        content = self.files[self._open]
        out = []
        seq, offset = req.seq + 1, req.offset
        while True:
            chunk = content[offset : offset + MAX_DATA] if offset < len(content) else b""
            if not chunk:
                nak = FtpPayload(seq, 0, NAK, 1, BURST, 0, offset, bytes([ERR_EOF]))
                out.append(self._message(nak, to))
                return out
            data = FtpPayload(seq, 0, ACK, len(chunk), BURST, 0, offset, chunk)
            out.append(self._message(data, to))
            seq, offset = seq + 1, offset + len(chunk)

    def _reply(
        self, req: FtpPayload, to: tuple[int, int], error: int = 0, data: bytes | None = None
    ) -> Any:
        if error:
            rsp = FtpPayload(
                req.seq + 1, req.session, NAK, 1, req.opcode, 0, req.offset, bytes([error])
            )
        else:
            body = req.data if data is None else data
            size = req.size if data is None else len(data)
            rsp = FtpPayload(req.seq + 1, req.session, ACK, size, req.opcode, 0, req.offset, body)
        msg = self._message(rsp, to)
        # PX4 keeps small replies to answer a repeated request (not "no sessions").
        keep = rsp.size <= 4 and not (rsp.opcode == NAK and error == ERR_NO_SESSIONS)
        self._last_reply = msg if keep else None
        return msg

    @staticmethod
    def _message(payload: FtpPayload, to: tuple[int, int]) -> Any:
        return mavlink.MAVLink_file_transfer_protocol_message(0, *to, payload.encode())
