"""Multistep inputs (13211, 3211, 121, doublets ...) and their area-preserving rate limiter.

A jump of the ideal becomes a ramp at the rate limit *centred on the ideal switching time*,
so the area lost before the switch is gained after it and ``∫u dt`` is unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._errors import ManoeuvreDefinitionError

__all__ = ["multistep_levels", "multistep_deg", "centred_ramp_limit"]

_FloatArray = NDArray[np.float64]


def _times(t_s: ArrayLike) -> _FloatArray:
    return np.asarray(t_s, dtype=np.float64)


def multistep_levels(
    pattern: str,
    amplitude_deg: float,
    *,
    first_sign: int = 1,
    step_factors: Sequence[float] | None = None,
) -> tuple[tuple[int, ...], tuple[float, ...]]:
    """Step lengths (in base durations) and step levels (deg) of a multistep pattern.

    Parameters
    ----------
    pattern : str
        Digit string, digit k is the length of step k in base durations Δt (``"13211"``,
        ``"3211"``, ``"121"``, ``"11"`` for a doublet). Digits 1-9 only.
    amplitude_deg : float
        Nominal amplitude A, degrees.
    first_sign : {+1, -1}
        Sign of the first step.
    step_factors : sequence of float, optional
        Signed amplitude factors per step (the paper's modified 3211: 0.8, -1.2, 1.1, -1.1).
        Must alternate in sign starting positive. Default: +1, -1, +1, ...

    Returns
    -------
    lengths, levels : tuple of int, tuple of float
        ``levels[k] = first_sign * amplitude_deg * factor_k``.

    Examples
    --------
    >>> multistep_levels("121", 10.0)
    ((1, 2, 1), (10.0, -10.0, 10.0))
    """
    if not pattern or not pattern.isascii() or not all(c in "123456789" for c in pattern):
        bad = next((c for c in pattern if c not in "123456789"), "")
        detail = f"character {bad!r} is not a step length" if bad else "it is empty"
        raise ManoeuvreDefinitionError(
            f"pattern = {pattern!r}: {detail}; allowed are the digits 1-9", field="pattern"
        )
    if first_sign not in (1, -1):
        raise ManoeuvreDefinitionError(f"first_sign = {first_sign!r} must be +1 or -1", field="first_sign")
    if step_factors is None:
        factors = tuple(1.0 if k % 2 == 0 else -1.0 for k in range(len(pattern)))
    else:
        factors = tuple(float(f) for f in step_factors)
        if len(factors) != len(pattern):
            raise ManoeuvreDefinitionError(
                f"step_factors has {len(factors)} entries but pattern {pattern!r} has "
                f"{len(pattern)} steps",
                field="step_factors",
            )
        for k, factor in enumerate(factors):
            wanted = 1.0 if k % 2 == 0 else -1.0
            if not math.isfinite(factor) or factor * wanted <= 0.0:
                raise ManoeuvreDefinitionError(
                    f"step_factors[{k}] = {factor!r} must be {'positive' if wanted > 0 else 'negative'}"
                    " (signs alternate, the first step goes in the manoeuvre's direction)",
                    field="step_factors",
                )
    lengths = tuple(int(c) for c in pattern)
    levels = tuple(first_sign * amplitude_deg * f for f in factors)
    return lengths, levels


def multistep_deg(
    t_s: ArrayLike,
    pattern: str,
    base_duration_s: float,
    *,
    amplitude_deg: float,
    start_s: float = 0.0,
    first_sign: int = 1,
    step_factors: Sequence[float] | None = None,
) -> _FloatArray:
    """Ideal multistep input: step k lasts ``digit_k · Δt`` and has level ``±A·factor_k``.

    The signal is right-continuous: at a switching time the new level holds; before
    ``start_s`` and from ``start_s + sum(digits)·Δt`` on it is zero (trim).

    Parameters
    ----------
    t_s : array_like, shape (n_samples,)
        Sample times, s.
    pattern, amplitude_deg, first_sign, step_factors
        See :func:`multistep_levels`.
    base_duration_s : float
        Base duration Δt, s (> 0).
    start_s : float
        Time of the first switch, s.

    Returns
    -------
    ndarray, shape (n_samples,)
        Deflection about trim, deg.

    Examples
    --------
    >>> multistep_deg([0.0, 1.0, 2.0, 3.0], "11", 1.0, amplitude_deg=10.0).tolist()
    [10.0, -10.0, 0.0, 0.0]
    """
    if not base_duration_s > 0.0:
        raise ManoeuvreDefinitionError(
            f"base_duration_s = {base_duration_s!r} must be > 0 s", field="base_duration_s"
        )
    t = _times(t_s)
    lengths, levels = multistep_levels(
        pattern, amplitude_deg, first_sign=first_sign, step_factors=step_factors
    )
    out = np.zeros_like(t)
    edge_s = start_s
    for length, level in zip(lengths, levels):
        end_s = edge_s + length * base_duration_s
        out[(t >= edge_s) & (t < end_s)] = level
        edge_s = end_s
    return out


def centred_ramp_limit(t_s: ArrayLike, ideal_deg: ArrayLike, rate_limit_deg_s: float) -> _FloatArray:
    """Rate-limit a piecewise-constant signal with ramps centred on its switching times.

    A jump of ``Δ`` at sample time ``t_k`` (``ideal[k] != ideal[k-1]``) becomes a ramp of
    slope ``rate_limit_deg_s`` over ``[t_k - L/2, t_k + L/2]`` with ``L = |Δ|/R``:

    ``u(t) = Σ_k Δ_k · clip((t - t_k)/L_k + 1/2, 0, 1)``

    Each ramp is point-symmetric about its switching time, so the net area ``Σ u·dt`` equals
    that of the ideal exactly. The slope is a hair (1e-9 relative) below R so that float
    rounding never shows a sampled rate above R. Ramps of neighbouring jumps must not overlap and must fit
    inside the sample window; otherwise the step is too short for the rate limit.

    Parameters
    ----------
    t_s : array_like, shape (n_samples,)
        Evenly spaced sample times, s.
    ideal_deg : array_like, shape (n_samples,)
        Piecewise-constant ideal deflection, deg; its first sample must be 0 (trim).
    rate_limit_deg_s : float
        Rate limit R, deg/s (> 0).

    Returns
    -------
    ndarray, shape (n_samples,)
        Executed deflection, deg, ``|Δu| <= R·dt`` between samples.

    Examples
    --------
    >>> t = [0.0, 0.1, 0.2, 0.3, 0.4]
    >>> centred_ramp_limit(t, [0.0, 0.0, 6.0, 6.0, 6.0], 30.0).round(6).tolist()
    [0.0, 0.0, 3.0, 6.0, 6.0]
    """
    if not rate_limit_deg_s > 0.0:
        raise ManoeuvreDefinitionError(
            f"rate_limit_deg_s = {rate_limit_deg_s!r} must be > 0 deg/s", field="rate_limit_deg_s"
        )
    t = _times(t_s)
    u = np.asarray(ideal_deg, dtype=np.float64)
    if u.size and u[0] != 0.0:
        raise ManoeuvreDefinitionError(
            f"ideal signal starts at {u[0]!r} deg; it must start at trim (0 deg)", field="ideal_deg"
        )
    jumps = np.flatnonzero(np.diff(u)) + 1
    deltas = u[jumps] - u[jumps - 1]
    half_s = np.abs(deltas) / rate_limit_deg_s / 2.0
    times = t[jumps]
    slack = 1e-9
    for k in range(len(jumps)):
        if times[k] - half_s[k] < t[0] - slack:
            raise ManoeuvreDefinitionError(
                f"the ramp of the jump at t = {times[k]:.6g} s needs {half_s[k]:.6g} s before it; "
                "pad the ideal signal with trim", field="ideal_deg",
            )
        if times[k] + half_s[k] > t[-1] + slack:
            raise ManoeuvreDefinitionError(
                f"the ramp of the jump at t = {times[k]:.6g} s needs {half_s[k]:.6g} s after it; "
                "pad the ideal signal with trim", field="ideal_deg",
            )
        if k and times[k] - times[k - 1] < half_s[k] + half_s[k - 1] - slack:
            raise ManoeuvreDefinitionError(
                f"step from t = {times[k - 1]:.6g} s lasts {times[k] - times[k - 1]:.6g} s, shorter "
                f"than the {half_s[k] + half_s[k - 1]:.6g} s its ramps need at "
                f"rate_limit_deg_s = {rate_limit_deg_s:g}",
                field="base_duration_s",
            )
    # Start from the ideal and change it only inside each ramp, so that between ramps the
    # executed signal equals the ideal exactly (no float residue of summed ramps at trim).
    out = u.copy()
    half_s = half_s * (1.0 + 1e-9)
    for jump, delta, t_k, half in zip(jumps, deltas, times, half_s):
        inside = np.abs(t - t_k) < half
        ramp = np.clip((t[inside] - t_k) / (2.0 * half) + 0.5, 0.0, 1.0)
        out[inside] = u[jump - 1] + delta * ramp
    return out
