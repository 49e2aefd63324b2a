"""Our FtpClient against an FTP server we did not write: MAVSDK's C++ MAVLink FTP server."""

from __future__ import annotations

import socket

import pytest

from protocol.ftp import ftp_crc32
from telemetry.ftp import FtpClient, FtpFileNotFound
from tests.sitl.gcs_link import PymavlinkLink

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def mavsdk_server(tmp_path):
    mavsdk = pytest.importorskip("mavsdk.mavsdk")
    from mavsdk.component_type import ComponentType
    from mavsdk.plugins.ftp_server import FtpServer

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    instance = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(ComponentType.AUTOPILOT))
    instance.add_any_connection(f"udpin://127.0.0.1:{port}")
    server = FtpServer(instance.server_component())
    server.set_root_dir(str(tmp_path))
    link = PymavlinkLink(f"udpout:127.0.0.1:{port}")
    link.heartbeat()
    # the server learns our address from our heartbeat; its own heartbeat reaching us says it has
    link.wait_for("HEARTBEAT", lambda m: m.get_srcSystem() != 255, timeout_s=10.0)
    yield link, tmp_path
    link.close()
    instance.destroy()


def test_our_client_against_mavsdk_ftp_server(mavsdk_server):
    link, root = mavsdk_server
    data = bytes((i * 7) % 256 for i in range(10_000))
    with FtpClient(link, timeout_s=0.5, retries=4) as ftp:
        assert ftp.upload("/up.bin", data) == ftp_crc32(data)
        assert (root / "up.bin").read_bytes() == data
        assert ftp.crc32("/up.bin") == ftp_crc32(data)  # same CRC variant as PX4/ArduPilot
        ftp.burst = False
        assert ftp.download("/up.bin") == data  # ReadFile
        ftp.burst = True
        assert ftp.download("/up.bin") == data  # BurstReadFile
        ftp.mkdir("/sub")
        assert (root / "sub").is_dir()
        ftp.rename("/up.bin", "/sub/moved.bin")
        entries = {e.name: e for e in ftp.list_directory("/sub")}
        assert entries["moved.bin"].kind == "file" and entries["moved.bin"].size == len(data)
        with pytest.raises(FtpFileNotFound):
            ftp.download("/missing.bin")
        ftp.remove("/sub/moved.bin")
        assert not (root / "sub" / "moved.bin").exists()
        ftp.rmdir("/sub")
        assert not (root / "sub").exists()
