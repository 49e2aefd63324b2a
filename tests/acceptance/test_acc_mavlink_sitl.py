"""Acceptance: the MAVLink contract of docs/protocol.md, exercised with plain pymavlink.

One ``hapgs sitl --mavlink udpin:127.0.0.1:0`` subprocess for the module. The ground station is
pymavlink's ``mavutil.mavlink_connection`` (a reader thread keeps every message) and pymavlink's own
``mavftp`` client on a second connection. Tables are written by hand from the format in
docs/protocol.md (no hapgs code), plus one catalogue table from ``hapgs catalogue table --file-format``.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import math
import os
import re
import socket
import struct
import threading
import time
import zlib

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavftp, mavutil  # noqa: E402

from acc_support import ROOT, run_hapgs, start_sitl  # noqa: E402

pytestmark = pytest.mark.timeout(60)

mavlink = mavutil.mavlink
LOAD, ARM, START, ABORT = 31010, 31011, 31012, 31013
IDLE, VERIFIED, ARMED, RUNNING, COMPLETED, ABORTED, FAILED = range(7)
ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED = 0, 1, 2, 3


def documented_params() -> list[tuple[str, float]]:
    """The parameter table of docs/protocol.md (name, default), in its order: the contract."""
    rows = re.findall(r"^\| `(HPG_[A-Z_]+)` \| ([0-9.]+) \|", (ROOT / "docs/protocol.md").read_text(), re.M)
    assert len(rows) >= 13, rows
    return [(name, float(default)) for name, default in rows]


PARAM_DEFAULTS = documented_params()
COLUMNS = "t_s,stabiliser_deg,aileron_deg,rudder_deg"


class Gcs:
    """A pymavlink ground station (255/190) whose reader thread keeps every message received."""

    def __init__(self, port: int):
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255,
                                               source_component=190, dialect="common")
        # A ground station's reader gets starved on a loaded machine (its GIL is shared with the
        # test's FTP transfers); the kernel's default 208 kB buffer then drops the vehicle's
        # datagrams, an ack among them. QGroundControl sizes its buffer for the same reason.
        self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        self.mav = self.conn.mav
        self.messages: list[tuple[float, object]] = []
        self._cv = threading.Condition()
        self._stop = False
        self._send_lock = threading.Lock()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop:
            try:
                msg = self.conn.recv_msg()
            except OSError:
                if self._stop:
                    return
                time.sleep(0.01)
                continue
            if msg is None:
                time.sleep(0.0005)
                continue
            with self._cv:
                self.messages.append((time.monotonic(), msg))
                self._cv.notify_all()

    def send(self, fn, *args, **kwargs) -> None:
        with self._send_lock:
            getattr(self.mav, fn)(*args, **kwargs)

    def mark(self) -> int:
        with self._cv:
            return len(self.messages)

    def since(self, mark: int, mtype: str | None = None) -> list:
        with self._cv:
            return [m for _, m in self.messages[mark:] if mtype is None or m.get_type() == mtype]

    def wait(self, mtype: str, cond=lambda m: True, *, since: int = 0, timeout_s: float = 3.0):
        """The first message of ``mtype`` after index ``since`` meeting ``cond``; AssertionError if none."""
        deadline = time.monotonic() + timeout_s
        index = since
        with self._cv:
            while True:
                while index < len(self.messages):
                    msg = self.messages[index][1]
                    index += 1
                    if msg.get_type() == mtype and cond(msg):
                        return msg
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise AssertionError(f"no {mtype} within {timeout_s} s")
                self._cv.wait(remaining)

    def command(self, command: int, *params: float, confirmation: int = 0, timeout_s: float = 6.0,
                resend_s: float = 1.5):
        """COMMAND_LONG to 1/1; returns (ack, statustexts received after the send up to the ack).

        Like any MAVLink ground station it sends the command again, ``confirmation`` incremented,
        when no ack came within ``resend_s`` (docs/protocol.md: the vehicle answers such a
        retransmission from memory, without executing the command twice).
        """
        p = list(params) + [0.0] * (7 - len(params))
        mark = self.mark()
        deadline = time.monotonic() + timeout_s
        while True:
            self.send("command_long_send", 1, 1, command, confirmation % 256, *p)
            wait_s = min(resend_s, deadline - time.monotonic())
            try:
                ack = self.wait("COMMAND_ACK", lambda m: m.command == command, since=mark, timeout_s=wait_s)
                break
            except AssertionError:
                if time.monotonic() >= deadline:
                    raise AssertionError(f"no COMMAND_ACK for {command} within {timeout_s} s") from None
                confirmation += 1
        texts = []
        for m in self.since(mark):
            if m is ack:
                break
            if m.get_type() == "STATUSTEXT":
                texts.append(m)
        return ack, texts

    def player_state(self, *, since: int | None = None, timeout_s: float = 2.0) -> int:
        mark = self.mark() if since is None else since
        return self.wait("NAMED_VALUE_INT", lambda m: m.name == "PLY_STATE", since=mark, timeout_s=timeout_s).value

    def wait_player_state(self, state: int, *, since: int, timeout_s: float) -> object:
        return self.wait("NAMED_VALUE_INT", lambda m: m.name == "PLY_STATE" and m.value == state, since=since,
                         timeout_s=timeout_s)

    def close(self) -> None:
        self._stop = True
        self.conn.close()
        self.thread.join(2.0)


@pytest.fixture(scope="module")
def sitl():
    process, port = start_sitl()
    yield port
    process.stop()


@pytest.fixture(scope="module")
def gcs(sitl):
    station = Gcs(sitl)
    # udpin: the vehicle answers every address it has heard from; a parameter read introduces us
    # without a GCS HEARTBEAT (which would arm the vehicle's heartbeat-loss abort, tested last).
    station.send("param_request_read_send", 1, 1, b"HPG_VS", -1)
    station.wait("HEARTBEAT", since=0, timeout_s=5.0)
    yield station
    station.close()


@pytest.fixture(scope="module")
def ftp_client(sitl):
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{sitl}", source_system=255, source_component=190,
                                      dialect="common")
    # mavftp reads only while an operation runs, and the vehicle streams ~780 datagrams/s to every
    # peer: the kernel's default buffer is full after ~0.3 s of not reading, and then drops the FTP
    # reply itself (mavftp does not resend a RemoveFile; it returns Fail once idle). See drain().
    conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    conn.mav.param_request_read_send(1, 1, b"HPG_VS", -1)
    settings = mavftp.MAVFTPSettings([
        ("debug", int, int(os.environ.get("ACC_FTP_DEBUG", "0"))), ("pkt_loss_tx", int, 0), ("pkt_loss_rx", int, 0),
        ("max_backlog", int, 5), ("burst_read_size", int, 239), ("write_size", int, 239), ("write_qsize", int, 5),
        ("idle_detection_time", float, 0.6), ("read_retry_time", float, 0.5), ("retry_time", float, 0.3)])
    client = mavftp.MAVFTP(conn, target_system=1, target_component=1, settings=settings)
    yield client
    conn.close()


def drain(client) -> None:
    """Discard the telemetry that piled up while nobody read, so the next FTP reply has room.

    One datagram is one whole frame (test_each_udp_datagram_is_exactly_one_frame), so dropping
    datagrams unread cannot leave the parser in the middle of a frame."""
    port = client.master.port
    blocking = port.getblocking()
    port.setblocking(False)
    try:
        while True:
            port.recv(65536)
    except BlockingIOError:
        pass
    finally:
        port.setblocking(blocking)


@pytest.fixture
def ftp(ftp_client):
    drain(ftp_client)
    return ftp_client


def ftp_put(client, data: bytes, remote: str) -> None:
    # pymavlink 2.4.50 mavftp's idle task may send the first WriteFile requests before the
    # CreateFile ACK arrives, on the session number it guessed (ArduPilot adopts the client's
    # number; the MAVLink FTP spec lets the server assign it). The SITL assigns the lowest free
    # session, 0 here since every earlier transfer terminated its session, so guess 0. A client
    # quirk, not a product finding (see docs/acceptance.md, notes).
    client.session = 0
    drain(client)
    done = client.cmd_put(["local", remote], fh=io.BytesIO(data))
    assert done.error_code == mavftp.FtpError.Success, done.error_code
    reply = client.process_ftp_reply("CreateFile", timeout=15)
    assert reply.error_code == mavftp.FtpError.Success, reply.error_code


def ftp_get(client, remote: str) -> bytes:
    got: dict[str, bytes] = {}
    drain(client)
    started = client.cmd_get([remote], callback=lambda fh: got.setdefault("data", fh.read()))
    assert started.error_code == mavftp.FtpError.Success
    reply = client.process_ftp_reply("OpenFileRO", timeout=15)
    assert reply.error_code == mavftp.FtpError.Success, reply.error_code
    return got["data"]


def make_table(rows, *, content_hash: str = "sha256:" + "ab" * 32, rate_hz: float = 100.0,
               manoeuvre_id: str = "acceptance-hand-made", samples: int | None = None) -> bytes:
    """A table file written from docs/protocol.md alone."""
    body = COLUMNS + "\n" + "".join(f"{i / rate_hz:.6f},{s:.6f},{a:.6f},{r:.6f}\n" for i, (s, a, r) in enumerate(rows))
    head = ("# hapgs-table 1\n"
            f"# manoeuvre_id: {manoeuvre_id}\n"
            f"# content_hash: {content_hash}\n"
            f"# table_sha256: {hashlib.sha256(body.encode()).hexdigest()}\n"
            f"# rate_hz: {rate_hz:g}\n"
            "# rate_limit_deg_s: 30\n"
            f"# samples: {len(rows) if samples is None else samples}\n")
    return (head + body).encode()


def ramp_rows(peak_deg: float, *, step_deg: float = 0.25, hold: int = 5, column: int = 2):
    """Trim -> ramp to peak at step_deg per row -> hold -> ramp back -> trim."""
    n = int(round(peak_deg / step_deg))
    up = [i * step_deg for i in range(n + 1)]
    values = up + [peak_deg] * hold + up[::-1]
    rows = []
    for v in values:
        row = [0.0, 0.0, 0.0]
        row[column] = v
        rows.append(tuple(row))
    return rows


def load_params(data: bytes, content_hash: str, slot: int = 0, crc: int | None = None) -> list[float]:
    crc = zlib.crc32(data) & 0xFFFFFFFF if crc is None else crc
    words = struct.unpack(">4H", bytes.fromhex(content_hash.split(":", 1)[1][:16]))
    return [crc >> 16, crc & 0xFFFF, *words, slot]


def header_value(data: bytes, key: str) -> str:
    for line in data.decode().splitlines():
        if line.startswith(f"# {key}: "):
            return line.split(": ", 1)[1]
    raise KeyError(key)


def reset_player(gcs: Gcs) -> None:
    ack, _ = gcs.command(ABORT, 0)
    assert ack.result == ACCEPTED


@pytest.fixture(scope="module")
def catalogue_table() -> bytes:
    proc = run_hapgs("catalogue", "table", "rud-doublet-short-left", "--file-format")
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.encode()


# ---------------------------------------------------------------- heartbeat, framing, ids


def test_heartbeat_fields(gcs):
    hb = gcs.wait("HEARTBEAT", since=0, timeout_s=3)
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert hb.type == mavlink.MAV_TYPE_FIXED_WING
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_GENERIC
    expected = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb.base_mode == expected
    assert hb.system_status == mavlink.MAV_STATE_ACTIVE
    assert hb.mavlink_version == 3
    assert hb.custom_mode == 0  # HOLD


def test_frames_are_mavlink2(gcs):
    hb = gcs.wait("HEARTBEAT", since=0)
    assert hb.get_msgbuf()[0] == 0xFD


def test_tcpin_link_serves_a_pymavlink_tcp_client():
    """docs/protocol.md: `tcpin:127.0.0.1:PORT` (the vehicle is a TCP server, any number of clients)."""
    from acc_support import Background

    process = Background(["sitl", "--mavlink", "tcpin:127.0.0.1:0"])
    try:
        port = int(process.wait_for_line(r"127\.0\.0\.1:(\d+)").group(1))
        clients = [mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255, source_component=190,
                                              dialect="common", autoreconnect=False) for _ in range(2)]
        try:
            for client in clients:
                hb = client.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
                assert hb is not None and hb.type == mavlink.MAV_TYPE_FIXED_WING
        finally:
            for client in clients:
                client.close()
    finally:
        process.stop()


def test_tcp_link_connects_to_a_ground_station_server():
    """docs/protocol.md: `tcp:127.0.0.1:PORT` (the vehicle connects to a TCP server)."""
    import socket

    from acc_support import Background

    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    server.settimeout(15)
    process = Background(["sitl", "--mavlink", f"tcp:127.0.0.1:{server.getsockname()[1]}"])
    try:
        conn, _ = server.accept()
        with conn:
            conn.settimeout(5)
            parser = mavlink.MAVLink(None)
            parser.robust_parsing = True
            seen = set()
            deadline = time.monotonic() + 5
            while not {"HEARTBEAT", "ATTITUDE"} <= seen and time.monotonic() < deadline:
                for msg in parser.parse_buffer(conn.recv(65536)) or []:
                    seen.add(msg.get_type())
            assert "HEARTBEAT" in seen and "ATTITUDE" in seen, seen
    finally:
        process.stop()
        server.close()


def test_speedup_runs_vehicle_time_faster_than_wall_time():
    """`hapgs sitl --speedup N`: N times real time; the streams stay due every interval of vehicle time."""
    process, port = start_sitl("--speedup", "4")
    station = Gcs(port)
    try:
        station.send("param_request_read_send", 1, 1, b"HPG_VS", -1)
        station.wait("ATTITUDE", since=0, timeout_s=5)
        t0, mark = time.monotonic(), station.mark()
        time.sleep(1.5)
        wall = time.monotonic() - t0
        stamps = [m.time_boot_ms for m in station.since(mark, "ATTITUDE")]
        assert (stamps[-1] - stamps[0]) / 1000.0 / wall == pytest.approx(4.0, rel=0.3)
        steps = [b - a for a, b in zip(stamps, stamps[1:])]
        assert sorted(steps)[len(steps) // 2] == 20 and all(x % 20 == 0 for x in steps), steps[:20]
    finally:
        station.close()
        process.stop()


# ---------------------------------------------------------------- parameters


def test_param_list_order_defaults_and_type(gcs):
    mark = gcs.mark()
    gcs.send("param_request_list_send", 1, 1)
    deadline = time.monotonic() + 5
    got = {}
    while len(got) < len(PARAM_DEFAULTS) and time.monotonic() < deadline:
        time.sleep(0.05)
        for m in gcs.since(mark, "PARAM_VALUE"):
            got[m.param_index] = m
    assert sorted(got) == list(range(len(PARAM_DEFAULTS)))
    for index, (name, default) in enumerate(PARAM_DEFAULTS):
        pv = got[index]
        assert pv.param_id == name
        assert pv.param_value == pytest.approx(default, rel=1e-6)
        assert pv.param_count == len(PARAM_DEFAULTS)
        assert pv.param_type == mavlink.MAV_PARAM_TYPE_REAL32


def test_mavutil_helpers_see_a_standard_vehicle(sitl):
    """pymavlink's own helpers: wait_heartbeat, motors_armed, param_fetch_all -> master.params."""
    master = mavutil.mavlink_connection(f"udpout:127.0.0.1:{sitl}", source_system=255, source_component=190,
                                        dialect="common")
    try:
        master.mav.param_request_read_send(1, 1, b"HPG_VS", -1)  # introduce ourselves (udpin vehicle)
        assert master.wait_heartbeat(timeout=5) is not None
        assert master.target_system == 1
        assert master.motors_armed()  # MAV_MODE_FLAG_SAFETY_ARMED: airborne
        master.param_fetch_all()
        deadline = time.monotonic() + 5
        while len(master.params) < len(PARAM_DEFAULTS) and time.monotonic() < deadline:
            master.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
        for name, default in PARAM_DEFAULTS:
            assert master.params[name] == pytest.approx(default, rel=1e-6), name
    finally:
        master.close()


