"""Fuzzed input never takes the vehicle down; exported names; doctests; real-time player."""

from __future__ import annotations

import doctest
import random
import time

import pytest

import sim_bridge.autopilot as autopilot
import protocol.ftp as ftp_wire_module
import telemetry.ftp as ftp_module
from sim_bridge.autopilot import CMD_ARM, CMD_LOAD, CMD_START, PlayerState, VehicleCore
from sim_bridge.model import FlexibleHapSim
from protocol.ftp import FtpPayload
from telemetry.ftp import FtpClient
from protocol.mavlink import mavlink, new_codec
from tests.sitl.gcs_link import PymavlinkLink
from tests.sitl.player_helpers import arm_and_start, catalogue_table, upload_and_verify

pytestmark = pytest.mark.timeout(60)


def _valid_frames(codec, rng):
    """Well-formed frames with random field values aimed at the vehicle's handlers."""
    r = rng.random
    yield mavlink.MAVLink_command_long_message(1, 1, rng.choice([CMD_LOAD, CMD_ARM, CMD_START, 31013, 511, 512, 520,
                                                                  rng.randrange(65536)]), rng.randrange(3),
                                               *[rng.choice([r() * 1e9, -1.0, float("nan"), float("inf"), 0.0])
                                                 for _ in range(7)]).pack(codec)
    yield mavlink.MAVLink_command_int_message(1, 1, 0, rng.randrange(65536), 0, 0, r(), r(), r(), r(),
                                              rng.randrange(-2**31, 2**31), rng.randrange(-2**31, 2**31), r()).pack(codec)
    yield mavlink.MAVLink_param_set_message(1, 1, bytes(rng.randrange(32, 127) for _ in range(rng.randrange(1, 17))),
                                            rng.choice([float("nan"), 1e30, -5.0, 3.0]), 9).pack(codec)
    yield mavlink.MAVLink_param_request_read_message(1, 1, b"HPG_X", rng.randrange(-5, 40)).pack(codec)
    data = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 240)))
    payload = FtpPayload(rng.randrange(65536), rng.randrange(6), rng.randrange(20), rng.randrange(256),
                         0, 0, rng.randrange(2**32), data[:239])
    yield mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, payload.pack()).pack(codec)
    yield mavlink.MAVLink_timesync_message(0, rng.randrange(2**62)).pack(codec)


def test_fuzzed_input_is_counted_never_fatal():
    core = VehicleCore(FlexibleHapSim(dt_s=0.01, seed=0, turbulence=False))
    rng = random.Random(1234)
    codec = new_codec(255, 190)
    for round_ in range(300):
        frames = list(_valid_frames(codec, rng))
        blob = bytearray(b"".join(frames))
        for _ in range(rng.randrange(4)):  # flip bytes: bad CRCs, bad lengths, bogus ids
            blob[rng.randrange(len(blob))] = rng.randrange(256)
        blob += bytes(rng.randrange(256) for _ in range(rng.randrange(40)))
        core.receive(bytes(blob), peer=("fuzz", round_ % 3))
        if round_ % 10 == 0:
            core.step()
    c = core.counters
    assert c["rx_frames"] > 500
    assert c["rx_bad_crc"] + c["rx_garbage"] + c["rx_bad_frame"] + c["rx_unknown_id"] > 50
    assert c["rx_handler_error"] == 0, "a handler raised on fuzzed input"
    assert core.ftp.counters["naks"] > 50
    core.take_output()
    # and the vehicle still works normally afterwards
    core.receive(mavlink.MAVLink_param_request_read_message(1, 1, b"HPG_VNE", -1).pack(codec), peer="after")
    replies = [m for _, frame in core.take_output() for m in (new_codec(255, 190).parse_buffer(frame) or [])]
    assert any(m.get_type() == "PARAM_VALUE" and m.param_id == "HPG_VNE" for m in replies)


def test_exported_names_resolve():
    for module in (autopilot, ftp_module, ftp_wire_module):
        for name in module.__all__:
            assert getattr(module, name) is not None, name
    assert {"VehicleCore", "SitlVehicle", "Player", "FtpServer", "Reason"} <= set(autopilot.__all__)
    assert {"FtpClient", "FtpError", "FtpTimeout"} <= set(ftp_module.__all__)
    assert {"FtpPayload", "Opcode", "FtpErrorCode", "ftp_crc32", "MAX_DATA_SIZE"} <= set(ftp_wire_module.__all__)
    assert issubclass(ftp_module.FtpError, OSError) and issubclass(ftp_module.FtpTimeout, TimeoutError)


@pytest.mark.parametrize("module", ["telemetry.ftp", "protocol.ftp", "protocol.player", "protocol.mavlink",
                                    "sim_bridge.autopilot.player", "sim_bridge.autopilot.table"])
def test_doctests(module):
    import importlib

    result = doctest.testmod(importlib.import_module(module))
    assert result.failed == 0


def test_real_time_speedup_plays_the_same_table_and_times_heartbeat_loss_in_wall_time(vehicle_factory):
    """Real-time mode at 8x: the 4.2 s manoeuvre (more than HPG_GCS_TMO of vehicle time) completes
    in well under HPG_GCS_TMO of wall time, so the single GCS heartbeat does not expire."""
    vehicle = vehicle_factory("udpin:127.0.0.1:0", speedup=8.0)
    gcs = PymavlinkLink(f"udpout:127.0.0.1:{vehicle.local_address[1]}")
    try:
        gcs.heartbeat()
        for stream in (mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY, mavlink.MAVLINK_MSG_ID_HIGHRES_IMU):
            assert gcs.command(511, stream, -1).result == mavlink.MAV_RESULT_ACCEPTED  # a GCS picks its rates
        with FtpClient(gcs, timeout_s=1.0) as ftp:
            data, content_hash = catalogue_table("stab-13211-short-down")
            assert upload_and_verify(gcs, ftp, data, content_hash).result == mavlink.MAV_RESULT_ACCEPTED
        wall_start, vehicle_start_s = time.monotonic(), vehicle.core.t_s
        arm, start = arm_and_start(gcs)
        assert start.result == mavlink.MAV_RESULT_ACCEPTED
        done = gcs.wait_for("NAMED_VALUE_INT", lambda m: m.name == "PLY_STATE" and m.value == PlayerState.COMPLETED,
                            timeout_s=20)
        wall = time.monotonic() - wall_start
        assert done is not None and vehicle.core.player.abort_reason == 0
        assert wall < vehicle.core.params["HPG_GCS_TMO"]
        assert vehicle.core.t_s - vehicle_start_s > vehicle.core.params["HPG_GCS_TMO"]  # in vehicle time
        assert vehicle.core.player.state == PlayerState.COMPLETED
    finally:
        gcs.close()
