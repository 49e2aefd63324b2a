"""MAVLink FTP: our client against our server, raw protocol edge cases, and pymavlink's mavftp."""

from __future__ import annotations

import logging
import os
import random
import struct

import pytest

from protocol.ftp import MAX_DATA_SIZE, FtpErrorCode, FtpPayload, Opcode, ftp_crc32
from protocol.mavlink import mavlink
from telemetry.ftp import FtpClient, FtpError, FtpFileNotFound, FtpTimeout

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def ftp_setup(vehicle_factory, gcs_factory):
    vehicle = vehicle_factory("udpin:127.0.0.1:0", lockstep=True)
    gcs = gcs_factory(vehicle)
    client = FtpClient(gcs, timeout_s=0.5, retries=3)
    yield vehicle, gcs, client
    client.close()


@pytest.mark.parametrize("size", [0, 1, MAX_DATA_SIZE, MAX_DATA_SIZE + 1, 20_000])
def test_upload_download_crc_roundtrip(ftp_setup, size):
    vehicle, _gcs, ftp = ftp_setup
    data = random.Random(size).randbytes(size)
    assert ftp.upload("/hapgs/blob.bin", data) == ftp_crc32(data)
    assert vehicle.core.vfs.read("/hapgs/blob.bin") == data
    assert ftp.download("/hapgs/blob.bin") == data
    assert ftp.crc32("/hapgs/blob.bin") == ftp_crc32(data)


def test_download_without_burst(ftp_setup):
    _vehicle, gcs, _ftp = ftp_setup
    data = bytes(range(256)) * 10
    with FtpClient(gcs, timeout_s=0.5, burst=False) as plain:
        plain.upload("/hapgs/plain.bin", data)
        assert plain.download("/hapgs/plain.bin") == data


def test_directory_operations(ftp_setup):
    _vehicle, _gcs, ftp = ftp_setup
    ftp.mkdir("/logs")
    ftp.upload("/logs/a.txt", b"alpha")
    ftp.upload("/logs/b.txt", b"bravo!")
    ftp.mkdir("/logs/sub")
    entries = {e.name: e for e in ftp.list_directory("/logs")}
    assert entries["a.txt"].kind == "file" and entries["a.txt"].size == 5
    assert entries["b.txt"].size == 6 and entries["sub"].kind == "dir"
    root = {e.name for e in ftp.list_directory("/")}
    assert {"hapgs", "logs"} <= root
    assert any(e.name == "channel_map.json" for e in ftp.list_directory("/hapgs"))
    ftp.rename("/logs/a.txt", "/logs/c.txt")
    assert ftp.download("/logs/c.txt") == b"alpha"
    ftp.truncate("/logs/c.txt", 2)
    assert ftp.download("/logs/c.txt") == b"al"
    with pytest.raises(FtpError) as not_empty:
        ftp.rmdir("/logs")
    assert not_empty.value.error == "FAIL_ERRNO" and "REMOVE_DIRECTORY" in str(not_empty.value)
    for name in ("b.txt", "c.txt"):
        ftp.remove(f"/logs/{name}")
    ftp.rmdir("/logs/sub")
    ftp.rmdir("/logs")
    assert "logs" not in {e.name for e in ftp.list_directory("/")}
    with pytest.raises(FtpError) as exists:
        ftp.mkdir("/hapgs")
    assert exists.value.error == "FILE_EXISTS"


def test_many_entries_list_in_pages(ftp_setup):
    _vehicle, _gcs, ftp = ftp_setup
    ftp.mkdir("/many")
    names = [f"file_with_a_longish_name_{i:03d}.csv" for i in range(40)]
    for name in names:
        ftp.upload(f"/many/{name}", b"x")
    assert [e.name for e in ftp.list_directory("/many")] == sorted(names)


