"""Randomised checks of the design invariants over many generated definitions (seeded)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from manoeuvre_lib import ManoeuvreDefinitionError, ManoeuvreSpec, design, render_table, signal_properties

RNG_SEED = 20261213


def _random_multistep(rng: np.random.Generator, k: int) -> ManoeuvreSpec:
    n_steps = int(rng.integers(1, 7))
    pattern = "".join(str(d) for d in rng.integers(1, 10, n_steps))
    factors = None
    if rng.random() < 0.4:
        factors = tuple(float(rng.uniform(0.5, 1.3)) * (1 if i % 2 == 0 else -1) for i in range(n_steps))
    return ManoeuvreSpec(
        id=f"rand-{k}-down", surface=rng.choice(["stabiliser", "aileron", "rudder"]).item(), kind="multistep",
        amplitude_deg=float(rng.uniform(0.5, 10.0)),
        direction="down", rate_limit_deg_s=float(rng.uniform(10.0, 80.0)), pattern=pattern,
        base_duration_s=float(rng.choice([0.5, 1.0, 2.0, 5.0])), step_factors=factors,
    )


def _fix_direction(spec: ManoeuvreSpec) -> ManoeuvreSpec:
    from manoeuvre_lib import Surface

    if Surface(spec.surface) is Surface.STABILISER:
        return dataclasses.replace(spec, surface=Surface.STABILISER)
    return dataclasses.replace(spec, surface=Surface(spec.surface), direction="left", id=spec.id.replace("down", "left"))


def test_random_multisteps_keep_area_rate_and_mirror_symmetry():
    rng = np.random.default_rng(RNG_SEED)
    designed = refused = 0
    for k in range(150):
        spec = _fix_direction(_random_multistep(rng, k))
        rate_hz = float(rng.choice([50.0, 100.0, 200.0]))
        try:
            m = design(spec, rate_hz=rate_hz)
        except ManoeuvreDefinitionError as exc:
            # only two legitimate refusals: beyond the position limit, or a step too short for the limiter
            assert exc.field in ("amplitude_deg", "base_duration_s"), str(exc)
            refused += 1
            continue
        designed += 1
        lc = m.limiter_change
        assert lc.net_area_executed_deg_s == pytest.approx(lc.net_area_ideal_deg_s, abs=1e-9)
        assert lc.peak_rate_executed_deg_s <= spec.rate_limit_deg_s
        u = m.executed.deflection_deg
        assert u[0] == 0.0 and u[-1] == 0.0 and u[np.flatnonzero(u)[0]] > 0
        assert signal_properties(m.ideal).duration_s == pytest.approx(spec.nominal_duration_s, abs=1e-9)
        mirror = design(spec.mirrored(), rate_hz=rate_hz)
        np.testing.assert_array_equal(mirror.executed.deflection_deg, -u)
        render_table(m).check_limits()
    assert designed > 100 and refused > 0


@pytest.mark.parametrize("law", ["linear", "exponential", "flight-test"])
@pytest.mark.parametrize("fade_s", [None, 3.0])
def test_every_sweep_law_designs_a_centred_flyable_table(law, fade_s):
    spec = ManoeuvreSpec(
        id=f"sweep-{law}-up", surface="stabiliser", kind="sweep", amplitude_deg=2.0, direction="up",
        f_start_hz=0.3, f_end_hz=8.0, sweep_duration_s=30.0, sweep_law=law, fade_s=fade_s,
    )
    m = design(spec, rate_hz=50.0)
    table = render_table(m)
    table.check_limits()
    u = m.executed.deflection_deg
    assert u[np.flatnonzero(np.abs(u) > 1e-9)[0]] < 0  # first up = negative
    assert m.limiter_change.changed  # 2 deg at 8 Hz is 100 deg/s ideal
    limited = np.flatnonzero(np.abs(u - m.ideal.deflection_deg) > 1e-9)
    tail = u[limited[0]:]
    # centred on trim as well as the ideal: per cycle, the crests balance as in the ideal
    # (the sampled crests of both miss the true crest by up to 1 - cos(π f / rate))
    ideal_tail = m.ideal.deflection_deg[limited[0]:]
    upward = np.flatnonzero((tail[:-1] < 0) & (tail[1:] >= 0))
    if fade_s:  # the fade-out changes the amplitude on purpose
        fade_start = m.ideal.t_s[-1] - fade_s - m.ideal.t_s[limited[0]]
        upward = upward[upward / m.rate_hz < fade_start]
    assert upward.size > 10
    for a, b in zip(upward[:-1], upward[1:]):
        cycle, ideal_cycle = tail[a : b + 1], ideal_tail[a : b + 1]
        imbalance = abs(np.max(cycle) + np.min(cycle)) / np.max(np.abs(cycle))
        ideal_imbalance = abs(np.max(ideal_cycle) + np.min(ideal_cycle)) / np.max(np.abs(ideal_cycle))
        assert imbalance < ideal_imbalance + 0.03
    bands = dict(((lo, hi), share) for lo, hi, share in signal_properties(m.ideal).band_energy)
    assert sum(bands.values()) == pytest.approx(1.0)
    assert bands[(10.0, 25.0)] < 0.01  # nothing above the sweep's end


def test_sine_beyond_the_rate_limit_is_reduced_not_clipped():
    spec = ManoeuvreSpec(id="fast-sine-left", surface="aileron", kind="sine", amplitude_deg=5.0,
                         direction="left", frequency_hz=2.0, cycles=3)
    m = design(spec)
    u = m.executed.deflection_deg
    assert m.limiter_change.peak_rate_ideal_deg_s > 60.0
    assert m.limiter_change.peak_rate_executed_deg_s <= 30.0
    assert np.max(u) == pytest.approx(-np.min(u), abs=1e-6)
    assert np.max(u) == pytest.approx(0.98 * 30.0 / (2 * np.pi * 2.0), rel=3e-3)  # sampled crest
    assert abs(m.executed.net_area_deg_s) < 1e-9


def test_sine_nyquist_is_refused():
    spec = ManoeuvreSpec(id="s-left", surface="aileron", kind="sine", amplitude_deg=0.1,
                         direction="left", frequency_hz=10.0, cycles=3)
    with pytest.raises(ManoeuvreDefinitionError, match="rate_hz = 20 .*10 Hz"):
        design(spec, rate_hz=20.0)
    design(spec, rate_hz=21.0)


def test_render_table_rejects_other_types():
    with pytest.raises(TypeError):
        render_table({"id": "x"})  # type: ignore[arg-type]
