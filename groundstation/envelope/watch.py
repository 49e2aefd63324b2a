"""The envelope watch: pure logic that turns envelope samples into alerts and an abort decision.

No I/O, no threads, no clock: every call carries its own time, so a rehearsal replays a
recording and gets the alerts the live monitor raised.

Estimation: each quantity keeps the samples of the last ``trend_window_s``; a least-squares
line through them gives the filtered current value (the line at the newest sample) and the
trend (its slope). The filtered value goes into the threshold rules, so one noisy sample does
not abort; the slope predicts the time to each limit, so an excursion is aborted *before* the
abort limit is crossed when the trend reaches it within ``prediction_horizon_s``.

With ``curvature_window_s > 0`` a least-squares parabola over that longer window predicts
instead of the line. It is off by default: on the SITL's Table 5 stabiliser manoeuvres it
raised false aborts (docs/envelope.md), because the curvature of a 1 s window is noisy and lags
the reversal of a doublet.
"""

from __future__ import annotations

import math

from .rules import Alert, EnvelopeRules, EnvelopeSample, EnvelopeStatus
from .trend import Trend, _History

__all__ = ["EnvelopeWatch", "Trend"]

_QUANTITIES = ("v_tas_m_s", "phi_deg", "nz", "load_ratio")


def _time_to(distance: float, closing_rate: float | None) -> float | None:
    """Time until a limit ``distance`` away (positive inside) is reached at ``closing_rate``."""
    if distance <= 0:
        return 0.0
    if closing_rate is None or closing_rate <= 0:
        return None
    return distance / closing_rate


