"""Conformance of the mock's ground-station side with PX4 SITL's, by replaying a recording.

tests/data/px4_traces/gcs_protocol.jsonl is what real PX4 SITL answered a scripted ground
station (sitl/record/record_gcs_protocol.py; how it was recorded is in that folder's
README): message intervals, REQUEST_MESSAGE, parameter errors, MAVLink FTP, mission /
fence / rally upload, download, errors, time-outs and clearing, SET_MODE, a take-off with
an altitude. The ground station's side goes into ``AutopilotCore`` at the recorded times;
what the mock answers is compared with what PX4 answered, part by part of the script.
"""

from __future__ import annotations

import itertools
import json
import math
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import development as mavlink

from coaa_offboard.mock.config import MockConfig
from coaa_offboard.mock.core import AutopilotCore

TRACE = Path(__file__).resolve().parent.parent / "data" / "px4_traces" / "gcs_protocol.jsonl"
# The trace starts after PX4 was ready; the mock boots this long before the replay starts.
LEAD_S = 5.0
PX4_SYSID = 3  # SITL instance 2: MAV_SYS_ID = instance + 1
GCS = (255, 190)
_CUR = "<HHBBIII"  # MISSION_CURRENT with its extension fields (mission, fence, rally ids)


def load() -> list[dict[str, Any]]:
    return [json.loads(line) for line in TRACE.read_text().splitlines()]


RECORDS = load()


def steps() -> list[tuple[str, float, float]]:
    """(name, start, end) of each part of the recorded script [s, trace time]."""
    marks = [(r["type"], r["t"]) for r in RECORDS if r["dir"] == "step"]
    return [(name, t0, t1) for (name, t0), (_, t1) in itertools.pairwise(marks)]


def window(first: str, last: str | None = None) -> tuple[float, float]:
    """Trace time from the start of step ``first`` to the end of ``last`` (or of first)."""
    spans = {name: (t0, t1) for name, t0, t1 in steps()}
    return spans[first][0], spans[last or first][1]


def _num(value: Any) -> Any:
    if isinstance(value, str) and value in ("nan", "inf", "-inf"):
        return float(value)
    return value


def gcs_message(record: dict[str, Any]) -> Any:
    """The pymavlink message of a recorded gcs->px4 record."""
    kind = record["type"]
    if kind == "FILE_TRANSFER_PROTOCOL":
        ftp = record["ftp"]
        head = struct.pack(
            "<HBBBBBBI",
            ftp["seq"],
            ftp["session"],
            ftp["opcode"],
            ftp["size"],
            ftp["req_opcode"],
            ftp["burst_complete"],
            0,
            ftp["offset"],
        )
        raw = head + bytes.fromhex(ftp["data"])
        f = record["f"]
        return mavlink.MAVLink_file_transfer_protocol_message(
            f["target_network"],
            f["target_system"],
            f["target_component"],
            list(raw + bytes(251 - len(raw))),
        )
    cls = getattr(mavlink, f"MAVLink_{kind.lower()}_message")
    args = []
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        value = _num(record["f"][name])
        if ftype == "char":
            value = value.encode()
        args.append(value)
    return cls(*args)


def px4_said(kind: str, t0: float, t1: float) -> list[dict[str, Any]]:
    return [
        r for r in RECORDS if r["dir"] == "px4->gcs" and r["type"] == kind and t0 <= r["t"] < t1
    ]


def ext(msg: Any, fmt: str) -> tuple[Any, ...]:
    """A message's payload (MAVLink 2 zero-trimmed) read with ``fmt``, extensions included."""
    buf = bytes(msg.get_msgbuf())
    raw = buf[10 : 10 + buf[1]]
    raw += bytes(max(0, struct.calcsize(fmt) - len(raw)))
    return struct.unpack_from(fmt, raw)


def f32(value: float) -> float:
    return float(struct.unpack("<f", struct.pack("<f", value))[0])


@dataclass
class Replay:
    """The mock's answers to the recorded ground station, in trace time."""

    core: AutopilotCore
    sent: list[tuple[float, Any]] = field(default_factory=list)
    # MISSION_CURRENT as the mock would have sent it at each time PX4 sent one.
    current_at_px4_times: list[tuple[float, tuple[Any, ...]]] = field(default_factory=list)

    def of(self, kind: str, t0: float = -math.inf, t1: float = math.inf) -> list[Any]:
        return [m for t, m in self.sent if m.get_type() == kind and t0 <= t < t1]

    def timed(self, kind: str, t0: float, t1: float) -> list[tuple[float, Any]]:
        return [(t, m) for t, m in self.sent if m.get_type() == kind and t0 <= t < t1]


