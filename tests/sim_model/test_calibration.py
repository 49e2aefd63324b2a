"""Section 4 of the paper as calibration targets, one test per target (calm air)."""

from __future__ import annotations

import numpy as np
import pytest

from sim_bridge.model import linear_model

from .conftest import after_input, corr, during_input

V_TRIM = 10.0
V_O_MIN = 9.1  # Table 4


@pytest.mark.parametrize("which", ["long", "short"])
@pytest.mark.parametrize("direction", ["up", "down"])
def test_13211_keeps_airspeed_within_about_1_m_s(flown, which, direction):
    peaks = flown(f"stab-13211-{which}-{direction}").peaks
    assert peaks["v_tas_min_m_s"] >= V_TRIM - 1.2
    assert peaks["v_tas_max_m_s"] <= V_TRIM + 1.2
    # and it does excite speed: not a flat line
    assert peaks["v_tas_max_m_s"] - peaks["v_tas_min_m_s"] > 0.8


def test_13211_long_touches_v_o_min_without_falling_far_below(flown):
    v_min = min(flown(f"stab-13211-long-{d}").peaks["v_tas_min_m_s"] for d in ("up", "down"))
    assert V_O_MIN - 0.3 <= v_min <= V_O_MIN + 0.2


def test_aileron_121_roll_rate_bank_and_roll_yaw_coupling(flown):
    r = flown("ail-121-left")
    pk = r.peaks
    assert 1.5 <= pk["p_max_deg_s"] <= 2.7  # "approximately ±2 °/s"
    assert 4.0 <= pk["phi_max_deg"] <= 6.5  # "Φ = ±5°"
    assert pk["r_max_deg_s"] > pk["p_max_deg_s"]  # yaw rate larger than roll rate
    # roll rate reaches both signs (±2 °/s)
    p = r.p_deg_s[during_input(r)]
    assert p.max() > 1.0 and p.min() < -1.0
    # sideslip "values and trends similar to those of the bank angle"
    assert corr(r.beta_deg, r.phi_deg) > 0.8
    assert 0.5 <= pk["beta_max_deg"] / pk["phi_max_deg"] <= 2.0


def test_aileron_121_first_left_rolls_left_first(flown):
    r = flown("ail-121-left")
    first = np.flatnonzero(np.abs(r.p_deg_s) > 0.5)[0]
    assert r.p_deg_s[first] < 0  # positive deflection, negative moment (LN 9300)


def test_aileron_sine_roll_rate_about_1_deg_s_small_sideslip(flown):
    pk = flown("ail-sine-left").peaks
    assert 0.6 <= pk["p_max_deg_s"] <= 1.3
    assert pk["beta_max_deg"] < 0.5
    assert pk["r_max_deg_s"] < pk["p_max_deg_s"]
    assert pk["beta_max_deg"] < 0.1 * flown("ail-121-left").peaks["beta_max_deg"]


def test_rudder_doublets_long_builds_sideslip_short_builds_yaw_rate(flown):
    long_, short = flown("rud-doublet-long-left"), flown("rud-doublet-short-left")
    assert long_.peaks["beta_max_deg"] > 1.5 * short.peaks["beta_max_deg"]
    assert short.peaks["r_max_deg_s"] > long_.peaks["r_max_deg_s"]


@pytest.mark.parametrize("which", ["long", "short"])
def test_rudder_doublet_settles_fast_with_small_overshoot(flown, which):
    r = flown(f"rud-doublet-{which}-left")
    beta_end = r.beta_deg[r.input_samples]
    after = r.beta_deg[after_input(r)]
    peak = np.abs(r.beta_deg).max()
    overshoot = -np.sign(beta_end) * after  # positive = past zero
    assert 0.02 * peak < overshoot.max() < 0.25 * peak  # visible but small
    assert np.abs(after[300]) < 0.15 * peak  # 3 s after the input: settled


def test_stabiliser_sweep_moves_airspeed_by_about_half_a_metre_per_second(flown):
    for d in ("up", "down"):
        pk = flown(f"stab-sweep-{d}").peaks
        deviation = max(V_TRIM - pk["v_tas_min_m_s"], pk["v_tas_max_m_s"] - V_TRIM)
        assert 0.25 <= deviation <= 0.8


@pytest.mark.parametrize("direction", ["up", "down"])
def test_stabiliser_doublet_keeps_nz_within_0_75_and_1_25(flown, direction):
    pk = flown(f"stab-doublet-{direction}").peaks
    assert 0.75 <= pk["nz_min"] < 0.95
    assert 1.05 < pk["nz_max"] <= 1.25


def test_stabiliser_doublet_leaves_a_visible_phugoid(flown):
    r = flown("stab-doublet-down", settle_s=40.0)
    dv = r.v_tas_m_s[r.input_samples + 100 :] - V_TRIM
    crossings = np.flatnonzero(np.diff(np.sign(dv)) != 0)
    assert len(crossings) >= 3  # oscillates after the input is removed
    assert np.abs(dv[:1500]).max() > 0.3  # visible
    assert np.abs(dv[-1000:]).max() < 0.5 * np.abs(dv[:1500]).max()  # and damped


@pytest.mark.parametrize("column", ["sitl", "linear"])
def test_short_period_overcritically_damped_two_real_roots(column):
    a = linear_model(column).A
    lon = [0, 1, 4, 7]  # V, alpha, q, Theta
    ev = np.linalg.eigvals(a[np.ix_(lon, lon)])
    fast = ev[np.abs(ev) > 3.0]
    assert len(fast) == 2
    assert np.all(np.abs(fast.imag) < 1e-9) and np.all(fast.real < 0)
    # with the flexible modes coupled in, the full 14-state A keeps them real as well
    full = np.linalg.eigvals(linear_model(column).A)
    assert np.sum((np.abs(full.imag) < 1e-9) & (full.real < -3.0)) >= 3  # roll + 2 short period
    slow = ev[np.abs(ev) <= 3.0]  # the phugoid: oscillatory, comparatively strongly damped
    assert np.all(np.abs(slow.imag) > 0.1)
    assert -slow[0].real / abs(slow[0]) > 0.15


def test_dutch_roll_strongly_damped():
    a = linear_model("sitl").A
    lat = [2, 3, 5, 6]  # beta, p, r, Phi
    ev = np.linalg.eigvals(a[np.ix_(lat, lat)])
    dutch = ev[np.abs(ev.imag) > 1e-6]
    assert len(dutch) == 2
    zeta = -dutch[0].real / abs(dutch[0])
    assert zeta > 0.4  # barely oscillates: overshoot exp(-πζ/√(1-ζ²)) < 25 %
    # the Table 6 columns themselves fix this damping (β̇/β + ṙ/r): both give ζ > 0.4 too
    for column in ("linear", "estimated"):
        ev = np.linalg.eigvals(linear_model(column).A[np.ix_(lat, lat)])
        dutch = ev[np.abs(ev.imag) > 1e-6]
        assert -dutch[0].real / abs(dutch[0]) > 0.4


def test_table5_loads_stay_within_half_the_target_and_rudder_doublets_are_critical(
    flown, catalogue
):
    ratios = {mid: flown(mid).peaks["load_ratio_max"] for mid in catalogue}
    assert max(ratios.values()) < 0.5
    worst = max(ratios, key=ratios.get)
    assert worst.startswith("rud-doublet")
    assert ratios[worst] > 0.3  # loads are exercised, not negligible
    assert ratios["stab-doublet-down"] > ratios["stab-13211-long-down"]