def test_naks_name_opcode_and_error(ftp_setup):
    _vehicle, _gcs, ftp = ftp_setup
    with pytest.raises(FtpFileNotFound) as missing:
        ftp.download("/hapgs/nope.csv")
    assert missing.value.opcode == "OPEN_FILE_RO" and missing.value.error == "FILE_NOT_FOUND"
    assert isinstance(missing.value, FileNotFoundError)
    with pytest.raises(FtpFileNotFound):
        ftp.crc32("/nope")
    with pytest.raises(FtpFileNotFound):
        ftp.remove("/nope")
    with pytest.raises(FtpFileNotFound):
        ftp.list_directory("/nope")
    with pytest.raises(FtpFileNotFound):
        ftp.upload("/no/such/dir/file", b"x")
    with pytest.raises(FtpError) as protected:
        ftp.upload("/hapgs/channel_map.json", b"{}")
    assert protected.value.error == "FILE_PROTECTED"
    with pytest.raises(FtpError) as protected_rm:
        ftp.remove("/hapgs/channel_map.json")
    assert protected_rm.value.error == "FILE_PROTECTED"


class RawFtp:
    """Hand-made FTP requests, to reach the corners a well-behaved client never visits."""

    def __init__(self, gcs):
        self.gcs = gcs

    def request(self, payload: FtpPayload, *, expect: int = 1, timeout_s: float = 2.0) -> list[FtpPayload]:
        """Send ``payload``; return the ``expect`` FTP messages that answer it."""
        since = self.gcs.count("FILE_TRANSFER_PROTOCOL")
        self.gcs.send(mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, payload.pack()))
        # the answer to a request sent after this one arrives after all of this one's answers,
        # so anything extra shows up as a failed length check, without guessing a delay
        self.gcs.barrier(timeout_s=timeout_s)
        return [FtpPayload.unpack(m.payload) for m in self.gcs.messages("FILE_TRANSFER_PROTOCOL")[since:]]


def test_raw_sequence_duplicates_and_bad_requests(ftp_setup):
    vehicle, gcs, ftp = ftp_setup
    ftp.upload("/hapgs/raw.bin", bytes(range(100)))
    raw = RawFtp(gcs)
    # out of sequence: a request with an unexpected seq is still answered (seq + 1)
    [reply] = raw.request(FtpPayload(seq_number=5000, opcode=Opcode.OPEN_FILE_RO, size=14, data=b"/hapgs/raw.bin"))
    assert reply.opcode == Opcode.ACK and reply.seq_number == 5001 and reply.req_opcode == Opcode.OPEN_FILE_RO
    session = reply.session
    assert struct.unpack("<I", reply.data[:4])[0] == 100
    read = FtpPayload(seq_number=5001, session=session, opcode=Opcode.READ_FILE, size=10, offset=20)
    [first] = raw.request(read)
    assert first.data == bytes(range(20, 30)) and first.offset == 20
    # a duplicate (retry after a lost answer) gets the same answer again, not a second execution
    before = vehicle.core.ftp.counters["duplicates"]
    [again] = raw.request(read)
    assert again == first and vehicle.core.ftp.counters["duplicates"] == before + 1
    [eof] = raw.request(FtpPayload(seq_number=5003, session=session, opcode=Opcode.READ_FILE, size=10, offset=100))
    assert eof.opcode == Opcode.NAK and eof.error_code == FtpErrorCode.EOF
    [burst_eof] = raw.request(FtpPayload(seq_number=5005, session=session, opcode=Opcode.BURST_READ_FILE,
                                         size=10, offset=200))
    assert burst_eof.error_code == FtpErrorCode.EOF
    burst = raw.request(FtpPayload(seq_number=5007, session=session, opcode=Opcode.BURST_READ_FILE, size=30),
                        expect=4)
    assert [b.offset for b in burst] == [0, 30, 60, 90] and [b.burst_complete for b in burst] == [0, 0, 0, 1]
    assert [b.seq_number for b in burst] == [5008, 5009, 5010, 5011]
    assert b"".join(b.data for b in burst) == bytes(range(100))
    [bad_session] = raw.request(FtpPayload(seq_number=6000, session=99, opcode=Opcode.READ_FILE, size=10))
    assert bad_session.opcode == Opcode.NAK and bad_session.error_code == FtpErrorCode.INVALID_SESSION
    [write_ro] = raw.request(FtpPayload(seq_number=6002, session=session, opcode=Opcode.WRITE_FILE, size=1,
                                        data=b"x"))
    assert write_ro.error_code == FtpErrorCode.INVALID_SESSION
    [unknown] = raw.request(FtpPayload(seq_number=6004, opcode=77))
    assert unknown.opcode == Opcode.NAK and unknown.error_code == FtpErrorCode.UNKNOWN_COMMAND
    [empty_path] = raw.request(FtpPayload(seq_number=6006, opcode=Opcode.REMOVE_FILE, size=0))
    assert empty_path.error_code == FtpErrorCode.INVALID_DATA_SIZE
    [oversize] = raw.request(FtpPayload(seq_number=6008, opcode=Opcode.REMOVE_FILE, size=250, data=b"a" * 239))
    assert oversize.error_code == FtpErrorCode.INVALID_DATA_SIZE
    # sessions run out, ResetSessions frees them
    for index in range(4):
        [opened] = raw.request(FtpPayload(seq_number=7000 + 2 * index, opcode=Opcode.OPEN_FILE_RO, size=14,
                                          data=b"/hapgs/raw.bin"))
    assert opened.opcode == Opcode.NAK and opened.error_code == FtpErrorCode.NO_SESSIONS_AVAILABLE
    [reset] = raw.request(FtpPayload(seq_number=7100, opcode=Opcode.RESET_SESSIONS))
    assert reset.opcode == Opcode.ACK
    [reopened] = raw.request(FtpPayload(seq_number=7102, opcode=Opcode.OPEN_FILE_RO, size=14, data=b"/hapgs/raw.bin"))
    assert reopened.opcode == Opcode.ACK
    assert vehicle.core.ftp.counters["out_of_sequence"] >= 1
    # the vehicle keeps serving our own client afterwards
    assert ftp.download("/hapgs/raw.bin") == bytes(range(100))