def gcs_link_rates() -> dict[str, float]:
    """The mock's stream rates set to what PX4 sent on its GCS link (idle, disarmed)."""
    summary = next(r for r in RECORDS if r["type"] == "STREAM_RATES")
    gcs = summary["f"]["rates_hz"]["gcs"]
    rates = {}
    for name in MockConfig().stream_rates_hz:
        rate = gcs.get(name, 0.0)
        rates[name] = round(rate) if rate >= 1.0 else round(rate, 1)
    return rates


def run_replay(dt_s: float = 0.005) -> Replay:
    config = MockConfig(
        sysid=PX4_SYSID,
        ready_after_s=1.0,
        stream_rates_hz=gcs_link_rates(),
        onboard=None,
        gcs=None,
    )
    core = AutopilotCore(config, t0_s=-LEAD_S)
    # PX4 served its working directory; the mock serves the one file the script reads, with
    # the size and first bytes PX4 sent.
    opened = next(
        r
        for r in RECORDS
        if r["type"] == "FILE_TRANSFER_PROTOCOL"
        and r["dir"] == "px4->gcs"
        and r["ftp"]["req_opcode"] == 4
        and r["ftp"]["opcode"] == 128
    )
    size = struct.unpack("<I", bytes.fromhex(opened["ftp"]["data"]))[0]
    first = next(
        r
        for r in RECORDS
        if r["type"] == "FILE_TRANSFER_PROTOCOL"
        and r["dir"] == "px4->gcs"
        and r["ftp"]["req_opcode"] == 5
        and r["ftp"]["opcode"] == 128
    )
    head = bytes.fromhex(first["ftp"]["data"])
    ftp = getattr(core, "ftp", None)  # (getattr: the replay also runs on a mock without)
    if ftp is not None:
        ftp.files["/etc/init.d-posix/rcS"] = head + b"#" * (size - len(head))
    replay = Replay(core)
    encoder = mavlink.MAVLink(None, srcSystem=GCS[0], srcComponent=GCS[1])
    decoder = mavlink.MAVLink(None)
    out_encoder = mavlink.MAVLink(None, srcSystem=PX4_SYSID, srcComponent=1)

    def wire(msg: Any, enc: Any) -> Any:
        buf = msg.pack(enc)
        enc.seq = (enc.seq + 1) % 256
        parsed = decoder.parse_buffer(buf)
        assert parsed is not None and len(parsed) == 1
        return parsed[0]

    def collect(now: float) -> None:
        for out in core.pop_outgoing():
            replay.sent.append((now, wire(out.msg, out_encoder)))

    inputs = [r for r in RECORDS if r["dir"] == "gcs->px4"]
    samples = [r["t"] for r in RECORDS if r["type"] == "MISSION_CURRENT"]
    end = RECORDS[-1]["t"]
    for record in [*inputs, None]:
        until = end if record is None else record["t"]
        while core.t_s < until - 1e-9:
            core.step(min(core.t_s + dt_s, until))
            collect(core.t_s)
            while samples and samples[0] <= core.t_s and hasattr(core, "missions"):
                state = ext(wire(core.missions.mission_current(core.mode), out_encoder), _CUR)
                replay.current_at_px4_times.append((samples.pop(0), state))
        if record is not None:
            core.receive(wire(gcs_message(record), encoder), core.t_s)
            collect(core.t_s)
    return replay


@pytest.fixture(scope="module")
def replay() -> Replay:
    return run_replay()


# -- missions, fence, rally ------------------------------------------------------------

_MISSION_KINDS = (
    "MISSION_COUNT",
    "MISSION_REQUEST_INT",
    "MISSION_REQUEST",
    "MISSION_ITEM_INT",
    "MISSION_ITEM",
    "MISSION_ACK",
)
_ITEM_FIELDS = (
    "seq",
    "frame",
    "command",
    "current",
    "autocontinue",
    "param1",
    "param2",
    "param3",
    "param4",
    "x",
    "y",
    "z",
    "mission_type",
)


