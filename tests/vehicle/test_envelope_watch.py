"""The envelope watch on synthetic sample streams: every rule, tolerance, persistence, prediction."""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundstation.envelope import (
    RULE_NAMES, EnvelopeRuleError, EnvelopeRules, EnvelopeSample, EnvelopeWatch,
)

RATE_HZ = 100.0


def stream(v_of_t, *, duration_s, phi_of_t=lambda t: 0.0, nz_of_t=lambda t: 1.0,
           load_of_t=lambda t: 0.1, noise=True, seed=1):
    """Samples at 100 Hz like the SITL's FHP/AIR/LOADS arrays and ATTITUDE, with sensor noise."""
    rng = np.random.default_rng(seed)
    n = int(duration_s * RATE_HZ)
    for k in range(n):
        t = k / RATE_HZ
        jitter = rng.normal(size=3) if noise else np.zeros(3)
        yield EnvelopeSample(t_s=t, v_tas_m_s=v_of_t(t) + 0.05 * jitter[0],
                             phi_deg=phi_of_t(t) + 0.1 * jitter[1], nz=nz_of_t(t) + 0.02 * jitter[2],
                             load_ratio=load_of_t(t))


def fly(watch, samples, *, heartbeat=True):
    """Feed samples (and a 1 Hz heartbeat); return every status."""
    statuses = []
    for s in samples:
        if heartbeat and math.isclose(s.t_s % 1.0, 0.0, abs_tol=1e-9):
            watch.note_heartbeat(s.t_s)
        statuses.append(watch.update(s))
        if round(s.t_s * RATE_HZ) % 5 == 0:
            statuses.append(watch.check_timeouts(s.t_s))
    return statuses


def first_abort(statuses):
    return next((s for s in statuses if s.abort), None)


def dip(depth_m_s, period_s, start_s=1.0, trim=10.0):
    """A raised-cosine V_TAS excursion like the response to a 13211 (down then back)."""
    def v(t):
        x = (t - start_s) / period_s
        if 0.0 <= x <= 1.0:
            return trim - depth_m_s * 0.5 * (1.0 - math.cos(2.0 * math.pi * x))
        return trim
    return v


def test_defaults_are_table_4_and_section_4_1():
    rules = EnvelopeRules()
    assert (rules.v_s_m_s, rules.v_o_min_m_s, rules.v_o_max_m_s, rules.v_ne_m_s) == (6.5, 9.1, 11.0, 14.5)
    assert rules.bank_limit_deg == 7.0
    assert rules.load_ratio_limit == 0.5
    assert rules.nz_min < 0.75 and rules.nz_max > 1.25  # the approved manoeuvres' n_z band fits


def test_rules_round_trip_and_refuse_bad_values():
    rules = EnvelopeRules(band_tolerance_m_s=0.3, bank_limit_deg=6.0)
    assert EnvelopeRules.from_dict(rules.to_dict()) == rules
    assert EnvelopeRules.from_dict({"v_o_max_m_s": "11.5"}).v_o_max_m_s == 11.5
    with pytest.raises(EnvelopeRuleError, match="v_o_max_m_s=9.0 must be greater than v_o_min_m_s=9.1"):
        EnvelopeRules(v_o_max_m_s=9.0)
    with pytest.raises(EnvelopeRuleError, match="unknown envelope rule.*bank_deg"):
        EnvelopeRules.from_dict({"bank_deg": 5})
    with pytest.raises(EnvelopeRuleError, match="telemetry_timeout_s"):
        EnvelopeRules(telemetry_timeout_s=0)
    with pytest.raises(EnvelopeRuleError, match="outer_margin_m_s"):
        EnvelopeRules(outer_margin_m_s=2.5)
    with pytest.raises(EnvelopeRuleError, match="bank_limit_deg=nan"):
        EnvelopeRules(bank_limit_deg=float("nan"))


def test_calm_air_trim_raises_nothing():
    watch = EnvelopeWatch(EnvelopeRules())
    statuses = fly(watch, stream(lambda t: 10.0, duration_s=20.0))
    assert all(not s.alerts for s in statuses), [s.alerts for s in statuses if s.alerts][:1]
    last = statuses[-1]
    assert last.margins["v_o_min"] == pytest.approx(0.9, abs=0.05)
    assert last.margins["v_o_max"] == pytest.approx(1.0, abs=0.05)
    assert last.margins["bank"] == pytest.approx(7.0, abs=0.2)
    assert set(last.margins) <= set(RULE_NAMES)


def test_brief_touch_of_the_band_warns_but_does_not_abort():
    # Fig. 10 / section 4.2: the approved vertical manoeuvres reach V_O,min and dip slightly below.
    watch = EnvelopeWatch(EnvelopeRules())
    statuses = fly(watch, stream(dip(1.0, 4.0), duration_s=8.0))
    assert first_abort(statuses) is None
    warnings = {a.rule for s in statuses for a in s.alerts if a.severity == "warning"}
    assert "v_o_min" in warnings
    assert min(s.values["v_tas_m_s"] for s in statuses) < 9.1  # it really left the band


