"""The paper's section 6.2 end to end: the first-flight card in the lockstep SITL with light
turbulence, recorded to MCAP through the project's recorder, identified from the recording by
the filter-error method (the default) and checked for amplitude-dependent elements.

Measured on the shared 2-core machine: about 30 s of flight (220 s simulated), 3 s to read the
recording back, 10-35 s for each 20-element estimation (the paper's structure, and with the yaw
row's dynamic-pressure terms) and 20-40 s for each amplitude check, depending on the load (see
docs/sysid.md for the numbers).
"""

from __future__ import annotations

import math

import pytest

from sysid.flight import FIRST_FLIGHT_CARD
from sysid.paper import initial_values
from sysid.report import sitl_truth, table6_rows, write_table
from sysid.reproduce import reproduce
from sysid.structure import table6_names
from telemetry.recording import Recording

pytestmark = pytest.mark.timeout(600)
# elements a rudder/aileron/stabiliser input of the card excites strongly: these must land
# within 3 σ of the SITL's linearisation (b_5_1 is not here: the SITL's HTP lift saturates,
# δ_eff = 6° tanh(δ/6°), so the 5° short 13211s see a smaller stabiliser slope than the trim
# linearisation, and the amplitude check flags it; see the saturation test below)
PRIMARY = ("a_1_8", "a_4_4", "b_4_2", "a_5_2", "c_15_8", "c_17_1")
# the known exceptions (docs/sysid.md): the yaw-moment row. The aileron's yaw coupling, ∂ṙ/∂p
# and ∂ṙ/∂ξ̂, comes out 4-6 % larger and −0.005 instead of −0.0012 over the seeds, and the card
# flies one aileron amplitude only, so the amplitude check cannot test them; the filter-error σ
# of ∂ṙ/∂r is 1.8x smaller than its scatter over seeds (this flight, not bit-identical from run
# to run on a loaded machine, has shown a_6_4 and b_6_2 off, or a_6_6 alone)
AILERON_YAW = {"a_6_4", "b_6_2"}
YAW_ROW = {"a_6_1", "a_6_2", "a_6_3", "a_6_4", "a_6_5", "a_6_6", "b_6_1", "b_6_2", "b_6_3"}


@pytest.fixture(scope="module")
def reproduction(tmp_path_factory):
    return reproduce(tmp_path_factory.mktemp("sec62"), variants=("paper", "qbar"), seed=1, settle_s=5.0)


def test_the_card_was_flown_and_recorded(reproduction):
    flight = reproduction.flight
    assert [e.manoeuvre_id for e in flight.entries] == list(FIRST_FLIGHT_CARD)
    assert all(e.state == "completed" for e in flight.entries)
    assert flight.link_errors == 0 and flight.frames > 100_000
    with Recording(reproduction.recording) as rec:
        flown = rec.manoeuvres()
        assert [m.manoeuvre_id for m in flown] == list(FIRST_FLIGHT_CARD)
        assert all(m.status == "completed" for m in flown)
        assert rec.metadata()["flight"]["clock"] == "simulation time (lockstep)"


def test_table6_from_the_paper_start(reproduction, tmp_path):
    est = reproduction.estimates["paper"]
    assert est.converged, est.message
    assert est.method == "fem" and est.amplitude_checked
    truth = sitl_truth()
    rows = table6_rows(est, truth=truth)
    assert [r["parameter"] for r in rows] == list(initial_values())
    for r in rows:
        assert r["start"] == initial_values()[r["parameter"]]
        assert r["std"] is not None and r["std"] > 0 and r["true_sitl"] is not None
    distance = {r["parameter"]: abs(r["distance_sigma"]) for r in rows}
    for name in PRIMARY:
        assert distance[name] < 3.0, (name, distance[name])
    # the goal: every element within 3 σ of the truth or flagged — all but the one known exception
    flag = {r["parameter"]: r["flag"] for r in rows}
    missed = [n for n, d in distance.items() if d >= 3.0 and flag[n] == "ok"]
    assert set(missed) <= YAW_ROW and len(missed) <= 3, {n: round(distance[n], 2) for n in missed}
    # every well-determined estimate (σ/|θ| < 20 %) is closer to the truth than its ±50 % start
    # (b_6_2 starts at −0.0018, 0.0006 from its truth, and is the aileron-yaw exception)
    for r in rows:
        if r["relative_error_pct"] < 20.0 and r["parameter"] not in AILERON_YAW and r["parameter"] not in missed:
            assert abs(r["estimate"] - r["true_sitl"]) < abs(r["start"] - r["true_sitl"]), r["parameter"]
    csv_path, md_path = write_table(rows, tmp_path)
    assert "c_17_2" in md_path.read_text() and csv_path.stat().st_size > 0


