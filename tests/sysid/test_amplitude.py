"""The amplitude check: an element the linear model cannot represent over the flown amplitudes is flagged."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sysid import EstimationOptions, estimate, sitl_structure
from sysid.amplitude import amplitude_check, amplitude_groups, apply_amplitude_check
from sysid.report import format_table, table6_rows
from tests.sysid.sysid_synthetic import synthetic_card

TRUTH = sitl_structure("sitl")
STAB = ("stab-13211-long-up", "stab-13211-long-down", "stab-13211-short-up", "stab-13211-short-down")
FREE = ("a_5_2", "b_5_1", "c_17_2")
OE = EstimationOptions(hold="zoh-end", x0_states=(), colour_lag_s=0.0)  # white noise, data from trim


def _saturating(u: np.ndarray) -> np.ndarray:
    """The SITL's HTP lift: δ_eff = 6° tanh(δ/6°) on the stabiliser (docs/model.md)."""
    out = u.copy()
    s = math.radians(6.0)
    out[:, 0] = s * np.tanh(u[:, 0] / s)
    return out


def _flown(saturate: bool, seed: int = 4):
    from tests.sysid.sysid_synthetic import card_inputs, NOISE_STD, OUTPUTS
    from sysid import ManoeuvreData, simulate

    rng = np.random.default_rng(seed)
    data = []
    for mid, u in card_inputs(STAB, free_s=4.0):
        flown = _saturating(u) if saturate else u
        _x, y = simulate(TRUTH.A, TRUTH.B, TRUTH.C, TRUTH.D, flown, 0.01, hold="zoh-end")
        z = y[:, [TRUTH.output_index(o) for o in OUTPUTS]] + NOISE_STD * rng.standard_normal((len(u), len(OUTPUTS)))
        data.append(ManoeuvreData(mid, np.arange(len(u)) * 0.01, u, z, OUTPUTS))  # the data carry the commanded δ
    return data


def test_manoeuvres_are_grouped_by_input_and_amplitude():
    data = synthetic_card(TRUTH, STAB + ("ail-121-left", "rud-doublet-long-left", "rud-doublet-short-left"))
    groups = amplitude_groups(data, ["stabiliser", "aileron", "rudder"])
    assert groups["stabiliser"] == [(2.0, ("stab-13211-long-down", "stab-13211-long-up")),
                                    (5.0, ("stab-13211-short-down", "stab-13211-short-up"))]
    assert groups["aileron"] == [(10.0, ("ail-121-left",))]
    assert [a for a, _ids in groups["rudder"]] == [5.0, 10.0]


def test_a_saturating_stabiliser_is_flagged_amplitude_dependent_with_both_numbers():
    data = _flown(saturate=True)
    est = estimate(TRUTH, data, FREE, options=OE)
    check = amplitude_check(est.structure, data, FREE, options=OE)
    assert "b_5_1" in check.flagged
    split = check.for_element("b_5_1")[0]
    assert split.input_name == "stabiliser" and (split.small.amplitude_deg, split.large.amplitude_deg) == (2.0, 5.0)
    truth = TRUTH.value("b_5_1")
    # the describing function of 6 tanh(δ/6): ~0.96 of the slope at 2°, ~0.83 at 5°
    assert 0.9 < split.small.estimate / truth < 1.0 and 0.78 < split.large.estimate / truth < 0.88
    assert split.distance_sigma > 3.0 and split.dependent
    flagged = apply_amplitude_check(est, check)
    p = flagged.parameter("b_5_1")
    assert p.flag == "amplitude-dependent" and p.identifiable
    assert "amplitude-dependent (non-linear)" in p.note and "2° stabiliser" in p.note and "from the 5° ones" in p.note
    doc = flagged.to_dict()
    json.dumps(doc, allow_nan=False)
    row = next(r for r in doc["parameters"] if r["name"] == "b_5_1")
    assert row["flag"] == "amplitude-dependent" and doc["amplitude_checked"] is True
    assert [h["amplitude_deg"] for h in (row["amplitude"][0]["small"], row["amplitude"][0]["large"])] == [2.0, 5.0]
    # never a confident number in the table: the estimate carries ⚑ and the flag says why
    rows = table6_rows(flagged)
    table = format_table(rows, paper=False)
    line = next(line for line in table.splitlines() if line.startswith("b_5_1"))
    assert "⚑" in line and "AMPLITUDE-DEPENDENT" in line