def test_client_times_out_on_silent_server(vehicle_factory, gcs_factory):
    vehicle = vehicle_factory(lockstep=True)
    gcs = gcs_factory(vehicle)
    with FtpClient(gcs, target_system=42, timeout_s=0.1, retries=2) as ftp:
        with pytest.raises(FtpTimeout) as timeout:
            ftp.crc32("/hapgs/channel_map.json")
    assert isinstance(timeout.value, TimeoutError) and "CALC_FILE_CRC32" in str(timeout.value)


def test_pymavlink_mavftp_list_get_put_crc(vehicle_factory, tmp_path, caplog):
    """pymavlink's own mavutil + mavftp (a client we did not write) against the SITL server."""
    from pymavlink import mavftp, mavutil

    vehicle = vehicle_factory("tcpin:127.0.0.1:0", lockstep=True)
    master = mavutil.mavlink_connection(f"tcp:127.0.0.1:{vehicle.local_address[1]}", source_system=255,
                                        source_component=190, dialect="common", autoreconnect=False)
    try:
        settings = mavftp.MAVFTPSettings([
            ("debug", int, 0), ("pkt_loss_tx", int, 0), ("pkt_loss_rx", int, 0), ("max_backlog", int, 5),
            ("burst_read_size", int, 80), ("write_size", int, 80), ("write_qsize", int, 5),
            ("idle_detection_time", float, 0.7), ("read_retry_time", float, 0.6), ("retry_time", float, 0.5)])
        client = mavftp.MAVFTP(master, target_system=1, target_component=1, settings=settings)
        listing = client.cmd_list(["/hapgs"])
        assert listing.error_code == mavftp.FtpError.Success
        assert "channel_map.json" in {e.name for e in listing.directory_listing}
        local = tmp_path / "up.bin"
        payload = os.urandom(5000)
        local.write_bytes(payload)
        assert client.cmd_put([str(local), "/hapgs/from_mavftp.bin"]).error_code == mavftp.FtpError.Success
        assert client.process_ftp_reply("CreateFile", timeout=10).error_code == mavftp.FtpError.Success
        assert vehicle.core.vfs.read("/hapgs/from_mavftp.bin") == payload
        target = tmp_path / "down.json"
        assert client.cmd_get(["/hapgs/channel_map.json", str(target)]).error_code == mavftp.FtpError.Success
        assert client.process_ftp_reply("OpenFileRO", timeout=10).error_code == mavftp.FtpError.Success
        assert target.read_bytes() == vehicle.core.vfs.read("/hapgs/channel_map.json")
        with caplog.at_level(logging.INFO, logger="root"):
            assert client.cmd_crc(["/hapgs/from_mavftp.bin"]).error_code == mavftp.FtpError.Success
        assert f"0x{ftp_crc32(payload):08x}" in caplog.text
        assert client.cmd_rm(["/hapgs/nothing"]).error_code == mavftp.FtpError.FileNotFound
    finally:
        master.close()