def _key_recorded(r: dict[str, Any]) -> tuple[Any, ...]:
    kind, f = r["type"], r["f"]
    if kind == "MISSION_COUNT":
        return (kind, f["count"], f["mission_type"], r["ext"]["opaque_id"])
    if kind == "MISSION_ACK":
        return (kind, f["type"], f["mission_type"], r["ext"]["opaque_id"])
    if kind.startswith("MISSION_REQUEST"):
        return (kind, f["seq"], f["mission_type"])
    values = [_num(f[n]) for n in _ITEM_FIELDS]
    return (kind, *(_same_nan(f32(v) if isinstance(v, float) else v) for v in values))


def _key_mock(m: Any) -> tuple[Any, ...]:
    kind = m.get_type()
    if kind == "MISSION_COUNT":
        return (kind, m.count, m.mission_type, ext(m, "<HBBBI")[4])
    if kind == "MISSION_ACK":
        return (kind, m.type, m.mission_type, ext(m, "<BBBBI")[4])
    if kind.startswith("MISSION_REQUEST"):
        return (kind, m.seq, m.mission_type)
    values = [getattr(m, n) for n in _ITEM_FIELDS]
    return (kind, *(_same_nan(f32(v) if isinstance(v, float) else v) for v in values))


def _same_nan(value: Any) -> Any:
    return "nan" if isinstance(value, float) and math.isnan(value) else value


def _runs(keys: list[tuple[Any, ...]]) -> tuple[list[tuple[Any, ...]], list[int]]:
    """Consecutive repeats collapsed (PX4's re-requests), with the length of each run."""
    out, lengths = [], []
    for key, group in itertools.groupby(keys):
        out.append(key)
        lengths.append(len(list(group)))
    return out, lengths


MISSION_STEPS = [
    name
    for name, _, _ in steps()
    if name.startswith(("mission_", "fence_", "rally_", "download_", "upload_", "item_"))
    or name in ("count_zero_clears", "clear_all")
]


