"""The filter-error method: its Kalman filter, and known parameters back from data with process noise."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm, solve_discrete_are

from sysid import EstimationOptions, estimate, initial_values, sitl_structure
from sysid.riccati import gain_derivatives, process_noise_covariance, steady_gain
from sysid.simulate import discretise
from tests.sysid.sysid_synthetic import GUST_PROCESS_STD, NOISE_STD, OUTPUTS, synthetic_card_with_process_noise

TRUTH = sitl_structure("sitl")
FEM = EstimationOptions(method="fem", hold="zoh-end")
NOISE_STATES = [TRUTH.state_index(s) for s in ("V_TAS", "alpha", "beta")]
C_MEAS = TRUTH.C[[TRUTH.output_index(o) for o in OUTPUTS]]
F = np.array([GUST_PROCESS_STD[s] for s in ("V_TAS", "alpha", "beta")])


def _gain(a, c, f, r_var):
    parts, _ = process_noise_covariance(a, NOISE_STATES, 0.01)
    return steady_gain(expm(a * 0.01), c, np.diag(r_var), sum(fl**2 * q for fl, q in zip(f, parts)))


def test_the_steady_state_filter_is_the_textbook_one_and_its_derivatives_are_exact():
    r_var = NOISE_STD**2
    gain = _gain(TRUTH.A, C_MEAS, F, r_var)
    parts, _ = process_noise_covariance(TRUTH.A, NOISE_STATES, 0.01)
    q = sum(fl**2 * p for fl, p in zip(F, parts))
    phi = expm(TRUTH.A * 0.01)
    p_ref = solve_discrete_are(phi.T, C_MEAS.T, q, np.diag(r_var))
    np.testing.assert_allclose(gain.p, p_ref, rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(gain.k, p_ref @ C_MEAS.T @ np.linalg.inv(C_MEAS @ p_ref @ C_MEAS.T + np.diag(r_var)),
                               rtol=1e-7, atol=1e-12)
    # ∂K/∂ψ and ∂S/∂ψ against central differences: an element of A (through Φ and Q), of C,
    # a process-noise intensity and a measurement variance
    _parts, dq = process_noise_covariance(TRUTH.A, NOISE_STATES, 0.01, f=F, directions=[(3, 3)])
    _disc, ders = discretise(TRUTH.A, TRUTH.B, 0.01, hold="zoh", directions=[("A", 3, 3)])
    dc = np.zeros_like(C_MEAS)
    dc[OUTPUTS.index("a_z"), 1] = 1.0
    dr = np.zeros((len(OUTPUTS), len(OUTPUTS)))
    dr[1, 1] = 1.0
    dk, ds = gain_derivatives(gain, d_phi=[ders[0].phi, None, None, None], d_q=[dq[0], None, 2 * F[1] * parts[1], None],
                              d_c=[None, dc, None, None], d_r=[None, None, None, dr])

    def moved(h, which):
        a, c, f, r = TRUTH.A.copy(), C_MEAS.copy(), F.copy(), r_var.copy()
        if which == 0:
            a[3, 3] += h
        elif which == 1:
            c[OUTPUTS.index("a_z"), 1] += h
        elif which == 2:
            f[1] += h
        else:
            r[1] += h
        return _gain(a, c, f, r)

    for which, h in enumerate((1e-3, 1e-3, 1e-6, 1e-10)):
        plus, minus = moved(h, which), moved(-h, which)
        np.testing.assert_allclose(dk[which], (plus.k - minus.k) / (2 * h), rtol=0, atol=1e-4 * np.abs(dk[which]).max())
        np.testing.assert_allclose(ds[which], (plus.s - minus.s) / (2 * h), rtol=0, atol=1e-4 * np.abs(ds[which]).max())


LATERAL = ("ail-121-left", "rud-doublet-long-left", "rud-doublet-short-right")
LATERAL_FREE = ("a_3_4", "a_3_6", "a_4_3", "a_4_4", "a_4_6", "a_6_4", "a_6_6", "b_4_2", "b_4_3", "b_6_3", "c_16_3")


@pytest.fixture(scope="module")
def lateral_runs():
    start = TRUTH.with_values({n: v for n, v in initial_values().items() if n in LATERAL_FREE})
    return [estimate(start, synthetic_card_with_process_noise(TRUTH, LATERAL, seed=seed, free_s=6.0), LATERAL_FREE,
                     options=FEM)
            for seed in range(8)]


def test_known_parameters_come_back_from_data_with_process_noise_within_three_sigma(lateral_runs):
    for est in lateral_runs:
        assert est.converged and est.method == "fem", est.message
        for p in est.parameters:
            assert p.flag == "ok", (p.name, p.note)
            assert abs(p.estimate - TRUTH.value(p.name)) < 3.0 * p.std_reported, (p.name, p.estimate, p.std_reported)
    # the process noise and the measurement noise of the simulation are estimated too
    est = lateral_runs[0]
    for q in est.process_noise:
        assert q.estimate == pytest.approx(GUST_PROCESS_STD[q.state], rel=0.15), q
    for o in ("beta", "p", "r", "Phi"):
        assert math.sqrt(est.noise_variance[o]) == pytest.approx(NOISE_STD[OUTPUTS.index(o)], rel=0.15), o


def test_the_innovations_bounds_agree_with_the_scatter_over_seeds(lateral_runs):
    values = np.array([[r.value(n) for n in LATERAL_FREE] for r in lateral_runs])
    sigma = np.array([[r.parameter(n).std_reported for n in LATERAL_FREE] for r in lateral_runs]).mean(axis=0)
    white = np.array([[r.parameter(n).std for n in LATERAL_FREE] for r in lateral_runs]).mean(axis=0)
    ratio = values.std(axis=0, ddof=1) / sigma
    assert np.all((ratio > 0.5) & (ratio < 2.0)), dict(zip(LATERAL_FREE, ratio.round(2)))
    # the innovations are white: the colour correction hardly changes the bound
    assert np.all(sigma < 1.3 * white), dict(zip(LATERAL_FREE, (sigma / white).round(2)))


def test_output_error_on_the_same_data_is_worse_and_its_white_bounds_are_not_honest(lateral_runs):
    start = TRUTH.with_values({n: v for n, v in initial_values().items() if n in LATERAL_FREE})
    data = [synthetic_card_with_process_noise(TRUTH, LATERAL, seed=seed, free_s=6.0) for seed in range(4)]
    oe = [estimate(start, d, LATERAL_FREE, options=EstimationOptions(hold="zoh-end")) for d in data]
    fem_scatter = np.array([[r.value(n) for n in LATERAL_FREE] for r in lateral_runs[:4]]).std(axis=0, ddof=1)
    oe_scatter = np.array([[r.value(n) for n in LATERAL_FREE] for r in oe]).std(axis=0, ddof=1)
    assert np.median(oe_scatter / fem_scatter) > 2.0, dict(zip(LATERAL_FREE, (oe_scatter / fem_scatter).round(2)))
    oe_white = np.array([[r.parameter(n).std for n in LATERAL_FREE] for r in oe]).mean(axis=0)
    assert np.median(oe_scatter / oe_white) > 3.0


def test_the_fixed_gain_approximation_runs_and_stops_short_of_the_full_optimum():
    data = synthetic_card_with_process_noise(TRUTH, LATERAL[:2], seed=11, free_s=5.0)
    start = TRUTH.with_values({"a_4_4": -10.0, "b_4_2": -2.0, "a_6_6": -0.6})
    free = ["a_4_4", "b_4_2", "a_6_6"]
    full = estimate(start, data, free, options=FEM)
    fixed = estimate(start, data, free, options=EstimationOptions(method="fem", hold="zoh-end", gain_sensitivity="fixed"))
    assert full.converged and fixed.iterations >= 1
    assert full.cost_history[-1] <= fixed.cost_history[-1] + 1e-6
    with pytest.raises(ValueError, match="gain_sensitivity"):
        estimate(start, data, free, options=EstimationOptions(method="fem", gain_sensitivity="none"))
    with pytest.raises(ValueError, match="method must be one of oe, fem"):
        estimate(start, data, free, options=EstimationOptions(method="kalman"))


def test_the_json_carries_the_method_and_the_process_noise(lateral_runs):
    import json

    doc = lateral_runs[0].to_dict()
    json.dumps(doc, allow_nan=False)
    assert doc["method"] == "fem"
    assert [q["state"] for q in doc["process_noise"]] == ["V_TAS", "alpha", "beta"]
    assert all(q["estimate"] > 0 and q["std"] > 0 for q in doc["process_noise"])
    assert set(doc["fit"]["beta"]) >= {"rms", "theil", "r2", "noise_std", "innovation_std"}
    assert all(p["flag"] == "ok" for p in doc["parameters"])
