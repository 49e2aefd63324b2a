"""Heartbeat, telemetry rates, parameters, TIMESYNC, AUTOPILOT_VERSION over real loopback sockets."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from telemetry.ftp import FtpClient
from protocol.mavlink import mavlink
from tests.sitl.gcs_link import PymavlinkLink

pytestmark = pytest.mark.timeout(60)


def _wait_until(predicate, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise TimeoutError("condition not met")
        time.sleep(0.01)


def test_heartbeat_and_stream_rates_in_lockstep(vehicle_factory, gcs_factory):
    """TCP is lossless, so lockstep at full speed must deliver every frame at its rate."""
    vehicle = vehicle_factory("tcpin:127.0.0.1:0", lockstep=True)
    assert vehicle.local_address[1] != 0
    gcs = gcs_factory(vehicle)
    _wait_until(lambda: vehicle.transport.peers)
    vehicle.run_for(2.0)
    gcs.barrier()  # every frame of those two seconds has arrived
    assert gcs.messages("SERVO_OUTPUT_RAW")[-1].time_usec >= 2_000_000
    hb = gcs.messages("HEARTBEAT")[-1]
    assert hb.type == mavlink.MAV_TYPE_FIXED_WING
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_GENERIC
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.system_status == mavlink.MAV_STATE_ACTIVE
    assert hb.custom_mode == 0  # HOLD
    expected = {"HEARTBEAT": 1, "SYS_STATUS": 1, "ATTITUDE": 50, "GLOBAL_POSITION_INT": 10, "VFR_HUD": 10,
                "HIGHRES_IMU": 100, "SCALED_PRESSURE": 20, "SERVO_OUTPUT_RAW": 50}
    for kind, rate_hz in expected.items():
        assert abs(gcs.count(kind) - 2.0 * rate_hz) <= 1, (kind, gcs.count(kind))
    imu_us = [m.time_usec for m in gcs.messages("HIGHRES_IMU")]
    assert set(np.diff(imu_us)) == {10_000}
    arrays = {}
    for m in gcs.messages("DEBUG_FLOAT_ARRAY"):
        arrays.setdefault(m.array_id, []).append(m.time_usec)
    assert set(arrays) == {a.array_id for a in vehicle.core.sim.channel_map()}
    for stamps in arrays.values():
        assert abs(len(stamps) - 200) <= 1 and set(np.diff(stamps)) == {10_000}
    assert {m.name for m in gcs.messages("NAMED_VALUE_INT")} >= {"PLY_STATE", "PLY_IDX", "PLY_CRC", "PLY_ABRT"}
    imu = gcs.messages("HIGHRES_IMU")[-1]
    assert imu.zacc == pytest.approx(-9.81, abs=0.5)
    hud = gcs.messages("VFR_HUD")[-1]
    assert hud.airspeed == pytest.approx(10.0, abs=0.5) and hud.alt == pytest.approx(100.0, abs=2.0)
    servo = gcs.messages("SERVO_OUTPUT_RAW")[-1]
    assert abs(servo.servo1_raw - 1500) < 100 and servo.servo2_raw == pytest.approx(1500, abs=20)


@pytest.mark.parametrize("scheme", ["udpin", "udpout"])
def test_udp_real_time_heartbeat_and_rate(vehicle_factory, scheme):
    """Real-time mode over UDP: heartbeat at 1 Hz of vehicle time, ATTITUDE at 50 Hz."""
    if scheme == "udpin":
        vehicle = vehicle_factory("udpin:127.0.0.1:0", speedup=2.0)
        gcs = PymavlinkLink(f"udpout:127.0.0.1:{vehicle.local_address[1]}")
        gcs.heartbeat()
    else:
        gcs = PymavlinkLink("udpin:127.0.0.1:0")
        port = gcs.conn.port.getsockname()[1]
        vehicle = vehicle_factory(f"udpout:127.0.0.1:{port}", speedup=2.0)
    try:
        first = gcs.wait_for("HEARTBEAT", lambda m: m.get_srcSystem() == 1, timeout_s=5)
        assert first.type == mavlink.MAV_TYPE_FIXED_WING
        gcs.wait_for("ATTITUDE", lambda m: m.time_boot_ms >= 2500, timeout_s=10)
        stamps = [m.time_boot_ms for m in gcs.messages("ATTITUDE")]
        diffs = np.diff(stamps)
        assert np.median(diffs) == 20
        beats = gcs.count("HEARTBEAT")
        assert 2 <= beats <= 4
    finally:
        gcs.close()


def test_set_message_interval_and_request_message(vehicle_factory, gcs_factory):
    vehicle = vehicle_factory(lockstep=True)
    gcs = gcs_factory(vehicle)
    ack = gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 100_000)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    ack = gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, -1)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    ack = gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000)
    assert ack.result == mavlink.MAV_RESULT_DENIED
    gcs.clear()
    vehicle.run_for(1.0)
    gcs.barrier()  # every frame of that second has arrived
    assert abs(gcs.count("ATTITUDE") - 10) <= 1
    assert gcs.count("HIGHRES_IMU") == 0
    ack = gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    version = gcs.wait_for("AUTOPILOT_VERSION")
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_FTP
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    since = gcs.count("AUTOPILOT_VERSION")
    ack = gcs.command(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    gcs.wait_for("AUTOPILOT_VERSION", since=since)
    ack = gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF)
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED and ack.result_param2 == 12


def test_timesync_answers_with_vehicle_time(vehicle_factory, gcs_factory):
    vehicle = vehicle_factory(lockstep=True)
    gcs = gcs_factory(vehicle)
    vehicle.run_for(0.5)
    gcs.send(mavlink.MAVLink_timesync_message(0, 123456789))
    reply = gcs.wait_for("TIMESYNC", lambda m: m.ts1 == 123456789)
    assert reply.tc1 == pytest.approx(0.5e9, abs=2e7)


def test_timesync_before_the_first_tick_is_still_an_answer(vehicle_factory, gcs_factory):
    # tc1 == 0 marks a TIMESYNC *request* (MAVLink's time-sync protocol): an answer of 0 at boot
    # would make a ground station answer back instead of counting it
    vehicle = vehicle_factory(lockstep=True)
    gcs = gcs_factory(vehicle)
    gcs.send(mavlink.MAVLink_timesync_message(0, 987654321))
    reply = gcs.wait_for("TIMESYNC", lambda m: m.ts1 == 987654321)
    assert 0 < reply.tc1 < 1e6  # the vehicle's clock, still at boot


def test_parameter_protocol(vehicle_factory, gcs_factory):
    vehicle = vehicle_factory(lockstep=True)
    gcs = gcs_factory(vehicle)
    gcs.send(mavlink.MAVLink_param_request_list_message(1, 1))
    gcs.wait_for("PARAM_VALUE", lambda m: m.param_index == m.param_count - 1)
    values = {m.param_id: m for m in gcs.messages("PARAM_VALUE")}
    expected = {"HPG_VS": 6.5, "HPG_VOMIN": 9.1, "HPG_VOMAX": 11.0, "HPG_VNE": 14.5, "HPG_OUT_MARG": 0.5,
                "HPG_GCS_TMO": 3.0, "HPG_RATE_LIM": 30.0, "HPG_LIM_STAB": 15.0, "HPG_LIM_AIL": 15.0,
                "HPG_LIM_RUD": 15.0, "HPG_TRIM_V": 10.0, "HPG_LOOP_HZ": 100.0, "HPG_TBL_MAXB": 1048576.0,
                "HPG_FREE_S": 0.0}
    assert set(values) == set(expected)
    for name, value in expected.items():
        assert values[name].param_value == pytest.approx(value, rel=1e-6)
        assert values[name].param_type == mavlink.MAV_PARAM_TYPE_REAL32
        assert values[name].param_count == len(expected)
    gcs.clear()
    gcs.send(mavlink.MAVLink_param_set_message(1, 1, b"HPG_GCS_TMO", 5.0, mavlink.MAV_PARAM_TYPE_REAL32))
    echo = gcs.wait_for("PARAM_VALUE", lambda m: m.param_id == "HPG_GCS_TMO")
    assert echo.param_value == 5.0 and vehicle.core.params["HPG_GCS_TMO"] == 5.0
    gcs.send(mavlink.MAVLink_param_request_read_message(1, 1, b"HPG_VNE", -1))
    assert gcs.wait_for("PARAM_VALUE", lambda m: m.param_id == "HPG_VNE").param_value == 14.5
    gcs.send(mavlink.MAVLink_param_request_read_message(1, 1, b"", 0))
    assert gcs.wait_for("PARAM_VALUE", lambda m: m.param_index == 0).param_id == "HPG_VS"
    # out of range: refused with a reason, value unchanged and echoed
    gcs.clear()
    gcs.send(mavlink.MAVLink_param_set_message(1, 1, b"HPG_GCS_TMO", -4.0, mavlink.MAV_PARAM_TYPE_REAL32))
    assert gcs.wait_for("PARAM_VALUE", lambda m: m.param_id == "HPG_GCS_TMO").param_value == 5.0
    text = gcs.wait_for("STATUSTEXT", lambda m: "HPG_GCS_TMO" in m.text)
    assert "outside" in text.text and text.severity == mavlink.MAV_SEVERITY_WARNING
    gcs.send(mavlink.MAVLink_param_set_message(1, 1, b"HPG_NOPE", 1.0, mavlink.MAV_PARAM_TYPE_REAL32))
    assert "unknown parameter" in gcs.wait_for("STATUSTEXT", lambda m: "HPG_NOPE" in m.text).text


def test_channel_map_published_over_ftp(vehicle_factory, gcs_factory):
    vehicle = vehicle_factory(lockstep=True)
    gcs = gcs_factory(vehicle)
    with FtpClient(gcs, timeout_s=1.0) as ftp:
        document = json.loads(ftp.download("/hapgs/channel_map.json"))
    assert document["version"] == 1
    names = {a["name"] for a in document["arrays"]}
    assert {"FHP", "SURF"} <= names
    sim_arrays = {a.array_id: a for a in vehicle.core.sim.channel_map()}
    for array in document["arrays"]:
        spec = sim_arrays[array["array_id"]]
        assert [c["name"] for c in array["channels"]] == [c.name for c in spec.channels]
        for channel in array["channels"]:
            assert {"index", "name", "unit", "location_m", "description"} <= set(channel)


def test_tcp_client_transport_connects_to_a_ground_station_server(vehicle_factory):
    import socket

    from protocol.mavlink import new_codec

    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    server.settimeout(5)
    try:
        vehicle = vehicle_factory(f"tcp:127.0.0.1:{server.getsockname()[1]}", lockstep=True)
        conn, _ = server.accept()
        with conn:
            vehicle.run_for(1.0)
            conn.settimeout(5)
            codec = new_codec(255, 190)
            kinds = set()
            while "HEARTBEAT" not in kinds:
                kinds |= {m.get_type() for m in codec.parse_buffer(conn.recv(65536)) or []}
            assert {"ATTITUDE", "HIGHRES_IMU"} <= kinds
    finally:
        server.close()


@pytest.mark.parametrize("connection, message", [
    ("udpin:8.8.8.8:14550", "not a loopback"), ("udpin:127.0.0.1:x", "not a number"),
    ("udpout:127.0.0.1:0", "needs the peer's port"), ("serial:/dev/ttyS0:57600", "expected one of"),
    ("tcpin:127.0.0.1:70000", "outside 0..65535"),
])
def test_bad_connection_strings_name_the_problem(connection, message):
    from sim_bridge.autopilot import ConnectionStringError, parse_connection

    with pytest.raises(ConnectionStringError, match=message):
        parse_connection(connection)
