"""Acceptance: section 4 response magnitudes of the paper through ``hapgs rehearse ID ... --json``.

The issue (3) names the keys; the paper (sections 4.2-4.5, 5) the magnitudes. Tolerances are
those of the paper's wording ("about", "approximately"); calm air (the default).
"""

from __future__ import annotations

import json

import pytest

from acc_support import run_hapgs

pytestmark = pytest.mark.timeout(120)

KEYS = {"v_tas_min_m_s", "v_tas_max_m_s", "alpha_max_deg", "beta_max_deg", "p_max_deg_s", "q_max_deg_s",
        "r_max_deg_s", "phi_max_deg", "theta_max_deg", "nz_min", "nz_max", "load_ratio_max"}
IDS = ["stab-13211-long-up", "stab-13211-long-down", "stab-13211-short-up", "stab-13211-short-down",
       "stab-doublet-up", "stab-doublet-down", "stab-sweep-down", "ail-121-left", "ail-121-right",
       "ail-sine-left", "ail-sine-right", "rud-doublet-long-left", "rud-doublet-long-right",
       "rud-doublet-short-left", "rud-doublet-short-right"]


@pytest.fixture(scope="module")
def peaks():
    proc = run_hapgs("rehearse", *IDS, "--json", timeout=110)
    assert proc.returncode == 0, proc.stderr[-2000:]
    data = json.loads(proc.stdout)
    assert isinstance(data, list) and len(data) == len(IDS)
    return {entry.get("id", entry.get("manoeuvre_id")): entry for entry in data}


def test_every_documented_key_per_manoeuvre(peaks):
    assert list(peaks) == IDS
    for manoeuvre_id, entry in peaks.items():
        missing = KEYS - set(entry)
        assert not missing, (manoeuvre_id, missing)
        assert entry["v_tas_min_m_s"] <= entry["v_tas_max_m_s"]
        assert entry["nz_min"] <= 1.0 <= entry["nz_max"] + 1e-9  # n_z is 1 at trim
        for key in KEYS - {"v_tas_min_m_s", "v_tas_max_m_s", "nz_min", "nz_max"}:
            assert entry[key] >= 0.0, (manoeuvre_id, key)  # largest magnitudes


@pytest.mark.parametrize("manoeuvre_id", IDS[:4])
def test_13211_keeps_v_tas_within_about_1_m_s(peaks, manoeuvre_id):
    """Sec. 4.2: 'the airspeed variation remains within about +-1 m/s'."""
    p = peaks[manoeuvre_id]
    assert 10.0 - 1.2 <= p["v_tas_min_m_s"] and p["v_tas_max_m_s"] <= 10.0 + 1.2


@pytest.mark.parametrize("manoeuvre_id", ["stab-13211-long-down", "stab-13211-short-down"])
def test_13211_first_down_reaches_v_o_min_without_falling_far_below(peaks, manoeuvre_id):
    """Sec. 4.2 / Fig. 5a (first down): '...reaches V_O,min but does not significantly fall below'."""
    assert 9.1 - 0.3 <= peaks[manoeuvre_id]["v_tas_min_m_s"] <= 9.1 + 0.3


def test_aileron_121_roll_rate_bank_yaw_and_sideslip(peaks):
    """Sec. 4.3: p about +-2 deg/s, bank about +-5 deg, r larger than p, beta similar to bank."""
    for manoeuvre_id in ("ail-121-left", "ail-121-right"):
        p = peaks[manoeuvre_id]
        assert 1.5 <= p["p_max_deg_s"] <= 2.6
        assert 4.0 <= p["phi_max_deg"] <= 6.5
        assert p["phi_max_deg"] < 7.0  # local stall of the inner wing above about 7 deg
        assert p["r_max_deg_s"] > p["p_max_deg_s"]
        assert 0.6 <= p["beta_max_deg"] / p["phi_max_deg"] <= 1.6


def test_aileron_sine_roll_rate_up_to_about_1_deg_s_small_sideslip(peaks):
    for manoeuvre_id in ("ail-sine-left", "ail-sine-right"):
        p = peaks[manoeuvre_id]
        assert 0.6 <= p["p_max_deg_s"] <= 1.3
        assert p["beta_max_deg"] < 1.0
        assert p["r_max_deg_s"] < p["p_max_deg_s"]
        assert p["beta_max_deg"] < peaks["ail-121-left"]["beta_max_deg"] / 5


def test_rudder_doublets_long_builds_sideslip_short_builds_yaw_rate(peaks):
    """Sec. 4.4."""
    for side in ("left", "right"):
        long_, short = peaks[f"rud-doublet-long-{side}"], peaks[f"rud-doublet-short-{side}"]
        assert long_["beta_max_deg"] > short["beta_max_deg"]
        assert short["r_max_deg_s"] > long_["r_max_deg_s"]


def test_stabiliser_doublet_load_factor_within_0_75_to_1_25(peaks):
    """Sec. 5 / Fig. 10."""
    for manoeuvre_id in ("stab-doublet-up", "stab-doublet-down"):
        p = peaks[manoeuvre_id]
        assert 0.75 <= p["nz_min"] and p["nz_max"] <= 1.25
        assert p["nz_max"] - p["nz_min"] > 0.2  # it does reach 'stronger vertical load factors'


def test_stabiliser_sweep_moves_v_tas_by_about_0_5_m_s(peaks):
    """Sec. 4.5: 'The airspeed V_TAS deviates only by around 0.5 m/s'."""
    p = peaks["stab-sweep-down"]
    deviation = max(10.0 - p["v_tas_min_m_s"], p["v_tas_max_m_s"] - 10.0)
    assert 0.25 <= deviation <= 0.8


def test_loads_within_50_percent_rudder_doublet_most_critical(peaks):
    """Sec. 4.1 / 5 and the abstract: all within 50 % of target; rudder doublets most critical."""
    assert all(p["load_ratio_max"] < 0.5 for p in peaks.values())
    worst = max(peaks, key=lambda i: peaks[i]["load_ratio_max"])
    assert worst.startswith("rud-doublet")


def test_outer_envelope_never_approached(peaks):
    """Sec. 4.1: never close to V_S = 6.5 or V_NE = 14.5 m/s (Table 4)."""
    for p in peaks.values():
        assert p["v_tas_min_m_s"] > 6.5 + 2.0 and p["v_tas_max_m_s"] < 14.5 - 2.0


def test_turbulence_flag_changes_the_response_and_seed_reproduces_it():
    a = run_hapgs("rehearse", "ail-sine-left", "--json", "--turbulence", "--seed", "3")
    b = run_hapgs("rehearse", "ail-sine-left", "--json", "--turbulence", "--seed", "3")
    calm = run_hapgs("rehearse", "ail-sine-left", "--json")
    assert a.returncode == b.returncode == calm.returncode == 0, a.stderr + calm.stderr
    assert json.loads(a.stdout) == json.loads(b.stdout)
    assert json.loads(a.stdout) != json.loads(calm.stdout)