def test_the_stabiliser_saturation_is_flagged_with_both_amplitudes_numbers(reproduction):
    """The one clear bias, from the SITL's non-linear HTP: the card's 2° and 5° 13211s see 0.96 and
    0.83 of the trim slope (6 tanh(δ/6)/δ), so b_5_1 comes out between those fractions of the truth,
    and the amplitude check, estimating it from each amplitude apart, flags it with both numbers."""
    est = reproduction.estimates["paper"]
    truth = sitl_truth()["b_5_1"]
    ratio = est.value("b_5_1") / truth
    low, high = 6 * math.tanh(5 / 6) / 5, 6 * math.tanh(2 / 6) / 2
    assert low - 0.03 < ratio < high, ratio
    p = est.parameter("b_5_1")
    assert p.flag == "amplitude-dependent" and "amplitude-dependent (non-linear)" in p.note
    split = next(s for s in p.amplitude if s.input_name == "stabiliser")
    # the executed peaks relative to the slice's first sample (the HOLD leaves a few tenths of trim offset)
    assert 1.8 < split.small.amplitude_deg < 2.4 and 4.6 < split.large.amplitude_deg < 5.6 and split.dependent
    assert high - 0.04 < split.small.estimate / truth < high + 0.02, split.small
    assert low - 0.03 < split.large.estimate / truth < low + 0.04, split.large
    assert "b_5_1" in reproduction.checks["paper"].flagged


def test_the_quick_look_finds_every_card_manoeuvre_adequate(reproduction):
    verdicts = {v.manoeuvre_id: v for v in reproduction.verdicts}
    assert set(verdicts) == set(FIRST_FLIGHT_CARD)
    assert all(v.verdict == "adequate" for v in verdicts.values()), {k: v.reason for k, v in verdicts.items()}


def test_the_yaw_rows_dynamic_pressure_terms_take_its_bias(reproduction):
    """With (ΔV/V₀)·(β, p, r, ξ, ζ) in ṙ (sysid.qbar) the aileron's yaw coupling is no exception any
    more, and the rudder term comes out at its physical value: the moment ∝ q̄ ∝ V², so 2 n_ζ."""
    est = reproduction.estimates["qbar"]
    assert est.converged, est.message
    assert est.amplitude_checked and "b_5_1" in reproduction.checks["qbar"].flagged
    truth = sitl_truth()
    rows = {r["parameter"]: r for r in table6_rows(est, truth=truth)}
    assert list(rows)[:20] == list(table6_names()) and len(rows) == 25
    for name in AILERON_YAW:
        assert abs(rows[name]["distance_sigma"]) < 3.0 or rows[name]["flag"] != "ok", rows[name]
    # this flight is not bit-identical from run to run on a loaded machine; measured: a_6_6 −3.09σ and
    # b_4_2 −3.04σ in one run, and over 10 seeds of the card 4 of 190 estimates beyond 3σ, none beyond 3.8σ
    missed = {n: round(rows[n]["distance_sigma"], 2) for n in table6_names()
              if abs(rows[n]["distance_sigma"]) >= 3.0 and rows[n]["flag"] == "ok"}
    assert len(missed) <= 2 and all(abs(d) < 4.0 for d in missed.values()), missed
    rudder_term = est.value("b_6_8")  # ∂ṙ/∂(ΔV/V₀·ζ)
    assert rudder_term == pytest.approx(2 * truth["b_6_3"], rel=0.3), rudder_term
    assert rows["b_6_8"]["derivative"] == "∂r'/∂dV*zeta" and rows["b_6_8"]["true_sitl"] is None