def test_param_read_by_name_and_index(gcs):
    mark = gcs.mark()
    gcs.send("param_request_read_send", 1, 1, b"HPG_VNE", -1)
    assert gcs.wait("PARAM_VALUE", lambda m: m.param_id == "HPG_VNE", since=mark).param_value == 14.5
    mark = gcs.mark()
    gcs.send("param_request_read_send", 1, 1, b"", 2)
    # (answers go to every peer the vehicle has heard from, so skip other tests' late PARAM_VALUEs)
    pv = gcs.wait("PARAM_VALUE", lambda m: m.param_index == 2, since=mark)
    assert (pv.param_id, pv.param_value) == ("HPG_VOMAX", 11.0)


def test_param_set_in_range_out_of_range_and_unknown(gcs):
    mark = gcs.mark()
    gcs.send("param_set_send", 1, 1, b"HPG_TRIM_V", 10.5, mavlink.MAV_PARAM_TYPE_REAL32)
    assert gcs.wait("PARAM_VALUE", lambda m: m.param_id == "HPG_TRIM_V", since=mark).param_value == 10.5
    mark = gcs.mark()
    gcs.send("param_set_send", 1, 1, b"HPG_TRIM_V", 10.0, mavlink.MAV_PARAM_TYPE_REAL32)
    assert gcs.wait("PARAM_VALUE", lambda m: m.param_id == "HPG_TRIM_V", since=mark).param_value == 10.0

    mark = gcs.mark()
    gcs.send("param_set_send", 1, 1, b"HPG_VS", 99.0, mavlink.MAV_PARAM_TYPE_REAL32)
    text = gcs.wait("STATUSTEXT", lambda m: "HPG_VS" in m.text, since=mark)
    assert text.severity == mavlink.MAV_SEVERITY_WARNING
    assert "1" in text.text and "30" in text.text  # names the range 1-30 m/s
    echo = gcs.wait("PARAM_VALUE", lambda m: m.param_id == "HPG_VS", since=mark)
    assert echo.param_value == 6.5

    mark = gcs.mark()
    gcs.send("param_set_send", 1, 1, b"HPG_NOPE", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    gcs.wait("STATUSTEXT", lambda m: "HPG_NOPE" in m.text, since=mark)
    time.sleep(0.3)
    assert not [m for m in gcs.since(mark, "PARAM_VALUE") if m.param_id == "HPG_NOPE"]


# ---------------------------------------------------------------- telemetry


@pytest.fixture(scope="module")
def telemetry_window(gcs):
    mark = gcs.mark()
    time.sleep(3.0)
    return gcs.since(mark)


def _intervals(values):
    return [b - a for a, b in zip(values, values[1:])]


@pytest.mark.parametrize("mtype,field,interval", [
    ("HIGHRES_IMU", "time_usec", 10_000), ("ATTITUDE", "time_boot_ms", 20),
    ("SCALED_PRESSURE", "time_boot_ms", 50), ("GLOBAL_POSITION_INT", "time_boot_ms", 100),
    ("SYS_STATUS", None, None), ("HEARTBEAT", None, None), ("SERVO_OUTPUT_RAW", "time_usec", 20_000)])
def test_stream_intervals_in_vehicle_time(telemetry_window, mtype, field, interval):
    msgs = [m for m in telemetry_window if m.get_type() == mtype]
    if field is None:
        assert 2 <= len(msgs) <= 4  # 1 Hz over 3 s
        return
    stamps = [getattr(m, field) for m in msgs]
    steps = _intervals(stamps)
    assert steps, mtype
    # every stream is due every interval of vehicle time (lost datagrams would show as multiples)
    assert sorted(steps)[len(steps) // 2] == interval, (mtype, steps[:20])
    assert all(s % interval == 0 and s > 0 for s in steps), (mtype, steps[:20])


def test_rates_relative_to_the_100_hz_imu(telemetry_window):
    count = {}
    for m in telemetry_window:
        key = m.get_type()
        if key == "DEBUG_FLOAT_ARRAY":
            key = f"DFA{m.array_id}"
        if key == "NAMED_VALUE_INT":
            key = f"NVI_{m.name}"
        count[key] = count.get(key, 0) + 1
    imu = count["HIGHRES_IMU"]
    expected = {"ATTITUDE": 0.5, "SERVO_OUTPUT_RAW": 0.5, "SCALED_PRESSURE": 0.2, "GLOBAL_POSITION_INT": 0.1,
                "VFR_HUD": 0.1, "DFA1": 1.0, "DFA2": 1.0, "DFA3": 1.0, "DFA4": 1.0, "DFA5": 1.0,
                "NVI_PLY_STATE": 0.1, "NVI_PLY_IDX": 0.1, "NVI_PLY_CRC": 0.1, "NVI_PLY_ABRT": 0.1}
    for key, ratio in expected.items():
        assert count.get(key, 0) == pytest.approx(ratio * imu, rel=0.2, abs=2), (key, count)


def test_telemetry_contents_at_trim(telemetry_window):
    last = {}
    for m in telemetry_window:
        key = m.get_type() if m.get_type() != "DEBUG_FLOAT_ARRAY" else f"DFA{m.array_id}"
        last[key] = m
    imu, hud, gpi, sp, servo = (last[k] for k in ("HIGHRES_IMU", "VFR_HUD", "GLOBAL_POSITION_INT",
                                                   "SCALED_PRESSURE", "SERVO_OUTPUT_RAW"))
    assert imu.zacc == pytest.approx(-9.81, abs=0.3)  # z down, -9.81 at 1 g level
    assert hud.airspeed == pytest.approx(10.0, abs=0.5)
    assert gpi.lat / 1e7 == pytest.approx(48.0817, abs=0.02) and gpi.lon / 1e7 == pytest.approx(11.2835, abs=0.03)
    assert gpi.relative_alt / 1000 == pytest.approx(100.0, abs=5.0)
    assert gpi.alt == pytest.approx(gpi.relative_alt, abs=1000)  # home at mean sea level
    assert sp.temperature == 1500
    assert math.hypot(gpi.vx, gpi.vy) / 100 == pytest.approx(10.0, abs=0.6)  # velocities from V_TAS (calm air)
    assert hud.groundspeed == pytest.approx(10.0, abs=0.6) and hud.alt == pytest.approx(100.0, abs=5.0)
    att = last["ATTITUDE"]
    assert abs(math.degrees(att.roll)) < 2.0  # wings level in HOLD
    for pwm in (servo.servo1_raw, servo.servo2_raw, servo.servo3_raw):
        assert abs(pwm - 1500) < 60  # trim = 1500 us
    fhp = last["DFA1"]
    assert fhp.name == "FHP"
    assert fhp.data[0] == pytest.approx(10.0, abs=0.5)  # fhp.v_tas
    assert last["DFA5"].name == "AIR" and last["DFA5"].data[0] == pytest.approx(1.0, abs=0.05)  # n_z


def test_timesync_answers_tc1_zero(gcs):
    mark = gcs.mark()
    gcs.send("timesync_send", 0, 987654321)
    reply = gcs.wait("TIMESYNC", lambda m: m.ts1 == 987654321 and m.tc1 != 0, since=mark)
    hb_time_ms = gcs.wait("ATTITUDE", since=mark).time_boot_ms
    assert abs(reply.tc1 / 1e6 - hb_time_ms) < 2000  # vehicle time in ns


def test_request_message_autopilot_version(gcs):
    mark = gcs.mark()
    ack, _ = gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == ACCEPTED
    # docs/protocol.md says the message is sent "once after the ack"; the order is not asserted
    # here (finding A-1 in docs/acceptance.md), only that it arrives.
    version = gcs.wait("AUTOPILOT_VERSION", since=mark, timeout_s=2)
    wanted = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_FTP
              | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)
    assert version.capabilities & wanted == wanted


def test_request_message_unknown_id_denied_12(gcs):
    ack, _ = gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 9999)
    assert (ack.result, ack.result_param2) == (DENIED, 12)


