"""Every bad input of issue 3: counted, refused with a reason where the protocol has one, no crash."""

from __future__ import annotations

import time

import pytest

from sim_bridge.autopilot import CMD_ARM, CMD_LOAD, CMD_START, PlayerState
from telemetry.ftp import FtpClient
from protocol.mavlink import mavlink, new_codec
from tests.sitl.player_helpers import (
    arm_and_start, catalogue_table, load_params, rewrite_rows, upload_and_verify,
)

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def setup(vehicle_factory, gcs_factory):
    vehicle = vehicle_factory("tcpin:127.0.0.1:0", lockstep=True)
    gcs = gcs_factory(vehicle)
    ftp = FtpClient(gcs, timeout_s=1.0)
    yield vehicle, gcs, ftp
    ftp.close()


def _wait_counter(vehicle, name, value, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while vehicle.core.counters[name] < value:
        assert time.monotonic() < deadline, (name, dict(vehicle.core.counters))
        time.sleep(0.01)


def _still_alive(gcs):
    since = gcs.count("PARAM_VALUE")
    gcs.send(mavlink.MAVLink_param_request_read_message(1, 1, b"HPG_VS", -1))
    assert gcs.wait_for("PARAM_VALUE", lambda m: m.param_id == "HPG_VS", since=since).param_value == 6.5


def test_garbage_bad_crc_unknown_id_are_counted_and_skipped(setup):
    vehicle, gcs, _ftp = setup
    codec = new_codec(255, 190)
    gcs.send_bytes(bytes(range(0x00, 0xFD)) * 4 + b"\x00garbage")  # no frame start inside except 0xFD/0xFE
    _wait_counter(vehicle, "rx_garbage", 1)
    frame = bytearray(mavlink.MAVLink_param_request_read_message(1, 1, b"HPG_VNE", -1).pack(codec))
    frame[-1] ^= 0x5A
    gcs.send_bytes(bytes(frame))
    _wait_counter(vehicle, "rx_bad_crc", 1)
    # a MAVLink 2 frame with a message id that common.xml does not define (0x7FFFF)
    payload = b"\x01\x02\x03"
    header = bytes([0xFD, len(payload), 0, 0, 0, 255, 190]) + (0x7FFFF).to_bytes(3, "little")
    gcs.send_bytes(header + payload + b"\x00\x00")
    _wait_counter(vehicle, "rx_unknown_id", 1)
    # a frame for another system is counted, not executed
    gcs.send(mavlink.MAVLink_command_long_message(7, 1, CMD_START, 0, 0, 0, 0, 0, 0, 0, 0))
    _wait_counter(vehicle, "rx_other_target", 1)
    _still_alive(gcs)
    vehicle.run_for(1.1)
    status = gcs.wait_for("SYS_STATUS", lambda m: m.errors_comm >= 3)
    assert status.errors_comm == sum(vehicle.core.counters[k] for k in
                                     ("rx_garbage", "rx_bad_crc", "rx_bad_frame", "rx_unknown_id"))


@pytest.mark.parametrize("case, reason", [
    ("missing_file", 1), ("crc_mismatch", 2), ("unapproved_hash", 3), ("corrupt_rows", 4), ("bad_rate_hz", 4),
    ("rate_limit", 5), ("position_limit", 6), ("oversize", 7),
])
def test_bad_tables_are_denied_with_reason(setup, case, reason):
    vehicle, gcs, ftp = setup
    data, content_hash = catalogue_table("stab-doublet-down")
    slot, crc = 0, None
    if case == "missing_file":
        slot = 3
        ack = gcs.command(CMD_LOAD, *load_params(data, content_hash, slot))
    else:
        if case == "crc_mismatch":
            crc = 0x12345678
        elif case == "unapproved_hash":
            content_hash = "sha256:" + "ab" * 32
        elif case == "corrupt_rows":
            data = data.replace(b"\n0.010000,", b"\n0.010000,1", 1)  # rows no longer match table_sha256
        elif case == "bad_rate_hz":
            data = data.replace(b"# rate_hz: 100", b"# rate_hz: 50")
        elif case == "rate_limit":
            data = rewrite_rows(data, lambda rows: [r if i != 5 else [r[0], r[1] + 2.0, r[2], r[3]]
                                                    for i, r in enumerate(rows)])
        elif case == "position_limit":
            gcs.send(mavlink.MAVLink_param_set_message(1, 1, b"HPG_LIM_STAB", 1.0, mavlink.MAV_PARAM_TYPE_REAL32))
            gcs.wait_for("PARAM_VALUE", lambda m: m.param_id == "HPG_LIM_STAB" and m.param_value == 1.0)
        elif case == "oversize":
            gcs.send(mavlink.MAVLink_param_set_message(1, 1, b"HPG_TBL_MAXB", 4096, mavlink.MAV_PARAM_TYPE_REAL32))
            gcs.wait_for("PARAM_VALUE", lambda m: m.param_id == "HPG_TBL_MAXB" and m.param_value == 4096)
        since = gcs.count("STATUSTEXT")
        ack = upload_and_verify(gcs, ftp, data, content_hash, slot=slot, crc=crc)
    assert ack.command == CMD_LOAD
    assert ack.result == mavlink.MAV_RESULT_DENIED and ack.result_param2 == reason, (ack, case)
    warning = gcs.wait_for("STATUSTEXT", lambda m: m.severity == mavlink.MAV_SEVERITY_WARNING)
    assert warning.text.startswith("HPG: ")
    assert vehicle.core.player.state == PlayerState.FAILED
    # nothing to arm or start now
    assert gcs.command(CMD_ARM, 1).result_param2 == 10
    assert gcs.command(CMD_START).result_param2 == 10
    _still_alive(gcs)


def test_start_without_verify_and_while_running(setup):
    vehicle, gcs, ftp = setup
    ack = gcs.command(CMD_START)
    assert ack.result == mavlink.MAV_RESULT_DENIED and ack.result_param2 == 10
    assert "cannot start in IDLE" in gcs.wait_for("STATUSTEXT", lambda m: "start" in m.text).text
    data, content_hash = catalogue_table("stab-13211-long-down")
    upload_and_verify(gcs, ftp, data, content_hash)
    assert gcs.command(CMD_START).result_param2 == 8  # verified but not armed
    arm_and_start(gcs)
    vehicle.run_for(0.2)
    again = gcs.command(CMD_START)
    assert again.result == mavlink.MAV_RESULT_DENIED and again.result_param2 == 9
    reload = gcs.command(CMD_LOAD, *load_params(data, content_hash))
    assert reload.result == mavlink.MAV_RESULT_DENIED and reload.result_param2 == 9
    assert gcs.command(CMD_ARM, 0).result_param2 == 9
    assert vehicle.core.player.state == PlayerState.RUNNING


def test_command_retry_gets_the_same_ack(setup):
    vehicle, gcs, ftp = setup
    data, content_hash = catalogue_table("stab-doublet-up")
    upload_and_verify(gcs, ftp, data, content_hash)
    gcs.command(CMD_ARM, 1)
    first = gcs.command(CMD_START)
    assert first.result == mavlink.MAV_RESULT_ACCEPTED
    retry = gcs.command(CMD_START, confirmation=1)  # the ack was "lost": same answer, no second start
    assert retry.result == mavlink.MAV_RESULT_ACCEPTED
    assert vehicle.core.counters["command_retries"] == 1


def test_outer_envelope_refuses_start(setup):
    vehicle, gcs, ftp = setup
    data, content_hash = catalogue_table("stab-doublet-up")
    upload_and_verify(gcs, ftp, data, content_hash)
    gcs.command(CMD_ARM, 1)
    v = vehicle.core.aircraft.v_tas_m_s
    gcs.send(mavlink.MAVLink_param_set_message(1, 1, b"HPG_VS", v - 0.2, mavlink.MAV_PARAM_TYPE_REAL32))
    gcs.wait_for("PARAM_VALUE", lambda m: m.param_id == "HPG_VS" and m.param_value < 11)
    ack = gcs.command(CMD_START)
    assert ack.result == mavlink.MAV_RESULT_DENIED and ack.result_param2 == 11
