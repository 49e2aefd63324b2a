"""Facts from the paper (sections 4.1-4.6, Table 5) that the catalogue must reproduce."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from manoeuvre_lib import (
    ManoeuvreSpec,
    Surface,
    design,
    multistep_deg,
    render_table,
    signal_properties,
)

MULTISTEP_IDS = [
    "stab-13211-long-up", "stab-13211-long-down", "stab-13211-short-up", "stab-13211-short-down",
    "stab-doublet-up", "stab-doublet-down", "ail-121-left", "ail-121-right",
    "rud-doublet-long-left", "rud-doublet-long-right", "rud-doublet-short-left", "rud-doublet-short-right",
]


def _multistep(pattern: str, factors=None) -> ManoeuvreSpec:
    return ManoeuvreSpec(
        id=f"test-{pattern}", surface=Surface.STABILISER, kind="multistep", amplitude_deg=2.0,
        direction="down", pattern=pattern, base_duration_s=1.0, step_factors=factors,
    )


@pytest.mark.parametrize("manoeuvre_id", MULTISTEP_IDS)
def test_catalogue_multisteps_have_zero_net_area_ideal_and_executed(catalogue, manoeuvre_id):
    m = design(catalogue[manoeuvre_id].spec)
    assert m.limiter_change.changed  # the limiter did act ...
    assert abs(m.ideal.net_area_deg_s) < 1e-9  # ... and kept the area
    assert abs(m.executed.net_area_deg_s) < 1e-9
    assert abs(m.limiter_change.net_area_executed_deg_s - m.limiter_change.net_area_ideal_deg_s) < 1e-9


@pytest.mark.parametrize(
    ("pattern", "factors", "area_deg_s"),
    [
        ("13211", None, 0.0),
        ("121", None, 0.0),
        ("11", None, 0.0),
        ("3211", (0.8, -1.2, 1.1, -1.1), 0.0),  # the paper's modified 3211
        ("3211", None, 2.0),  # plain 3211: (3 - 2 + 1 - 1) Δt A = 1 s * 2 deg
        ("1123", None, -2.0),  # flipped 3211
    ],
)
def test_net_area_of_patterns(pattern, factors, area_deg_s):
    m = design(_multistep(pattern, factors))
    assert m.ideal.net_area_deg_s == pytest.approx(area_deg_s, abs=1e-9)
    assert m.executed.net_area_deg_s == pytest.approx(area_deg_s, abs=1e-9)


def test_naive_limiter_biases_a_10_deg_doublet_but_ours_does_not(catalogue):
    """The issue's figure: a naive slew limiter gives the 10 deg doublet about 3.3 deg·s."""
    m = design(catalogue["stab-doublet-down"].spec)
    ideal = np.concatenate([m.ideal.deflection_deg, np.zeros(100)])  # room for the lagging ramp
    step = 30.0 / m.rate_hz
    naive = np.zeros_like(ideal)
    for i in range(1, ideal.size):
        naive[i] = naive[i - 1] + np.clip(ideal[i] - naive[i - 1], -step, step)
    naive_area = float(np.sum(naive) / m.rate_hz)
    assert naive_area == pytest.approx(10.0 / 3.0, abs=0.05)
    assert abs(m.executed.net_area_deg_s) < 1e-9


@pytest.mark.parametrize(
    ("manoeuvre_id", "duration_s"),
    [
        ("stab-13211-long-up", 8.0), ("stab-13211-long-down", 8.0),
        ("stab-13211-short-up", 4.0), ("stab-13211-short-down", 4.0),
        ("stab-doublet-up", 2.0), ("stab-doublet-down", 2.0),
        ("ail-121-left", 20.0), ("ail-121-right", 20.0),
        ("rud-doublet-long-left", 10.0), ("rud-doublet-long-right", 10.0),
        ("rud-doublet-short-left", 2.0), ("rud-doublet-short-right", 2.0),
    ],
)
def test_durations(catalogue, manoeuvre_id, duration_s):
    spec = catalogue[manoeuvre_id].spec
    m = design(spec)
    assert spec.nominal_duration_s == pytest.approx(duration_s)
    assert signal_properties(m.ideal).duration_s == pytest.approx(duration_s, abs=1e-9)
    # the executed input adds half a ramp at each end, nothing more
    first, last = abs(m.ideal.deflection_deg[m.ideal.deflection_deg != 0][[0, -1]])
    extra_s = (first + last) / spec.rate_limit_deg_s / 2.0
    executed_s = signal_properties(m.executed).duration_s
    assert duration_s < executed_s <= duration_s + extra_s + 2.0 / m.rate_hz


@pytest.mark.parametrize("manoeuvre_id", MULTISTEP_IDS)
def test_step_levels_follow_table5_magnitude(catalogue, manoeuvre_id):
    spec = catalogue[manoeuvre_id].spec
    u = design(spec).ideal.deflection_deg
    assert set(np.unique(np.abs(u))) == {0.0, spec.amplitude_deg}


def test_13211_shape_matches_pattern(catalogue):
    m = design(catalogue["stab-13211-long-down"].spec)
    u, rate = m.ideal.deflection_deg, m.rate_hz
    start = int(np.flatnonzero(u)[0])
    expected = multistep_deg(np.arange(800) / rate, "13211", 1.0, amplitude_deg=2.0)
    np.testing.assert_array_equal(u[start : start + 800], expected)
    assert expected[0] == 2.0 and expected[150] == -2.0 and expected[450] == 2.0
    assert expected[650] == -2.0 and expected[750] == 2.0


@pytest.mark.parametrize("manoeuvre_id", ["stab-13211-long-down", "stab-doublet-down", "stab-sweep-down",
                                          "ail-121-left", "ail-sine-left", "ail-sweep-left",
                                          "rud-doublet-long-left", "rud-doublet-short-left", "rud-sweep-left"])