def test_set_message_interval_and_restore(gcs):
    ack, _ = gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_VFR_HUD, 500_000)
    assert ack.result == ACCEPTED
    time.sleep(0.3)
    mark = gcs.mark()
    time.sleep(1.5)
    slow = len(gcs.since(mark, "VFR_HUD"))
    ack, _ = gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_VFR_HUD, 0)
    assert ack.result == ACCEPTED
    assert 2 <= slow <= 5  # 2 Hz instead of 10 Hz
    ack, _ = gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 100_000)
    assert (ack.result, ack.result_param2) == (DENIED, 12)


# ---------------------------------------------------------------- FTP and the channel map


def test_channel_map_over_ftp(ftp):
    listing = ftp.cmd_list(["/hapgs"])
    assert listing.error_code == mavftp.FtpError.Success
    assert "channel_map.json" in {e.name for e in listing.directory_listing}
    cmap = json.loads(ftp_get(ftp, "/hapgs/channel_map.json"))
    assert cmap["version"] == 1
    arrays = {a["array_id"]: a for a in cmap["arrays"]}
    assert {i: arrays[i]["name"] for i in sorted(arrays)} == {1: "FHP", 2: "SURF", 3: "STRUCT", 4: "LOADS", 5: "AIR"}
    fhp = {c["index"]: c for c in arrays[1]["channels"]}
    assert fhp[0]["name"] == "fhp.v_tas" and fhp[0]["unit"] == "m/s"
    assert fhp[0]["location_m"][1] == pytest.approx(4.0)  # probe boom ~4 m right of the centre line
    assert len(arrays[2]["channels"]) == 6
    for array in cmap["arrays"]:
        for channel in array["channels"]:
            assert {"index", "name", "unit"} <= set(channel)


