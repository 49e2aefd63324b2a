"""An autopilot that publishes only standard messages (ArduPilot): its channels, recording and export.

What the vehicle does not publish (air-data angles, engineering arrays, loads) is absent from
the channel map and the export, not an empty column; the executed surfaces come from
SERVO_OUTPUT_RAW through the aircraft's mapping, V_TAS from VFR_HUD's equivalent airspeed.
"""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from groundstation.aircraft import load_profile
from groundstation.envelope import isa_eas_to_tas
from protocol.mavlink import mavlink, new_codec
from telemetry.channels import ChannelMap, ServoOutput, eas_to_tas_isa
from telemetry.export import export_recording
from telemetry.link.api import ReceivedMessage
from telemetry.recording.reading import Recording
from telemetry.recording.recorder import McapRecorder

PLANE = load_profile("arduplane-sitl")
SERVOS = [ServoOutput(o.surface, o.servo, o.pwm_trim, o.pwm_per_deg) for o in PLANE.outputs]


def test_the_autopilot_map_decodes_servo_output_raw_by_the_aircrafts_mapping():
    cmap = ChannelMap.for_autopilot(SERVOS)
    # ArduPlane: SERVO1 aileron, SERVO2 elevator, SERVO4 rudder; -25 us/deg about 1500
    msg = mavlink.MAVLink_servo_output_raw_message(0, 0, 1475, 1525, 1200, 1550, 0, 0, 0, 0)
    values = cmap.decode(msg)
    assert values == {"servo.aileron_pwm": 1475.0, "servo.aileron": 1.0, "servo.stabiliser_pwm": 1525.0,
                      "servo.stabiliser": -1.0, "servo.rudder_pwm": 1550.0, "servo.rudder": -2.0}
    assert not [n for n in cmap.units if n.startswith(("fhp.", "air.", "surf.", "loads."))]
    again = ChannelMap.from_json(cmap.to_json())
    assert again.servo_outputs == cmap.servo_outputs and again.airspeed == "eas" and again.units == cmap.units
    # the project's SITL keeps its own mapping: servo1..3, +-500 us at +-15 deg
    default = ChannelMap.protocol_default().decode(msg)
    assert default["servo.stabiliser"] == pytest.approx((1475 - 1500) / 500 * 15)
    assert "hud.v_tas" not in ChannelMap.protocol_default().units


def test_eas_vfr_hud_gives_true_airspeed_and_scaled_imu_is_si():
    cmap = ChannelMap.for_autopilot(SERVOS)
    hud = cmap.decode(mavlink.MAVLink_vfr_hud_message(22.0, 21.0, 0, 50, 697.0, 0.0))
    assert hud["hud.airspeed"] == 22.0
    assert hud["hud.v_tas"] == pytest.approx(isa_eas_to_tas(22.0, 697.0), rel=1e-12)
    for alt in (0.0, 350.0, 697.0, 4000.0):  # the two rooms' formulas stay one
        assert eas_to_tas_isa(20.0, alt) == pytest.approx(isa_eas_to_tas(20.0, alt), rel=1e-12)
    imu = cmap.decode(mavlink.MAVLink_scaled_imu_message(0, 100, -50, -1000, 10, -20, 30, 0, 0, 0))
    assert imu["imu1.az"] == pytest.approx(-9.80665) and imu["imu1.q"] == pytest.approx(-0.02)


