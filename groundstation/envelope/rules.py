"""Envelope rules (Table 4 and section 4.1 of the paper), samples, alerts and status.

All types here are frozen dataclasses: the watch is pure logic, so a test or a rehearsal
can replay a sample stream and get exactly the same alerts as the live monitor.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from typing import Any

__all__ = [
    "EnvelopeRules",
    "EnvelopeSample",
    "Alert",
    "EnvelopeStatus",
    "EnvelopeRuleError",
    "RULE_NAMES",
]

#: Names used as keys of ``EnvelopeStatus.margins`` / ``time_to_limit_s`` and as ``Alert.rule``.
RULE_NAMES = (
    "v_s",          # stall speed (outer envelope), margin in m/s
    "v_o_min",      # lower edge of the operating band, m/s
    "v_o_max",      # upper edge of the operating band, m/s
    "v_ne",         # never-exceed speed (outer envelope), m/s
    "bank",         # |bank angle| limit, deg
    "nz_min",       # lower vertical load factor, -
    "nz_max",       # upper vertical load factor, -
    "load_ratio",   # monitored load / target load, -
    "telemetry",    # envelope telemetry stale, s
    "heartbeat",    # vehicle heartbeat stale, s
)


class EnvelopeRuleError(ValueError):
    """An envelope rule set is inconsistent (names the field, its value and the limit)."""


@dataclass(frozen=True)
class EnvelopeRules:
    """The limits the envelope watch enforces. Speeds in m/s (true airspeed), angles in deg.

    Defaults: speeds from Table 4 (sea level); bank 7 deg, above which local stall of the
    inner wing is likely (section 4.3); loads below 50 % of the target loads (section 4.1);
    n_z within 0.5 ... 1.5, half of the sizing increment of n_z = 2.0 (section 5, where the
    approved vertical manoeuvres stay within 0.75 ... 1.25).

    Parameters
    ----------
    v_s_m_s, v_o_min_m_s, v_o_max_m_s, v_ne_m_s : float
        Stall, minimum and maximum operating, never-exceed speed (m/s).
    band_tolerance_m_s : float
        How far V_TAS may leave the operating band before an abort (m/s). The paper's approved
        vertical manoeuvres leave it "slightly" (Fig. 10), so this is not zero.
    band_persistence_s : float
        How long V_TAS may stay outside the operating band at all before an abort (s).
    outer_margin_m_s : float
        V_TAS within this of V_S or V_NE aborts at once (m/s).
    bank_limit_deg : float
        Largest |bank angle| (deg).
    nz_min, nz_max : float
        Vertical load factor band (-).
    load_ratio_limit : float
        Largest monitored load as a fraction of its target load (-).
    telemetry_timeout_s : float
        A quantity once received that stays silent this long is a telemetry loss (s).
    heartbeat_timeout_s : float
        Vehicle heartbeat silence that counts as a link loss (s).
    prediction_horizon_s : float
        Abort when the measured trend reaches an abort limit within this time (s). 0.3 s is
        about the time the player needs to bring a 10 deg deflection back to trim at 30 deg/s,
        and the longest horizon that did not false-abort the approved stabiliser doublet on
        the SITL (docs/envelope.md).
    trend_window_s : float
        Length of the least-squares window for value and slope estimates (s).
    curvature_window_s : float
        Length of the least-squares parabola window for the prediction (s); longer than
        ``trend_window_s`` because a curvature estimate is much noisier than a slope; 0 predicts
        with the line only.
    warning_fraction : float
        A quantity beyond this fraction of its limit (bank, loads) raises a warning (-).
    prestart_v_std_max_m_s : float
        Pre-start check: V_TAS standard deviation over the last ~2 s must be below this (m/s).
    prestart_bank_max_deg : float
        Pre-start check: |bank| must be below this (deg), wings near level.
    prestart_rate_max_deg_s : float
        Pre-start check: |p|, |q| and |r| must be below this (deg/s): the aircraft is in steady,
        trimmed flight (not still in the free response of the last input, or in a turn), so the
        next input starts from the trim point the catalogue was cleared for.
    """

    v_s_m_s: float = 6.5
    v_o_min_m_s: float = 9.1
    v_o_max_m_s: float = 11.0
    v_ne_m_s: float = 14.5
    band_tolerance_m_s: float = 0.5
    band_persistence_s: float = 2.0
    outer_margin_m_s: float = 1.0
    bank_limit_deg: float = 7.0
    nz_min: float = 0.5
    nz_max: float = 1.5
    load_ratio_limit: float = 0.5
    telemetry_timeout_s: float = 1.0
    heartbeat_timeout_s: float = 3.0
    prediction_horizon_s: float = 0.3
    trend_window_s: float = 0.5
    curvature_window_s: float = 0.0
    warning_fraction: float = 0.8
    prestart_v_std_max_m_s: float = 0.3
    prestart_bank_max_deg: float = 2.0
    prestart_rate_max_deg_s: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
                raise EnvelopeRuleError(f"envelope rule {f.name}={value!r} must be a finite number")
        positive = ("v_s_m_s", "outer_margin_m_s", "bank_limit_deg", "load_ratio_limit",
                    "telemetry_timeout_s", "heartbeat_timeout_s", "trend_window_s",
                    "prestart_v_std_max_m_s", "prestart_bank_max_deg", "prestart_rate_max_deg_s")
        for name in positive:
            if getattr(self, name) <= 0:
                raise EnvelopeRuleError(f"envelope rule {name}={getattr(self, name)} must be > 0")
        for name in ("band_tolerance_m_s", "band_persistence_s", "prediction_horizon_s", "curvature_window_s"):
            if getattr(self, name) < 0:
                raise EnvelopeRuleError(f"envelope rule {name}={getattr(self, name)} must be >= 0")
        order = [("v_s_m_s", self.v_s_m_s), ("v_o_min_m_s", self.v_o_min_m_s),
                 ("v_o_max_m_s", self.v_o_max_m_s), ("v_ne_m_s", self.v_ne_m_s)]
        for (low_name, low), (high_name, high) in zip(order, order[1:]):
            if not low < high:
                raise EnvelopeRuleError(
                    f"envelope rule {high_name}={high} must be greater than {low_name}={low}")
        if self.v_s_m_s + self.outer_margin_m_s >= self.v_o_min_m_s - self.band_tolerance_m_s:
            raise EnvelopeRuleError(
                f"envelope rule outer_margin_m_s={self.outer_margin_m_s}: V_S + margin must stay "
                f"below V_O,min - tolerance = {self.v_o_min_m_s - self.band_tolerance_m_s}")
        if self.v_ne_m_s - self.outer_margin_m_s <= self.v_o_max_m_s + self.band_tolerance_m_s:
            raise EnvelopeRuleError(
                f"envelope rule outer_margin_m_s={self.outer_margin_m_s}: V_NE - margin must stay "
                f"above V_O,max + tolerance = {self.v_o_max_m_s + self.band_tolerance_m_s}")
        if not self.nz_min < 1.0 < self.nz_max:
            raise EnvelopeRuleError(
                f"envelope rules nz_min={self.nz_min}, nz_max={self.nz_max} must bracket 1 g")
        if not 0 < self.warning_fraction < 1:
            raise EnvelopeRuleError(
                f"envelope rule warning_fraction={self.warning_fraction} must be in (0, 1)")

    def to_dict(self) -> dict[str, float]:
        """All rules as a flat JSON-ready dict (field name -> value, units in the names/docs)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "EnvelopeRules":
        """Build rules from a dict; missing fields keep their defaults, unknown ones are refused."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise EnvelopeRuleError(f"unknown envelope rule(s): {', '.join(unknown)}")
        values = {}
        for name, value in data.items():
            try:
                values[name] = float(value)
            except (TypeError, ValueError) as exc:
                raise EnvelopeRuleError(f"envelope rule {name}={value!r} must be a number") from exc
        return cls(**values)


@dataclass(frozen=True)
class EnvelopeSample:
    """One observation of envelope quantities; fields not in this packet are ``None``.

    Parameters
    ----------
    t_s : float
        Monotonic time of arrival (s).
    v_tas_m_s : float or None
        True airspeed (m/s).
    phi_deg : float or None
        Bank angle (deg).
    nz : float or None
        Vertical load factor at the c.g. (-), 1.0 in level flight.
    load_ratio : float or None
        Largest monitored load over its target load (-).
    """

    t_s: float
    v_tas_m_s: float | None = None
    phi_deg: float | None = None
    nz: float | None = None
    load_ratio: float | None = None


@dataclass(frozen=True)
class Alert:
    """One active envelope alert.

    ``rule`` is one of :data:`RULE_NAMES`; ``severity`` is ``"warning"`` or ``"abort"``;
    ``value`` and ``limit`` are in the rule's unit (m/s, deg, -, s). ``time_to_limit_s`` is set
    when the alert comes from the predicted trend rather than the measured value.
    """

    rule: str
    severity: str
    message: str
    value: float | None
    limit: float | None
    time_to_limit_s: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return asdict(self)


@dataclass(frozen=True)
class EnvelopeStatus:
    """The envelope at time ``t_s``.

    ``margins`` maps a rule name to its distance from the nominal limit (positive inside,
    unit of the rule); ``time_to_limit_s`` to the predicted time until that limit is reached
    from the measured trend (``0.0`` when already beyond, ``None`` when not approaching);
    ``values`` holds the filtered estimates used (``v_tas_m_s``, ``phi_deg``, ``nz``,
    ``load_ratio``, and their ``*_rate`` per second).
    """

    t_s: float
    margins: Mapping[str, float]
    time_to_limit_s: Mapping[str, float | None]
    alerts: tuple[Alert, ...]
    abort: bool
    abort_reason: str | None
    values: Mapping[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (for the live stream and the audit log)."""
        return {
            "t_s": self.t_s,
            "margins": dict(self.margins),
            "time_to_limit_s": dict(self.time_to_limit_s),
            "alerts": [a.to_dict() for a in self.alerts],
            "abort": self.abort,
            "abort_reason": self.abort_reason,
            "values": dict(self.values),
        }