def test_leaving_the_band_by_more_than_the_tolerance_aborts():
    rules = EnvelopeRules(prediction_horizon_s=0.0)  # measured value only
    watch = EnvelopeWatch(rules)
    statuses = fly(watch, stream(dip(2.0, 6.0), duration_s=8.0))
    hit = first_abort(statuses)
    assert hit is not None and hit.abort_reason.startswith("V_TAS")
    assert "by more than 0.50 m/s" in hit.abort_reason
    assert hit.values["v_tas_m_s"] == pytest.approx(rules.v_o_min_m_s - rules.band_tolerance_m_s, abs=0.05)


def test_staying_outside_the_band_longer_than_the_persistence_aborts():
    rules = EnvelopeRules(prediction_horizon_s=0.0)
    watch = EnvelopeWatch(rules)
    # Settles at 11.2 m/s: above V_O,max but inside the tolerance.
    v = lambda t: 10.0 + 1.2 * min(1.0, t / 2.0)
    statuses = fly(watch, stream(v, duration_s=8.0))
    hit = first_abort(statuses)
    assert hit is not None and "for" in hit.abort_reason and "V_O,max" in hit.abort_reason
    out_since = next(s.t_s for s in statuses if s.values.get("v_tas_m_s", 0) > 11.0)
    assert hit.t_s - out_since == pytest.approx(rules.band_persistence_s, abs=0.1)
    assert all(a.severity == "warning" for s in statuses if s.t_s < hit.t_s for a in s.alerts)


def test_trend_aborts_before_the_tolerance_is_crossed_and_reports_time_to_limit():
    rules = EnvelopeRules()
    watch = EnvelopeWatch(rules)
    # An over-strong pitch input: V_TAS falls steadily at 1.5 m/s^2 through the band.
    v = lambda t: 10.0 - 1.5 * max(0.0, t - 1.0)
    statuses = fly(watch, stream(v, duration_s=4.0))
    hit = first_abort(statuses)
    assert hit is not None and "trending past V_O,min" in hit.abort_reason
    limit = rules.v_o_min_m_s - rules.band_tolerance_m_s
    assert v(hit.t_s) > limit + 0.3  # well before the crossing
    abort_alert = next(a for a in hit.alerts if a.severity == "abort")
    assert abort_alert.time_to_limit_s == pytest.approx((v(hit.t_s) - limit) / 1.5, abs=0.15)
    approaching = [s for s in statuses if s.t_s > 1.5 and s.time_to_limit_s.get("v_o_min") is not None]
    assert approaching and approaching[0].time_to_limit_s["v_o_min"] > 0


def test_outer_margin_aborts_at_once():
    rules = EnvelopeRules(prediction_horizon_s=0.0, band_persistence_s=10.0)
    for v, name in ((13.8, "V_NE 14.50"), (7.3, "V_S 6.50")):
        watch = EnvelopeWatch(rules)
        watch.note_heartbeat(0.0)
        # The very first sample near V_S / V_NE aborts, naming the outer limit first.
        status = watch.update(EnvelopeSample(t_s=0.0, v_tas_m_s=v))
        assert status.abort and name in status.abort_reason, status.abort_reason
        assert status.alerts[0].rule in ("v_ne", "v_s")
    # Just outside the margin: the outer rule stays quiet.
    watch = EnvelopeWatch(EnvelopeRules(v_o_max_m_s=12.5, prediction_horizon_s=0.0))
    status = watch.update(EnvelopeSample(t_s=0.0, v_tas_m_s=13.4))
    assert "v_ne" not in {a.rule for a in status.alerts} and status.abort_reason.startswith("V_TAS 13.40")


def test_bank_limit_and_bank_prediction():
    rules = EnvelopeRules()
    watch = EnvelopeWatch(rules)
    # The aileron 121 of section 4.3 reaches about +-5 deg: no abort.
    phi_121 = lambda t: 5.0 * math.sin(2 * math.pi * t / 20.0)
    assert first_abort(fly(watch, stream(lambda t: 10.0, phi_of_t=phi_121, duration_s=10.0))) is None
    # Rolling on at 3 deg/s: aborts before 7 deg.
    watch = EnvelopeWatch(rules)
    statuses = fly(watch, stream(lambda t: 10.0, phi_of_t=lambda t: -3.0 * t, duration_s=4.0))
    hit = first_abort(statuses)
    assert hit is not None and hit.abort_reason.startswith("bank -")
    assert abs(hit.values["phi_deg"]) < rules.bank_limit_deg
    # Measured bank beyond the limit.
    watch = EnvelopeWatch(EnvelopeRules(prediction_horizon_s=0.0))
    hit = first_abort(fly(watch, stream(lambda t: 10.0, phi_of_t=lambda t: 1.0 * t, duration_s=9.0)))
    assert hit is not None and hit.values["phi_deg"] == pytest.approx(7.0, abs=0.1)


