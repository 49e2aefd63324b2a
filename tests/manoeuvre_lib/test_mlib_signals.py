"""Signal primitives: multistep, sine, the three sweep laws, the two rate limiters, limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from manoeuvre_lib import (
    FLIGHT_TEST_C1,
    FLIGHT_TEST_C2,
    ManoeuvreDefinitionError,
    Signal,
    centred_ramp_limit,
    check_position_limit,
    clip_to_position_limit,
    excitation_spectrum,
    multistep_deg,
    multistep_levels,
    peak_rate_deg_s,
    rate_limited_oscillation,
    signal_properties,
    sine_deg,
    sweep_deg,
    sweep_end_s,
    sweep_frequency_hz,
    sweep_phase_rad,
)

RATE = 100.0


def _t(duration_s: float) -> np.ndarray:
    return np.arange(int(round(duration_s * RATE)) + 1) / RATE


def test_flight_test_constants():
    assert FLIGHT_TEST_C1 == 4.0
    assert FLIGHT_TEST_C2 == pytest.approx(0.0187, abs=5e-5)
    assert FLIGHT_TEST_C2 * (math.exp(FLIGHT_TEST_C1) - 1.0) == pytest.approx(1.0)


@pytest.mark.parametrize("pattern", ["3211", "13211", "1123", "121", "11", "2112", "9", "123456789"])
def test_multistep_step_k_lasts_digit_k_base_durations(pattern):
    dt_base = 0.5
    t = _t(sum(map(int, pattern)) * dt_base + 1.0)
    u = multistep_deg(t, pattern, dt_base, amplitude_deg=3.0, start_s=0.5, first_sign=-1)
    lengths, levels = multistep_levels(pattern, 3.0, first_sign=-1)
    assert lengths == tuple(int(c) for c in pattern)
    start = 50
    for length, level in zip(lengths, levels):
        n = int(length * dt_base * RATE)
        assert np.all(u[start : start + n] == level)
        start += n
    assert np.all(u[start:] == 0.0) and np.all(u[:50] == 0.0)
    assert levels[0] == -3.0 and all(a * b < 0 for a, b in zip(levels, levels[1:]))  # alternating


def test_modified_3211_factors():
    _, levels = multistep_levels("3211", 2.0, step_factors=(0.8, -1.2, 1.1, -1.1))
    assert levels == pytest.approx((1.6, -2.4, 2.2, -2.2))


def test_sine_is_whole_cycles_from_trim():
    t = _t(3.0)
    u = sine_deg(t, 1.0, 4.5, cycles=2, first_sign=-1)
    assert u[0] == 0.0 and np.all(u[200:] == 0.0)
    assert u[25] == pytest.approx(-4.5)
    assert np.sum(u) / RATE == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("law", ["linear", "exponential", "flight-test"])
def test_sweep_laws_start_and_end_at_their_frequencies_and_phase_is_the_integral(law):
    T = 30.0
    t = np.linspace(0.0, T, 300001)
    f = sweep_frequency_hz(t, 0.2, 10.0, duration_s=T, law=law)
    assert f[0] == pytest.approx(0.2) and f[-1] == pytest.approx(10.0)
    assert np.all(np.diff(f) > 0)
    theta = sweep_phase_rad(t, 0.2, 10.0, duration_s=T, law=law)
    numeric = np.concatenate([[0.0], np.cumsum((f[1:] + f[:-1]) / 2 * np.diff(t))]) * 2 * np.pi
    np.testing.assert_allclose(theta, numeric, rtol=1e-6, atol=1e-6)


def test_sweep_law_formulas_at_mid_time():
    T, f0, f1 = 60.0, 0.2, 10.0
    mid = np.array([T / 2])
    assert sweep_frequency_hz(mid, f0, f1, duration_s=T, law="linear")[0] == pytest.approx(5.1)
    assert sweep_frequency_hz(mid, f0, f1, duration_s=T, law="exponential")[0] == pytest.approx(math.sqrt(f0 * f1))
    k = FLIGHT_TEST_C2 * (math.exp(FLIGHT_TEST_C1 / 2) - 1)
    assert sweep_frequency_hz(mid, f0, f1, duration_s=T, law="flight-test")[0] == pytest.approx(f0 + k * (f1 - f0))
    # the flight-test law lingers at low frequency: below 1.5 Hz for half the time (linear: 5.1 Hz)
    assert sweep_frequency_hz(mid, f0, f1, duration_s=T, law="flight-test")[0] < 1.5


@pytest.mark.parametrize("fade_s", [0.0, 2.0])
def test_sweep_starts_and_ends_at_zero(fade_s):
    end_s = sweep_end_s(0.2, 10.0, 20.0)
    assert 20.0 <= end_s < 20.0 + 0.05 + 1e-12
    t = _t(end_s + 0.1)
    u = sweep_deg(t, 0.2, 10.0, duration_s=20.0, amplitude_deg=1.0, fade_s=fade_s)
    assert u[0] == 0.0
    assert np.all(u[t >= end_s] == 0.0)
    last = u[t < end_s][-1]
    assert abs(last) < 2 * np.pi * 10.0 / RATE  # within one sample of a zero crossing
    if fade_s:
        assert np.max(np.abs(u[t < 1.0])) < 0.5 * np.max(np.abs(u[(t > 2.0) & (t < 5.0)]))


def test_centred_ramp_preserves_area_and_rate():
    t = _t(5.0)
    ideal = multistep_deg(t, "3211", 0.5, amplitude_deg=5.0, start_s=0.5)
    executed = centred_ramp_limit(t, ideal, 30.0)
    assert np.sum(executed) == pytest.approx(np.sum(ideal), abs=1e-9)
    assert peak_rate_deg_s(t, executed) <= 30.0
    # the ramp of the first jump is centred on t = 0.5 s: halfway there at the switching time
    assert executed[50] == pytest.approx(2.5)
    assert executed[50 - 8] == pytest.approx(2.5 - 30.0 * 0.08)


def test_centred_ramp_refuses_a_ramp_outside_the_window():
    t = _t(1.0)
    with pytest.raises(ManoeuvreDefinitionError, match="before it"):
        centred_ramp_limit(t, multistep_deg(t, "11", 0.3, amplitude_deg=10.0, start_s=0.02), 30.0)
    with pytest.raises(ManoeuvreDefinitionError, match="start at trim"):
        centred_ramp_limit(t, np.ones_like(t), 30.0)
    with pytest.raises(ManoeuvreDefinitionError, match="rate_limit_deg_s"):
        centred_ramp_limit(t, np.zeros_like(t), 0.0)


def test_rate_limited_oscillation_only_cuts_where_needed_and_stays_centred():
    t = _t(2.0)
    f = np.where(t < 1.0, 1.0, 10.0)
    phase = 2 * np.pi * np.cumsum(f) / RATE
    envelope = np.ones_like(t)
    u = rate_limited_oscillation(t, envelope, phase, frequency_hz=f, rate_limit_deg_s=30.0)
    assert peak_rate_deg_s(t, u) <= 30.0
    np.testing.assert_allclose(u[:100], np.sin(phase[:100]))
    assert np.max(u[120:]) == pytest.approx(-np.min(u[120:]), abs=0.02)
    # 0.98 R/ω, sampled at 36 deg steps of phase (so the sampled peak may miss the crest by cos 18°)
    cap = 0.98 * 30.0 / (2 * np.pi * 10.0)
    assert cap * math.cos(math.radians(18)) - 1e-9 <= np.max(np.abs(u[120:])) <= cap


def test_position_limit_primitives():
    np.testing.assert_array_equal(clip_to_position_limit([-20.0, 3.0, 16.0], 15.0), [-15.0, 3.0, 15.0])
    check_position_limit([14.9, -15.0], 15.0)
    with pytest.raises(ManoeuvreDefinitionError, match="15.5 deg, beyond the position limit of 15 deg"):
        check_position_limit([15.5], 15.0, field="aileron_deg")


def test_spectrum_parseval_and_band_fractions():
    t = _t(10.0)
    u = sine_deg(t, 1.0, 4.5, cycles=5)
    signal = Signal(t, u, RATE)
    f, density = excitation_spectrum(signal)
    assert f[1] - f[0] <= 0.005
    assert np.sum(density) * (f[1] - f[0]) == pytest.approx(np.sum(u**2) / RATE, rel=1e-9)
    bands = signal_properties(signal).band_energy
    assert sum(b[2] for b in bands) == pytest.approx(1.0)
    one_hz = next(b for b in bands if b[0] <= 1.0 < b[1])
    assert one_hz[2] > 0.9
