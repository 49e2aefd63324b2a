"""Bad input: each rule refuses with one message naming the field, its value and the limit."""

from __future__ import annotations

import dataclasses

import pytest

from manoeuvre_lib import ManoeuvreDefinitionError, ManoeuvreSpec, design, render_table, validate_spec


def _base(**kw):
    d = dict(id="t-doublet-down", surface="stabiliser", kind="multistep", amplitude_deg=5.0,
             direction="down", pattern="11", base_duration_s=1.0)
    d.update(kw)
    return d


def _sweep(**kw):
    d = dict(id="t-sweep-left", surface="aileron", kind="sweep", amplitude_deg=1.0, direction="left",
             f_start_hz=0.2, f_end_hz=10.0, sweep_duration_s=60.0, sweep_law="flight-test")
    d.update(kw)
    return d


@pytest.mark.parametrize(
    ("data", "field", "words"),
    [
        (_base(pattern="13a11"), "pattern", ["'a'", "1-9"]),
        (_base(pattern="1201"), "pattern", ["'0'", "1-9"]),
        (_base(pattern=""), "pattern", ["empty"]),
        (_base(base_duration_s=0.0), "base_duration_s", ["0.0", "> 0"]),
        (_base(base_duration_s=-1.0), "base_duration_s", ["-1.0", "> 0"]),
        (_base(amplitude_deg=20.0), "amplitude_deg", ["20.0", "15", "position limit"]),
        (_base(amplitude_deg=0.0), "amplitude_deg", ["0.0", "> 0"]),
        (_base(amplitude_deg=12.0, pattern="3211", step_factors=[0.8, -1.3, 1.1, -1.1]),
         "amplitude_deg", ["15.6", "15"]),
        (_base(step_factors=[1.0, 1.0]), "step_factors", ["step_factors[1]", "negative"]),
        (_base(step_factors=[1.0]), "step_factors", ["1 entries", "2 steps"]),
        (_base(rate_limit_deg_s=0.0), "rate_limit_deg_s", ["0.0", "> 0"]),
        (_base(rate_limit_deg_s=-30.0), "rate_limit_deg_s", ["-30.0", "> 0"]),
        (_base(direction="left"), "direction", ["'left'", "'down'", "'up'"]),
        (_base(surface="flap"), "surface", ["'flap'", "stabiliser"]),
        (_base(kind="triangle"), "kind", ["'triangle'", "multistep"]),
        (_base(frequency_hz=1.0), "frequency_hz", ["not used"]),
        (_base(pattern=None), "pattern", ["needs it"]),
        (_base(id="Bad Id"), "id", ["'Bad Id'"]),
        (_base(amplitude_deg="big"), "amplitude_deg", ["'big'", "number"]),
        (_base(extra=1), "extra", ["unknown field"]),
        (_sweep(f_end_hz=0.1), "f_end_hz", ["0.1", "greater than", "0.2"]),
        (_sweep(f_start_hz=0.0), "f_start_hz", ["0.0", "> 0"]),
        (_sweep(f_start_hz=-1.0, f_end_hz=-0.5), "f_start_hz", ["-1.0"]),
        (_sweep(sweep_duration_s=0.0), "sweep_duration_s", ["0.0", "> 0"]),
        (_sweep(sweep_law="cubic"), "sweep_law", ["'cubic'", "flight-test"]),
        (_sweep(fade_s=40.0), "fade_s", ["40.0", "half"]),
        (_sweep(fade_s=-1.0), "fade_s", ["-1.0", ">= 0"]),
        (dict(_base(kind="sine", pattern=None, base_duration_s=None), frequency_hz=1.0, cycles=0),
         "cycles", ["0", ">= 1"]),
        (dict(_base(kind="sine", pattern=None, base_duration_s=None), frequency_hz=1.0, cycles=2.5),
         "cycles", ["2.5", "whole"]),
        (dict(_base(kind="sine", pattern=None, base_duration_s=None), frequency_hz=-1.0, cycles=2),
         "frequency_hz", ["-1.0", "> 0"]),
    ],
)
def test_bad_definitions_name_field_value_and_limit(data, field, words):
    data = {k: v for k, v in data.items() if v is not None}
    with pytest.raises(ManoeuvreDefinitionError) as info:
        ManoeuvreSpec.from_dict(data)
    assert info.value.field == field
    message = str(info.value)
    assert "\n" not in message
    for word in words:
        assert word in message, (word, message)


def test_validate_spec_catches_a_hand_built_bad_spec():
    spec = ManoeuvreSpec.from_dict(_base())
    with pytest.raises(ManoeuvreDefinitionError, match="amplitude_deg = 16.0"):
        validate_spec(dataclasses.replace(spec, amplitude_deg=16.0))
    with pytest.raises(ManoeuvreDefinitionError, match="amplitude_deg"):
        design(dataclasses.replace(spec, amplitude_deg=16.0))


@pytest.mark.parametrize("rate_hz", [20.0, 15.0, 19.99])
def test_sweep_above_the_table_nyquist_rate_is_refused(rate_hz):
    spec = ManoeuvreSpec.from_dict(_sweep())
    with pytest.raises(ManoeuvreDefinitionError) as info:
        render_table(spec, rate_hz=rate_hz)
    assert info.value.field == "rate_hz"
    assert "10 Hz" in str(info.value) and "more than 20 Hz" in str(info.value)


def test_sweep_just_above_nyquist_renders():
    table = render_table(ManoeuvreSpec.from_dict(_sweep(sweep_duration_s=10.0)), rate_hz=25.0)
    table.check_limits()


@pytest.mark.parametrize("rate_hz", [0.0, -100.0, float("nan"), float("inf")])
def test_bad_rate_hz(rate_hz):
    with pytest.raises(ManoeuvreDefinitionError, match="rate_hz"):
        render_table(ManoeuvreSpec.from_dict(_base()), rate_hz=rate_hz)


def test_rate_that_misses_switching_times_is_refused():
    spec = ManoeuvreSpec.from_dict(_base(base_duration_s=0.5))
    with pytest.raises(ManoeuvreDefinitionError, match=r"rate_hz = 25 .*12.5 samples.*multiple of 2 Hz"):
        design(spec, rate_hz=25.0)
    design(spec, rate_hz=50.0)


def test_step_too_short_for_the_rate_limit_is_refused():
    spec = ManoeuvreSpec.from_dict(_base(amplitude_deg=10.0, base_duration_s=0.2))
    with pytest.raises(ManoeuvreDefinitionError) as info:
        design(spec)
    assert info.value.field == "base_duration_s"
    assert "rate_limit_deg_s = 30" in str(info.value)
