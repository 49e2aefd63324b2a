"""Sines and frequency sweeps (three laws) and their centred, rate-limited execution.

Wherever the local peak rate ``A·ω`` would exceed the limit, the local amplitude is reduced to
``R/ω``: the oscillation stays centred on trim with its phase and frequency unchanged (a
slew-rate limiter would instead produce a lagging triangle wave).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._errors import ManoeuvreDefinitionError

__all__ = [
    "FLIGHT_TEST_C1",
    "FLIGHT_TEST_C2",
    "SWEEP_LAWS",
    "sine_deg",
    "sweep_frequency_hz",
    "sweep_phase_rad",
    "sweep_end_s",
    "sweep_deg",
    "rate_limited_oscillation",
]

#: Exponent of the flight-test exponential sweep (Tischler; Klein & Morelli).
FLIGHT_TEST_C1 = 4.0
#: Gain of the flight-test exponential sweep: 1/(e^C1 - 1) = 0.018657, the literature's 0.0187,
#: chosen exactly so that the sweep ends at ``f_end_hz`` (0.0187 would overshoot by 0.2 %).
FLIGHT_TEST_C2 = 1.0 / math.expm1(FLIGHT_TEST_C1)
SWEEP_LAWS = ("linear", "exponential", "flight-test")

_FloatArray = NDArray[np.float64]

def _times(t_s: ArrayLike) -> _FloatArray:
    return np.asarray(t_s, dtype=np.float64)


def sine_deg(
    t_s: ArrayLike,
    frequency_hz: float,
    amplitude_deg: float,
    *,
    cycles: int,
    start_s: float = 0.0,
    first_sign: int = 1,
) -> _FloatArray:
    """Ideal sine input of a whole number of cycles, starting and ending at trim.

    ``u(t) = first_sign · A · sin(2π f (t - start_s))`` for ``0 <= t - start_s < cycles/f``,
    zero elsewhere. Whole cycles give zero net area.

    Parameters
    ----------
    t_s : array_like, shape (n_samples,)
        Sample times, s.
    frequency_hz : float
        Frequency f, Hz (> 0).
    amplitude_deg : float
        Amplitude A, deg.
    cycles : int
        Number of whole cycles (>= 1).
    start_s : float
        Start of the input, s.
    first_sign : {+1, -1}
        Sign of the first half-cycle.

    Returns
    -------
    ndarray, shape (n_samples,)
        Deflection about trim, deg.

    Examples
    --------
    >>> (sine_deg([0.0, 0.25, 0.5, 0.75, 1.0], 1.0, 4.5, cycles=1).round(6) + 0.0).tolist()
    [0.0, 4.5, 0.0, -4.5, 0.0]
    """
    t = _times(t_s) - start_s
    duration_s = cycles / frequency_hz
    inside = (t >= 0.0) & (t < duration_s)
    return np.where(inside, first_sign * amplitude_deg * np.sin(2.0 * np.pi * frequency_hz * t), 0.0)


def _check_sweep(f_start_hz: float, f_end_hz: float, duration_s: float, law: str) -> None:
    if law not in SWEEP_LAWS:
        raise ManoeuvreDefinitionError(
            f"sweep_law = {law!r} is not one of {', '.join(SWEEP_LAWS)}", field="sweep_law"
        )
    if not f_start_hz > 0.0:
        raise ManoeuvreDefinitionError(f"f_start_hz = {f_start_hz!r} must be > 0 Hz", field="f_start_hz")
    if not f_end_hz > f_start_hz:
        raise ManoeuvreDefinitionError(
            f"f_end_hz = {f_end_hz!r} must be greater than f_start_hz = {f_start_hz!r} Hz",
            field="f_end_hz",
        )
    if not duration_s > 0.0:
        raise ManoeuvreDefinitionError(
            f"sweep_duration_s = {duration_s!r} must be > 0 s", field="sweep_duration_s"
        )


def sweep_frequency_hz(
    t_s: ArrayLike, f_start_hz: float, f_end_hz: float, *, duration_s: float, law: str = "flight-test"
) -> _FloatArray:
    """Instantaneous frequency of a sweep, Hz; constant ``f_end_hz`` after ``duration_s``.

    With ``τ = t/T`` (T = ``duration_s``), ``f0 = f_start_hz``, ``f1 = f_end_hz``:

    * ``linear``:       ``f(t) = f0 + (f1 - f0) τ``
    * ``exponential``:  ``f(t) = f0 (f1/f0)^τ``
    * ``flight-test``:  ``f(t) = f0 + K(t) (f1 - f0)``, ``K(t) = C2 (exp(C1 τ) - 1)``,
      ``C1 = 4``, ``C2 = 1/(e^4 - 1) ≈ 0.0187`` (Tischler's exponential flight-test sweep).

    Parameters
    ----------
    t_s : array_like, shape (n_samples,)
        Times since the start of the sweep, s.
    f_start_hz, f_end_hz : float
        Start and end frequency, Hz (0 < f_start_hz < f_end_hz).
    duration_s : float
        Sweep time T, s.
    law : {"linear", "exponential", "flight-test"}

    Examples
    --------
    >>> [round(float(f), 6) for f in sweep_frequency_hz([0.0, 60.0], 0.2, 10.0, duration_s=60.0)]
    [0.2, 10.0]
    """
    _check_sweep(f_start_hz, f_end_hz, duration_s, law)
    tau = np.clip(_times(t_s) / duration_s, 0.0, 1.0)
    if law == "linear":
        return f_start_hz + (f_end_hz - f_start_hz) * tau
    if law == "exponential":
        return f_start_hz * (f_end_hz / f_start_hz) ** tau
    return f_start_hz + FLIGHT_TEST_C2 * np.expm1(FLIGHT_TEST_C1 * tau) * (f_end_hz - f_start_hz)


def sweep_phase_rad(
    t_s: ArrayLike, f_start_hz: float, f_end_hz: float, *, duration_s: float, law: str = "flight-test"
) -> _FloatArray:
    """Phase ``θ(t) = ∫0^t 2π f dt`` of a sweep, rad; ``θ(0) = 0``.

    With ``ω0 = 2π f0``, ``ω1 = 2π f1``, ``T = duration_s`` and ``0 <= t <= T``:

    * ``linear``:       ``θ = ω0 t + (ω1 - ω0) t² / (2T)``
    * ``exponential``:  ``θ = ω0 T / ln(ω1/ω0) · ((ω1/ω0)^(t/T) - 1)``
    * ``flight-test``:  ``θ = ω0 t + (ω1 - ω0) C2 (T/C1 · (exp(C1 t/T) - 1) - t)``

    After ``T`` the phase grows at ``ω1``. Negative times give phase 0.

    Parameters
    ----------
    t_s : array_like, shape (n_samples,)
        Times since the start of the sweep, s.
    f_start_hz, f_end_hz : float
        Start and end frequency, Hz.
    duration_s : float
        Sweep time T, s.
    law : {"linear", "exponential", "flight-test"}
    """
    _check_sweep(f_start_hz, f_end_hz, duration_s, law)
    t = _times(t_s)
    tc = np.clip(t, 0.0, duration_s)
    w0, w1, T = 2.0 * np.pi * f_start_hz, 2.0 * np.pi * f_end_hz, duration_s
    if law == "linear":
        phase = w0 * tc + (w1 - w0) * tc**2 / (2.0 * T)
    elif law == "exponential":
        ratio = w1 / w0
        phase = w0 * T / math.log(ratio) * np.expm1(math.log(ratio) * tc / T)
    else:
        c1, c2 = FLIGHT_TEST_C1, FLIGHT_TEST_C2
        phase = w0 * tc + (w1 - w0) * c2 * (T / c1 * np.expm1(c1 * tc / T) - tc)
    return phase + w1 * np.clip(t - duration_s, 0.0, None)


def sweep_end_s(f_start_hz: float, f_end_hz: float, duration_s: float, *, law: str = "flight-test") -> float:
    """End time of a sweep signal, s: the first zero of ``sin θ`` at or after ``duration_s``.

    The sweep is continued at ``f_end_hz`` for less than half a period so that it ends on a
    zero crossing and so back at trim without a jump.

    Parameters
    ----------
    f_start_hz, f_end_hz : float
        Start and end frequency, Hz.
    duration_s : float
        Sweep time T, s.
    law : {"linear", "exponential", "flight-test"}

    Examples
    --------
    >>> 60.0 <= sweep_end_s(0.2, 10.0, 60.0) < 60.05
    True
    """
    theta_T = float(sweep_phase_rad([duration_s], f_start_hz, f_end_hz, duration_s=duration_s, law=law)[0])
    half_cycles = math.ceil(theta_T / math.pi - 1e-9)
    return duration_s + (half_cycles * math.pi - theta_T) / (2.0 * math.pi * f_end_hz)


def _fade(t: _FloatArray, end_s: float, fade_s: float) -> _FloatArray:
    """Raised-cosine fade-in over [0, fade_s] and fade-out over [end_s - fade_s, end_s]."""
    if fade_s <= 0.0:
        return np.ones_like(t)
    w_in = 0.5 * (1.0 - np.cos(np.pi * np.clip(t / fade_s, 0.0, 1.0)))
    w_out = 0.5 * (1.0 - np.cos(np.pi * np.clip((end_s - t) / fade_s, 0.0, 1.0)))
    return w_in * w_out


def sweep_deg(
    t_s: ArrayLike,
    f_start_hz: float,
    f_end_hz: float,
    *,
    duration_s: float,
    amplitude_deg: float,
    law: str = "flight-test",
    fade_s: float = 0.0,
    first_sign: int = 1,
    start_s: float = 0.0,
) -> _FloatArray:
    """Ideal frequency sweep ``u = first_sign · A · w(t) · sin θ(t)``, zero outside the input.

    ``θ`` is :func:`sweep_phase_rad` (formulas there), ``w`` a raised-cosine fade-in and
    fade-out of ``fade_s`` seconds (1 when ``fade_s = 0``). The input lasts from ``start_s``
    to ``start_s + sweep_end_s(...)``, so it starts and ends at zero deflection.

    Parameters
    ----------
    t_s : array_like, shape (n_samples,)
        Sample times, s.
    f_start_hz, f_end_hz : float
        Start and end frequency, Hz (0 < f_start < f_end).
    duration_s : float
        Sweep time T, s.
    amplitude_deg : float
        Amplitude A, deg.
    law : {"linear", "exponential", "flight-test"}
    fade_s : float
        Fade-in/out time, s (>= 0).
    first_sign : {+1, -1}
    start_s : float
        Start of the input, s.

    Returns
    -------
    ndarray, shape (n_samples,)
        Deflection about trim, deg.
    """
    t = _times(t_s) - start_s
    end_s = sweep_end_s(f_start_hz, f_end_hz, duration_s, law=law)
    phase = sweep_phase_rad(t, f_start_hz, f_end_hz, duration_s=duration_s, law=law)
    inside = (t >= 0.0) & (t < end_s)
    u = first_sign * amplitude_deg * _fade(t, end_s, fade_s) * np.sin(phase)
    return np.where(inside, u, 0.0)


def rate_limited_oscillation(
    t_s: ArrayLike,
    envelope_deg: ArrayLike,
    phase_rad: ArrayLike,
    *,
    frequency_hz: ArrayLike,
    rate_limit_deg_s: float,
    first_sign: int = 1,
    margin: float = 0.02,
) -> _FloatArray:
    """Executed oscillation ``first_sign · a(t) · sin θ(t)`` whose rate stays within R.

    ``a(t) = min(envelope(t), (1 - margin) · R / ω(t))`` with ``ω = 2π f``: the amplitude is
    reduced only where ``A·ω`` exceeds the limit, so the signal keeps its phase, frequency
    and centre (trim). The margin covers the slope of the envelope itself; if the sampled
    signal still exceeds the limit, the reduced amplitude is scaled down until it does not.

    Parameters
    ----------
    t_s : array_like, shape (n_samples,)
        Sample times, s.
    envelope_deg : array_like, shape (n_samples,)
        Ideal non-negative amplitude envelope, deg (0 outside the input).
    phase_rad : array_like, shape (n_samples,)
        Phase θ(t), rad.
    frequency_hz : array_like, shape (n_samples,)
        Instantaneous frequency, Hz (> 0).
    rate_limit_deg_s : float
        Rate limit R, deg/s.
    first_sign : {+1, -1}
    margin : float
        Relative margin below R for the amplitude cap.

    Returns
    -------
    ndarray, shape (n_samples,)
        Executed deflection, deg.
    """
    if not rate_limit_deg_s > 0.0:
        raise ManoeuvreDefinitionError(
            f"rate_limit_deg_s = {rate_limit_deg_s!r} must be > 0 deg/s", field="rate_limit_deg_s"
        )
    t = _times(t_s)
    env = np.asarray(envelope_deg, dtype=np.float64)
    sin_phase = np.sin(np.asarray(phase_rad, dtype=np.float64))
    omega = 2.0 * np.pi * np.asarray(frequency_hz, dtype=np.float64)
    cap_deg_s = (1.0 - margin) * rate_limit_deg_s
    dt = np.diff(t)
    for _ in range(20):
        amplitude = np.minimum(env, cap_deg_s / omega)
        out = first_sign * amplitude * sin_phase
        if out.size < 2:
            return out
        worst = float(np.max(np.abs(np.diff(out)) / dt))
        if worst <= rate_limit_deg_s:
            return out
        cap_deg_s *= rate_limit_deg_s / worst * (1.0 - 1e-6)
    raise ManoeuvreDefinitionError(  # pragma: no cover - only for pathological envelopes
        f"cannot keep the oscillation within rate_limit_deg_s = {rate_limit_deg_s:g}",
        field="rate_limit_deg_s",
    )
