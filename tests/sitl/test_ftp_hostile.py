"""Issue 12: the SITL's FTP server and its replies when more than one peer talks to it.

- The read-only channel map cannot be replaced by any sequence of FTP operations (rename the
  directory, recreate it, create/write a forged map, move files over it, ...).
- FTP sessions belong to the client that opened them; ResetSessions and exhaustion stay local.
- Replies meant for one peer (FTP, COMMAND_ACK, PARAM_VALUE answers, TIMESYNC, REQUEST_MESSAGE)
  reach that peer only.

Every peer is a real UDP socket on loopback with its own port; the vehicle runs in lockstep.
"""

from __future__ import annotations

import json

import pytest

from protocol.ftp import FtpErrorCode, FtpPayload, Opcode
from protocol.mavlink import mavlink
from protocol.player import CHANNEL_MAP_PATH
from sim_bridge.autopilot.vfs import VirtualFilesystem
from telemetry.ftp import FtpClient, FtpError
from tests.sitl.gcs_link import PymavlinkLink

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def two_peers(vehicle_factory):
    """A vehicle on udpin and two ground stations on their own UDP ports (same MAVLink ids)."""
    vehicle = vehicle_factory("udpin:127.0.0.1:0", lockstep=True)
    peers = [PymavlinkLink(f"udpout:127.0.0.1:{vehicle.local_address[1]}") for _ in range(2)]
    for peer in peers:
        peer.heartbeat()
        peer.barrier()  # the vehicle has heard it
    yield vehicle, peers
    for peer in peers:
        peer.close()


def _raw(gcs, payload: FtpPayload) -> list[FtpPayload]:
    """Send one FTP request; return every FTP reply that reached ``gcs`` before its barrier."""
    since = gcs.count("FILE_TRANSFER_PROTOCOL")
    gcs.send(mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, payload.pack()))
    gcs.barrier()
    return [FtpPayload.unpack(m.payload) for m in gcs.messages("FILE_TRANSFER_PROTOCOL")[since:]]


def _open_ro(gcs, seq: int, path: bytes = CHANNEL_MAP_PATH.encode()) -> FtpPayload:
    [reply] = _raw(gcs, FtpPayload(seq_number=seq, opcode=Opcode.OPEN_FILE_RO, size=len(path), data=path))
    return reply


# ---------------------------------------------------------------- protected channel map
def test_the_channel_map_cannot_be_forged_by_moving_its_directory(two_peers):
    vehicle, (gcs, _other) = two_peers
    original = vehicle.core.vfs.read(CHANNEL_MAP_PATH)
    forged = json.dumps({"version": 1, "arrays": []}).encode()
    with FtpClient(gcs, timeout_s=0.5) as ftp:
        # the attack of the issue, step by step: each step is refused with FILE_PROTECTED
        with pytest.raises(FtpError) as moved:
            ftp.rename("/hapgs", "/hapgs_old")
        assert moved.value.error == "FILE_PROTECTED"
        with pytest.raises(FtpError) as exists:
            ftp.mkdir("/hapgs")
        assert exists.value.error == "FILE_EXISTS"
        for attempt in (lambda: ftp.upload(CHANNEL_MAP_PATH, forged),  # CreateFile over it
                        lambda: ftp.remove(CHANNEL_MAP_PATH),
                        lambda: ftp.truncate(CHANNEL_MAP_PATH, 0),
                        lambda: ftp.rmdir("/hapgs"),
                        lambda: ftp.rename(CHANNEL_MAP_PATH, "/elsewhere.json"),
                        lambda: ftp.rename("/hapgs", "/hapgs/sub"),
                        lambda: ftp.rename("/", "/root")):
            with pytest.raises(FtpError) as refused:
                attempt()
            assert refused.value.error in ("FILE_PROTECTED", "FAIL_ERRNO", "FILE_EXISTS"), refused.value
        # a forged file moved onto the protected path, directly or through ".."
        ftp.upload("/forged.json", forged)
        for target in (CHANNEL_MAP_PATH, "/x/../hapgs/channel_map.json", "//hapgs///channel_map.json"):
            with pytest.raises(FtpError) as over:
                ftp.rename("/forged.json", target)
            assert over.value.error == "FILE_PROTECTED"
        # writing through a write session opened on the protected path is impossible too
        [nak] = _raw(gcs, FtpPayload(seq_number=900, opcode=Opcode.OPEN_FILE_WO, size=len(CHANNEL_MAP_PATH),
                                     data=CHANNEL_MAP_PATH.encode()))
        assert nak.opcode == Opcode.NAK and nak.error_code == FtpErrorCode.FILE_PROTECTED
        # other files under /hapgs stay usable (uploads of tables go there)
        ftp.upload("/hapgs/table_0.csv", b"t_s,stab\n")
        ftp.rename("/hapgs/table_0.csv", "/hapgs/table_1.csv")
        ftp.remove("/hapgs/table_1.csv")
        assert ftp.download(CHANNEL_MAP_PATH) == original
    assert vehicle.core.vfs.read(CHANNEL_MAP_PATH) == original
    assert vehicle.core.ftp.counters["protection_violations"] == 0


