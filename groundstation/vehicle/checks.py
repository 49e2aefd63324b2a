"""Pre-start checks: the vehicle must be ready before a manoeuvre may start (issue 5)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from ..envelope.rules import EnvelopeRules

__all__ = ["CheckResult", "prestart_checks", "failed_checks", "HOLD_ONLY"]


@dataclass(frozen=True)
class CheckResult:
    """One pre-start check: ``name``, whether it passed, and a sentence with the numbers."""

    name: str
    ok: bool
    detail: str


#: The project's SITL (HAP-alpha): a manoeuvre starts only in HOLD (custom_mode 0).
HOLD_ONLY: Mapping[int, str] = {0: "HOLD"}


def prestart_checks(snapshot: Any, rules: EnvelopeRules, *, active_alerts: Iterable[Any] = (),
                    start_modes: Mapping[int, str] | None = None,
                    mode_names: Mapping[int, str] | None = None) -> list[CheckResult]:
    """Check link, mode, airspeed band and steadiness, wings level, steady rates and alerts.

    Parameters
    ----------
    snapshot : VehicleSnapshot
        What the vehicle last reported.
    rules : EnvelopeRules
        Band, steadiness (``prestart_v_std_max_m_s``) and bank (``prestart_bank_max_deg``) limits.
    active_alerts : iterable of Alert (or str)
        Alerts the envelope watch holds now; any one fails ``no_alert``.
    start_modes : mapping int -> str, optional
        The autopilot modes (``HEARTBEAT.custom_mode`` -> name) in which a start is allowed;
        default :data:`HOLD_ONLY` (the project's SITL). An aircraft profile gives its own.
    mode_names : mapping int -> str, optional
        Names of the other modes, for the message (default: the snapshot's own name).

    Returns
    -------
    list of CheckResult
        In a fixed order: ``link``, ``mode``, ``v_tas_band``, ``v_tas_steady``, ``wings_level``,
        ``rates_steady``, ``no_alert``.
    """
    results: list[CheckResult] = []
    hb, tel = snapshot.heartbeat_age_s, snapshot.telemetry_age_s
    if hb is None or tel is None:
        results.append(CheckResult("link", False, "no heartbeat heard" if hb is None else "no telemetry heard"))
    else:
        ok = hb <= rules.heartbeat_timeout_s and tel <= rules.telemetry_timeout_s
        results.append(CheckResult("link", ok, f"heartbeat {hb:.2f} s ago (limit {rules.heartbeat_timeout_s:.1f} s), "
                                   f"telemetry {tel:.2f} s ago (limit {rules.telemetry_timeout_s:.2f} s)"))
    mode = snapshot.custom_mode
    allowed = HOLD_ONLY if start_modes is None else start_modes
    if mode in allowed:
        results.append(CheckResult("mode", True, f"vehicle in {allowed[mode]}"))
    else:
        if mode_names is not None and mode in mode_names:
            name = mode_names[mode]
        elif mode_names is not None:
            name = mode if mode is None else f"MODE_{mode}"
        else:
            name = getattr(snapshot, "mode_name", None) or mode
        wanted = ", ".join(f"{n} ({m})" for m, n in sorted(allowed.items()))
        results.append(CheckResult("mode", False, f"vehicle mode {name}, needs {wanted}"))
    v = snapshot.v_tas_m_s
    if v is None:
        results.append(CheckResult("v_tas_band", False, "no V_TAS heard"))
    else:
        ok = rules.v_o_min_m_s <= v <= rules.v_o_max_m_s
        results.append(CheckResult("v_tas_band", ok, f"V_TAS {v:.2f} m/s, band {rules.v_o_min_m_s:.1f} .. "
                                   f"{rules.v_o_max_m_s:.1f} m/s"))
    std = snapshot.v_tas_std_m_s
    if std is None:
        results.append(CheckResult("v_tas_steady", False, "not enough V_TAS samples for steadiness"))
    else:
        results.append(CheckResult("v_tas_steady", std <= rules.prestart_v_std_max_m_s,
                                   f"V_TAS std {std:.2f} m/s over ~2 s (limit {rules.prestart_v_std_max_m_s:.2f} m/s)"))
    phi = snapshot.phi_deg
    if phi is None:
        results.append(CheckResult("wings_level", False, "no attitude heard"))
    else:
        results.append(CheckResult("wings_level", abs(phi) <= rules.prestart_bank_max_deg,
                                   f"bank {phi:+.1f} deg (limit {rules.prestart_bank_max_deg:.1f} deg)"))
    rates = getattr(snapshot, "rates_deg_s", None)
    if rates is None:
        results.append(CheckResult("rates_steady", False, "no body rates heard"))
    else:
        worst = max(abs(x) for x in rates)
        limit = rules.prestart_rate_max_deg_s
        results.append(CheckResult("rates_steady", worst <= limit,
                                   f"p, q, r = {rates[0]:+.2f}, {rates[1]:+.2f}, {rates[2]:+.2f} deg/s "
                                   f"(limit {limit:.1f} deg/s)"))
    alerts = list(active_alerts)
    if alerts:
        names = ", ".join(getattr(a, "message", None) or str(a) for a in alerts)
        results.append(CheckResult("no_alert", False, f"active alert(s): {names}"))
    else:
        results.append(CheckResult("no_alert", True, "no active envelope alert"))
    return results


def failed_checks(results: Iterable[CheckResult]) -> list[CheckResult]:
    """The failed ones of ``results``."""
    return [r for r in results if not r.ok]
