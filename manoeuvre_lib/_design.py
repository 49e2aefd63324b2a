"""Designing a manoeuvre: ideal and executed (rate-limited) signal of one surface."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._errors import ManoeuvreDefinitionError
from ._oscillation import _fade
from ._signals import (
    centred_ramp_limit,
    check_position_limit,
    multistep_levels,
    peak_rate_deg_s,
    rate_limited_oscillation,
    sine_deg,
    sweep_deg,
    sweep_end_s,
    sweep_frequency_hz,
    sweep_phase_rad,
)
from ._spec import DEFAULT_TABLE_RATE_HZ, SURFACE_LIMITS_DEG, ManoeuvreSpec, Surface, validate_spec

__all__ = ["Signal", "LimiterReport", "Manoeuvre", "design", "check_rate_hz"]

_SAMPLE_TOLERANCE = 1e-6  # how close to a whole number of samples a step must be


def _frozen_array(values: ArrayLike) -> NDArray[np.float64]:
    array = np.array(values, dtype=np.float64, copy=True)
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class Signal:
    """One surface's deflection about trim, evenly sampled.

    Attributes
    ----------
    t_s : ndarray, shape (n_samples,)
        Sample times, s, ``t_s[i] = i / rate_hz`` (read-only).
    deflection_deg : ndarray, shape (n_samples,)
        Deflection about trim, deg (read-only). Each sample holds until the next.
    rate_hz : float
        Sample rate, Hz.
    """

    t_s: NDArray[np.float64]
    deflection_deg: NDArray[np.float64]
    rate_hz: float

    def __post_init__(self) -> None:
        t = _frozen_array(self.t_s)
        u = _frozen_array(self.deflection_deg)
        if t.shape != u.shape or t.ndim != 1:
            raise ManoeuvreDefinitionError(
                f"t_s has shape {t.shape} but deflection_deg has shape {u.shape}", field="deflection_deg"
            )
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "deflection_deg", u)
        object.__setattr__(self, "rate_hz", float(self.rate_hz))

    @property
    def dt_s(self) -> float:
        """Sample interval, s."""
        return 1.0 / self.rate_hz

    @property
    def net_area_deg_s(self) -> float:
        """``Σ u·dt``, deg·s (each sample held for one interval)."""
        return float(np.sum(self.deflection_deg) * self.dt_s)


@dataclass(frozen=True)
class LimiterReport:
    """How much the rate limiter changed the ideal signal.

    Attributes
    ----------
    changed : bool
        Whether the executed signal differs from the ideal anywhere.
    rms_difference_deg, max_difference_deg : float
        RMS and largest ``|executed - ideal|``, deg.
    net_area_ideal_deg_s, net_area_executed_deg_s : float
        ``Σ u·dt`` of both signals, deg·s.
    peak_rate_ideal_deg_s, peak_rate_executed_deg_s : float
        Largest sample-to-sample rate of both signals, deg/s.
    limited_fraction : float
        Fraction of samples where the two differ by more than 1e-9 deg.
    """

    changed: bool
    rms_difference_deg: float
    max_difference_deg: float
    net_area_ideal_deg_s: float
    net_area_executed_deg_s: float
    peak_rate_ideal_deg_s: float
    peak_rate_executed_deg_s: float
    limited_fraction: float

    @classmethod
    def compare(cls, ideal: Signal, executed: Signal) -> LimiterReport:
        """Compare two signals on the same time grid."""
        diff = executed.deflection_deg - ideal.deflection_deg
        moved = np.abs(diff) > 1e-9
        return cls(
            changed=bool(np.any(moved)),
            rms_difference_deg=float(np.sqrt(np.mean(diff**2))) if diff.size else 0.0,
            max_difference_deg=float(np.max(np.abs(diff))) if diff.size else 0.0,
            net_area_ideal_deg_s=ideal.net_area_deg_s,
            net_area_executed_deg_s=executed.net_area_deg_s,
            peak_rate_ideal_deg_s=peak_rate_deg_s(ideal.t_s, ideal.deflection_deg),
            peak_rate_executed_deg_s=peak_rate_deg_s(executed.t_s, executed.deflection_deg),
            limited_fraction=float(np.mean(moved)) if diff.size else 0.0,
        )


@dataclass(frozen=True, eq=False)
class Manoeuvre:
    """A designed manoeuvre: its spec, ideal and executed signal on one time grid.

    ``t = 0`` is the start of the input; the first and the last sample of both signals are
    trim (0 deg). ``executed`` is what is flown: rate-limited without changing the net area
    (multisteps) or the centre (sines, sweeps) of ``ideal``.
    """

    spec: ManoeuvreSpec
    ideal: Signal
    executed: Signal
    limiter_change: LimiterReport

    @property
    def surface(self) -> Surface:
        """The surface this manoeuvre moves."""
        return Surface(self.spec.surface)

    @property
    def rate_hz(self) -> float:
        """Sample rate of both signals, Hz."""
        return self.ideal.rate_hz


def check_rate_hz(spec: ManoeuvreSpec, rate_hz: float) -> None:
    """Refuse a table rate that is not positive or not above twice the highest frequency."""
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float)) or not (
        math.isfinite(rate_hz) and rate_hz > 0.0
    ):
        raise ManoeuvreDefinitionError(f"rate_hz = {rate_hz!r} must be a finite number > 0 Hz", field="rate_hz")
    f_max = spec.highest_frequency_hz
    if f_max is not None and not rate_hz > 2.0 * f_max:
        raise ManoeuvreDefinitionError(
            f"rate_hz = {rate_hz:g} is not above the Nyquist rate of {spec.id}: its highest "
            f"frequency is {f_max:g} Hz, so the table needs more than {2.0 * f_max:g} Hz",
            field="rate_hz",
        )


def _whole_samples(spec: ManoeuvreSpec, seconds: float, rate_hz: float) -> int:
    samples = seconds * rate_hz
    whole = round(samples)
    if abs(samples - whole) > _SAMPLE_TOLERANCE:
        raise ManoeuvreDefinitionError(
            f"rate_hz = {rate_hz:g} does not put every switching time of {spec.id} on a sample: "
            f"a step of {seconds:g} s is {samples:g} samples; use a rate that is a multiple of "
            f"{1.0 / spec.base_duration_s if spec.base_duration_s else 1.0:g} Hz",
            field="rate_hz",
        )
    return int(whole)


def _design_multistep(spec: ManoeuvreSpec, rate_hz: float) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    assert spec.pattern is not None and spec.base_duration_s is not None
    lengths, levels = multistep_levels(
        spec.pattern, spec.amplitude_deg, first_sign=spec.first_sign, step_factors=spec.step_factors
    )
    rate = spec.rate_limit_deg_s
    first_half_s = abs(levels[0]) / rate / 2.0
    last_half_s = abs(levels[-1]) / rate / 2.0
    lead = max(1, math.ceil(first_half_s * rate_hz - 1e-9))
    tail = max(1, math.ceil(last_half_s * rate_hz - 1e-9))
    step_samples = [_whole_samples(spec, n * spec.base_duration_s, rate_hz) for n in lengths]
    n_samples = lead + sum(step_samples) + tail + 1
    ideal = np.zeros(n_samples)
    start = lead
    for count, level in zip(step_samples, levels):
        ideal[start : start + count] = level
        start += count
    t = np.arange(n_samples) / rate_hz
    return t, ideal, centred_ramp_limit(t, ideal, rate)


def _design_oscillation(spec: ManoeuvreSpec, rate_hz: float) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    sign, amplitude = spec.first_sign, spec.amplitude_deg
    if spec.kind == "sine":
        assert spec.frequency_hz is not None and spec.cycles is not None
        end_s = spec.cycles / spec.frequency_hz
        t = np.arange(math.ceil(end_s * rate_hz - 1e-9) + 1) / rate_hz
        ideal = sine_deg(t, spec.frequency_hz, amplitude, cycles=spec.cycles, first_sign=sign)
        inside = t < end_s
        envelope = np.where(inside, amplitude, 0.0)
        phase = 2.0 * np.pi * spec.frequency_hz * t
        frequency = np.full_like(t, spec.frequency_hz)
    else:
        assert spec.f_start_hz is not None and spec.f_end_hz is not None
        assert spec.sweep_duration_s is not None and spec.sweep_law is not None
        law, fade_s = spec.sweep_law, spec.fade_s or 0.0
        f0, f1, T = spec.f_start_hz, spec.f_end_hz, spec.sweep_duration_s
        end_s = sweep_end_s(f0, f1, T, law=law)
        t = np.arange(math.ceil(end_s * rate_hz - 1e-9) + 1) / rate_hz
        ideal = sweep_deg(t, f0, f1, duration_s=T, amplitude_deg=amplitude, law=law, fade_s=fade_s, first_sign=sign)
        envelope = np.where(t < end_s, amplitude * _fade(t, end_s, fade_s), 0.0)
        phase = sweep_phase_rad(t, f0, f1, duration_s=T, law=law)
        frequency = sweep_frequency_hz(t, f0, f1, duration_s=T, law=law)
    ideal[-1] = 0.0
    if peak_rate_deg_s(t, ideal) <= spec.rate_limit_deg_s:
        return t, ideal, ideal.copy()
    executed = rate_limited_oscillation(
        t, envelope, phase, frequency_hz=frequency, rate_limit_deg_s=spec.rate_limit_deg_s, first_sign=sign
    )
    executed[-1] = 0.0
    return t, ideal, executed


def design(spec: ManoeuvreSpec, *, rate_hz: float = DEFAULT_TABLE_RATE_HZ) -> Manoeuvre:
    """Design the ideal and the executed signal of ``spec`` sampled at ``rate_hz``.

    Parameters
    ----------
    spec : ManoeuvreSpec
        Validated with :func:`validate_spec` first.
    rate_hz : float
        Sample rate, Hz; above twice the highest frequency, and for multisteps a rate that
        puts every switching time on a sample.

    Returns
    -------
    Manoeuvre

    Raises
    ------
    ManoeuvreDefinitionError
        For any broken rule of the spec, a bad rate, steps too short for the rate limit, or a
        signal beyond the surface position limit.

    Examples
    --------
    >>> from manoeuvre_lib import load_catalogue
    >>> m = design(load_catalogue().get_entry("stab-doublet-down").spec)
    >>> abs(m.executed.net_area_deg_s) < 1e-9, m.limiter_change.peak_rate_executed_deg_s <= 30.0
    (True, True)
    """
    validate_spec(spec)
    check_rate_hz(spec, rate_hz)
    rate_hz = float(rate_hz)
    if spec.kind == "multistep":
        t, ideal_u, executed_u = _design_multistep(spec, rate_hz)
    else:
        t, ideal_u, executed_u = _design_oscillation(spec, rate_hz)
    limit = SURFACE_LIMITS_DEG[Surface(spec.surface)]
    check_position_limit(ideal_u, limit, field=f"{spec.id}: ideal deflection")
    check_position_limit(executed_u, limit, field=f"{spec.id}: executed deflection")
    ideal = Signal(t, ideal_u, rate_hz)
    executed = Signal(t, executed_u, rate_hz)
    return Manoeuvre(spec, ideal, executed, LimiterReport.compare(ideal, executed))
