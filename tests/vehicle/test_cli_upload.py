"""``hapgs upload`` against the SITL and against an independent MAVLink FTP server (MAVSDK's)."""

from __future__ import annotations

import re
import socket
from importlib import resources

import pytest

from groundstation.cli import main
from groundstation.cli.vehicle import load_approved_table
from groundstation.vehicle import ftp_crc32_variants

pytestmark = pytest.mark.timeout(60)

ID = "rud-doublet-short-right"


def _port(address) -> str:
    return f"udpout:{address[0]}:{address[1]}"


def test_upload_and_player_verify_against_the_sitl(sitl, capsys):
    code = main(["upload", ID, "--mavlink", _port(sitl.local_address)])
    out = capsys.readouterr().out
    assert code == 0, out
    table = load_approved_table(ID).to_file_bytes()
    crc = ftp_crc32_variants(table)
    assert f"{len(table)} bytes to /hapgs/manoeuvre.csv" in out
    # CalcFileCRC32 is the PX4/ArduPilot variant (docs/protocol.md), LOAD/VERIFY carries zlib's
    assert f"0x{crc['zlib']:08x} (zlib), vehicle CalcFileCRC32 0x{crc['raw']:08x}: match" in out
    assert "player LOAD/VERIFY: VERIFIED" in out
    assert sitl.core.player.state.name == "VERIFIED"  # the vehicle itself says so


def test_upload_remote_path_only_checks_the_crc(sitl, capsys):
    code = main(["upload", ID, "--mavlink", _port(sitl.local_address), "--remote-path", "/hapgs/bench.csv",
                 "--json"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert '"remote_path": "/hapgs/bench.csv"' in out and '"verified": true' in out
    assert '"player": null' in out


@pytest.fixture
def mavsdk_ftp_server(tmp_path):
    """MAVSDK's C++ MAVLink FTP server (an independent implementation) serving ``tmp_path``."""
    mavsdk = pytest.importorskip("mavsdk.mavsdk")
    from mavsdk.component_type import ComponentType
    from mavsdk.plugins.ftp_server import FtpServer

    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    config = mavsdk.Configuration.create_with_component_type(ComponentType.AUTOPILOT)
    instance = mavsdk.Mavsdk(config)
    instance.add_any_connection(f"udpin://127.0.0.1:{port}")
    server = FtpServer(instance.server_component())
    server.set_root_dir(str(tmp_path))
    yield ("127.0.0.1", port), tmp_path
    instance.destroy()


def test_upload_against_mavsdk_ftp_server(mavsdk_ftp_server, capsys):
    address, root = mavsdk_ftp_server
    code = main(["upload", ID, "--mavlink", _port(address), "--remote-path", "/table.csv"])
    out = capsys.readouterr().out
    assert code == 0, out
    data = load_approved_table(ID).to_file_bytes()
    assert (root / "table.csv").read_bytes() == data
    raw = ftp_crc32_variants(data)["raw"]
    assert f"vehicle CalcFileCRC32 0x{raw:08x}: match (CRC-32 init 0, no final xor" in out
    assert "no player commands" in out


@pytest.fixture
def silent_vehicle():
    """A UDP socket standing in for a vehicle: records whatever reaches it."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.3)
    yield sock
    sock.close()


def _received(sock) -> bytes:
    try:
        return sock.recv(65536)
    except TimeoutError:
        return b""


def _catalogue(tmp_path, edit):
    text = resources.files("manoeuvre_lib").joinpath("catalogue.toml").read_text()
    path = tmp_path / "catalogue.toml"
    path.write_text(edit(text))
    return str(path)


def test_changed_definition_is_refused_before_anything_is_sent(tmp_path, silent_vehicle, capsys):
    def stronger(text):  # the stabiliser doublet "first up" at 12 deg instead of Table 5's 10 deg
        head, sep, tail = text.partition('id = "stab-doublet-up"')
        return head + sep + tail.replace("amplitude_deg = 10.0", "amplitude_deg = 12.0", 1)

    path = _catalogue(tmp_path, stronger)
    code = main(["upload", "stab-doublet-up", "--catalogue", path, "--mavlink", _port(silent_vehicle.getsockname())])
    err = capsys.readouterr().err
    assert code == 2 and "changed after its approval" in err
    assert _received(silent_vehicle) == b""


def test_unapproved_and_unknown_are_refused(tmp_path, silent_vehicle, capsys):
    def unapprove(text):
        head, sep, tail = text.partition('id = "stab-doublet-down"')
        return head + sep + re.sub(r"\[manoeuvre\.approval\][^\[]*", "", tail, count=1)

    path = _catalogue(tmp_path, unapprove)
    target = _port(silent_vehicle.getsockname())
    assert main(["upload", "stab-doublet-down", "--catalogue", path, "--mavlink", target]) == 2
    assert "is not approved" in capsys.readouterr().err
    assert main(["upload", "stab-dublet-up", "--mavlink", target]) == 2
    assert "unknown manoeuvre id" in capsys.readouterr().err
    assert _received(silent_vehicle) == b""


def test_no_vehicle_is_a_clear_error(silent_vehicle, capsys):
    code = main(["upload", ID, "--mavlink", _port(silent_vehicle.getsockname()), "--timeout", "0.5"])
    assert code == 2 and "no heartbeat from system 1" in capsys.readouterr().err


def test_player_commands_against_a_plain_ftp_server_say_so(mavsdk_ftp_server, capsys):
    address, root = mavsdk_ftp_server
    (root / "hapgs").mkdir()
    code = main(["upload", ID, "--mavlink", _port(address)])  # no --remote-path: asks for LOAD/VERIFY too
    captured = capsys.readouterr()
    assert code == 1
    assert ": match" in captured.out  # the FTP part worked
    assert "player LOAD/VERIFY: NO ANSWER" in captured.out or "REFUSED" in captured.out
    assert "upload NOT verified" in captured.err
