"""The 14-state linear model of section 6.1 / Eq. (9) and its agreement with the SITL."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from sim_bridge.model import CALIBRATION, TABLE6, AircraftParams, linear_model
from sim_bridge.model.linearise import linearise_sitl

DOCS = Path(__file__).resolve().parents[2] / "docs" / "model.md"


def _get(lm, key):
    mat, i, j = key.split("_")
    return getattr(lm, mat.upper())[int(i) - 1, int(j) - 1]


def test_shapes_follow_eq_9():
    lm = linear_model("linear")
    assert lm.A.shape == (14, 14) and lm.B.shape == (14, 3)
    assert lm.C.shape == (17, 14) and lm.D.shape == (17, 3)
    np.testing.assert_array_equal(lm.C[:14], np.eye(14))
    np.testing.assert_array_equal(lm.D[:14], 0.0)


@pytest.mark.parametrize("column,index", [("linear", 0), ("estimated", 1)])
def test_table6_values_appear_exactly(column, index):
    lm = linear_model(column)
    for key, values in TABLE6.items():
        assert _get(lm, key) == values[index], key


def test_sitl_column_moves_only_listed_entries_within_the_column_range():
    lm = linear_model("sitl")
    for key, (lin, est) in TABLE6.items():
        value = _get(lm, key)
        if key in CALIBRATION:
            assert min(lin, est) <= value <= max(lin, est), key
        else:
            assert value == lin, key


def test_every_nonzero_entry_has_a_recorded_source():
    lm = linear_model("sitl")
    recorded = {(e.matrix, e.row, e.col) for e in lm.entries}
    for name in "ABCD":
        mat = getattr(lm, name)
        nonzero = {(name, i + 1, j + 1) for i, j in zip(*np.nonzero(mat))}
        assert nonzero == {k for k in recorded if k[0] == name}, name
    assert all(e.formula for e in lm.entries)


def test_docs_list_every_nonzero_entry_with_its_value():
    text = DOCS.read_text(encoding="utf-8")
    listed = {
        (m, int(i), int(j)): float(v)
        for m, i, j, v in re.findall(
            r"^\|\s*([abcd])_(\d+)_(\d+)\s*\|.*\|\s*([-+0-9.e]+)\s*\|\s*$", text, re.M)
    }
    entries = linear_model("sitl").entries
    assert len(listed) == len(entries)
    for e in entries:
        key = (e.matrix.lower(), e.row, e.col)
        assert key in listed, key
        assert listed[key] == pytest.approx(e.value, rel=1e-5), key


def test_flexible_modes_have_the_documented_low_frequencies_and_damping():
    p = AircraftParams()
    a = linear_model("sitl").A
    for k, (row, f_hz, zeta) in enumerate(zip((9, 11, 13), p.mode_freq_hz, p.mode_damping)):
        omega2 = -a[row, row - 1]
        assert np.isclose(np.sqrt(omega2) / (2 * np.pi), f_hz)
        assert f_hz < 5.0  # low compared with transport aircraft
    assert p.mode_freq_hz[0] < p.mode_freq_hz[1] < p.mode_freq_hz[2]
    assert p.mode_freq_hz[1] > 2.0  # the 1 Hz aileron sine stays well below η2 (4.3)


def test_sitl_linearisation_agrees_with_the_sitl_column():
    lm = linear_model("sitl")
    a, b, c, d = linearise_sitl()
    # V̇ per Θ: the SITL uses g = 9.80665; Table 6 has -9.8125 (documented)
    a_expected = lm.A.copy()
    a_expected[0, 7] = -9.80665
    np.testing.assert_allclose(a, a_expected, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(b, lm.B, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(d, lm.D, rtol=1e-4, atol=1e-5)
    # a_z per V_TAS: the q̄ scaling gives -2 g / V; Table 6 has -1.953; a_x per Θ: -g
    # against -9.8114 (both documented)
    c_expected = lm.C.copy()
    c_expected[16, 0] = -2 * 9.80665 / 10.0
    c_expected[14, 7] = -9.80665
    np.testing.assert_allclose(c, c_expected, rtol=1e-4, atol=1e-5)


def test_unknown_column_is_refused():
    with pytest.raises(ValueError, match="column"):
        linear_model("guessed")
