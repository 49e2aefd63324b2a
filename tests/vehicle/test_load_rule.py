"""The loads rule acts on the load itself, not on the trend line's overshoot at a peak."""

from __future__ import annotations

import math

from groundstation.envelope import EnvelopeRules, EnvelopeSample, EnvelopeWatch


def _fly(peak: float) -> list:
    """A short-rudder-doublet-like fin load: a 0.5 s rise rounding off at ``peak``, then a fall (100 Hz)."""
    watch = EnvelopeWatch(EnvelopeRules())
    statuses = []
    for k in range(150):
        t = k * 0.01
        ratio = peak * (1.0 - (1.0 - t / 0.5) ** 2) if t <= 0.5 else peak * max(0.0, 1.0 - (t - 0.5))
        statuses.append(watch.update(EnvelopeSample(t_s=t, v_tas_m_s=10.0, phi_deg=0.0, nz=1.0, load_ratio=ratio)))
    return statuses


def test_a_44_percent_peak_does_not_abort():
    statuses = _fly(0.44)
    assert not any(s.abort for s in statuses)
    assert max(s.values["load_ratio"] for s in statuses) > 0.44 - 1e-9  # the watch saw the peak
    assert any(a.rule == "load_ratio" and a.severity == "warning" for s in statuses for a in s.alerts)


def test_a_load_beyond_50_percent_aborts_at_once():
    statuses = _fly(0.52)
    first = next(i for i, s in enumerate(statuses) if s.abort)
    assert "load" in statuses[first].abort_reason
    # the load crossed 0.50 where 1 - (1 - t/0.5)^2 = 0.50/0.52: abort within a sample of that
    crossing = 0.5 * (1.0 - math.sqrt(1.0 - 0.50 / 0.52))
    assert abs(first * 0.01 - crossing) <= 0.011