def test_a_linear_stabiliser_is_not_flagged():
    data = _flown(saturate=False)
    est = estimate(TRUTH, data, FREE, options=OE)
    check = amplitude_check(est.structure, data, FREE, options=OE)
    assert {s.name for s in check.splits} == set(FREE)  # every element was compared ...
    assert check.flagged == ()  # ... and none disagrees
    assert all(s.distance_sigma < 3.0 for s in check.splits)
    flagged = apply_amplitude_check(est, check)
    assert all(p.flag == "ok" for p in flagged.parameters)


def test_elements_an_input_does_not_drive_are_not_compared_and_one_amplitude_gives_no_check():
    data = _flown(saturate=True)
    check = amplitude_check(TRUTH, data, ("b_5_1", "b_6_3", "a_6_6"), options=OE)
    assert {s.name for s in check.splits} == {"b_5_1"}
    single = amplitude_check(TRUTH, data[2:], FREE, options=OE)  # the 5° 13211s only
    assert single.splits == () and single.flagged == ()
    est = apply_amplitude_check(estimate(TRUTH, data[2:], FREE, options=OE), single)
    assert est.amplitude_checked and all(p.flag == "ok" and p.amplitude == () for p in est.parameters)


@pytest.mark.parametrize("saturate", [True, False])
def test_the_check_under_the_filter_error_method(saturate):
    from tests.sysid.sysid_synthetic import synthetic_card_with_process_noise

    data = synthetic_card_with_process_noise(TRUTH, STAB, seed=5, free_s=4.0,
                                             input_map=_saturating if saturate else None)
    fem = EstimationOptions(method="fem", hold="zoh-end")
    est = estimate(TRUTH, data, FREE, options=fem)
    check = amplitude_check(est.structure, data, FREE, options=fem)
    assert ("b_5_1" in check.flagged) is saturate, [(s.name, round(s.distance_sigma, 2)) for s in check.splits]


def test_each_amplitude_is_estimated_with_the_other_inputs_data_and_only_driven_elements_compared():
    from sysid import ManoeuvreData

    ids = STAB + ("rud-doublet-long-left", "rud-doublet-short-left")
    data = synthetic_card(TRUTH, ids, seed=6, free_s=4.0, hold="zoh-end")
    rng = np.random.default_rng(1)
    jittered = []
    for m in data:  # the stabiliser jitters about trim in the rudder doublets, as a recorded surface does
        u = m.u.copy()
        if m.name.startswith("rud"):
            u[:, 0] += 2e-5 * rng.standard_normal(len(u))
        jittered.append(ManoeuvreData(m.name, m.t_s, u, m.z, m.outputs))
    free = ("b_5_1", "a_5_2", "b_6_3", "a_6_6")
    check = amplitude_check(TRUTH, jittered, free, options=OE)
    assert {(s.input_name, s.name) for s in check.splits} == {("stabiliser", "b_5_1"), ("stabiliser", "a_5_2"),
                                                               ("rudder", "b_6_3"), ("rudder", "a_6_6")}
    assert check.flagged == ()
    # the rudder halves carry the stabiliser manoeuvres too (leave-out), apart they do not
    assert len(check.estimates["rudder 5°"].manoeuvres) == 5 and len(check.estimates["rudder 10°"].manoeuvres) == 5
    apart = amplitude_check(TRUTH, jittered, free, options=OE, mode="apart")
    assert len(apart.estimates["rudder 5°"].manoeuvres) == 1
    with pytest.raises(ValueError, match="mode must be"):
        amplitude_check(TRUTH, jittered, free, options=OE, mode="both")
