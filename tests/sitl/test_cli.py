"""``hapgs sitl`` as a process: prints where it listens, speaks MAVLink, stops on SIGTERM."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys

import pytest

from tests.sitl.gcs_link import PymavlinkLink

pytestmark = pytest.mark.timeout(60)


def _hapgs(*args: str, **kwargs) -> subprocess.Popen:
    env = dict(os.environ, MAVLINK20="1")
    return subprocess.Popen([sys.executable, "-m", "groundstation.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, **kwargs)


def test_sitl_command_serves_mavlink_until_sigterm():
    process = _hapgs("sitl", "--mavlink", "tcpin:127.0.0.1:0", "--speedup", "4", "--seed", "3")
    try:
        first = process.stdout.readline()
        match = re.search(r"listening \(TCP\) 127\.0\.0\.1:(\d+)", first)
        assert match, first
        gcs = PymavlinkLink(f"tcp:127.0.0.1:{match.group(1)}")
        try:
            gcs.heartbeat()
            heartbeat = gcs.wait_for("HEARTBEAT", lambda m: m.get_srcSystem() == 1, timeout_s=10)
            assert heartbeat.type == 1  # MAV_TYPE_FIXED_WING
            imu = gcs.wait_for("HIGHRES_IMU", lambda m: m.time_usec > 2_000_000, timeout_s=10)
            assert imu.zacc < -8
        finally:
            gcs.close()
        process.send_signal(signal.SIGTERM)
        _out, err = process.communicate(timeout=10)
        assert process.returncode == 0
        assert "stopped at t=" in err
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()


@pytest.mark.parametrize("args, message", [
    (["--mavlink", "udpin:192.0.2.1:14550"], "not a loopback address"),
    (["--mavlink", "serial:/dev/ttyUSB0"], "expected one of"),
    (["--mavlink", "udpin:127.0.0.1:0", "--speedup", "0"], "--speedup"),
])
def test_sitl_command_user_errors(args, message, capsys):
    from groundstation.cli import main

    assert main(["sitl", *args]) == 2
    err = capsys.readouterr().err
    assert message in err and err.startswith("hapgs: error:")


def _mavlink1_frame(msg) -> bytes:
    from protocol.mavlink import new_codec

    return bytes(msg.pack(new_codec(255, 190), force_mavlink1=True))


@pytest.mark.parametrize("allow", [False, True])
def test_sitl_refuses_mavlink1_unless_allowed(allow):
    """Issue 12: the contract is MAVLink 2 only; ``--allow-mavlink1`` lets MAVLink 1 frames in."""
    from protocol.mavlink import mavlink

    process = _hapgs("sitl", "--mavlink", "tcpin:127.0.0.1:0", *(["--allow-mavlink1"] if allow else []))
    try:
        port = re.search(r"listening \(TCP\) 127\.0\.0\.1:(\d+)", process.stdout.readline()).group(1)
        gcs = PymavlinkLink(f"tcp:127.0.0.1:{port}")
        try:
            request = mavlink.MAVLink_param_request_read_message(1, 1, b"HPG_VNE", -1)
            gcs.send_bytes(_mavlink1_frame(request))
            gcs.barrier(timeout_s=10)  # a MAVLink 2 request after it is answered: it has been read
            answered = [m for m in gcs.messages("PARAM_VALUE") if m.param_id == "HPG_VNE"]
            assert bool(answered) == allow
            if allow:
                assert answered[0].get_msgbuf()[0] == 0xFD  # answers stay MAVLink 2
        finally:
            gcs.close()
        process.send_signal(signal.SIGTERM)
        _out, err = process.communicate(timeout=10)
        assert f"MAVLink 1 refused {0 if allow else 1}" in err
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
