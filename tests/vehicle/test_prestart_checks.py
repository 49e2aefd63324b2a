"""Pre-start checks on snapshots: every check names its numbers; a turning aircraft may not start."""

from __future__ import annotations

from dataclasses import replace

from groundstation.envelope import EnvelopeRules
from groundstation.vehicle import failed_checks, prestart_checks
from groundstation.vehicle.reports import VehicleSnapshot

STEADY = VehicleSnapshot(heartbeat_age_s=0.4, custom_mode=0, v_tas_m_s=10.0, v_tas_std_m_s=0.05, phi_deg=0.3,
                         player_state="ARMED", player_index=-1, telemetry_age_s=0.01,
                         rates_deg_s=(0.1, -0.2, 0.3))


def _failed(snapshot, **kw):
    return {r.name: r.detail for r in failed_checks(prestart_checks(snapshot, EnvelopeRules(), **kw))}


def test_steady_trimmed_aircraft_passes_every_check_in_order():
    results = prestart_checks(STEADY, EnvelopeRules())
    assert [r.name for r in results] == ["link", "mode", "v_tas_band", "v_tas_steady", "wings_level",
                                         "rates_steady", "no_alert"]
    assert all(r.ok for r in results)


def test_residual_yaw_rate_from_the_last_input_fails_rates_steady():
    # what a back-to-back card showed: wings level within 2 deg but still turning at 3 deg/s
    failed = _failed(replace(STEADY, phi_deg=1.9, rates_deg_s=(-0.3, 0.0, 3.0)))
    assert list(failed) == ["rates_steady"]
    assert "+3.00 deg/s" in failed["rates_steady"] and "limit 1.0 deg/s" in failed["rates_steady"]


def test_rate_limit_is_a_rule_and_unknown_rates_fail():
    loose = EnvelopeRules(prestart_rate_max_deg_s=5.0)
    turning = replace(STEADY, rates_deg_s=(0.0, 0.0, 3.0))
    assert not failed_checks(prestart_checks(turning, loose))
    assert _failed(replace(STEADY, rates_deg_s=None)) == {"rates_steady": "no body rates heard"}


def test_each_failure_names_its_check():
    bad = replace(STEADY, custom_mode=1, v_tas_m_s=8.9, v_tas_std_m_s=0.6, phi_deg=4.0)
    failed = _failed(bad, active_alerts=["v_o_min"])
    assert set(failed) == {"mode", "v_tas_band", "v_tas_steady", "wings_level", "no_alert"}
    assert "8.90 m/s" in failed["v_tas_band"] and "needs HOLD" in failed["mode"]
