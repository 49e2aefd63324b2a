"""The onboard manoeuvre player, end to end over TCP loopback in lockstep."""

from __future__ import annotations


import numpy as np
import pytest

from sim_bridge.autopilot import CMD_ABORT, CMD_ARM, CMD_START, FlightMode, PlayerState
import zlib

from telemetry.ftp import FtpClient
from protocol.mavlink import mavlink
from tests.sitl.player_helpers import arm_and_start, catalogue_table, table_rows, upload_and_verify

pytestmark = pytest.mark.timeout(90)


def _named(gcs, name):
    return [(m.time_boot_ms, m.value) for m in gcs.messages("NAMED_VALUE_INT") if m.name == name]


def _surf(gcs, vehicle):
    """SURF array samples as {time_usec: (cmd_s, cmd_a, cmd_r, act_s, act_a, act_r)}."""
    spec = next(a for a in vehicle.core.sim.channel_map() if a.name == "SURF")
    index = {c.name: c.index for c in spec.channels}
    order = [index[f"surf.{k}_{s}"] for k in ("cmd", "act") for s in ("stabiliser", "aileron", "rudder")]
    return {m.time_usec: tuple(m.data[i] for i in order)
            for m in gcs.messages("DEBUG_FLOAT_ARRAY") if m.array_id == spec.array_id}


def _settle(gcs, vehicle):
    gcs.barrier(timeout_s=10)  # everything the vehicle sent so far has arrived
    assert gcs.messages("HIGHRES_IMU")[-1].time_usec >= (vehicle.core.tick - 1) * 10_000


@pytest.fixture
def player_setup(vehicle_factory, gcs_factory):
    vehicle = vehicle_factory("tcpin:127.0.0.1:0", lockstep=True)
    gcs = gcs_factory(vehicle)
    ftp = FtpClient(gcs, timeout_s=1.0)
    vehicle.run_for(0.5)
    yield vehicle, gcs, ftp
    ftp.close()


def test_full_cycle_is_sample_exact(player_setup):
    vehicle, gcs, ftp = player_setup
    data, content_hash = catalogue_table("stab-doublet-down")
    ack = upload_and_verify(gcs, ftp, data, content_hash)
    assert (ack.command, ack.result, ack.result_param2) == (31010, mavlink.MAV_RESULT_ACCEPTED, 0)
    assert gcs.wait_for("STATUSTEXT", lambda m: "verified stab-doublet-down" in m.text).severity == \
        mavlink.MAV_SEVERITY_INFO
    assert gcs.wait_for("NAMED_VALUE_INT", lambda m: m.name == "PLY_STATE" and m.value == PlayerState.VERIFIED)
    crc_report = gcs.wait_for("NAMED_VALUE_INT", lambda m: m.name == "PLY_CRC" and m.value != 0)
    assert crc_report.value & 0xFFFFFFFF == zlib.crc32(data)
    arm_ack, start_ack = arm_and_start(gcs)
    assert arm_ack.result == start_ack.result == mavlink.MAV_RESULT_ACCEPTED
    start_tick = vehicle.core.tick
    rows = table_rows(data)
    vehicle.run_for(len(rows) * 0.01 + 1.0)
    _settle(gcs, vehicle)
    surf = _surf(gcs, vehicle)
    # sample i is applied at control tick start_tick + 1 + i and reported with that tick's time
    played = [surf[(start_tick + 1 + i) * 10_000][:3] for i in range(len(rows))]
    assert played == rows
    assert max(abs(x) for x in surf[start_tick * 10_000][:3]) < 0.5  # HOLD near trim before the start
    # the actuators follow the command within the 30 deg/s rate limit
    act = np.array([surf[(start_tick + 1 + i) * 10_000][3] for i in range(len(rows))])
    assert np.max(np.abs(np.diff(act))) <= 0.3 + 1e-4
    assert np.max(np.abs(act)) > 0.5 * np.max(np.abs(np.array(rows)[:, 0]))
    states = [v for _, v in _named(gcs, "PLY_STATE")]
    assert PlayerState.RUNNING in states and states[-1] == PlayerState.COMPLETED
    progress = [v for _, v in _named(gcs, "PLY_IDX") if v >= 0]
    assert progress == sorted(progress) and len(progress) >= 15 and progress[-1] >= len(rows) - 15
    modes = [m.custom_mode for m in gcs.messages("HEARTBEAT") if m.get_srcSystem() == 1]
    assert FlightMode.MANOEUVRE in modes and modes[-1] == FlightMode.HOLD
    assert gcs.wait_for("STATUSTEXT", lambda m: "completed stab-doublet-down" in m.text)
    # completed: a new start needs a new verify
    assert gcs.command(CMD_START).result == mavlink.MAV_RESULT_DENIED