def test_channel_map_is_read_only(ftp):
    assert ftp.cmd_rm(["/hapgs/channel_map.json"]).error_code == mavftp.FtpError.FileProtected
    assert ftp.cmd_rm(["/hapgs/does-not-exist"]).error_code == mavftp.FtpError.FileNotFound


def test_ftp_crc32_is_the_px4_variant(ftp, caplog):
    data = os.urandom(3000)
    ftp_put(ftp, data, "/hapgs/acc_crc.bin")
    with caplog.at_level(logging.INFO):
        assert ftp.cmd_crc(["/hapgs/acc_crc.bin"]).error_code == mavftp.FtpError.Success
    px4 = zlib.crc32(data, 0xFFFFFFFF) ^ 0xFFFFFFFF
    assert f"0x{px4:08x}" in caplog.text
    assert ftp_get(ftp, "/hapgs/acc_crc.bin") == data


# ---------------------------------------------------------------- player commands and reason codes


def test_unknown_command_is_unsupported_12_without_statustext(gcs):
    ack, texts = gcs.command(31099)
    assert (ack.result, ack.result_param2) == (UNSUPPORTED, 12)
    assert texts == []


def test_commands_for_another_system_are_ignored(gcs):
    mark = gcs.mark()
    gcs.send("command_long_send", 7, 1, ABORT, 0, 0, 0, 0, 0, 0, 0, 0)
    time.sleep(0.5)
    assert not gcs.since(mark, "COMMAND_ACK")


