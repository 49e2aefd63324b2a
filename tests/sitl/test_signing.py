"""Issue 11 item 6: the SITL's side of MAVLink 2 signing, as ArduPilot does it.

The ground station here is pymavlink's own ``mavutil`` with pymavlink's own signing
(``conn.setup_signing``): a signing implementation we did not write, over real UDP sockets.
"""

from __future__ import annotations

import time

import pytest

from protocol.mavlink import mavlink, new_codec
from protocol.signing import OK, MessageSigning, frame_is_signed, signing_timestamp
from tests.sitl.gcs_link import PymavlinkLink
from tests.vehicle.conftest import wait_until

pytestmark = pytest.mark.timeout(60)
KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))


def _sign_with_pymavlink(gcs: PymavlinkLink, key: bytes, *, link_id: int = 0) -> None:
    gcs.conn.setup_signing(key, sign_outgoing=True, initial_timestamp=signing_timestamp(time.time_ns()))
    gcs.conn.mav.signing.link_id = link_id


def _setup(gcs: PymavlinkLink, key: bytes = KEY) -> None:
    gcs.send(mavlink.MAVLink_setup_signing_message(1, 1, list(key), signing_timestamp(time.time_ns())))


@pytest.fixture
def udp(vehicle_factory):
    vehicle = vehicle_factory("udpin:127.0.0.1:0", lockstep=True)
    made = []

    def gcs() -> PymavlinkLink:
        link = PymavlinkLink(f"udpout:127.0.0.1:{vehicle.local_address[1]}")
        made.append(link)
        return link

    yield vehicle, gcs
    for link in made:
        link.close()


def _param(gcs, name: bytes, value: float) -> None:
    gcs.send(mavlink.MAVLink_param_set_message(1, 1, name, value, mavlink.MAV_PARAM_TYPE_REAL32))


def test_setup_signing_then_only_signed_commands_count(udp):
    vehicle, make = udp
    gcs = make()
    gcs.heartbeat()
    gcs.barrier()
    _setup(gcs)
    wait_until(lambda: vehicle.core.signing is not None, timeout_s=30, what="the vehicle's key")
    # from now on the vehicle signs everything it sends, with the key
    vehicle.run_for(0.2)
    checker = MessageSigning(KEY)
    wait_until(lambda: gcs.count("ATTITUDE") > 0, timeout_s=30, what="telemetry")
    gcs.clear()
    vehicle.run_for(0.2)
    _sign_with_pymavlink(gcs, KEY)
    gcs.barrier()  # answered: a signed TIMESYNC went in, a signed one came back
    frames = [bytes(m.get_msgbuf()) for m in gcs.messages("ATTITUDE")]
    assert frames and all(frame_is_signed(f) for f in frames)
    assert all(checker.check(f) == OK for f in frames)
    # signed with the key: acted on
    _param(gcs, b"HPG_GCS_TMO", 5.0)
    assert gcs.wait_for("PARAM_VALUE", lambda m: m.param_id == "HPG_GCS_TMO", timeout_s=30).param_value == 5.0
    # unsigned, from another peer: refused and counted, nothing changes, no answer
    intruder = make()
    _param(intruder, b"HPG_GCS_TMO", 9.0)
    intruder.send(mavlink.MAVLink_command_long_message(1, 1, 31013, 0, 20, 0, 0, 0, 0, 0, 0))  # ABORT
    wait_until(lambda: vehicle.core.counters["rx_unsigned_refused"] >= 2, timeout_s=30, what="two refusals")
    assert vehicle.core.params["HPG_GCS_TMO"] == 5.0
    assert intruder.count("COMMAND_ACK") == 0 and intruder.count("PARAM_VALUE") == 0
    assert ("127.0.0.1", intruder.conn.port.getsockname()[1]) not in vehicle.transport.peers  # not a peer either


def test_wrong_key_and_replays_are_refused(udp):
    vehicle, make = udp
    gcs = make()
    _setup(gcs)
    wait_until(lambda: vehicle.core.signing is not None, timeout_s=30, what="the vehicle's key")
    wrong = make()
    _sign_with_pymavlink(wrong, OTHER_KEY)
    _param(wrong, b"HPG_GCS_TMO", 9.0)
    wait_until(lambda: vehicle.core.counters["rx_bad_signature"] >= 1, timeout_s=30, what="the wrong key refused")
    assert vehicle.core.params["HPG_GCS_TMO"] == 3.0
    # a replay of a good frame (a recorded PARAM_SET) is refused: the value does not go back
    ours = MessageSigning(KEY, link_id=4)
    codec = new_codec(255, 190)
    first = ours.sign(bytes(mavlink.MAVLink_param_set_message(1, 1, b"HPG_GCS_TMO", 5.0, 9).pack(codec)))
    second = ours.sign(bytes(mavlink.MAVLink_param_set_message(1, 1, b"HPG_GCS_TMO", 6.0, 9).pack(codec)))
    for frame in (first, second, first):
        gcs.send_bytes(frame)
    wait_until(lambda: vehicle.core.counters["rx_signature_replay"] >= 1, timeout_s=30, what="the replay refused")
    gcs.send_bytes(ours.sign(bytes(mavlink.MAVLink_timesync_message(0, 77).pack(codec))))
    gcs.wait_for("TIMESYNC", lambda m: m.ts1 == 77, timeout_s=30)  # everything before it has been handled
    assert vehicle.core.params["HPG_GCS_TMO"] == 6.0


def test_an_unsigned_setup_signing_cannot_replace_or_remove_the_key(udp):
    vehicle, make = udp
    owner = make()
    _setup(owner)
    wait_until(lambda: vehicle.core.signing is not None, timeout_s=30, what="the vehicle's key")
    fingerprint = vehicle.core.signing.fingerprint
    attacker = make()
    _setup(attacker, OTHER_KEY)  # unsigned: refused
    attacker.send(mavlink.MAVLink_setup_signing_message(1, 1, [0] * 32, 0))  # unsigned removal: refused
    wait_until(lambda: vehicle.core.counters["rx_unsigned_refused"] >= 2, timeout_s=30, what="both refused")
    assert vehicle.core.signing is not None and vehicle.core.signing.fingerprint == fingerprint
    # the owner, signing with the key, removes it: the vehicle speaks unsigned again
    _sign_with_pymavlink(owner, KEY)
    owner.send(mavlink.MAVLink_setup_signing_message(1, 1, [0] * 32, 0))
    wait_until(lambda: vehicle.core.signing is None, timeout_s=30, what="signing removed")
    assert vehicle.core.counters["signing_removed"] == 1


def test_radio_status_is_accepted_unsigned_as_ardupilot_does(vehicle_factory):
    vehicle = vehicle_factory("tcpin:127.0.0.1:0", lockstep=True, signing_key=KEY)
    radio = PymavlinkLink(f"tcp:127.0.0.1:{vehicle.local_address[1]}", source_system=51, source_component=68)
    try:
        before = vehicle.core.counters["rx_frames"]
        radio.send(mavlink.MAVLink_radio_status_message(200, 190, 100, 80, 70, 0, 0))
        radio.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))  # but not a heartbeat
        wait_until(lambda: vehicle.core.counters["rx_unsigned_refused"] == 1, timeout_s=30, what="the heartbeat refused")
        assert vehicle.core.counters["rx_frames"] == before + 1
    finally:
        radio.close()