@pytest.mark.parametrize("nz_peak, rule", [(1.6, "nz_max"), (0.4, "nz_min")])
def test_nz_band(nz_peak, rule):
    watch = EnvelopeWatch(EnvelopeRules())
    ok = lambda t: 1.0 + 0.25 * math.sin(2 * math.pi * t / 2.0)  # 0.75..1.25 as the doublet of Fig. 10
    assert first_abort(fly(watch, stream(lambda t: 10.0, nz_of_t=ok, duration_s=6.0))) is None
    watch = EnvelopeWatch(EnvelopeRules())
    bad = lambda t: 1.0 + (nz_peak - 1.0) * math.sin(2 * math.pi * t / 4.0)
    hit = first_abort(fly(watch, stream(lambda t: 10.0, nz_of_t=bad, duration_s=6.0)))
    assert hit is not None and hit.alerts[0].rule == rule and hit.abort_reason.startswith("n_z")


def test_load_ratio_beyond_half_the_target_aborts():
    watch = EnvelopeWatch(EnvelopeRules())
    statuses = fly(watch, stream(lambda t: 10.0, load_of_t=lambda t: 0.1 * t, duration_s=6.0))
    warn = next(s for s in statuses if s.alerts)
    assert warn.alerts[0].rule == "load_ratio" and warn.alerts[0].severity == "warning"
    hit = first_abort(statuses)
    assert hit is not None and hit.values["load_ratio"] == pytest.approx(0.5, abs=0.01)
    assert "50 %" in hit.abort_reason


def test_telemetry_and_heartbeat_loss():
    rules = EnvelopeRules()
    watch = EnvelopeWatch(rules)
    never = watch.check_timeouts(0.0)
    assert never.abort and {a.rule for a in never.alerts} == {"telemetry", "heartbeat"}
    fly(watch, stream(lambda t: 10.0, duration_s=2.0))
    assert not watch.check_timeouts(2.0).abort
    stale = watch.check_timeouts(2.0 + rules.telemetry_timeout_s + 0.05)
    assert stale.abort and stale.alerts[0].rule == "telemetry"
    # Telemetry flows but the heartbeat stopped at t = 1 s.
    later = 1.0 + rules.heartbeat_timeout_s + 0.1
    status = watch.update(EnvelopeSample(t_s=later, v_tas_m_s=10.0, phi_deg=0.0, nz=1.0, load_ratio=0.1))
    assert status.abort and [a.rule for a in status.alerts] == ["heartbeat"]


def test_bad_samples_are_counted_not_fatal():
    watch = EnvelopeWatch(EnvelopeRules())
    watch.note_heartbeat(0.0)
    watch.update(EnvelopeSample(t_s=1.0, v_tas_m_s=10.0))
    watch.update(EnvelopeSample(t_s=1.01, v_tas_m_s=float("nan")))
    watch.update(EnvelopeSample(t_s=0.5, v_tas_m_s=3.0))  # time ran backwards
    status = watch.update(EnvelopeSample(t_s=1.02, v_tas_m_s=10.0))
    assert watch.rejected_samples == 2
    assert not status.abort


def test_status_serialises_for_the_live_stream():
    watch = EnvelopeWatch(EnvelopeRules())
    statuses = fly(watch, stream(dip(2.0, 6.0), duration_s=4.0))
    hit = first_abort(statuses)
    data = hit.to_dict()
    assert data["abort"] is True and data["alerts"][0]["severity"] == "abort"
    assert data["abort_reason"] == hit.abort_reason


def test_optional_parabola_predicts_an_accelerating_trend_earlier():
    # V_TAS falls ever faster (0.8 m/s^3 jerk-free acceleration): the parabola sees it coming.
    v = lambda t: 10.0 - 0.8 * max(0.0, t - 1.0) ** 2
    linear = first_abort(fly(EnvelopeWatch(EnvelopeRules()), stream(v, duration_s=4.0)))
    curved = first_abort(fly(EnvelopeWatch(EnvelopeRules(curvature_window_s=1.0)), stream(v, duration_s=4.0)))
    assert linear is not None and curved is not None
    assert curved.t_s < linear.t_s
    assert curved.values["v_tas_m_s"] > linear.values["v_tas_m_s"]
    assert watch_trend_is_exact_for_a_parabola()


def watch_trend_is_exact_for_a_parabola() -> bool:
    watch = EnvelopeWatch(EnvelopeRules(curvature_window_s=1.0))
    for k in range(150):
        t = 1000.0 + k * 0.01  # large monotonic clock values keep precision
        watch.update(EnvelopeSample(t_s=t, v_tas_m_s=10.0 + 0.5 * (t - 1001.49) - 0.3 * (t - 1001.49) ** 2))
    trend = watch.trend("v_tas_m_s")
    assert trend.quadratic == pytest.approx((10.0, 0.5, -0.6), abs=1e-6)
    assert trend.predict(0.5) == pytest.approx(10.0 + 0.25 - 0.075, abs=1e-6)
    assert trend.crossing_s(10.1, rising=True, horizon_s=2.0) == pytest.approx(
        (0.5 - (0.25 - 4 * 0.3 * 0.1) ** 0.5) / 0.6, abs=1e-6)
    return True
