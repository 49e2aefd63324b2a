"""Issue 11 item 6: MAVLink 2 signing between the ground station's link and the SITL.

Signing round trip with the SITL (setup over the link, then a manoeuvre flown signed), a wrong
key refused on both sides, an unsigned sender changing nothing once signing is on, and the
``hapgs signing`` / ``hapgs record --signing-key-file`` command line as a user runs it.
Real processes and sockets on loopback.
"""

from __future__ import annotations

import os
import re
import socket
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from groundstation.cli.vehicle import load_approved_table
from groundstation.vehicle import VehicleClient
from groundstation.vehicle.signing import SigningSetupError, remove_signing, setup_signing
from protocol.mavlink import mavlink, new_codec
from protocol.signing import MessageSigning, frame_is_signed, key_fingerprint, load_key_file, write_key_file
from telemetry.link import open_link

from .conftest import wait_until

pytestmark = pytest.mark.timeout(90)
KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def sitl_unsigned():
    from sim_bridge.autopilot.runner import SitlVehicle
    from sim_bridge.model import FlexibleHapSim

    vehicle = SitlVehicle(FlexibleHapSim(seed=3), "udpin:127.0.0.1:0")
    vehicle.start()
    yield vehicle
    vehicle.close()


def test_signing_round_trip_setup_then_a_signed_manoeuvre(sitl_unsigned):
    vehicle = sitl_unsigned
    link = open_link(f"udpout:127.0.0.1:{vehicle.local_address[1]}", heartbeat=True)
    sent: list[bytes] = []
    link.subscribe_sent(lambda r: sent.append(r.raw))
    try:
        assert setup_signing(link, KEY, timeout_s=30) == key_fingerprint(KEY)
        assert vehicle.core.signing is not None and vehicle.core.signing.fingerprint == key_fingerprint(KEY)
        before = len(sent)
        # frames the vehicle sent unsigned while SETUP_SIGNING was on its way were refused: count from here
        link.flush(timeout_s=5)
        rejected_before = link.stats().signature_rejected
        with VehicleClient(link) as client:
            report = client.upload_table(load_approved_table("rud-doublet-short-left"))
            client.verify(report)
            client.arm()
            client.start()
            assert client.wait_player_state(["COMPLETED", "ABORTED"], timeout_s=20.0) == "COMPLETED"
        stats = link.stats()
        assert stats.signed_ok > 100 and stats.signature_rejected == rejected_before
        assert all(frame_is_signed(frame) for frame in sent[before:])  # everything we sent was signed
        assert vehicle.core.counters["rx_unsigned_refused"] <= 2  # at most the setup's own repeats
        assert vehicle.core.counters["rx_bad_signature"] == 0
        remove_signing(link, KEY, timeout_s=30)
        assert vehicle.core.signing is None
    finally:
        link.close()


def test_wrong_key_is_refused_both_ways(vehicle_factory_signed):
    link = open_link("udpin:127.0.0.1:0", heartbeat=True, signing_key=OTHER_KEY)
    # the vehicle sends to us (udpout), signed with its key, which is not ours
    vehicle = vehicle_factory_signed(KEY, f"udpout:127.0.0.1:{link.local_address[1]}")
    rejected: list[tuple[tuple[int, int], str]] = []
    link.subscribe_rejected(lambda source, verdict: rejected.append((source, verdict)))
    try:
        wait_until(lambda: link.stats().bad_signature >= 3, timeout_s=30, what="the vehicle's frames refused")
        assert link.last("HEARTBEAT") is None  # nothing signed with another key is delivered
        assert rejected[0] == ((1, 1), "bad_signature")
        assert link.stats().rejected_by_source[(1, 1)] >= 3
        wait_until(lambda: vehicle.core.counters["rx_bad_signature"] >= 1, timeout_s=30,
                   what="our heartbeat refused by the vehicle")
        with pytest.raises(SigningSetupError, match="no heartbeat"):  # it cannot be re-keyed without its key
            setup_signing(link, OTHER_KEY, current_key=OTHER_KEY, timeout_s=2)
        assert vehicle.core.signing.fingerprint == key_fingerprint(KEY)
    finally:
        link.close()


@pytest.fixture
def vehicle_factory_signed():
    from sim_bridge.autopilot.runner import SitlVehicle
    from sim_bridge.model import FlexibleHapSim

    made = []

    def factory(key: bytes, connection: str = "udpin:127.0.0.1:0"):
        vehicle = SitlVehicle(FlexibleHapSim(seed=3), connection, signing_key=key)
        vehicle.start()
        made.append(vehicle)
        return vehicle

    yield factory
    for vehicle in made:
        vehicle.close()


def test_an_unsigned_sender_changes_nothing_once_signing_is_on(vehicle_factory_signed):
    """Issue 11's finding, with signing on: one NAMED_VALUE_INT PLY_STATE=4 (COMPLETED) from a
    sender pretending to be the vehicle, unsigned, is refused by the link and never reaches the
    command client's view of the vehicle."""
    vehicle = vehicle_factory_signed(KEY)
    link = open_link(f"udpout:127.0.0.1:{vehicle.local_address[1]}", heartbeat=True, signing_key=KEY)
    try:
        with VehicleClient(link) as client:
            client.wait_player_state("IDLE", timeout_s=10.0)
            forger = new_codec(1, 1)  # the vehicle's own ids, but no key
            frame = bytes(mavlink.MAVLink_named_value_int_message(0, b"PLY_STATE", 4).pack(forger))
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
                sock.bind(("127.0.0.1", 0))
                for _ in range(5):
                    sock.sendto(frame, link.local_address)
            wait_until(lambda: link.stats().unsigned_rejected >= 5, timeout_s=30, what="the forgeries refused")
            link.flush(timeout_s=5)
            assert client.snapshot().player_state == "IDLE"
            assert link.stats().rejected_by_source[(1, 1)] >= 5
    finally:
        link.close()


