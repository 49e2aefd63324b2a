"""``hapgs serve --aircraft``: the service's aircraft, its catalogue, rules and refusals (no vehicle).

The flight itself on ArduPlane is tests/ardupilot/test_ardupilot_service.py; here what needs no
vehicle: ``GET /aircraft`` (the console's name and speed band), the aircraft's catalogue and
approvals as the service plans them, rules from the profile under ``--envelope-rules``, the
rehearsal refused for an aircraft the project's SITL model says nothing about, the safety
process's view of the profile, and the CLI's one-line refusals.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from groundstation.aircraft import load_profile
from groundstation.app.core.config import Settings
from groundstation.envelope import EnvelopeRules
from groundstation.safety import SafetyConfig
from groundstation.safety.aircraft import AircraftSide, load_aircraft
from protocol.mavlink import mavlink

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    return Settings(data_dir=tmp_path / "data", vehicle_mode="off", aircraft="arduplane-sitl")


def test_the_default_service_is_hap_alpha_with_table_4(tmp_path, tokens):
    from fastapi.testclient import TestClient

    from groundstation.app.main import create_app

    default = Settings(data_dir=tmp_path / "data", vehicle_mode="off")
    assert default.envelope_rules() == EnvelopeRules()  # unchanged: the paper's Table 4 / sec. 4.1
    with TestClient(create_app(default)) as client:
        answer = client.get("/api/v1/aircraft", headers={"Authorization": f"Bearer {tokens['viewer']}"}).json()
    assert answer["name"] == "hap-alpha" and answer["start_modes"] == ["HOLD"]
    e = answer["envelope"]
    assert (e["v_s_m_s"], e["v_o_min_m_s"], e["v_o_max_m_s"], e["v_ne_m_s"]) == (6.5, 9.1, 11.0, 14.5)


def test_get_aircraft_names_the_profile_and_its_speed_band(api):
    answer = api.get("/aircraft").json()
    assert answer["name"] == "arduplane-sitl" and answer["autopilot"] == "ardupilot"
    assert answer["content_hash"] == load_profile("arduplane-sitl").content_hash
    e = answer["envelope"]
    assert (e["v_s_m_s"], e["v_o_min_m_s"], e["v_o_max_m_s"], e["v_ne_m_s"], e["bank_limit_deg"]) == \
        (9.0, 18.0, 27.0, 33.0, 35.0)
    assert answer["start_modes"] == ["FBWA", "FBWB", "CRUISE"] and answer["mode_numbers"]["CRUISE"] == 7
    assert answer["telemetry"]["v_tas"] == ["VFR_HUD.airspeed_eas"] and answer["telemetry"]["surfaces"] == "SERVO_OUTPUT_RAW"
    assert api.client.get("/api/v1/aircraft").status_code == 401


def test_the_service_plans_only_the_aircrafts_approved_scaled_definitions(api):
    profile = load_profile("arduplane-sitl")
    listed = {m["id"]: m for m in api.get("/catalogue").json()}
    approved = sorted(i for i, m in listed.items() if m["approved"])
    assert approved == sorted(i for i in profile.catalogue() if profile.catalogue()[i].approval is not None)
    assert len(approved) == 4
    shown = api.get("/catalogue/stab-doublet-up").json()
    assert shown["content_hash"] == profile.catalogue()["stab-doublet-up"].spec.content_hash
    assert shown["spec"]["amplitude_deg"] == pytest.approx(1.0)  # Table 5's 10 deg scaled by 0.1
    # no open flight, but the approval check comes first for an unapproved scaled definition
    refused = api.post("/runs", json={"manoeuvre_id": "stab-13211-long-up"})
    assert refused.status_code == 409 and refused.json()["error"] == "not_approved", refused.json()


def test_rehearsal_is_refused_for_an_aircraft_the_sitl_model_does_not_describe(api):
    answer = api.post("/rehearsals", who="engineer", json={"manoeuvre_ids": ["stab-doublet-up"]})
    assert answer.status_code == 409 and answer.json()["error"] == "not_rehearsable", answer.json()
    assert "HAP-alpha" in answer.json()["detail"]


def test_envelope_rules_file_values_go_over_the_aircrafts(tmp_path):
    rules = tmp_path / "rules.json"
    rules.write_text('{"v_o_min_m_s": 19.0}')
    settings = Settings(data_dir=tmp_path, vehicle_mode="off", aircraft="arduplane-sitl", envelope_rules_path=rules)
    got = settings.envelope_rules()
    assert got.v_o_min_m_s == 19.0 and got.v_o_max_m_s == 27.0 and got.v_s_m_s == 9.0


def test_the_safety_process_reads_arduplanes_standard_messages_through_the_profile():
    side = load_aircraft("arduplane-sitl")
    assert isinstance(side, AircraftSide) and not side.reads_channel_map
    assert side.channel_map.airspeed == "eas" and side.channel_map.servo_outputs is not None
    assert side.mode_name(7) == "CRUISE" and side.mode_name(0) == "MANUAL" and side.mode_name(99) == "MODE_99"
    assert side.start_modes == {5: "FBWA", 6: "FBWB", 7: "CRUISE"}
    # SERVO1 aileron, SERVO2 elevator, SERVO4 rudder at -25 us/deg about 1500 (LN 9300 signs)
    servo = mavlink.MAVLink_servo_output_raw_message(0, 0, 1475, 1525, 1200, 1550, 0, 0, 0, 0)
    assert side.surfaces_deg(servo) == {"stabiliser": -1.0, "aileron": 1.0, "rudder": -2.0}
    meta = side.recording_metadata()
    assert (meta["name"], meta["v_o_min_m_s"], meta["v_ne_m_s"]) == ("arduplane-sitl", "18.0", "33.0")
    assert load_aircraft(None) is None  # no profile: the project SITL's path, unchanged
    hap = load_aircraft("hap-alpha")
    assert hap.reads_channel_map and hap.mode_name(0) == "HOLD"
    with pytest.raises(ValueError, match="changed since the service loaded it"):
        load_aircraft("arduplane-sitl", "sha256:" + "0" * 64)


def test_safety_config_carries_aircraft_and_forward_through_the_pipe():
    config = SafetyConfig(connection="tcp:127.0.0.1:5763", aircraft="arduplane-sitl", aircraft_hash="sha256:x",
                          forward=("udpout:127.0.0.1:14550", "udpout:127.0.0.1:14551"))
    data = config.to_dict()
    assert data["forward"] == ["udpout:127.0.0.1:14550", "udpout:127.0.0.1:14551"]
    assert SafetyConfig.from_dict(data) == config


def _serve(*argv: str, data: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "groundstation.cli", "serve", "--data", str(data), "--port", "0",
                           *argv], capture_output=True, text=True, timeout=60, cwd=ROOT)


@pytest.mark.parametrize("argv, needle", [
    (["--aircraft", "arduplane-sitl"], "the embedded SITL flies HAP-alpha"),
    (["--aircraft", "no-such-plane"], "no-such-plane"),
    (["--mavlink", "none", "--forward", "udpout:127.0.0.1:14550"], "--forward relays the vehicle link"),
    (["--mavlink", "tcp:127.0.0.1:5763", "--forward", "bogus"], "bogus"),
])
def test_serve_refuses_a_bad_aircraft_or_forward_in_one_line(tmp_path, argv, needle):
    proc = _serve(*argv, data=tmp_path / "d")
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in proc.stderr, proc.stderr


def test_a_vehicle_pinned_while_the_safety_core_is_built_gets_targeted(monkeypatch):
    """A TCP autopilot speaks the moment the link opens (ArduPlane): its first HEARTBEAT can pin the
    vehicle before the core's command client exists. Seen on the ArduPlane SITL as an
    AttributeError in the receive thread, the pin's follow-up (command target, message rates) lost.
    The race is forced here by delivering the heartbeat while the client is being made."""
    import groundstation.safety.core as core_module
    from groundstation.safety.core import SafetyCore
    from protocol.mavlink import new_codec
    from telemetry.link import open_link
    from telemetry.link.api import ReceivedMessage

    heartbeat = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                  0, 7, mavlink.MAV_STATE_ACTIVE, 3)
    frame = bytes(heartbeat.pack(new_codec(7, 1)))
    real_client = core_module.VehicleClient
    events: list[tuple] = []

    def client_after_the_first_heartbeat(vehicle, **kwargs):
        vehicle.identity.observe(ReceivedMessage(heartbeat, 0, frame, None))  # the receive thread, "now"
        return real_client(vehicle, **kwargs)

    monkeypatch.setattr(core_module, "VehicleClient", client_after_the_first_heartbeat)
    link = open_link("udpin:127.0.0.1:0")
    core = SafetyCore(SafetyConfig(connection="unused", aircraft="arduplane-sitl", read_channel_map=False),
                      events.append, link=link)
    try:
        assert core.identity.ids == (7, 1)
        assert (core.client.target_system, core.client.target_component) == (7, 1)
        assert ("pinned", 7, 1) in events
    finally:
        core.close()
