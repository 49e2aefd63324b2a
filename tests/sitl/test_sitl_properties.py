"""Property tests (hypothesis) for the SITL's FTP server and onboard table parser (issue 12).

FTP: arbitrary payloads and request sequences from several senders -> a NAK or a correct
answer, never an exception; the protected channel map intact after every request; sessions
bounded per sender and touched only by their owner. Table parser: arbitrary bytes and mutated
real tables -> TableRejected or a table that keeps every limit. Bounded and derandomized.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from manoeuvre_lib import load_catalogue, render_table
from protocol.ftp import MAX_DATA_SIZE, FtpErrorCode, FtpPayload, Opcode
from protocol.mavlink import mavlink, new_codec
from protocol.player import CHANNEL_MAP_PATH
from sim_bridge.autopilot.ftp_server import MAX_SESSIONS_PER_CLIENT, MAX_SESSIONS_PER_PEER, FtpServer
from sim_bridge.autopilot.table import TableLimits, TableRejected, parse_and_verify
from sim_bridge.autopilot.vfs import VirtualFilesystem

PROPERTY = settings(max_examples=100, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
PUBLISHED = json.dumps({"version": 1, "arrays": []}).encode()
_PATHS = ["/", "/hapgs", CHANNEL_MAP_PATH, "/hapgs/manoeuvre.csv", "/hapgs/x", "/a", "/a/b", "/hapgs/../hapgs",
          "//hapgs//channel_map.json", "/hapgs/./channel_map.json", "/a/../hapgs", "", "\0", "/h\u00e9", "/hapgs/"]
_SENDERS = [(("127.0.0.1", 1000), 255, 190), (("127.0.0.1", 1000), 255, 191), (("127.0.0.1", 2000), 255, 190)]


def _path_bytes(draw) -> bytes:
    first = draw(st.sampled_from(_PATHS)).encode("utf-8")
    if draw(st.booleans()):
        return first + b"\0" + draw(st.sampled_from(_PATHS)).encode("utf-8")  # Rename's old\0new
    return first


@st.composite
def ftp_request(draw) -> FtpPayload:
    """Mostly plausible requests (any opcode, small sessions, real paths), some pure noise."""
    if draw(st.integers(0, 9)) == 0:
        raw = draw(st.binary(min_size=12, max_size=251))
        return FtpPayload.unpack(raw)
    opcode = draw(st.one_of(st.sampled_from(list(Opcode)), st.integers(0, 255)))
    data = _path_bytes(draw) if draw(st.booleans()) else draw(st.binary(max_size=MAX_DATA_SIZE))
    size = draw(st.one_of(st.just(len(data)), st.integers(0, 255)))
    return FtpPayload(seq_number=draw(st.integers(0, 0xFFFF)), session=draw(st.integers(0, 9)), opcode=opcode,
                      size=size, offset=draw(st.one_of(st.integers(0, 300), st.integers(0, 2**32 - 1))),
                      data=data[:MAX_DATA_SIZE])


def _server() -> FtpServer:
    vfs = VirtualFilesystem(capacity_bytes=64 * 1024)
    vfs.mkdir("/hapgs")
    vfs.write_file(CHANNEL_MAP_PATH, PUBLISHED, protected=True)
    return FtpServer(vfs)


@PROPERTY
@given(st.lists(st.tuples(st.integers(0, len(_SENDERS) - 1), ftp_request()), min_size=1, max_size=40))
def test_any_request_sequence_from_several_senders(requests):
    server = _server()
    for index, request in requests:
        client = _SENDERS[index]
        before = {i: (s.owner, s.path) for i, s in server._sessions.items()}  # noqa: SLF001
        replies = server.handle(request, client=client, peer=client[0])
        assert replies, "every request is answered"
        for number, reply in enumerate(replies):
            assert reply.opcode in (Opcode.ACK, Opcode.NAK) and reply.req_opcode == request.opcode
            assert len(reply.data) <= MAX_DATA_SIZE and reply.pack()
            if reply.opcode == Opcode.NAK:
                assert reply.data and reply.data[0] in {int(c) for c in FtpErrorCode}
            if request.opcode != Opcode.BURST_READ_FILE:
                assert reply.seq_number == (request.seq_number + 1) & 0xFFFF
            else:
                assert reply.seq_number == (request.seq_number + 1 + number) & 0xFFFF
        server.vfs.check_protected()
        assert server.vfs.read(CHANNEL_MAP_PATH) == PUBLISHED
        sessions = server._sessions  # noqa: SLF001
        for sender in _SENDERS:
            assert len(server.sessions_of(sender)) <= MAX_SESSIONS_PER_CLIENT
        for peer in {s[0] for s in _SENDERS}:
            assert sum(1 for s in sessions.values() if s.peer == peer) <= MAX_SESSIONS_PER_PEER
        # another sender's sessions are never closed or changed by this request
        for session_id, (owner, path) in before.items():
            if owner != client:
                assert session_id in sessions and sessions[session_id].owner == owner
    assert server.counters["protection_violations"] == 0


@PROPERTY
@given(st.lists(st.tuples(st.integers(0, 2), st.binary(max_size=251)), max_size=20))
def test_ftp_payloads_of_any_bytes_through_the_vehicle(payloads):
    """Raw FILE_TRANSFER_PROTOCOL payloads through VehicleCore.receive: counted, answered, no exception."""
    from sim_bridge.autopilot.vehicle import VehicleCore
    from sim_bridge.model import FlexibleHapSim

    core = _core(VehicleCore, FlexibleHapSim)
    published = core.vfs.read(CHANNEL_MAP_PATH)
    codec = new_codec(255, 190)
    for peer, payload in payloads:
        msg = mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, list(payload.ljust(251, b"\0")))
        core.receive(bytes(msg.pack(codec)), peer=("127.0.0.1", 5000 + peer))
    core.take_output()
    assert core.counters["rx_handler_error"] == 0
    assert core.vfs.read(CHANNEL_MAP_PATH) == published


_CORE = {}


def _core(vehicle_core, sim):
    """One vehicle for the whole test (a flight model is slow to build), its FTP state reset."""
    if "core" not in _CORE:
        _CORE["core"] = vehicle_core(sim(dt_s=0.01, seed=0, turbulence=False))
    core = _CORE["core"]
    core.ftp._sessions.clear()  # noqa: SLF001
    core.ftp._memory.clear()  # noqa: SLF001
    core.counters.clear()
    return core


# ---------------------------------------------------------------- onboard table parser
LIMITS = TableLimits()
_VALID = render_table(load_catalogue()["stab-doublet-down"].spec).to_file_bytes()


def _check_accepted(table, data: bytes) -> None:
    """An accepted table keeps every limit the player promises (docs/protocol.md)."""
    u = table.deflections_deg
    assert u.ndim == 2 and u.shape[1] == 3 and u.shape[0] >= 2 and np.isfinite(u).all()
    assert not u[0].any() and not u[-1].any()
    steps = np.abs(np.diff(u, axis=0))
    assert steps.max(initial=0.0) <= LIMITS.rate_limit_deg_s / LIMITS.loop_hz + 1e-6
    assert np.abs(u).max() <= 15.0 + 1e-9
    assert len(data) <= LIMITS.max_bytes and table.rate_hz == LIMITS.loop_hz


@st.composite
def mutated_table(draw) -> bytes:
    lines = _VALID.decode().split("\n")
    for _ in range(draw(st.integers(1, 4))):
        at = draw(st.integers(0, len(lines) - 1))
        action = draw(st.sampled_from(["number"] * 6 + ["delete", "duplicate", "replace", "garbage", "swap"]))
        if action == "delete":
            del lines[at]
        elif action == "duplicate":
            lines.insert(at, lines[at])
        elif action == "replace":
            lines[at] = draw(st.text(max_size=60))
        elif action == "number":
            cells = lines[at].split(",")
            cells[draw(st.integers(0, len(cells) - 1))] = draw(st.one_of(st.sampled_from(
                ["nan", "inf", "-inf", "1e309", "-0", "0x10", "1_0", "", " ", "30", "-15.000001", "1e-300"]),
                st.floats(-20, 20).map(lambda v: f"{v:.6f}")))
            lines[at] = ",".join(cells)
        elif action == "garbage":
            lines.insert(at, draw(st.text(alphabet="#:,.0123456789abc\t\r ", max_size=30)))
        elif action == "swap" and len(lines) > 1:
            other = draw(st.integers(0, len(lines) - 1))
            lines[at], lines[other] = lines[other], lines[at]
        if not lines:
            lines = [""]
    text = "\n".join(lines)
    if draw(st.booleans()):
        # as a careful forger would: the table's own hash and sample count made to match the rows,
        # so that the rate and position checks are what must refuse it
        head, sep, body = text.partition("\nt_s,")
        if sep:
            body = "t_s," + body
            rows = [line for line in body.splitlines()[1:] if line.strip()]
            fixed = []
            for line in head.split("\n"):
                if line.startswith("# table_sha256:"):
                    line = "# table_sha256: " + hashlib.sha256(body.encode("utf-8", "surrogatepass")).hexdigest()
                elif line.startswith("# samples:"):
                    line = f"# samples: {len(rows)}"
                fixed.append(line)
            text = "\n".join(fixed) + "\n" + body
    return text.encode("utf-8", "surrogatepass")


@PROPERTY
@given(st.one_of(st.binary(max_size=2000), mutated_table()))
def test_table_parser_refuses_with_a_reason_or_accepts_within_limits(data):
    try:
        table = parse_and_verify(data, LIMITS)
    except TableRejected as exc:
        assert int(exc.reason) in (4, 5, 6, 7) and str(exc)  # FORMAT, RATE_LIMIT, POSITION_LIMIT, TOO_LARGE
        event(f"refused: {exc.reason.name}")
        return
    event("accepted")
    _check_accepted(table, data)


def test_the_unmutated_table_is_accepted():
    _check_accepted(parse_and_verify(_VALID, LIMITS), _VALID)