def test_broadcast_target_is_accepted(gcs):
    mark = gcs.mark()
    gcs.send("command_long_send", 0, 0, ABORT, 0, 0, 0, 0, 0, 0, 0, 0)
    assert gcs.wait("COMMAND_ACK", lambda m: m.command == ABORT, since=mark).result == ACCEPTED


def test_each_udp_datagram_is_exactly_one_frame(sitl):
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.settimeout(1.0)
        codec = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        sock.sendto(bytes(mavlink.MAVLink_param_request_read_message(1, 1, b"HPG_VS", -1).pack(codec)),
                    ("127.0.0.1", sitl))
        datagrams = []
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline and len(datagrams) < 300:
            datagrams.append(sock.recv(65536))
    assert len(datagrams) >= 100
    for d in datagrams:
        assert d[0] == 0xFD  # MAVLink 2
        signed = 13 if d[2] & 0x01 else 0
        assert len(d) == 10 + d[1] + 2 + signed, d[:12].hex()


def test_refusals_in_idle(gcs):
    reset_player(gcs)
    ack, texts = gcs.command(START)
    assert (ack.result, ack.result_param2) == (DENIED, 10)
    assert texts and texts[-1].text.startswith("HPG: ") and texts[-1].severity == mavlink.MAV_SEVERITY_WARNING
    ack, _ = gcs.command(ARM, 1)
    assert (ack.result, ack.result_param2) == (DENIED, 10)
    ack, _ = gcs.command(ARM, 0)
    assert (ack.result, ack.result_param2) == (DENIED, 8)


def test_load_without_file_is_1_and_state_failed(gcs):
    ack, texts = gcs.command(LOAD, *load_params(b"x", "sha256:" + "00" * 32, slot=7))
    assert (ack.result, ack.result_param2) == (DENIED, 1)
    assert texts and texts[-1].severity == mavlink.MAV_SEVERITY_WARNING
    assert gcs.player_state() == FAILED
    ack, _ = gcs.command(START)
    assert (ack.result, ack.result_param2) == (DENIED, 10)  # 10 in FAILED


@pytest.mark.parametrize("case,reason", [("crc", 2), ("hash", 3), ("format", 4), ("samples", 4),
                                         ("rate", 5), ("position", 6)])