def test_abort_returns_surfaces_to_trim_at_rate_limit(player_setup):
    vehicle, gcs, ftp = player_setup
    data, content_hash = catalogue_table("stab-13211-long-down")
    assert upload_and_verify(gcs, ftp, data, content_hash).result == mavlink.MAV_RESULT_ACCEPTED
    arm_and_start(gcs)
    start_tick = vehicle.core.tick
    vehicle.run_for(1.0)
    abort_tick = vehicle.core.tick
    rows = table_rows(data)
    commanded_at_abort = rows[abort_tick - start_tick - 1][0]
    assert abs(commanded_at_abort) > 1.0
    ack = gcs.command(CMD_ABORT, 7)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.wait_for("STATUSTEXT", lambda m: "ground abort (code 7)" in m.text)
    assert vehicle.core.player.mode == FlightMode.RECOVER
    vehicle.run_for(2.0)
    _settle(gcs, vehicle)
    surf = _surf(gcs, vehicle)
    cmd = [surf[(abort_tick + k) * 10_000][0] for k in range(0, 200)]
    ramp_ticks = int(np.ceil(abs(commanded_at_abort) / 0.3 - 1e-6))
    steps = np.abs(np.diff(cmd[:ramp_ticks + 1]))
    assert np.allclose(steps[:-1], 0.3, atol=1e-5)  # exactly the 30 deg/s rate limit
    assert abs(cmd[ramp_ticks]) <= 1e-6
    assert abs(cmd[ramp_ticks - 1]) > 1e-6
    aborts = [v for _, v in _named(gcs, "PLY_ABRT")]
    assert aborts[-1] == 20
    assert [v for _, v in _named(gcs, "PLY_STATE")][-1] == PlayerState.ABORTED
    modes = [m.custom_mode for m in gcs.messages("HEARTBEAT") if m.get_srcSystem() == 1]
    assert modes[-1] == FlightMode.HOLD
    # the recovery autopilot keeps the aircraft flying near trim after the abort
    assert abs(vehicle.core.aircraft.phi_rad) < np.radians(10)
    assert 8.0 < vehicle.core.aircraft.v_tas_m_s < 12.0
    # abort is always accepted, even with nothing running or a nonsense reason code
    assert gcs.command(CMD_ABORT).result == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(CMD_ABORT, float("nan")).result == mavlink.MAV_RESULT_ACCEPTED
    # after an abort the table must be verified again before arming
    assert gcs.command(CMD_ARM, 1).result_param2 == 10


def test_disarm_and_rearm(player_setup):
    _vehicle, gcs, ftp = player_setup
    data, content_hash = catalogue_table("rud-doublet-short-left")
    upload_and_verify(gcs, ftp, data, content_hash)
    assert gcs.command(CMD_ARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(CMD_ARM, 0).result == mavlink.MAV_RESULT_ACCEPTED
    denied = gcs.command(CMD_START)
    assert denied.result == mavlink.MAV_RESULT_DENIED and denied.result_param2 == 8
    assert gcs.command(CMD_ARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(CMD_START).result == mavlink.MAV_RESULT_ACCEPTED


def test_recovery_autopilot_levels_the_wings_after_an_abort(player_setup):
    vehicle, gcs, ftp = player_setup
    for stream in (mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY, mavlink.MAVLINK_MSG_ID_HIGHRES_IMU,
                   mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW):
        gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, stream, -1)  # 30 s of flight, quickly
    data, content_hash = catalogue_table("ail-121-left")
    assert upload_and_verify(gcs, ftp, data, content_hash).result == mavlink.MAV_RESULT_ACCEPTED
    arm_and_start(gcs)
    peak_bank = 0.0
    for _ in range(600):
        vehicle.step()
        peak_bank = max(peak_bank, abs(np.degrees(vehicle.core.aircraft.phi_rad)))
    assert peak_bank > 2.0  # the manoeuvre banked the aircraft
    gcs.command(CMD_ABORT)
    vehicle.run_for(3.0)
    assert vehicle.core.player.mode == FlightMode.HOLD
    hold_altitude = vehicle.core.aircraft.alt_m
    vehicle.run_for(25.0)
    s = vehicle.core.aircraft
    assert abs(np.degrees(s.phi_rad)) < 1.0
    assert abs(s.v_tas_m_s - vehicle.core.params["HPG_TRIM_V"]) < 0.5
    assert abs(s.alt_m - hold_altitude) < 5.0