class EnvelopeWatch:
    """Feed :class:`EnvelopeSample` objects, get :class:`EnvelopeStatus`.

    Parameters
    ----------
    rules : EnvelopeRules
        Limits to enforce.

    Examples
    --------
    >>> watch = EnvelopeWatch(EnvelopeRules())
    >>> watch.note_heartbeat(0.0)
    >>> status = watch.update(EnvelopeSample(t_s=0.0, v_tas_m_s=10.0, phi_deg=0.0))
    >>> status.abort, round(status.margins["v_o_min"], 2)
    (False, 0.9)
    >>> near_stall = EnvelopeWatch(EnvelopeRules())
    >>> near_stall.update(EnvelopeSample(t_s=0.0, v_tas_m_s=7.2)).abort_reason
    'V_TAS 7.20 m/s within 1.00 m/s of V_S 6.50 m/s'
    """

    def __init__(self, rules: EnvelopeRules) -> None:
        self.rules = rules
        self._histories = {name: _History(rules.trend_window_s, rules.curvature_window_s) for name in _QUANTITIES}
        self._last_heartbeat_s: float | None = None
        self._band_out_since: dict[str, float | None] = {"v_o_min": None, "v_o_max": None}
        self._latest: EnvelopeStatus | None = None
        #: Samples refused because a value was not finite or time ran backwards (counted, not fatal).
        self.rejected_samples = 0

    # -- inputs -------------------------------------------------------------------------
    def note_heartbeat(self, t_s: float) -> None:
        """Record a vehicle HEARTBEAT received at monotonic time ``t_s`` (s)."""
        self._last_heartbeat_s = t_s

    @property
    def last_heartbeat_s(self) -> float | None:
        """Monotonic time of the last vehicle HEARTBEAT noted (None: none yet)."""
        return self._last_heartbeat_s

    def update(self, sample: EnvelopeSample) -> EnvelopeStatus:
        """Add one sample and evaluate every rule at ``sample.t_s``.

        Timeout rules count only sources already seen; :meth:`check_timeouts` also flags
        sources never heard from.
        """
        for name in _QUANTITIES:
            value = getattr(sample, name)
            if value is None:
                continue
            history = self._histories[name]
            last = history.last_t_s
            if not math.isfinite(value) or (last is not None and sample.t_s < last):
                self.rejected_samples += 1
                continue
            history.add(sample.t_s, float(value))
        return self._evaluate(sample.t_s, strict=False)

    def check_timeouts(self, now_s: float) -> EnvelopeStatus:
        """Evaluate every rule at ``now_s`` including telemetry and heartbeat loss."""
        return self._evaluate(now_s, strict=True)

    def latest(self) -> EnvelopeStatus | None:
        """The status returned by the last call, or ``None``."""
        return self._latest

    def trend(self, quantity: str) -> Trend | None:
        """Latest :class:`Trend` of ``v_tas_m_s``, ``phi_deg``, ``nz`` or ``load_ratio``."""
        return self._histories[quantity].trend

    # -- rules --------------------------------------------------------------------------
    def _evaluate(self, now_s: float, *, strict: bool) -> EnvelopeStatus:
        alerts: list[Alert] = []
        margins: dict[str, float] = {}
        ttl: dict[str, float | None] = {}
        values: dict[str, float] = {}
        for name, history in self._histories.items():
            if history.trend is not None:
                values[name] = history.trend.value
                if history.trend.rate_per_s is not None:
                    values[name + "_rate"] = history.trend.rate_per_s
        self._speed_rules(now_s, alerts, margins, ttl)
        self._bank_rules(alerts, margins, ttl)
        self._nz_rules(alerts, margins, ttl)
        self._load_rules(alerts, margins, ttl)
        self._timeout_rules(now_s, strict, alerts, margins)
        aborts = [a for a in alerts if a.severity == "abort"]
        status = EnvelopeStatus(
            t_s=now_s, margins=margins, time_to_limit_s=ttl, alerts=tuple(alerts),
            abort=bool(aborts), abort_reason=aborts[0].message if aborts else None, values=values)
        self._latest = status
        return status

    def _speed_rules(self, now_s: float, alerts: list[Alert], margins: dict, ttl: dict) -> None:
        trend = self._histories["v_tas_m_s"].trend
        if trend is None:
            return
        r = self.rules
        v, rate = trend.value, trend.rate_per_s
        falling = -rate if rate is not None else None
        rising = rate
        horizon = r.prediction_horizon_s
        margins.update(v_s=v - r.v_s_m_s, v_o_min=v - r.v_o_min_m_s,
                       v_o_max=r.v_o_max_m_s - v, v_ne=r.v_ne_m_s - v)
        ttl.update(v_s=_time_to(v - r.v_s_m_s, falling), v_o_min=_time_to(v - r.v_o_min_m_s, falling),
                   v_o_max=_time_to(r.v_o_max_m_s - v, rising), v_ne=_time_to(r.v_ne_m_s - v, rising))

        def add(rule: str, severity: str, message: str, limit: float, time_to: float | None = None) -> None:
            alerts.append(Alert(rule, severity, message, v, limit, time_to))

        # Outer envelope: within the margin of V_S / V_NE aborts at once, or when the trend gets there.
        for rule, name, limit, sign, closing in (
                ("v_s", "V_S", r.v_s_m_s, 1.0, falling), ("v_ne", "V_NE", r.v_ne_m_s, -1.0, rising)):
            abort_at = limit + sign * r.outer_margin_m_s
            distance = sign * (v - abort_at)
            if distance <= 0:
                add(rule, "abort", f"V_TAS {v:.2f} m/s within {r.outer_margin_m_s:.2f} m/s of "
                    f"{name} {limit:.2f} m/s", abort_at)
                continue
            t_hit = trend.crossing_s(abort_at, rising=sign < 0, horizon_s=horizon)
            if t_hit is not None:
                add(rule, "abort", f"V_TAS {v:.2f} m/s trending to {name} margin {abort_at:.2f} m/s "
                    f"in {t_hit:.2f} s", abort_at, t_hit)

        # Operating band: tolerance, persistence and prediction.
        for rule, name, edge, sign, closing in (
                ("v_o_min", "V_O,min", r.v_o_min_m_s, 1.0, falling),
                ("v_o_max", "V_O,max", r.v_o_max_m_s, -1.0, rising)):
            if any(a.rule in ("v_s", "v_ne") and a.severity == "abort" for a in alerts):
                self._band_out_since[rule] = self._band_out_since[rule] or now_s
                continue
            abort_at = edge - sign * r.band_tolerance_m_s
            inside = sign * (v - edge)  # > 0 inside the band
            beyond_tol = sign * (v - abort_at)  # > 0 not yet past the tolerance
            if inside < 0:
                since = self._band_out_since[rule]
                if since is None:
                    since = self._band_out_since[rule] = now_s
            else:
                since = self._band_out_since[rule] = None
            if beyond_tol <= 0:
                add(rule, "abort", f"V_TAS {v:.2f} m/s outside {name} {edge:.2f} m/s by more than "
                    f"{r.band_tolerance_m_s:.2f} m/s", abort_at)
                continue
            if since is not None and now_s - since >= r.band_persistence_s:
                add(rule, "abort", f"V_TAS {v:.2f} m/s outside {name} {edge:.2f} m/s for "
                    f"{now_s - since:.2f} s (limit {r.band_persistence_s:.2f} s)", edge)
                continue
            t_hit = trend.crossing_s(abort_at, rising=sign < 0, horizon_s=horizon)
            if t_hit is not None:
                add(rule, "abort", f"V_TAS {v:.2f} m/s trending past {name} - tolerance "
                    f"{abort_at:.2f} m/s in {t_hit:.2f} s", abort_at, t_hit)
            elif since is not None:
                add(rule, "warning", f"V_TAS {v:.2f} m/s outside {name} {edge:.2f} m/s for "
                    f"{now_s - since:.2f} s", edge)
            elif ttl[rule] is not None and ttl[rule] <= horizon:
                add(rule, "warning", f"V_TAS {v:.2f} m/s trending to {name} {edge:.2f} m/s in "
                    f"{ttl[rule]:.2f} s", edge, ttl[rule])

    def _bank_rules(self, alerts: list[Alert], margins: dict, ttl: dict) -> None:
        trend = self._histories["phi_deg"].trend
        if trend is None:
            return
        r = self.rules
        phi, rate = trend.value, trend.rate_per_s
        magnitude = abs(phi)
        closing = None if rate is None else math.copysign(1.0, phi) * rate
        margins["bank"] = r.bank_limit_deg - magnitude
        ttl["bank"] = _time_to(r.bank_limit_deg - magnitude, closing)
        side = math.copysign(1.0, phi)
        t_hit = trend.crossing_s(side * r.bank_limit_deg, rising=side > 0, horizon_s=r.prediction_horizon_s)
        if magnitude >= r.bank_limit_deg:
            alerts.append(Alert("bank", "abort", f"bank {phi:+.1f} deg beyond {r.bank_limit_deg:.1f} deg",
                                phi, r.bank_limit_deg))
        elif t_hit is not None:
            alerts.append(Alert("bank", "abort", f"bank {phi:+.1f} deg trending past "
                                f"{r.bank_limit_deg:.1f} deg in {t_hit:.2f} s", phi, r.bank_limit_deg, t_hit))
        elif magnitude >= r.warning_fraction * r.bank_limit_deg:
            alerts.append(Alert("bank", "warning", f"bank {phi:+.1f} deg near {r.bank_limit_deg:.1f} deg",
                                phi, r.bank_limit_deg))

    def _nz_rules(self, alerts: list[Alert], margins: dict, ttl: dict) -> None:
        trend = self._histories["nz"].trend
        if trend is None:
            return
        r = self.rules
        nz, rate = trend.value, trend.rate_per_s
        margins["nz_min"] = nz - r.nz_min
        margins["nz_max"] = r.nz_max - nz
        ttl["nz_min"] = _time_to(nz - r.nz_min, None if rate is None else -rate)
        ttl["nz_max"] = _time_to(r.nz_max - nz, rate)
        for rule, limit, outside, near in (
                ("nz_min", r.nz_min, nz <= r.nz_min, 1.0 - nz >= r.warning_fraction * (1.0 - r.nz_min)),
                ("nz_max", r.nz_max, nz >= r.nz_max, nz - 1.0 >= r.warning_fraction * (r.nz_max - 1.0))):
            if outside:
                alerts.append(Alert(rule, "abort", f"n_z {nz:.2f} beyond {limit:.2f}", nz, limit))
            elif near:
                alerts.append(Alert(rule, "warning", f"n_z {nz:.2f} near {limit:.2f}", nz, limit))

    def _load_rules(self, alerts: list[Alert], margins: dict, ttl: dict) -> None:
        history = self._histories["load_ratio"]
        trend = history.trend
        if trend is None:
            return
        r = self.rules
        # The load channels are computed loads, not noisy sensors: compare the newest value.
        # The least-squares line's end value overshoots a peak (a rising, rounding-off load is
        # concave) and false-aborted an approved short rudder doublet at 51 % whose load
        # never exceeded 44 %; the line still gives the rate for the time-to-limit.
        ratio, rate = history.last_value, trend.rate_per_s
        margins["load_ratio"] = r.load_ratio_limit - ratio
        ttl["load_ratio"] = _time_to(r.load_ratio_limit - ratio, rate)
        if ratio >= r.load_ratio_limit:
            alerts.append(Alert("load_ratio", "abort", f"load {100 * ratio:.0f} % of target beyond "
                                f"{100 * r.load_ratio_limit:.0f} %", ratio, r.load_ratio_limit))
        elif ratio >= r.warning_fraction * r.load_ratio_limit:
            alerts.append(Alert("load_ratio", "warning", f"load {100 * ratio:.0f} % of target near "
                                f"{100 * r.load_ratio_limit:.0f} %", ratio, r.load_ratio_limit))

    def _timeout_rules(self, now_s: float, strict: bool, alerts: list[Alert], margins: dict) -> None:
        r = self.rules
        seen = {name: h.last_t_s for name, h in self._histories.items() if h.last_t_s is not None}
        if seen:
            name, last = min(seen.items(), key=lambda item: item[1])
            age = now_s - last
            margins["telemetry"] = r.telemetry_timeout_s - age
            if age > r.telemetry_timeout_s:
                alerts.append(Alert("telemetry", "abort", f"telemetry lost: no {name} for {age:.2f} s "
                                    f"(limit {r.telemetry_timeout_s:.2f} s)", age, r.telemetry_timeout_s))
        elif strict:
            alerts.append(Alert("telemetry", "abort", "telemetry lost: no envelope telemetry received",
                                None, r.telemetry_timeout_s))
        if self._last_heartbeat_s is not None:
            age = now_s - self._last_heartbeat_s
            margins["heartbeat"] = r.heartbeat_timeout_s - age
            if age > r.heartbeat_timeout_s:
                alerts.append(Alert("heartbeat", "abort", f"vehicle heartbeat lost for {age:.2f} s "
                                    f"(limit {r.heartbeat_timeout_s:.2f} s)", age, r.heartbeat_timeout_s))
        elif strict:
            alerts.append(Alert("heartbeat", "abort", "no vehicle heartbeat received",
                                None, r.heartbeat_timeout_s))
