"""Only the vehicle speaks for the vehicle (issue 11, item 6): a foreign sender changes nothing.

Against the embedded SITL over real UDP: while a manoeuvre runs, another MAVLink system
(and another component of the vehicle's own system) sends the player's "COMPLETED" state, a
COMMAND_ACK and a heartbeat straight to the safety process's link port. Before, one such
``PLY_STATE`` completed the run and disarmed the envelope watch while the vehicle still flew.
"""

from __future__ import annotations

import socket

import pytest

from groundstation.app.core.config import Settings
from groundstation.app.main import create_app
from protocol.mavlink import mavlink, new_codec
from protocol.player import PlayerState
from tests.service.conftest import Api, TestClient
from tests.service.e2e_support import wait_state
from tests.service.fake_vehicle import wait_for

pytestmark = pytest.mark.timeout(120)


def send_as(address: tuple[str, int], system_id: int, component_id: int, *messages) -> None:
    codec = new_codec(system_id, component_id)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for msg in messages:
            sock.sendto(msg.pack(codec), address)
            codec.seq = (codec.seq + 1) % 256


def forged() -> list:
    return [mavlink.MAVLink_named_value_int_message(0, b"PLY_STATE", int(PlayerState.COMPLETED)),
            mavlink.MAVLink_command_ack_message(31013, mavlink.MAV_RESULT_ACCEPTED, 0, 0, 255, 190),
            mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0,
                                              mavlink.MAV_STATE_ACTIVE, 3)]


def test_a_foreign_ply_state_neither_ends_the_run_nor_disarms_the_watch(tmp_path, tokens) -> None:
    settings = Settings(data_dir=tmp_path / "data", vehicle_mode="embedded")
    with TestClient(create_app(settings)) as client:
        api = Api(client, tokens)
        vehicle = client.app.state.services.vehicle
        assert vehicle.wait_link(timeout_s=30.0)
        health = api.get("/health").json()["vehicle"]
        assert health["identity"] == {"system_id": 1, "component_id": 1, "source": "pinned"}  # shown to the operator
        api.post("/flights", json={"name": "FT-foreign"})
        run_id = api.post("/runs", json={"manoeuvre_id": "rud-doublet-long-left"}).json()["id"]  # a 10 s input
        assert api.post(f"/runs/{run_id}/upload").json()["state"] == "verified"
        assert api.post(f"/runs/{run_id}/arm").json()["state"] == "armed"
        started = api.post(f"/runs/{run_id}/start")
        assert started.status_code == 200 and started.json()["state"] == "running", started.text
        link_port = tuple(vehicle.safety.info["local_address"])
        send_as(link_port, 42, 1, *forged())  # another system
        send_as(link_port, 1, 2, *forged())  # another component of the vehicle's own system
        # both are counted per sender and raised as alerts ...
        senders = wait_for(lambda: {(s["system_id"], s["component_id"]): s["messages"]
                                    for s in api.get("/health").json()["vehicle"]["foreign_senders"]}
                           if len(api.get("/health").json()["vehicle"]["foreign_senders"]) >= 2 else None,
                           what="both foreign senders counted")
        assert senders == {(42, 1): 3, (1, 2): 3}
        alerts = wait_for(lambda: [e for e in api.get("/audit", params={"action": "link.foreign_sender"}).json()]
                          if len(api.get("/audit", params={"action": "link.foreign_sender"}).json()) >= 2 else None,
                          what="foreign-sender audit entries")
        assert {(e["detail"]["system_id"], e["detail"]["component_id"]) for e in alerts} == {(42, 1), (1, 2)}
        assert all(e["result"] == "ignored" for e in alerts)
        # ... and never acted on: the run still runs, the watch is still armed
        status = vehicle.status
        assert status["monitor_armed"] is True and status["player_state"] == "RUNNING"
        assert api.get(f"/runs/{run_id}").json()["state"] == "running"
        # the real vehicle still ends it
        final = wait_state(api, run_id, {"completed", "aborted", "failed"}, timeout_s=40)
        assert final["state"] == "completed", final
        assert [h["by"] for h in final["history"]][-1] == "vehicle"
        assert api.get("/health").json()["vehicle"]["identity"]["system_id"] == 1


def test_a_configured_identity_is_not_pinned_by_a_first_heartbeat(tmp_path, tokens) -> None:
    """With the vehicle's ids configured, even the real vehicle's heartbeat from other ids is not it."""
    settings = Settings(data_dir=tmp_path / "data", vehicle_mode="embedded", vehicle_system_id=7,
                        vehicle_component_id=1)
    with TestClient(create_app(settings)) as client:
        api = Api(client, tokens)
        vehicle = client.app.state.services.vehicle
        assert vehicle.wait_ready(timeout_s=30.0)
        senders = wait_for(lambda: api.get("/health").json()["vehicle"]["foreign_senders"], timeout_s=20,
                           what="the SITL (1/1) counted as foreign")
        assert senders[0]["system_id"] == 1 and senders[0]["component_id"] == 1
        health = api.get("/health").json()
        assert health["vehicle"]["identity"] == {"system_id": 7, "component_id": 1, "source": "configured"}
        assert health["vehicle_link"] is False and health["vehicle"]["state"] == "silent"


def test_with_signing_on_an_unsigned_sender_with_the_vehicles_own_ids_changes_nothing(tmp_path, tokens) -> None:
    """Signing on (``--signing-key-file``): unsigned frames even from the vehicle's own ids (1/1,
    which the identity check alone would accept) are refused by the link, counted, alerted and
    audited once, and never end the run."""
    from protocol.signing import generate_key, write_key_file

    key_file = write_key_file(tmp_path / "signing.key", generate_key())
    settings = Settings(data_dir=tmp_path / "data", vehicle_mode="embedded", signing_key_file=key_file)
    with TestClient(create_app(settings)) as client:
        api = Api(client, tokens)
        vehicle = client.app.state.services.vehicle
        assert vehicle.wait_link(timeout_s=30.0)
        api.post("/flights", json={"name": "FT-unsigned"})
        run_id = api.post("/runs", json={"manoeuvre_id": "rud-doublet-long-left"}).json()["id"]
        assert api.post(f"/runs/{run_id}/upload").json()["state"] == "verified"
        assert api.post(f"/runs/{run_id}/arm").json()["state"] == "armed"
        started = api.post(f"/runs/{run_id}/start")
        assert started.status_code == 200 and started.json()["state"] == "running", started.text
        link_port = tuple(vehicle.safety.info["local_address"])
        send_as(link_port, 1, 1, *forged())  # unsigned, as the vehicle
        link = wait_for(lambda: (api.get("/health").json()["vehicle"]["link"] or {})
                        if (api.get("/health").json()["vehicle"]["link"] or {}).get("signature_rejected", 0) >= 3
                        else None, what="the unsigned frames counted")
        assert link["signing"] is True and link["signed_ok"] > 0
        entries = wait_for(lambda: api.get("/audit", params={"action": "link.signature_rejected"}).json() or None,
                           what="the refusal audited")
        assert len(entries) == 1 and entries[0]["detail"]["verdict"] == "unsigned"
        assert entries[0]["detail"]["system_id"] == 1 and entries[0]["result"] == "ignored"
        status = vehicle.status
        assert status["monitor_armed"] is True and status["player_state"] == "RUNNING"
        assert api.get(f"/runs/{run_id}").json()["state"] == "running"
        assert api.get("/health").json()["vehicle"]["foreign_messages"] == 0  # refused before the identity check
        final = wait_state(api, run_id, {"completed", "aborted", "failed"}, timeout_s=40)
        assert final["state"] == "completed", final