def test_load_refusal_reason_codes(gcs, ftp, case, reason):
    good_hash = "sha256:" + hashlib.sha256(case.encode()).hexdigest()
    rows = ramp_rows(5.0)
    data = make_table(rows, content_hash=good_hash)
    params = load_params(data, good_hash, slot=3)
    if case == "crc":
        params[1] = (int(params[1]) + 1) & 0xFFFF
    elif case == "hash":
        params = load_params(data, "sha256:" + "12" * 32, slot=3)
    elif case == "format":
        data = data.replace(b"# hapgs-table 1", b"# hapgs-table 9")
        params = load_params(data, good_hash, slot=3)
    elif case == "samples":
        data = make_table(rows, content_hash=good_hash, samples=len(rows) + 1)
        params = load_params(data, good_hash, slot=3)
    elif case == "rate":
        data = make_table(ramp_rows(5.0, step_deg=1.0), content_hash=good_hash)  # 100 deg/s
        params = load_params(data, good_hash, slot=3)
    elif case == "position":
        data = make_table(ramp_rows(20.0), content_hash=good_hash)  # 20 deg > HPG_LIM_RUD 15 deg
        params = load_params(data, good_hash, slot=3)
    ftp_put(ftp, data, "/hapgs/manoeuvre_3.csv")
    ack, texts = gcs.command(LOAD, *params)
    assert (ack.result, ack.result_param2) == (DENIED, reason), [t.text for t in texts]
    assert texts and texts[-1].text.startswith("HPG: ")
    assert gcs.player_state() == FAILED


def test_table_too_large_is_7(gcs, ftp):
    content_hash = "sha256:" + "cd" * 32
    data = make_table(ramp_rows(2.0), content_hash=content_hash)
    ftp_put(ftp, data, "/hapgs/manoeuvre_2.csv")
    mark = gcs.mark()
    gcs.send("param_set_send", 1, 1, b"HPG_TBL_MAXB", 64.0, mavlink.MAV_PARAM_TYPE_REAL32)
    gcs.wait("PARAM_VALUE", lambda m: m.param_id == "HPG_TBL_MAXB" and m.param_value == 64.0, since=mark)
    try:
        ack, _ = gcs.command(LOAD, *load_params(data, content_hash, slot=2))
        assert (ack.result, ack.result_param2) == (DENIED, 7)
    finally:
        mark = gcs.mark()
        gcs.send("param_set_send", 1, 1, b"HPG_TBL_MAXB", 1048576.0, mavlink.MAV_PARAM_TYPE_REAL32)
        gcs.wait("PARAM_VALUE", lambda m: m.param_id == "HPG_TBL_MAXB" and m.param_value == 1048576.0, since=mark)


def test_hand_made_table_verifies_and_reports_crc(gcs, ftp):
    content_hash = "sha256:" + hashlib.sha256(b"hand").hexdigest()
    data = make_table(ramp_rows(3.0), content_hash=content_hash)
    ftp_put(ftp, data, "/hapgs/manoeuvre_1.csv")
    mark = gcs.mark()
    ack, _ = gcs.command(LOAD, *load_params(data, content_hash, slot=1))
    assert (ack.result, ack.result_param2) == (ACCEPTED, 0)
    crc = zlib.crc32(data) & 0xFFFFFFFF
    gcs.wait_player_state(VERIFIED, since=mark, timeout_s=2)
    # PLY_CRC: the CRC32 of the verified table as a signed int32 bit pattern (10 Hz and on change)
    gcs.wait("NAMED_VALUE_INT", lambda m: m.name == "PLY_CRC" and m.value & 0xFFFFFFFF == crc, since=mark,
             timeout_s=1.0)
    assert gcs.wait("STATUSTEXT", lambda m: "verified" in m.text, since=mark).severity == mavlink.MAV_SEVERITY_INFO
    ack, _ = gcs.command(START)
    assert (ack.result, ack.result_param2) == (DENIED, 8)  # 8 in VERIFIED
    ack, _ = gcs.command(ARM, 1)
    assert ack.result == ACCEPTED and gcs.player_state() == ARMED
    ack, _ = gcs.command(ARM, 0)
    assert ack.result == ACCEPTED and gcs.player_state() == VERIFIED
    reset_player(gcs)


def test_catalogue_table_flies_sample_exact_to_completion(gcs, ftp, catalogue_table):
    data = catalogue_table
    content_hash = header_value(data, "content_hash")
    samples = int(header_value(data, "samples"))
    ftp_put(ftp, data, "/hapgs/manoeuvre.csv")
    ack, _ = gcs.command(LOAD, *load_params(data, content_hash))
    assert (ack.result, ack.result_param2) == (ACCEPTED, 0)
    ack, _ = gcs.command(ARM, 1)
    assert ack.result == ACCEPTED
    ack, _ = gcs.command(ARM, 1)
    assert ack.result == ACCEPTED and gcs.player_state() == ARMED  # arming when ARMED: accepted, no change
    mark = gcs.mark()
    ack, _ = gcs.command(START)
    assert (ack.result, ack.result_param2) == (ACCEPTED, 0)
    # a retry with confirmation > 0 right after gets the same ack and is not executed twice
    retry, _ = gcs.command(START, confirmation=1)
    assert (retry.result, retry.result_param2) == (ACCEPTED, 0)
    gcs.wait_player_state(RUNNING, since=mark, timeout_s=1)
    for command, params in ((START, ()), (ARM, (1,)), (LOAD, load_params(data, content_hash))):
        ack, _ = gcs.command(command, *params)
        assert (ack.result, ack.result_param2) == (DENIED, 9), command
    hb = gcs.wait("HEARTBEAT", since=mark, timeout_s=2)
    assert hb.custom_mode == 1  # MANOEUVRE
    done = gcs.wait_player_state(COMPLETED, since=mark, timeout_s=samples / 100 + 3)
    assert gcs.wait("HEARTBEAT", since=gcs.mark(), timeout_s=2).custom_mode == 0  # HOLD at once
    during = gcs.since(mark)
    indices = [m.value for m in during if m.get_type() == "NAMED_VALUE_INT" and m.name == "PLY_IDX"
               and m.value >= 0]
    assert indices and max(indices) <= samples - 1 and max(indices) >= samples - 15
    assert indices == sorted(indices)
    # commanded rudder (SURF cmd_rudder, 100 Hz) follows the table: peak 10 deg, steps <= 0.3 deg
    surf = [m.data[2] for m in during if m.get_type() == "DEBUG_FLOAT_ARRAY" and m.array_id == 2]
    assert max(surf) == pytest.approx(10.0, abs=1e-3) and min(surf) == pytest.approx(-10.0, abs=1e-3)
    assert max(abs(b - a) for a, b in zip(surf, surf[1:])) <= 0.3 + 1e-4
    servo = [m.servo3_raw for m in during if m.get_type() == "SERVO_OUTPUT_RAW"]
    assert max(servo) >= 1500 + 500 * 9.0 / 15.0  # +10 deg of the +-15 deg range, actual position
    assert done is not None
    ack, _ = gcs.command(START)
    assert (ack.result, ack.result_param2) == (DENIED, 8)  # 8 in COMPLETED
    ack, _ = gcs.command(ARM, 1)
    assert (ack.result, ack.result_param2) == (DENIED, 10)  # a new LOAD is needed