def test_vfs_protection_is_by_resolved_path():
    vfs = VirtualFilesystem()
    vfs.mkdir("/a")
    vfs.mkdir("/a/b")
    vfs.write_file("/a/b/keep.json", b"real", protected=True)
    vfs.write_file("/a/other.bin", b"x")
    for change in (lambda: vfs.rename("/a", "/z"), lambda: vfs.rename("/a/b", "/a/c"),
                   lambda: vfs.rmdir("/a/b"), lambda: vfs.remove("/a/b/keep.json"),
                   lambda: vfs.create("/a/b/keep.json"), lambda: vfs.open_for_write("/a/./b/keep.json"),
                   lambda: vfs.write_at("/a/b/keep.json", 0, b"fake"), lambda: vfs.truncate("/a/b/keep.json", 1),
                   lambda: vfs.rename("/a/other.bin", "/a/b/keep.json"),
                   lambda: vfs.rename("/a/b/keep.json", "/a/moved.json")):
        with pytest.raises(PermissionError):
            change()
        vfs.check_protected()
    assert vfs.read("/a/b/keep.json") == b"real"
    assert vfs.is_protected("/a") and vfs.is_protected("/a/b/keep.json") and not vfs.is_protected("/a/other.bin")
    vfs.rename("/a/other.bin", "/a/b/new.bin")  # beside a protected file, changes are fine
    vfs.remove("/a/b/new.bin")


# ---------------------------------------------------------------- sessions per client
def test_sessions_belong_to_the_client_that_opened_them(two_peers):
    vehicle, (alice, mallory) = two_peers
    opened = _open_ro(alice, 10)
    assert opened.opcode == Opcode.ACK
    session = opened.session
    # the other peer (same sysid/compid, another UDP port) can neither read nor close it ...
    [read] = _raw(mallory, FtpPayload(seq_number=20, session=session, opcode=Opcode.READ_FILE, size=10))
    assert read.opcode == Opcode.NAK and read.error_code == FtpErrorCode.INVALID_SESSION
    [close] = _raw(mallory, FtpPayload(seq_number=22, session=session, opcode=Opcode.TERMINATE_SESSION))
    assert close.opcode == Opcode.NAK and close.error_code == FtpErrorCode.INVALID_SESSION
    # ... and its ResetSessions closes only its own sessions
    [reset] = _raw(mallory, FtpPayload(seq_number=24, opcode=Opcode.RESET_SESSIONS))
    assert reset.opcode == Opcode.ACK
    [still] = _raw(alice, FtpPayload(seq_number=11, session=session, opcode=Opcode.READ_FILE, size=10))
    assert still.opcode == Opcode.ACK and still.data == vehicle.core.vfs.read(CHANNEL_MAP_PATH)[:10]
    assert vehicle.core.ftp.counters["foreign_session"] == 2


def test_one_client_holding_every_session_does_not_starve_another(two_peers):
    vehicle, (hog, gcs) = two_peers
    replies = [_open_ro(hog, 100 + 2 * i) for i in range(6)]
    assert [r.opcode for r in replies[:4]] == [Opcode.ACK] * 4
    assert all(r.opcode == Opcode.NAK and r.error_code == FtpErrorCode.NO_SESSIONS_AVAILABLE for r in replies[4:])
    with FtpClient(gcs, timeout_s=0.5) as ftp:  # the real ground station still works
        assert ftp.download(CHANNEL_MAP_PATH) == vehicle.core.vfs.read(CHANNEL_MAP_PATH)
    assert vehicle.core.ftp.counters["sessions_refused"] == 2


