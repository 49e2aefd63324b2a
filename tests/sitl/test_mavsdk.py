"""MAVSDK 4.x (native binding, a MAVLink client we did not write) against the SITL vehicle.

Heartbeat/discovery, telemetry, parameters, FTP list, upload, download and CRC compare.
"""

from __future__ import annotations

import threading
import time

import pytest

mavsdk = pytest.importorskip("mavsdk")
from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.ftp import Ftp, FtpResult  # noqa: E402
from mavsdk.plugins.param import Param  # noqa: E402
from mavsdk.plugins.telemetry import Telemetry  # noqa: E402

pytestmark = pytest.mark.timeout(60)


def _free_udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def mavsdk_system(vehicle_factory):
    port = _free_udp_port()
    vehicle = vehicle_factory(f"udpout:127.0.0.1:{port}")  # real time, sends to MAVSDK's udpin
    gcs = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    assert gcs.add_any_connection(f"udpin://127.0.0.1:{port}").name == "SUCCESS"
    system = gcs.first_autopilot(10.0)
    assert system is not None, "MAVSDK discovered no autopilot (no HEARTBEAT understood)"
    yield vehicle, system
    gcs.destroy()


def _wait_transfer(start) -> tuple[FtpResult, list]:
    done = threading.Event()
    results: list = []

    def callback(result, progress, _user_data):
        results.append((result, progress.bytes_transferred, progress.total_bytes))
        if result != FtpResult.NEXT:
            done.set()

    start(callback)
    assert done.wait(20.0), "MAVSDK FTP transfer did not finish"
    return results[-1][0], results


def test_mavsdk_heartbeat_telemetry_params_ftp(mavsdk_system, tmp_path):
    vehicle, system = mavsdk_system
    assert system.is_connected() and system.has_autopilot()
    assert system.get_system_id() == 1

    telemetry = Telemetry(system)
    deadline = time.monotonic() + 5
    while telemetry.attitude_euler().timestamp_us == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    euler = telemetry.attitude_euler()
    assert euler.timestamp_us > 0
    assert abs(euler.roll_deg) < 5 and abs(euler.pitch_deg) < 15
    position = telemetry.position()
    while position.relative_altitude_m != position.relative_altitude_m and time.monotonic() < deadline:  # NaN
        time.sleep(0.05)
        position = telemetry.position()
    assert position.relative_altitude_m == pytest.approx(100.0, abs=5.0)
    assert position.latitude_deg == pytest.approx(48.08, abs=0.01)

    param = Param(system)
    assert param.get_param_float("HPG_VNE") == pytest.approx(14.5)
    param.set_param_float("HPG_GCS_TMO", 4.5)
    assert vehicle.core.params["HPG_GCS_TMO"] == pytest.approx(4.5)
    assert param.get_param_float("HPG_GCS_TMO") == pytest.approx(4.5)
    names = {p.name for p in param.get_all_params().float_params}
    assert {"HPG_VS", "HPG_VOMIN", "HPG_VOMAX", "HPG_VNE", "HPG_TBL_MAXB"} <= names

    ftp = Ftp(system)
    entries = {e.name: e for e in ftp.list_directory("/hapgs").entries}
    assert "channel_map.json" in entries
    assert entries["channel_map.json"].size_bytes == len(vehicle.core.vfs.read("/hapgs/channel_map.json"))

    local = tmp_path / "table.csv"
    payload = bytes(range(256)) * 37 + b"tail"
    local.write_bytes(payload)
    result, progress = _wait_transfer(lambda cb: ftp.upload_async(str(local), "/hapgs", cb))
    assert result == FtpResult.SUCCESS, progress[-3:]
    assert vehicle.core.vfs.read("/hapgs/table.csv") == payload
    assert ftp.are_files_identical(str(local), "/hapgs/table.csv") is True

    download_dir = tmp_path / "down"
    download_dir.mkdir()
    for use_burst in (False, True):
        result, progress = _wait_transfer(
            lambda cb, b=use_burst: ftp.download_async("/hapgs/channel_map.json", str(download_dir), b, cb))
        assert result == FtpResult.SUCCESS, (use_burst, progress[-3:])
        assert (download_dir / "channel_map.json").read_bytes() == vehicle.core.vfs.read("/hapgs/channel_map.json")
        (download_dir / "channel_map.json").unlink()