def test_abort_while_running_returns_to_trim_at_the_rate_limit(gcs, ftp, catalogue_table):
    data = catalogue_table
    content_hash = header_value(data, "content_hash")
    ftp_put(ftp, data, "/hapgs/manoeuvre.csv")
    assert gcs.command(LOAD, *load_params(data, content_hash))[0].result == ACCEPTED
    assert gcs.command(ARM, 1)[0].result == ACCEPTED
    mark = gcs.mark()
    assert gcs.command(START)[0].result == ACCEPTED
    gcs.wait("DEBUG_FLOAT_ARRAY", lambda m: m.array_id == 2 and m.data[2] > 5.0, since=mark, timeout_s=2)
    abort_mark = gcs.mark()
    ack, _ = gcs.command(ABORT, 42)
    assert (ack.result, ack.result_param2) == (ACCEPTED, 0)
    gcs.wait_player_state(ABORTED, since=abort_mark, timeout_s=1)
    gcs.wait("NAMED_VALUE_INT", lambda m: m.name == "PLY_ABRT" and m.value == 20, since=abort_mark, timeout_s=1)
    time.sleep(1.0)
    after = [m.data[2] for m in gcs.since(abort_mark, "DEBUG_FLOAT_ARRAY") if m.array_id == 2]
    # RECOVER: from >5 deg back to trim within ~|delta|/30 deg/s; then HOLD's recovery autopilot
    # (yaw damper) commands small deflections of its own
    assert min(abs(v) for v in after[:60]) < 1.0, after[:60]
    assert abs(after[-1]) < 3.0
    assert max(abs(b - a) for a, b in zip(after, after[1:])) <= 0.3 + 1e-4  # HPG_RATE_LIM / HPG_LOOP_HZ
    assert gcs.wait("HEARTBEAT", since=gcs.mark(), timeout_s=2).custom_mode == 0  # HOLD after RECOVER
    ack, _ = gcs.command(ABORT, 0)
    assert ack.result == ACCEPTED  # always accepted


def test_start_refused_11_near_the_outer_envelope(gcs, ftp):
    """START is refused with 11 when V_TAS is within HPG_OUT_MARG of V_S; parameters act at once."""
    content_hash = "sha256:" + hashlib.sha256(b"env").hexdigest()
    data = make_table(ramp_rows(2.0), content_hash=content_hash)
    ftp_put(ftp, data, "/hapgs/manoeuvre_1.csv")
    assert gcs.command(LOAD, *load_params(data, content_hash, slot=1))[0].result == ACCEPTED
    assert gcs.command(ARM, 1)[0].result == ACCEPTED
    mark = gcs.mark()
    gcs.send("param_set_send", 1, 1, b"HPG_VS", 9.8, mavlink.MAV_PARAM_TYPE_REAL32)
    gcs.wait("PARAM_VALUE", lambda m: m.param_id == "HPG_VS" and m.param_value == pytest.approx(9.8), since=mark)
    try:
        ack, texts = gcs.command(START)
        assert (ack.result, ack.result_param2) == (DENIED, 11), [t.text for t in texts]
        assert gcs.player_state() == ARMED
    finally:
        mark = gcs.mark()
        gcs.send("param_set_send", 1, 1, b"HPG_VS", 6.5, mavlink.MAV_PARAM_TYPE_REAL32)
        gcs.wait("PARAM_VALUE", lambda m: m.param_id == "HPG_VS" and m.param_value == 6.5, since=mark)
        reset_player(gcs)


def test_garbage_and_bad_crc_are_counted_in_errors_comm(gcs, sitl):
    """docs/protocol.md: SYS_STATUS errors_comm counts garbage, bad-CRC and unknown-id frames."""
    import socket

    before = gcs.wait("SYS_STATUS", since=gcs.mark(), timeout_s=2.5).errors_comm
    good = mavlink.MAVLink_param_request_read_message(1, 1, b"HPG_VS", -1)
    codec = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    frame = bytearray(good.pack(codec))
    frame[-1] ^= 0xFF  # bad CRC
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for payload in (b"\x00garbage garbage", bytes(frame), b"\xfd\x01\x02"):
            sock.sendto(payload, ("127.0.0.1", sitl))
    deadline = time.monotonic() + 4
    after = before
    while after <= before and time.monotonic() < deadline:
        after = gcs.wait("SYS_STATUS", since=gcs.mark(), timeout_s=2.5).errors_comm
    assert after >= before + 2, (before, after)
    assert gcs.wait("HEARTBEAT", since=gcs.mark(), timeout_s=2.5)  # and it keeps flying