def test_one_peer_cannot_exhaust_sessions_by_changing_its_ids(vehicle_factory):
    from protocol.mavlink import new_codec

    vehicle = vehicle_factory("udpin:127.0.0.1:0", lockstep=True)
    hog = PymavlinkLink(f"udpout:127.0.0.1:{vehicle.local_address[1]}")
    gcs = PymavlinkLink(f"udpout:127.0.0.1:{vehicle.local_address[1]}")
    try:
        hog.heartbeat()
        path = CHANNEL_MAP_PATH.encode()
        for compid in range(1, 40):  # 39 "clients" behind one UDP port, 4 sessions each
            codec = new_codec(200, compid)
            for seq in range(4):
                payload = FtpPayload(seq_number=seq, opcode=Opcode.OPEN_FILE_RO, size=len(path), data=path)
                hog.send_bytes(bytes(mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, payload.pack())
                                     .pack(codec)))
        hog.barrier()
        assert len(vehicle.core.ftp._sessions) <= 8  # noqa: SLF001 - the per-peer bound
        gcs.heartbeat()
        with FtpClient(gcs, timeout_s=0.5) as ftp:
            assert ftp.download(CHANNEL_MAP_PATH) == vehicle.core.vfs.read(CHANNEL_MAP_PATH)
    finally:
        hog.close()
        gcs.close()


# ---------------------------------------------------------------- replies to the requester only
def test_answers_go_to_the_requester_only(two_peers):
    vehicle, (asker, bystander) = two_peers
    bystander.clear()
    opened = _open_ro(asker, 300)
    assert opened.opcode == Opcode.ACK
    ack = asker.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    asker.wait_for("AUTOPILOT_VERSION", timeout_s=30)
    refused = asker.command(31011, 1)  # ARM with nothing verified: refused, with a STATUSTEXT
    assert refused.result == mavlink.MAV_RESULT_DENIED
    asker.send(mavlink.MAVLink_param_request_read_message(1, 1, b"HPG_VNE", -1))
    asker.wait_for("PARAM_VALUE", lambda m: m.param_id == "HPG_VNE", timeout_s=30)
    asker.send(mavlink.MAVLink_param_request_list_message(1, 1))
    asker.wait_for("PARAM_VALUE", lambda m: m.param_index == m.param_count - 1, timeout_s=30)
    asker.barrier()  # TIMESYNC, answered to the asker
    bystander.barrier()  # everything the vehicle sent the bystander before now has arrived
    for kind in ("FILE_TRANSFER_PROTOCOL", "COMMAND_ACK", "AUTOPILOT_VERSION", "PARAM_VALUE", "STATUSTEXT"):
        assert bystander.count(kind) == 0, (kind, bystander.messages(kind))
    assert len(bystander.messages("TIMESYNC")) == 1  # its own barrier's answer, not the asker's
    # a change everybody must know about still goes to everybody: the echo of a PARAM_SET
    asker.send(mavlink.MAVLink_param_set_message(1, 1, b"HPG_GCS_TMO", 4.0, mavlink.MAV_PARAM_TYPE_REAL32))
    echo = bystander.wait_for("PARAM_VALUE", lambda m: m.param_id == "HPG_GCS_TMO", timeout_s=30)
    assert echo.param_value == 4.0 and vehicle.core.params["HPG_GCS_TMO"] == 4.0
    # and so does telemetry
    vehicle.run_for(0.1)
    bystander.barrier()
    asker.barrier()  # each peer's own barrier: the CI run counted the asker's before its last datagrams arrived
    assert bystander.count("ATTITUDE") >= 5 and asker.count("ATTITUDE") >= 5


def test_command_retry_memory_is_per_peer(two_peers):
    """Peer B's retry (confirmation 1) of a command peer A just sent is executed, not answered
    from A's memory: the retry memory is keyed by peer too."""
    vehicle, (a, b) = two_peers
    ack_a = a.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 100_000)
    assert ack_a.result == mavlink.MAV_RESULT_ACCEPTED
    before = vehicle.core.counters["command_retries"]
    ack_b = b.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 100_000, confirmation=1)
    assert ack_b.result == mavlink.MAV_RESULT_ACCEPTED
    assert vehicle.core.counters["command_retries"] == before
