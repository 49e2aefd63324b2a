"""Dynamic-pressure terms (sysid.qbar): a known second-order term is recovered, and without it the
linear element it multiplies comes out biased, as the SITL's yaw row does (docs/sysid.md)."""

from __future__ import annotations

import numpy as np
import pytest

from sysid.data import ManoeuvreData
from sysid.errors import DataError, MissingChannelError, SysidError
from sysid.estimate import EstimationOptions, estimate
from sysid.qbar import DynamicPressureTerms, augment_manoeuvres, augment_structure, sitl_terms, term_names, with_terms
from sysid.structure import ModelStructure, sitl_structure

V0, A_V, B_V, A_R, B_R = 10.0, -0.5, 10.0, -1.0, -0.4  # m/s, 1/s, m/s²/rad, 1/s, 1/s² per rad
DT = 0.01


def _fly(kq_factor: float) -> list[ManoeuvreData]:
    """V̇ = A_V ΔV + B_V δ_s, ṙ = A_R r + (1 + kq_factor ΔV/V0) B_R ζ: an elevator step moves V by
    ±20 % and rudder doublets are flown at both speeds (RK4, 10 substeps per 10 ms sample)."""
    n = 3000
    t = np.arange(n) * DT
    stab = np.where(t < 5, 0.0, np.where(t < 15, 0.1, -0.1))  # ΔV → +2 m/s, then → −2 m/s
    zeta = np.zeros(n)
    for start in (2.0, 11.0, 13.0, 21.0, 24.0, 27.0):
        zeta[(t >= start) & (t < start + 0.5)] = 0.1
        zeta[(t >= start + 0.5) & (t < start + 1.0)] = -0.1

    def f(x, ds, dz):
        dv, r = x
        return np.array([A_V * dv + B_V * ds, A_R * r + (1.0 + kq_factor * dv / V0) * B_R * dz])

    x, h, z = np.zeros(2), DT / 10, []
    for k in range(n):
        z.append([V0 + x[0], x[1]])
        for _ in range(10):  # the input held over the sample (ZOH)
            k1 = f(x, stab[k], zeta[k]); k2 = f(x + h / 2 * k1, stab[k], zeta[k])
            k3 = f(x + h / 2 * k2, stab[k], zeta[k]); k4 = f(x + h * k3, stab[k], zeta[k])
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return [ManoeuvreData("step-and-doublets", t, np.column_stack([stab, zeta]), np.array(z), ("V_TAS", "r"))]


def _model() -> ModelStructure:
    return ModelStructure(np.diag([A_V, A_R]), np.array([[B_V, 0.0], [0.0, B_R]]), np.eye(2), np.zeros((2, 2)),
                          ("V_TAS", "r"), ("i_HTP", "zeta"), ("V_TAS", "r"))


def test_the_term_is_recovered_and_without_it_the_linear_element_is_biased():
    data = _fly(kq_factor=2.0)  # the moment ∝ q̄ ∝ V²: 1 + 2 ΔV/V0
    start = _model().with_values({"b_2_2": -0.2, "a_2_2": -0.5})
    options = EstimationOptions(hold="zoh")
    plain = estimate(start, data, ["a_2_2", "b_2_2"], options=options)
    assert plain.converged
    # the doublets at +2 and −2 m/s do not cancel: ΔV·ζ is not a multiple of ζ
    assert abs(plain.value("b_2_2") / B_R - 1) > 0.03, plain.value("b_2_2")

    terms = DynamicPressureTerms(V0, rows=("r",), factors=("zeta",))
    names = term_names(start, terms)
    assert names == ("b_2_3",)
    aug = estimate(augment_structure(start, terms), augment_manoeuvres(data, start, terms),
                   ["a_2_2", "b_2_2", *names], options=options)
    assert aug.converged
    assert aug.value("b_2_2") == pytest.approx(B_R, rel=2e-3)
    assert aug.value("a_2_2") == pytest.approx(A_R, rel=2e-3)
    assert aug.value("b_2_3") == pytest.approx(2.0 * B_R, rel=2e-2)  # the physical value, 2 n_ζ


def test_with_a_linear_truth_the_term_comes_out_zero():
    data = _fly(kq_factor=0.0)
    start = _model()
    terms = DynamicPressureTerms(V0, rows=("r",), factors=("zeta", "r"))
    aug = estimate(augment_structure(start, terms), augment_manoeuvres(data, start, terms),
                   ["b_2_2", *term_names(start, terms)], options=EstimationOptions(hold="zoh"))
    assert abs(aug.value("b_2_3")) < 0.01 * abs(B_R) and abs(aug.value("b_2_4")) < 0.01 * abs(A_R)
    assert aug.value("b_2_2") == pytest.approx(B_R, rel=1e-3)


def test_the_sitl_terms_name_the_yaw_row_and_keep_the_model():
    base = sitl_structure("sitl")
    terms = sitl_terms()
    assert terms.v_ref_m_s == 10.0 and terms.rows == ("r",)
    s = augment_structure(base, terms)
    assert s.input_names == base.input_names + ("dV*beta", "dV*p", "dV*r", "dV*xi", "dV*zeta")
    assert np.array_equal(s.A, base.A) and np.array_equal(s.B[:, :3], base.B) and not s.B[:, 3:].any()
    data = _fly(kq_factor=2.0)
    model, augmented, free = with_terms(_model(), data, ["b_2_2", "b_2_3"], DynamicPressureTerms(V0, ("r",), ("zeta",)))
    assert free == ["b_2_2", "b_2_3"] and model.value("b_2_3") == 0.0  # named once, starting from the linear model
    assert np.allclose(augmented[0].u[:, 2], (data[0].z[:, 0] - V0) / V0 * data[0].u[:, 1])
    assert term_names(base, sitl_terms(rows=("p", "r"))) == tuple(
        f"b_{row}_{col}" for row in (4, 6) for col in range(4, 9))


def test_bad_terms_and_data_are_clear_errors():
    base = sitl_structure("sitl")
    with pytest.raises(SysidError, match="v_ref_m_s must be a finite airspeed > 0"):
        DynamicPressureTerms(0.0)
    with pytest.raises(SysidError, match="rows: 'yaw' is not a state"):
        augment_structure(base, DynamicPressureTerms(10.0, rows=("yaw",)))
    with pytest.raises(SysidError, match="factors: 'gamma' is neither an input"):
        augment_structure(base, DynamicPressureTerms(10.0, factors=("gamma",)))
    with pytest.raises(SysidError, match="already has the input"):
        augment_structure(augment_structure(base, sitl_terms()), sitl_terms())
    t = np.arange(300) * DT
    u = np.zeros((300, 3))
    no_airspeed = ManoeuvreData("m", t, u, np.zeros((300, 2)), ("beta", "r"))
    with pytest.raises(MissingChannelError, match="need the measured airspeed 'V_TAS'"):
        augment_manoeuvres([no_airspeed], base, sitl_terms())
    perturbation = ManoeuvreData("m", t, u, np.zeros((300, 4)), ("V_TAS", "beta", "p", "r"))
    with pytest.raises(DataError, match="median 0 m/s is not within 50 % of v_ref 10 m/s"):
        augment_manoeuvres([perturbation], base, sitl_terms())
    no_beta = ManoeuvreData("m", t, u, np.full((300, 3), 10.0), ("V_TAS", "p", "r"))
    with pytest.raises(MissingChannelError, match="factor 'beta' is not measured"):
        augment_manoeuvres([no_beta], base, sitl_terms())