def test_first_down_and_first_left_start_positive(catalogue, manoeuvre_id):
    for signal in (design(catalogue[manoeuvre_id].spec).ideal, design(catalogue[manoeuvre_id].spec).executed):
        u = signal.deflection_deg
        first = u[np.flatnonzero(np.abs(u) > 1e-9)[0]]
        assert first > 0.0


@pytest.mark.parametrize(
    ("a", "b"),
    [
        ("stab-13211-long-up", "stab-13211-long-down"), ("stab-13211-short-up", "stab-13211-short-down"),
        ("stab-doublet-up", "stab-doublet-down"), ("stab-sweep-up", "stab-sweep-down"),
        ("ail-121-left", "ail-121-right"), ("ail-sine-left", "ail-sine-right"),
        ("ail-sweep-left", "ail-sweep-right"), ("rud-doublet-long-left", "rud-doublet-long-right"),
        ("rud-doublet-short-left", "rud-doublet-short-right"), ("rud-sweep-left", "rud-sweep-right"),
    ],
)
def test_both_directions_are_exact_mirror_images(catalogue, a, b):
    ma, mb = design(catalogue[a].spec), design(catalogue[b].spec)
    np.testing.assert_array_equal(ma.ideal.deflection_deg, -mb.ideal.deflection_deg)
    np.testing.assert_array_equal(ma.executed.deflection_deg, -mb.executed.deflection_deg)
    ta, tb = render_table(ma), render_table(mb)
    col = ta.column(ma.surface)
    np.testing.assert_array_equal(col, -tb.column(mb.surface))
    assert np.any(col != 0.0)
    assert catalogue[a].spec.mirrored() == catalogue[b].spec


def test_aileron_sine_peaks_at_28_3_deg_s_and_passes_the_limiter_unchanged(catalogue):
    spec = catalogue["ail-sine-left"].spec
    assert (spec.frequency_hz, spec.amplitude_deg) == (1.0, 4.5)
    m = design(spec)
    assert 2 * np.pi * 1.0 * 4.5 == pytest.approx(28.27, abs=0.01)
    assert m.limiter_change.peak_rate_ideal_deg_s == pytest.approx(28.3, abs=0.1)
    assert m.limiter_change.peak_rate_ideal_deg_s < 30.0
    assert not m.limiter_change.changed
    np.testing.assert_array_equal(m.executed.deflection_deg, m.ideal.deflection_deg)
    assert abs(m.executed.net_area_deg_s) < 1e-9


@pytest.mark.parametrize("manoeuvre_id", ["stab-sweep-down", "ail-sweep-left", "rud-sweep-right"])
def test_10_hz_end_of_the_1_deg_sweep_is_rate_limited(catalogue, manoeuvre_id):
    spec = catalogue[manoeuvre_id].spec
    assert (spec.f_start_hz, spec.f_end_hz, spec.amplitude_deg) == (0.2, 10.0, 1.0)
    m = design(spec)
    rate = m.rate_hz
    u_ideal, u_exec = m.ideal.deflection_deg, m.executed.deflection_deg
    end = slice(-int(rate * 1.0), None)  # the last second, close to 10 Hz
    start = slice(0, int(rate * 10.0))  # the first ten seconds, below 0.5 Hz
    assert np.max(np.abs(np.diff(u_ideal[end]))) * rate > 55.0  # 2π·10 Hz·1° = 62.8 deg/s ideal
    assert np.max(np.abs(np.diff(u_exec[end]))) * rate <= 30.0
    assert np.max(np.abs(u_exec[end])) < 0.5  # amplitude cut to about R/ω = 0.48 deg
    np.testing.assert_array_equal(u_exec[start], u_ideal[start])  # low frequencies untouched
    # centred on trim: over the limited part positive and negative peaks balance
    limited = np.abs(u_exec - u_ideal) > 1e-9
    assert limited.any()
    seg = u_exec[np.flatnonzero(limited)[0] :]
    assert abs(np.max(seg) + np.min(seg)) < 0.02
    assert abs(np.mean(seg)) < 0.005
    assert m.executed.net_area_deg_s == pytest.approx(m.ideal.net_area_deg_s, abs=0.02)


def test_no_executed_table_exceeds_its_rate_limit(catalogue):
    for manoeuvre_id, entry in catalogue.items():
        for rate_hz in (100.0, 50.0):
            table = render_table(entry.spec, rate_hz=rate_hz)
            table.check_limits()  # the player's own verification, raises on failure
            u = table.column(entry.spec.surface)
            steps_deg = np.abs(np.diff(u))
            assert np.max(steps_deg) <= entry.spec.rate_limit_deg_s / rate_hz + 1e-6, manoeuvre_id
            assert u[0] == 0.0 and u[-1] == 0.0


def test_ideal_multistep_table_would_exceed_the_rate_limit(catalogue):
    table = render_table(catalogue["stab-doublet-up"].spec, ideal=True)
    with pytest.raises(ValueError, match="rate_limit_deg_s"):
        table.check_limits()


def test_all_catalogue_rate_limits_are_the_papers_30_deg_s(catalogue):
    assert {e.spec.rate_limit_deg_s for e in catalogue.values()} == {30.0}


def test_stronger_rate_limit_keeps_the_area(catalogue):
    spec = dataclasses.replace(catalogue["stab-13211-short-down"].spec, rate_limit_deg_s=60.0)
    m = design(spec)
    assert abs(m.executed.net_area_deg_s) < 1e-9
    assert m.limiter_change.peak_rate_executed_deg_s == pytest.approx(60.0)