@pytest.mark.parametrize("step", MISSION_STEPS)
def test_mission_protocol_answers_as_px4(replay: Replay, step: str) -> None:
    t0, t1 = window(step)
    expected = [
        _key_recorded(r)
        for r in RECORDS
        if r["dir"] == "px4->gcs" and r["type"] in _MISSION_KINDS and t0 <= r["t"] < t1
    ]
    got = [_key_mock(m) for t, m in replay.sent if m.get_type() in _MISSION_KINDS and t0 <= t < t1]
    exp_seq, exp_runs = _runs(expected)
    got_seq, got_runs = _runs(got)
    assert got_seq == exp_seq
    # PX4 re-asked every ~262 ms (250 ms + its loop); the mock every 250 ms + one step.
    for want, have in zip(exp_runs, got_runs, strict=True):
        assert abs(want - have) <= max(1, want // 10), (want, have)


def _texts(items: list[tuple[float, str]]) -> list[str]:
    return [text.rstrip("\t") for _, text in items]


@pytest.mark.parametrize("step", MISSION_STEPS)
def test_mission_statustexts_as_px4(replay: Replay, step: str) -> None:
    t0, t1 = window(step)
    expected = _texts([(r["t"], r["f"]["text"]) for r in px4_said("STATUSTEXT", t0, t1)])
    expected = [t for t in expected if not t.startswith("RTL:")]  # the navigator's, below
    got = _texts([(t, m.text) for t, m in replay.timed("STATUSTEXT", t0, t1)])
    assert got == expected


def test_upload_timeout_timing_as_px4(replay: Replay) -> None:
    """Re-requests every 250 ms, "Operation timeout" 5 s after the ground station's last
    message that counts: in an upload the last item, after an empty download it never
    acknowledged the MISSION_REQUEST_LIST (the refused upload in between does not count)."""
    for step, counted in (
        ("upload_timeout", "MISSION_ITEM_INT"),
        ("mission_empty_no_ack", "MISSION_REQUEST_LIST"),
    ):
        t0, t1 = window(step)
        last_in = max(
            r["t"]
            for r in RECORDS
            if r["dir"] == "gcs->px4" and t0 <= r["t"] < t1 and r["type"] == counted
        )
        px4_t = [r["t"] for r in px4_said("STATUSTEXT", t0, t1) if "timeout" in r["f"]["text"]]
        mock_t = [t for t, m in replay.timed("STATUSTEXT", t0, t1) if "timeout" in m.text]
        assert len(px4_t) == len(mock_t) == 1
        assert px4_t[0] - last_in == pytest.approx(5.05, abs=0.03)
        assert mock_t[0] == pytest.approx(px4_t[0], abs=0.03)


def test_mission_current_follows_px4(replay: Replay) -> None:
    """seq, total, mission state and mode, and the mission / fence / rally ids, at each time
    PX4 sent MISSION_CURRENT (the 1 Hz ticks of the two fall at different times)."""
    # Up to the take-off: then mission_mode follows the mode (1 in TAKEOFF and LAND), and
    # when TAKEOFF ends is the flight model's business (test_mock_modes_px4.py).
    t0, t1 = window("mission_empty_no_ack")[0], window("takeoff_with_altitude")[0]
    # Within 0.25 s of an accepted upload the navigator's report of the new current item
    # (0.13-0.20 s on PX4, 0.15 s in the mock) may or may not have come.
    acks = [r["t"] for r in px4_said("MISSION_ACK", t0, t1) if r["f"]["type"] == 0]

    def settled(t: float) -> bool:
        return not any(0.0 <= t - a < 0.25 for a in acks)

    expected = [
        (r["t"], tuple(r["ext"].values()))
        for r in px4_said("MISSION_CURRENT", t0, t1)
        if settled(r["t"])
    ]
    got = [(t, state) for t, state in replay.current_at_px4_times if t0 <= t < t1 and settled(t)]
    assert got == expected
    assert len({state for _, state in expected}) >= 9  # empty, lists, ids, cleared, modes


def test_mission_current_sent_when_a_new_mission_starts(replay: Replay) -> None:
    """PX4 sends MISSION_CURRENT 0.2 s after an upload (its navigator reports the new
    current item), besides its 1 Hz."""
    for step in ("mission_upload", "upload_out_of_sequence"):
        t0, t1 = window(step)
        ack_t = next(r["t"] for r in px4_said("MISSION_ACK", t0, t1) if r["f"]["type"] == 0)
        px4_t = px4_said("MISSION_CURRENT", ack_t, ack_t + 1.0)[0]["t"]
        mock_t = replay.timed("MISSION_CURRENT", ack_t, ack_t + 1.0)[0][0]
        assert 0.1 < px4_t - ack_t < 0.25
        assert mock_t == pytest.approx(px4_t, abs=0.06)


def test_mission_requests_are_addressed_as_px4_checks() -> None:
    """PX4 answers only requests for its own system id (not 0), to component 1, 190
    (MAV_COMP_ID_MISSIONPLANNER) or 0."""
    core = AutopilotCore(MockConfig(sysid=PX4_SYSID, onboard=None, gcs=None), t0_s=0.0)
    answered = []
    for target in ((PX4_SYSID, 1), (PX4_SYSID, 190), (PX4_SYSID, 0), (0, 1), (7, 1), (3, 2)):
        core.pop_outgoing()
        msg = mavlink.MAVLink_mission_request_list_message(*target, 0)
        msg.pack(mavlink.MAVLink(None, srcSystem=GCS[0], srcComponent=GCS[1]))
        core.receive(msg, 0.0)
        replies = [o.msg for o in core.pop_outgoing() if o.msg.get_type() == "MISSION_COUNT"]
        answered.append(len(replies))
        if replies:
            ack = mavlink.MAVLink_mission_ack_message(PX4_SYSID, 1, 0, 0)
            ack.pack(mavlink.MAVLink(None, srcSystem=GCS[0], srcComponent=GCS[1]))
            core.receive(ack, 0.0)
    assert answered == [1, 1, 1, 0, 0, 0]


# -- parameters ------------------------------------------------------------------------


def _param_answers(
    kinds: tuple[str, ...], t0: float, t1: float, recorded: bool, rp: Replay
) -> list[tuple[Any, ...]]:
    out: list[tuple[Any, ...]] = []
    if recorded:
        for r in RECORDS:
            if r["dir"] == "px4->gcs" and r["type"] in kinds and t0 <= r["t"] < t1:
                out.append(_param_key(r["type"], r["f"]))
    else:
        for t, m in rp.sent:
            if m.get_type() in kinds and t0 <= t < t1:
                out.append(_param_key(m.get_type(), m.to_dict()))
    return out


def _param_key(kind: str, f: dict[str, Any]) -> tuple[Any, ...]:
    if kind == "PARAM_ERROR":
        # PX4 leaves the field not used as the identifier uninitialised (the mock: -1, "").
        name = f["param_id"]
        ident = name if name and name.replace("_", "").isalnum() else f["param_index"]
        return (kind, ident, f["error"])
    name = f["param_id"]
    if f["param_index"] == 0:
        return (kind, "index 0")  # each one's first parameter
    if name == "_HASH_CHECK":
        return (kind, name, f["param_type"])
    return (kind, name, f["param_value"], f["param_type"])


def test_param_errors_as_px4(replay: Replay) -> None:
    t0, t1 = window("params")
    kinds = ("PARAM_VALUE", "PARAM_ERROR")
    expected = _param_answers(kinds, t0, t1, True, replay)
    assert ("PARAM_ERROR", "NO_SUCH_PARAM", 1) in expected  # PX4 answers, and fast
    assert _param_answers(kinds, t0, t1, False, replay) == expected


# -- MAVLink FTP -----------------------------------------------------------------------


def _ftp_key(ftp: dict[str, Any]) -> tuple[Any, ...]:
    listing = ftp["req_opcode"] == 3 and ftp["opcode"] == 128
    data = "<listing>" if listing else ftp["data"]
    return (
        ftp["seq"],
        ftp["session"],
        ftp["opcode"],
        ftp["req_opcode"],
        ftp["offset"],
        None if listing else ftp["size"],
        data,
    )


def test_ftp_answers_as_px4(replay: Replay) -> None:
    from coaa_offboard.mock.ftp import FtpPayload

    t0, t1 = window("ftp", "ftp_listing_root")
    expected = [_ftp_key(r["ftp"]) for r in px4_said("FILE_TRANSFER_PROTOCOL", t0, t1 + 0.01)]
    got = []
    for m in replay.of("FILE_TRANSFER_PROTOCOL", t0, t1 + 0.01):
        p = FtpPayload.decode(m.payload)
        fields = {
            "seq": p.seq,
            "session": p.session,
            "opcode": p.opcode,
            "size": p.size,
            "req_opcode": p.req_opcode,
            "offset": p.offset,
            "data": p.data.hex(),
        }
        got.append(_ftp_key(fields))
    assert len(expected) == 14
    # The listing of "/" is of each one's own tree (PX4: its working directory).
    assert got == expected


def test_ftp_listing_is_well_formed(replay: Replay) -> None:
    from coaa_offboard.mock.ftp import FtpPayload

    t0, t1 = window("ftp", "ftp_listing_root")
    listings = [FtpPayload.decode(m.payload) for m in replay.of("FILE_TRANSFER_PROTOCOL", t0, t1)]
    (listing,) = [p for p in listings if p.req_opcode == 3 and p.opcode == 128]
    entries = listing.data.rstrip(b"\0").split(b"\0")
    assert entries == [b"Detc"]  # the mock's tree holds /etc/init.d-posix/rcS
    px4 = next(
        r["ftp"]
        for r in px4_said("FILE_TRANSFER_PROTOCOL", t0, t1)
        if r["ftp"]["req_opcode"] == 3 and r["ftp"]["opcode"] == 128
    )
    px4_entries = bytes.fromhex(px4["data"]).rstrip(b"\0").split(b"\0")
    # Files as "F<name>\t<size>", directories "D<name>", anything else (PX4's "etc" is a
    # symbolic link) a bare "S".
    assert all(e[:1] in (b"D", b"F") or e == b"S" for e in px4_entries)
    assert all(len(e.split(b"\t")) == 2 for e in px4_entries if e[:1] == b"F")
    assert b"Dlog" in px4_entries


# -- message intervals, REQUEST_MESSAGE, commands --------------------------------------

# Commands whose answers differ on purpose (docs/mock_px4.md): messages the mock does not
# have (PROTOCOL_VERSION 300, COMPONENT_INFORMATION 395, COMPONENT_METADATA 397,
# AVAILABLE_MODES 435, ALTITUDE 141, which PX4 can stream on request).
_NOT_MODELLED_IDS = {300.0, 395.0, 397.0, 435.0, 141.0}


def _commands(t0: float, t1: float) -> list[tuple[float, dict[str, Any]]]:
    return [
        (r["t"], r["f"])
        for r in RECORDS
        if r["dir"] == "gcs->px4" and r["type"] == "COMMAND_LONG" and t0 <= r["t"] < t1
    ]


@pytest.mark.parametrize(
    "step", ["identify", "get_message_interval", "request_message", "set_message_interval"]
)
def test_command_answers_as_px4(replay: Replay, step: str) -> None:
    t0, t1 = window(step)
    compared = 0
    for t, f in _commands(t0, t1):
        if f["command"] == 519 or (
            f["command"] in (510, 511, 512) and _num(f["param1"]) in _NOT_MODELLED_IDS
        ):
            continue
        nxt = t + 0.25
        px4_acks = [
            r["f"]["result"]
            for r in px4_said("COMMAND_ACK", t, nxt)
            if r["f"]["command"] == f["command"]
        ]
        mock_acks = [
            m.result for m in replay.of("COMMAND_ACK", t, nxt) if m.command == f["command"]
        ]
        assert mock_acks == px4_acks, f
        px4_iv = [
            (r["f"]["message_id"], r["f"]["interval_us"])
            for r in px4_said("MESSAGE_INTERVAL", t, nxt)
        ]
        mock_iv = [(m.message_id, m.interval_us) for m in replay.of("MESSAGE_INTERVAL", t, nxt)]
        assert mock_iv == px4_iv, f
        compared += 1
    assert compared >= 3


def test_requested_message_comes_before_its_ack(replay: Replay) -> None:
    """REQUEST_MESSAGE and GET_HOME_POSITION: PX4 sends the message, then the ACK."""
    t0, t1 = window("request_message")
    wanted = {242.0: "HOME_POSITION", 49.0: "GPS_GLOBAL_ORIGIN", 244.0: "MESSAGE_INTERVAL"}
    checked = 0
    for t, f in _commands(t0, t1):
        name = wanted.get(_num(f["param1"])) if f["command"] == 512 else None
        if f["command"] == 410:
            name = "HOME_POSITION"
        if name is None:
            continue
        px4 = [
            r["type"]
            for r in RECORDS
            if r["dir"] == "px4->gcs"
            and t <= r["t"] < t + 0.25
            and r["type"] in (name, "COMMAND_ACK")
        ]
        mock = [
            m.get_type()
            for tm, m in replay.sent
            if t <= tm < t + 0.25 and m.get_type() in (name, "COMMAND_ACK")
        ]
        if name == "HOME_POSITION":  # also PX4's 0.5 Hz stream: only the pair's order
            px4, mock = px4[:2], mock[:2]
        assert mock == px4, (f, px4)
        checked += 1
    assert checked >= 3


@pytest.mark.parametrize("name", ["vfr_hud_5hz", "vfr_hud_disabled", "vfr_hud_default"])
def test_set_message_interval_changes_the_rate_as_px4(replay: Replay, name: str) -> None:
    summary = next(r for r in RECORDS if r["type"] == "STREAM_RATES" and r["f"]["name"] == name)
    window_s = summary["f"]["window_s"]
    t1 = summary["t"]
    px4_hz = summary["f"]["rates_hz"]["gcs"].get("VFR_HUD", 0.0)
    mock_hz = len(replay.of("VFR_HUD", t1 - window_s, t1)) / window_s
    assert mock_hz == pytest.approx(px4_hz, abs=1.0 / window_s + 0.01)


# -- SET_MODE, streams, take-off -------------------------------------------------------


def test_set_mode_message_as_px4(replay: Replay) -> None:
    t0, t1 = window("set_mode")
    px4 = [(r["f"]["command"], r["f"]["result"]) for r in px4_said("COMMAND_ACK", t0, t1)]
    mock = [(m.command, m.result) for m in replay.of("COMMAND_ACK", t0, t1)]
    assert mock == px4 == [(176, 0), (176, 0), (176, 1), (176, 1)]
    px4_text = [r["f"]["text"].rstrip("\t") for r in px4_said("STATUSTEXT", t0, t1)]
    assert [m.text.rstrip("\t") for m in replay.of("STATUSTEXT", t0, t1)] == [
        t for t in px4_text if t.startswith("Unsupported")
    ]
    px4_modes = [
        k
        for k, _ in itertools.groupby(r["f"]["custom_mode"] for r in px4_said("HEARTBEAT", t0, t1))
    ]
    mock_modes = [
        k for k, _ in itertools.groupby(m.custom_mode for m in replay.of("HEARTBEAT", t0, t1))
    ]
    assert mock_modes == px4_modes


def test_vfr_hud_mission_current_current_mode_streams(replay: Replay) -> None:
    defaults = MockConfig().stream_rates_hz
    summary = next(r for r in RECORDS if r["type"] == "STREAM_RATES")["f"]["rates_hz"]
    for name in ("VFR_HUD", "MISSION_CURRENT", "CURRENT_MODE"):
        assert defaults[name] == pytest.approx(summary["gcs"][name], abs=0.15), name
    t0, t1 = window("streams_idle")
    hud = replay.of("VFR_HUD", t0, t1)[-1]
    px4_hud = px4_said("VFR_HUD", t0, t1)[-1]["f"]
    assert math.isnan(hud.airspeed) and px4_hud["airspeed"] == "nan"
    assert hud.throttle == px4_hud["throttle"] == 0
    modes = {(m.standard_mode, m.custom_mode) for m in replay.of("CURRENT_MODE")}
    px4_modes = {
        (r["f"]["standard_mode"], r["f"]["custom_mode"])
        for r in RECORDS
        if r["type"] == "CURRENT_MODE"
    }
    assert (0, 50593792) in modes & px4_modes  # HOLD
    assert (1, 196608) in modes & px4_modes  # POSCTL, from SET_MODE


def test_current_mode_intends_offboard_during_the_offboard_loss_failsafe() -> None:
    """CURRENT_MODE's intended mode is the user's during a failsafe: in PX4 SITL's recorded
    MAVSDK flight (flight_protocol_trace.jsonl, the source of tests/data/mock's excerpt) PX4
    sent (5, RTL, OFFBOARD) after the offboard loss, and (0, HOLD, HOLD) once stopped."""
    core = AutopilotCore(MockConfig(ready_after_s=1.0, onboard=None, gcs=None), t0_s=0.0)
    enc = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    nan = float("nan")
    sent: list[Any] = []

    def cmd(command: int, *p: float) -> None:
        msg = mavlink.MAVLink_command_long_message(1, 1, command, 0, *p, *[nan] * (7 - len(p)))
        msg.pack(enc)
        core.receive(msg, core.t_s)

    def run(seconds: float, setpoints: bool = False) -> None:
        end = core.t_s + seconds
        while core.t_s < end - 1e-9:
            if setpoints:
                sp = mavlink.MAVLink_set_position_target_local_ned_message(
                    0, 1, 1, 1, 2503, nan, nan, nan, 1.0, 0.0, 0.0, nan, nan, nan, 0.0, nan
                )
                sp.pack(enc)
                core.receive(sp, core.t_s)
            core.step(core.t_s + 0.05)
            sent.extend(o.msg for o in core.pop_outgoing())

    run(1.5)
    cmd(400, 1.0)
    cmd(22)
    run(15.0)
    run(1.0, setpoints=True)
    cmd(176, 129.0, 6.0, 0.0)
    run(3.0, setpoints=True)
    modes = [
        (m.standard_mode, m.custom_mode, m.intended_custom_mode)
        for m in sent
        if m.get_type() == "CURRENT_MODE"
    ]
    assert modes[-1] == (0, 393216, 393216)  # OFFBOARD
    run(4.0)  # the setpoints stop: failsafe 1.04 s later, RTL
    modes = [
        (m.standard_mode, m.custom_mode, m.intended_custom_mode)
        for m in sent
        if m.get_type() == "CURRENT_MODE"
    ]
    assert modes[-1] == (5, 84148224, 393216)


def test_takeoff_with_altitude_keeps_mis_takeoff_alt(replay: Replay) -> None:
    t0, t1 = window("takeoff_disarmed", "land")
    t1 = RECORDS[-1]["t"]
    px4 = [
        r["f"]["param_value"]
        for r in px4_said("PARAM_VALUE", t0, t1)
        if r["f"]["param_id"] == "MIS_TAKEOFF_ALT"
    ]
    mock = [
        m.param_value for m in replay.of("PARAM_VALUE", t0, t1) if m.param_id == "MIS_TAKEOFF_ALT"
    ]
    assert px4 == [3.0, 3.0, 3.0]  # set to 3 in the params step; param7 asked for 4 m
    assert mock == px4