def _frames(start_ns: int, duration_s: float, manoeuvre: tuple[float, float]):
    """50 Hz ArduPlane-like traffic: a 1 deg elevator step (servo2 -25 us/deg) during ``manoeuvre``."""
    codec = new_codec(1, 1)
    for k in range(int(duration_s * 50)):
        t_s = k / 50
        t_ns = start_ns + int(t_s * 1e9)
        active = manoeuvre[0] <= t_s < manoeuvre[0] + manoeuvre[1]
        ms = int(t_s * 1000)
        for msg in (
            mavlink.MAVLink_attitude_message(ms, 0.01, 0.02 + (0.05 if active else 0.0), 1.0, 0.0, 0.0, 0.0),
            mavlink.MAVLink_vfr_hud_message(22.0 - (0.5 if active else 0.0), 21.0, 0, 50, 697.0, 0.0),
            mavlink.MAVLink_scaled_imu_message(ms, 0, 0, -1000, 0, 0, 0, 0, 0, 0),
            mavlink.MAVLink_servo_output_raw_message(ms * 1000, 0, 1500, 1500 - (25 if active else 0), 1400, 1500,
                                                     0, 0, 0, 0),
        ):
            frame = bytes(msg.pack(codec))
            codec.seq = (codec.seq + 1) % 256
            yield t_ns, ReceivedMessage(msg, t_ns, frame, ms * 1_000_000)


def test_an_autopilot_recording_exports_only_what_the_vehicle_published(tmp_path):
    start = 1_780_000_000_000_000_000
    path = tmp_path / "plane.mcap"
    r = PLANE.rules
    rec = McapRecorder(path, channel_map=ChannelMap.for_autopilot(SERVOS), metadata={
        "flight": {"flight_id": "1"},
        "aircraft": {"name": PLANE.name, "content_hash": PLANE.content_hash, "v_s_m_s": str(r.v_s_m_s),
                     "v_o_min_m_s": str(r.v_o_min_m_s), "v_o_max_m_s": str(r.v_o_max_m_s),
                     "v_ne_m_s": str(r.v_ne_m_s)}})
    try:
        logged = False
        for t_ns, received in _frames(start, 8.0, (2.0, 3.0)):
            if not logged and t_ns >= start + 2_000_000_000:
                rec.log_event("info", "manoeuvre.start", "start", time_ns=t_ns, manoeuvre_id="stab-doublet-up")
                logged = True
            if logged and t_ns == start + 5_000_000_000:
                rec.log_event("info", "manoeuvre.end", "COMPLETED", time_ns=t_ns, manoeuvre_id="stab-doublet-up")
            rec.record(received)
    finally:
        rec.close()
    with Recording(path) as recording:
        assert recording.channel_map.servo_outputs is not None and recording.channel_map.airspeed == "eas"
        series = recording.read_channels()
    assert "servo.stabiliser" in series and "fhp.v_tas" not in series and "surf.act_stabiliser" not in series
    result = export_recording(path, tmp_path / "out", pre_s=1.0, post_s=1.0)
    table = result.slices[0]
    assert table.sources["u_stabiliser_deg"] == "servo.stabiliser"
    assert table.sources["z_v_tas_m_s"] == "hud.v_tas" and table.sources["z_az_m_s2"] == "imu1.az"
    for absent in ("z_alpha_rad", "z_beta_rad", "cmd_stabiliser_deg"):
        assert absent not in table.columns  # not published: not exported, not an empty column
    inside = (table.t_s > 0.2) & (table.t_s < 2.8)
    assert np.allclose(table.columns["u_stabiliser_deg"][inside], 1.0)  # 1525 - ... LN 9300: -25 us/deg
    assert np.allclose(table.columns["u_aileron_deg"][inside], 0.0)
    assert np.allclose(table.columns["z_v_tas_m_s"][inside], isa_eas_to_tas(21.5, 697.0))
    with open(result.summary_path) as f:
        row = next(csv.DictReader(f))
    v_min = float(row["v_tas_min_m_s"])
    assert float(row["margin_to_v_s_m_s"]) == pytest.approx(v_min - PLANE.rules.v_s_m_s, abs=1e-4)
    assert float(row["time_outside_operating_envelope_s"]) == 0.0  # 22 m/s is inside this aircraft's band
    with open(result.files[0]) as f:
        header = [line for line in f if not line.startswith("#")][0].strip().split(",")
    assert "z_alpha_rad" not in header and "u_stabiliser_deg" in header
    assert math.isfinite(float(row["u_stabiliser_peak_deg"]))
