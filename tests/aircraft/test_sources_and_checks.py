"""Telemetry sources per aircraft (the watch reads ArduPilot's standard messages) and the mode check."""

from __future__ import annotations

import math

import pytest

from groundstation.aircraft import load_profile
from groundstation.envelope import (ChannelLocator, EnvelopeMonitor, EnvelopeRuleError, SourceDecoder,
                                    TelemetrySources, isa_eas_to_tas)
from groundstation.vehicle import VehicleSnapshot, prestart_checks
from protocol.mavlink import mavlink


def _vfr(airspeed, alt=600.0):
    msg = mavlink.MAVLink_vfr_hud_message(airspeed, airspeed, 0, 50, alt, 0.0)
    return msg


def _array(v_tas, nz=1.0):
    data = [0.0] * 58
    data[0] = v_tas
    return mavlink.MAVLink_debug_float_array_message(0, b"FHP", 1, data)


def test_default_sources_prefer_the_engineering_channels_then_fall_back_after_a_second():
    decoder = SourceDecoder(TelemetrySources(), ChannelLocator())
    assert decoder.decode("VFR_HUD", _vfr(10.5), 0.0).v_tas_m_s == 10.5  # nothing better heard yet
    assert decoder.decode("DEBUG_FLOAT_ARRAY", _array(10.0), 0.1).v_tas_m_s == 10.0
    assert decoder.decode("VFR_HUD", _vfr(10.5), 0.5) is None  # the probe is fresh: VFR_HUD ignored
    assert decoder.decode("VFR_HUD", _vfr(10.6), 1.2).v_tas_m_s == 10.6  # probe silent for 1.1 s
    imu = mavlink.MAVLink_highres_imu_message(0, 0, 0, -9.80665 * 1.2, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert decoder.decode("HIGHRES_IMU", imu, 1.3).nz == pytest.approx(1.2)


def test_arduplane_sources_read_vfr_hud_as_eas_and_scaled_imu_in_milli_g():
    sources = load_profile("arduplane-sitl").sources
    decoder = SourceDecoder(sources, ChannelLocator())
    sample = decoder.decode("VFR_HUD", _vfr(22.0, alt=697.0), 0.0)
    # ISA at 697 m: T = 288.15 - 0.0065 h, p = 101325 (T / 288.15)^5.2559, rho = p / (287.05 T)
    t = 288.15 - 0.0065 * 697.0
    rho = 101325.0 * (t / 288.15) ** 5.2559 / (287.05 * t)
    assert sample.v_tas_m_s == pytest.approx(22.0 * math.sqrt(1.225 / rho), rel=2e-4)
    assert isa_eas_to_tas(22.0, 0.0) == 22.0
    imu = mavlink.MAVLink_scaled_imu_message(0, 10, -20, -1250, 0, 0, 0, 0, 0, 0)
    assert decoder.decode("SCALED_IMU", imu, 0.1).nz == pytest.approx(1.25)
    assert decoder.decode("DEBUG_FLOAT_ARRAY", _array(99.0), 0.2) is None  # not a source of this aircraft
    assert sources.message_types == ("HEARTBEAT", "VFR_HUD", "SCALED_IMU", "ATTITUDE")


def test_sources_refuse_unknown_names():
    with pytest.raises(EnvelopeRuleError, match=r"telemetry\.nz: unknown source 'IMU\.z'"):
        TelemetrySources(nz=("IMU.z",))
    with pytest.raises(EnvelopeRuleError, match=r"telemetry\.v_tas must name a source"):
        TelemetrySources(v_tas=())
    with pytest.raises(EnvelopeRuleError, match=r"telemetry: unknown field 'speed'"):
        TelemetrySources.from_dict({"speed": ["VFR_HUD.airspeed"]})


class _Link:
    def __init__(self):
        self.callbacks = []

    def subscribe(self, callback, types=None):
        self.callbacks.append((callback, types))
        return lambda: None


def test_the_monitor_subscribes_to_the_profiles_messages():
    link = _Link()
    monitor = EnvelopeMonitor(link, load_profile("arduplane-sitl").rules, on_abort=lambda s: None,
                              sources=load_profile("arduplane-sitl").sources)
    try:
        assert set(link.callbacks[0][1]) == {"HEARTBEAT", "VFR_HUD", "SCALED_IMU", "ATTITUDE"}
    finally:
        monitor.close()


def _snapshot(mode):
    return VehicleSnapshot(heartbeat_age_s=0.1, custom_mode=mode, v_tas_m_s=22.0, v_tas_std_m_s=0.05, phi_deg=0.5,
                           player_state="VERIFIED", player_index=0, telemetry_age_s=0.05, rates_deg_s=(0.1, 0.2, 0.1))


def test_the_mode_check_follows_the_profile():
    plane = load_profile("arduplane-sitl")
    checks = {c.name: c for c in prestart_checks(_snapshot(7), plane.rules, start_modes=plane.start_mode_table(),
                                                  mode_names=plane.mode_names())}
    assert checks["mode"].ok and checks["mode"].detail == "vehicle in CRUISE"
    assert checks["v_tas_band"].ok  # 22 m/s is inside this aircraft's band, not HAP-alpha's
    manual = {c.name: c for c in prestart_checks(_snapshot(0), plane.rules, start_modes=plane.start_mode_table(),
                                                  mode_names=plane.mode_names())}
    assert not manual["mode"].ok
    assert manual["mode"].detail == "vehicle mode MANUAL, needs FBWA (5), FBWB (6), CRUISE (7)"
    stream = {c.name: c for c in prestart_checks(_snapshot(0), plane.rules, start_modes=plane.stream_mode_table(),
                                                  mode_names=plane.mode_names())}
    assert stream["mode"].ok
    # HAP-alpha: as before profiles (HOLD only; ArduPlane's MANUAL = 0 would have passed as "HOLD")
    hap = load_profile("hap-alpha")
    old = {c.name: c for c in prestart_checks(_snapshot(1), hap.rules)}
    assert old["mode"].detail == "vehicle mode MANOEUVRE, needs HOLD (0)" and not old["v_tas_band"].ok