def test_param_set_not_finite_is_refused(gcs):
    mark = gcs.mark()
    gcs.send("param_set_send", 1, 1, b"HPG_VNE", float("nan"), mavlink.MAV_PARAM_TYPE_REAL32)
    echo = gcs.wait("PARAM_VALUE", lambda m: m.param_id == "HPG_VNE", since=mark)
    assert echo.param_value == 14.5


def test_free_response_time_holds_trim_in_running_then_completes(gcs, ftp):
    """docs/protocol.md HPG_FREE_S: after the last sample trim is held open loop (RUNNING,
    PLY_IDX = last sample), then COMPLETED; the commanded surface is the table value exactly."""
    content_hash = "sha256:" + hashlib.sha256(b"free").hexdigest()
    rows = ramp_rows(3.0, step_deg=0.25, hold=10)
    table_values = {round(r[2], 6) for r in rows}
    data = make_table(rows, content_hash=content_hash)
    ftp_put(ftp, data, "/hapgs/manoeuvre_1.csv")
    mark = gcs.mark()
    gcs.send("param_set_send", 1, 1, b"HPG_FREE_S", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    gcs.wait("PARAM_VALUE", lambda m: m.param_id == "HPG_FREE_S" and m.param_value == 1.0, since=mark)
    try:
        assert gcs.command(LOAD, *load_params(data, content_hash, slot=1))[0].result == ACCEPTED
        assert gcs.command(ARM, 1)[0].result == ACCEPTED
        mark = gcs.mark()
        assert gcs.command(START)[0].result == ACCEPTED
        started = time.monotonic()
        gcs.wait_player_state(COMPLETED, since=mark, timeout_s=5)
        elapsed = time.monotonic() - started
        assert elapsed >= len(rows) / 100 + 0.8, elapsed  # table + ~1 s free response
        during = gcs.since(mark)
        indices = [m.value for m in during if m.get_type() == "NAMED_VALUE_INT" and m.name == "PLY_IDX" and m.value >= 0]
        assert indices and max(indices) <= len(rows) - 1
        # held at the last sample for ~1 s, on the vehicle's own clock (a SITL starved by a loaded
        # machine catches up its ticks in a burst, and the periodic PLY_IDX reports of that second
        # may then never go out; the state edges always do)
        states = [(m.value, m.time_boot_ms) for m in during if m.get_type() == "NAMED_VALUE_INT" and m.name == "PLY_STATE"]
        t_running = next(t for v, t in states if v == RUNNING)
        t_completed = next(t for v, t in states if v == COMPLETED)
        assert t_completed - t_running >= (len(rows) / 100 + 0.8) * 1000, states
        running = False
        commanded = []
        for m in during:
            if m.get_type() == "NAMED_VALUE_INT" and m.name == "PLY_STATE":
                running = m.value == RUNNING
            elif running and m.get_type() == "DEBUG_FLOAT_ARRAY" and m.array_id == 2:
                commanded.append(m.data[2])
        assert commanded and max(commanded) == pytest.approx(3.0, abs=1e-6)
        assert all(any(abs(v - t) < 1e-5 for t in table_values) for v in commanded)
    finally:
        mark = gcs.mark()
        gcs.send("param_set_send", 1, 1, b"HPG_FREE_S", 0.0, mavlink.MAV_PARAM_TYPE_REAL32)
        gcs.wait("PARAM_VALUE", lambda m: m.param_id == "HPG_FREE_S" and m.param_value == 0.0, since=mark)


def test_command_int_is_handled_like_command_long(gcs, ftp):
    content_hash = "sha256:" + hashlib.sha256(b"int").hexdigest()
    data = make_table(ramp_rows(2.0), content_hash=content_hash)
    ftp_put(ftp, data, "/hapgs/manoeuvre_1.csv")
    assert gcs.command(LOAD, *load_params(data, content_hash, slot=1))[0].result == ACCEPTED
    mark = gcs.mark()
    gcs.send("command_int_send", 1, 1, 0, ARM, 0, 0, 1.0, 0, 0, 0, 0, 0, 0)
    ack = gcs.wait("COMMAND_ACK", lambda m: m.command == ARM, since=mark)
    assert ack.result == ACCEPTED
    assert gcs.player_state() == ARMED
    reset_player(gcs)


def test_gcs_heartbeat_loss_aborts_an_armed_manoeuvre(gcs, ftp):
    """Last test of the module: after it the vehicle has heard a GCS heartbeat."""
    content_hash = "sha256:" + hashlib.sha256(b"hb").hexdigest()
    data = make_table(ramp_rows(2.0), content_hash=content_hash)
    ftp_put(ftp, data, "/hapgs/manoeuvre_1.csv")
    mark = gcs.mark()
    gcs.send("param_set_send", 1, 1, b"HPG_GCS_TMO", 0.5, mavlink.MAV_PARAM_TYPE_REAL32)
    gcs.wait("PARAM_VALUE", lambda m: m.param_id == "HPG_GCS_TMO" and m.param_value == 0.5, since=mark)
    try:
        assert gcs.command(LOAD, *load_params(data, content_hash, slot=1))[0].result == ACCEPTED
        assert gcs.command(ARM, 1)[0].result == ACCEPTED
        mark = gcs.mark()
        gcs.send("heartbeat_send", mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)
        gcs.wait_player_state(ABORTED, since=mark, timeout_s=3)
        assert gcs.wait("NAMED_VALUE_INT", lambda m: m.name == "PLY_ABRT" and m.value == 21, since=mark,
                        timeout_s=1)
        time.sleep(0.3)
        texts = [(m.severity, m.text) for m in gcs.since(mark, "STATUSTEXT")]
        assert any(sev == mavlink.MAV_SEVERITY_WARNING and text.startswith("HPG: abort") for sev, text in texts), texts
    finally:
        mark = gcs.mark()
        gcs.send("param_set_send", 1, 1, b"HPG_GCS_TMO", 60.0, mavlink.MAV_PARAM_TYPE_REAL32)
        gcs.wait("PARAM_VALUE", lambda m: m.param_id == "HPG_GCS_TMO" and m.param_value == 60.0, since=mark)