# ---------------------------------------------------------------- the command line
def _hapgs(*args: str, **kwargs) -> subprocess.CompletedProcess:
    env = dict(os.environ, MAVLINK20="1")
    return subprocess.run([sys.executable, "-m", "groundstation.cli", *args], capture_output=True, text=True,
                          env=env, timeout=120, **kwargs)


def test_keygen_writes_a_private_key_outside_repositories(tmp_path):
    key_file = tmp_path / "signing.key"
    result = _hapgs("signing", "keygen", "--key-file", str(key_file))
    assert result.returncode == 0, result.stderr
    assert stat.S_IMODE(key_file.stat().st_mode) == 0o600
    key = load_key_file(key_file)
    assert key.hex() not in result.stdout + result.stderr and key_fingerprint(key) in result.stdout
    again = _hapgs("signing", "keygen", "--key-file", str(key_file))
    assert again.returncode == 2 and "exists" in again.stderr
    inside = _hapgs("signing", "keygen", "--key-file", str(ROOT / "tests" / "leaked.key"))
    assert inside.returncode == 2 and "git work tree" in inside.stderr and not (ROOT / "tests" / "leaked.key").exists()
    key_file.chmod(0o644)
    readable = _hapgs("signing", "setup", "--mavlink", "udpout:127.0.0.1:9", "--key-file", str(key_file))
    assert readable.returncode == 2 and "chmod 600" in readable.stderr


def test_setup_and_record_from_the_command_line(tmp_path):
    key_file = write_key_file(tmp_path / "signing.key", KEY)
    sitl = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "sitl", "--mavlink", "udpin:127.0.0.1:0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ, MAVLINK20="1"))
    try:
        port = re.search(r"127\.0\.0\.1:(\d+)", sitl.stdout.readline()).group(1)
        setup = _hapgs("signing", "setup", "--mavlink", f"udpout:127.0.0.1:{port}", "--key-file", str(key_file))
        assert setup.returncode == 0, setup.stderr
        assert "refuses unsigned commands" in setup.stdout and KEY.hex() not in setup.stdout + setup.stderr
        # a second setup with another key but without the current one: the vehicle does not answer it
        other = write_key_file(tmp_path / "other.key", OTHER_KEY)
        refused = _hapgs("signing", "setup", "--mavlink", f"udpout:127.0.0.1:{port}", "--key-file", str(other),
                         "--timeout-s", "3")
        assert refused.returncode == 1 and "--current-key-file" in refused.stderr
        out = tmp_path / "signed.mcap"
        record = _hapgs("record", "--mavlink", f"udpout:127.0.0.1:{port}", "--heartbeat", "--out", str(out),
                        "--duration", "3", "--no-download", "--signing-key-file", str(key_file))
        assert record.returncode == 0, record.stderr
        final = record.stdout.strip().splitlines()[-1]
        assert "0 refused for their signature" in final, final
        packets = int(re.search(r"recorded (\d+) messages", final).group(1))
        assert packets > 500  # ~540 msg/s for 3 s, all signed and checked
    finally:
        sitl.terminate()
        _, err = sitl.communicate(timeout=20)
    assert "unsigned refused" in err
    assert KEY.hex() not in err


def test_keys_never_appear_in_reprs_or_logs(caplog):
    signing = MessageSigning(KEY)
    assert KEY.hex() not in repr(signing) and key_fingerprint(KEY) in repr(signing)
    with caplog.at_level("DEBUG"):
        link = open_link("udpin:127.0.0.1:0", signing_key=KEY)
        link.close()
    assert KEY.hex() not in caplog.text and key_fingerprint(KEY) in caplog.text



def test_the_service_settings_sign_the_vehicle_link_and_the_embedded_sitl(tmp_path):
    """`hapgs serve --signing-key-file FILE` (Settings.signing_key_file): the safety process's link
    signs and checks, the embedded SITL starts with the same key (its telemetry arrives signed and
    it takes our parameter write, which it would refuse unsigned); only the file's path travels."""
    from groundstation.app.core.config import Settings
    from groundstation.app.services.flight_control import FlightControl

    key_file = write_key_file(tmp_path / "signing.key", KEY)
    control = FlightControl.from_settings(Settings(data_dir=tmp_path, vehicle_mode="embedded",
                                                   signing_key_file=key_file))
    try:
        assert control.wait_ready(60.0), control.start_error
        assert KEY.hex() not in repr(control.safety.config) and str(key_file) == control.safety.config.signing_key_file

        def link() -> dict:
            return (control.status or {}).get("link") or {}

        wait_until(lambda: link().get("signed_ok", 0) >= 20, timeout_s=30, what="signed telemetry")
        assert link()["signing"] is True and link()["signature_rejected"] == 0
        assert control.wait_link(timeout_s=30)
        assert control.set_param("HPG_VS", 6.6)  # the SITL refuses unsigned parameter writes
        assert control.health()["link"]["signature_rejected"] == 0
    finally:
        control.close()


def test_a_bad_signing_key_file_is_refused_before_the_service_starts(tmp_path):
    from groundstation.app.core.config import Settings
    from groundstation.app.services.flight_control import FlightControl
    from protocol.signing import SigningKeyError

    bad = tmp_path / "bad.key"
    bad.write_text("not a key\n")
    bad.chmod(0o600)
    with pytest.raises(SigningKeyError):
        FlightControl.from_settings(Settings(data_dir=tmp_path, vehicle_mode="embedded", signing_key_file=bad))