def test_fast_framing_matches_pymavlink_bytes():
    """The vehicle's framing is byte-identical to pymavlink's own ``pack``."""
    from sim_bridge.autopilot.framing import pack_frame
    from protocol.mavlink import new_codec

    ours, theirs = new_codec(1, 1), new_codec(1, 1)
    messages = [
        mavlink.MAVLink_debug_float_array_message(123, b"FHP", 1, [1.5, -2.0] + [0.0] * 56),
        mavlink.MAVLink_debug_float_array_message(5, b"ZERO", 9, [0.0] * 58),
        mavlink.MAVLink_heartbeat_message(1, 0, 0, 0, 4, 3),
        mavlink.MAVLink_file_transfer_protocol_message(0, 255, 190, FtpPayload(3, 1, Opcode.ACK, 2).pack()),
        mavlink.MAVLink_highres_imu_message(1, *[0.5] * 13, 7),
    ]
    for seq, msg in enumerate(messages):
        ours.seq = theirs.seq = seq
        assert pack_frame(msg, ours) == bytes(msg.pack(theirs))


class LossyLink:
    """Drops every ``n``-th FTP message each way: lost requests and lost answers (a real fault)."""

    def __init__(self, link, *, drop_every_tx: int = 4, drop_every_rx: int = 5):
        self.link = link
        self.tx = self.rx = 0
        self.drop_every_tx, self.drop_every_rx = drop_every_tx, drop_every_rx

    def send(self, msg):
        self.tx += 1
        if self.tx % self.drop_every_tx:
            self.link.send(msg)

    def subscribe(self, callback, *, types=None):
        def lossy(received):
            self.rx += 1
            if self.rx % self.drop_every_rx:
                callback(received)
        return self.link.subscribe(lossy, types=types)

    def close(self):
        pass


def test_client_recovers_from_lost_requests_and_answers(ftp_setup):
    vehicle, gcs, _ftp = ftp_setup
    data = random.Random(7).randbytes(3000)
    with FtpClient(LossyLink(gcs), timeout_s=0.1, retries=6) as ftp:
        ftp.upload("/hapgs/lossy.bin", data)
        assert vehicle.core.vfs.read("/hapgs/lossy.bin") == data
        assert ftp.download("/hapgs/lossy.bin") == data
        assert ftp.crc32("/hapgs/lossy.bin") == ftp_crc32(data)
    # lost answers were re-sent from the server's memory of its last reply, not re-executed
    assert vehicle.core.ftp.counters["duplicates"] > 0


def test_ftp_client_over_the_product_link(vehicle_factory):
    """FtpClient over telemetry.link (the ground station's real MessageLink), not the test adapter."""
    link_module = pytest.importorskip("telemetry.link")
    vehicle = vehicle_factory("udpin:127.0.0.1:0", lockstep=True)
    link = link_module.open_link(f"udpout:127.0.0.1:{vehicle.local_address[1]}", heartbeat=True)
    try:
        data = bytes(range(256)) * 20
        with FtpClient(link, timeout_s=0.5) as ftp:
            ftp.upload("/hapgs/via_link.bin", data)
            assert ftp.download("/hapgs/via_link.bin") == data
            assert ftp.crc32("/hapgs/via_link.bin") == ftp_crc32(data)
            assert "via_link.bin" in {e.name for e in ftp.list_directory("/hapgs")}
    finally:
        link.close()


def test_sequence_number_wraps_around(ftp_setup):
    vehicle, _gcs, ftp = ftp_setup
    ftp._seq = 0xFFF8  # noqa: SLF001 - start just below the 16-bit wrap
    data = bytes(range(200)) * 30  # 26 WriteFile requests: crosses 0xFFFF -> 0
    ftp.upload("/hapgs/wrap.bin", data)
    assert ftp.download("/hapgs/wrap.bin") == data
    assert ftp._seq < 0x100  # noqa: SLF001
    assert vehicle.core.vfs.read("/hapgs/wrap.bin") == data
