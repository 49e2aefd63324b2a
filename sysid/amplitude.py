"""Amplitude check: elements the linear model cannot represent over the flown amplitudes.

A linear model has one value per element whatever the input amplitude. Where the aircraft is
not linear over the flown range — the SITL's stabiliser lift saturates, δ_eff = 6° tanh(δ/6°)
(docs/model.md), so its 5° 13211s see 0.83 of the trim slope and its 2° ones 0.96 — a single
estimate from both is a mixture that matches neither, and its Cramér-Rao σ says nothing about
that. The check estimates the same elements from the small- and from the large-amplitude
manoeuvres of each input apart (the 2° long and the 5° short 13211s; the 5° long and 10° short
rudder doublets) and flags an element whose two estimates differ by more than ``threshold``
times their combined σ, √(σ_small² + σ_large²), as **amplitude-dependent (non-linear)**, with
both numbers. A flagged element is never a confident number: its ``flag`` is
``"amplitude-dependent"`` and its note carries both estimates.

Manoeuvres are grouped by the input they move most (peak |deflection| relative to trim) and by
that peak: peaks within ``tolerance`` (relative) of each other are one amplitude. Only elements
that both halves' *inputs* excite are compared (non-zero output-error sensitivity to the
input-driven response: a lateral element is not compared between two stabiliser amplitudes),
and only where both halves determine them (finite σ).

Example
-------
>>> from sysid.amplitude import amplitude_groups  # doctest: +SKIP
>>> amplitude_groups(card)  # doctest: +SKIP
{'stabiliser': [(2.0, ('stab-13211-long-up', 'stab-13211-long-down')), (5.0, (...))], ...}
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .data import ManoeuvreData
from .estimate import Estimate, EstimationOptions, _Problem, estimate
from .structure import ModelStructure

__all__ = ["AmplitudeHalf", "AmplitudeSplit", "AmplitudeCheck", "amplitude_groups", "amplitude_check",
           "apply_amplitude_check", "DEFAULT_THRESHOLD"]

#: combined σ two amplitudes' estimates may differ by before an element is flagged
DEFAULT_THRESHOLD = 3.0
_TOLERANCE = 0.25  # peaks within 25 % of each other are one amplitude
_MIN_PEAK_DEG = 0.25  # an input that never moved more than this did not fly the manoeuvre
_UNEXCITED = 1e-10  # relative diagonal information of an element the halves' inputs do not excite


@dataclass(frozen=True)
class AmplitudeHalf:
    """One amplitude's estimate of one element: peak input (deg), manoeuvres, estimate, σ."""

    amplitude_deg: float
    manoeuvres: tuple[str, ...]
    estimate: float
    std: float

    def to_dict(self) -> dict:
        """JSON-able dict (∞ as None)."""
        return {"amplitude_deg": self.amplitude_deg, "manoeuvres": list(self.manoeuvres), "estimate": self.estimate,
                "std": self.std if math.isfinite(self.std) else None}


@dataclass(frozen=True)
class AmplitudeSplit:
    """The comparison of one element between the small and the large amplitude of one input."""

    name: str
    input_name: str
    small: AmplitudeHalf
    large: AmplitudeHalf
    distance_sigma: float
    dependent: bool

    def describe(self) -> str:
        """One line for notes and reports."""
        return (f"{self.small.estimate:.4g} ± {self.small.std:.2g} from the {self.small.amplitude_deg:g}° "
                f"{self.input_name} manoeuvres, {self.large.estimate:.4g} ± {self.large.std:.2g} from the "
                f"{self.large.amplitude_deg:g}° ones ({self.distance_sigma:.1f} σ apart)")

    def to_dict(self) -> dict:
        """JSON-able dict."""
        return {"input": self.input_name, "small": self.small.to_dict(), "large": self.large.to_dict(),
                "distance_sigma": self.distance_sigma, "dependent": self.dependent}


@dataclass(frozen=True, eq=False)
class AmplitudeCheck:
    """All comparisons, the groups they came from, and the estimates of each half."""

    splits: tuple[AmplitudeSplit, ...]
    groups: dict[str, list[tuple[float, tuple[str, ...]]]]
    threshold: float
    estimates: dict[str, Estimate]

    def for_element(self, name: str) -> tuple[AmplitudeSplit, ...]:
        """The comparisons of one element (empty when no input flew two amplitudes that excite it)."""
        return tuple(s for s in self.splits if s.name == name)

    @property
    def flagged(self) -> tuple[str, ...]:
        """Names of the amplitude-dependent elements, in order of first appearance."""
        return tuple(dict.fromkeys(s.name for s in self.splits if s.dependent))


def _peaks(man: ManoeuvreData) -> np.ndarray:
    return np.degrees(np.max(np.abs(man.u - man.u[:1]), axis=0))


def amplitude_groups(manoeuvres: Sequence[ManoeuvreData], input_names: Sequence[str] | None = None, *,
                     tolerance: float = _TOLERANCE) -> dict[str, list[tuple[float, tuple[str, ...]]]]:
    """Manoeuvres by the input they move most and by its peak deflection.

    Parameters
    ----------
    manoeuvres : sequence of ManoeuvreData
    input_names : sequence of str, optional
        Names of the input columns (default ``u0``, ``u1``, ...).
    tolerance : float
        Relative difference of peaks still counted as one amplitude.

    Returns
    -------
    dict
        ``{input: [(amplitude_deg, (manoeuvre names...)), ...]}`` with amplitudes ascending
        (each the median peak of its manoeuvres, rounded to 0.1°).
    """
    by_input: dict[str, list[tuple[float, str]]] = {}
    for man in manoeuvres:
        peaks = _peaks(man)
        j = int(np.argmax(peaks))
        if peaks[j] < _MIN_PEAK_DEG:
            continue
        name = input_names[j] if input_names is not None else f"u{j}"
        by_input.setdefault(name, []).append((float(peaks[j]), man.name))
    out: dict[str, list[tuple[float, tuple[str, ...]]]] = {}
    for name, items in by_input.items():
        items.sort()
        clusters: list[list[tuple[float, str]]] = []
        for peak, mid in items:
            if clusters and peak <= clusters[-1][0][0] * (1.0 + tolerance):
                clusters[-1].append((peak, mid))
            else:
                clusters.append([(peak, mid)])
        out[name] = [(round(float(np.median([p for p, _ in c])), 1), tuple(m for _, m in c)) for c in clusters]
    return out


_INPUT_LABELS = {"i_HTP": "stabiliser", "xi": "aileron", "zeta": "rudder"}


def _excited(structure: ModelStructure, data: Sequence[ManoeuvreData], free: Sequence[str],
             options: EstimationOptions, column: int) -> np.ndarray:
    """Per element: does the response of these manoeuvres to input ``column`` alone depend on it?

    The other inputs are zeroed first: a recorded surface that only jitters about trim while
    another one flies the manoeuvre must not make its derivatives count as driven.
    """
    only = []
    for man in data:
        u = np.zeros_like(man.u)
        u[:, column] = man.u[:, column]
        only.append(ManoeuvreData(man.name, man.t_s, u, man.z, man.outputs))
    problem = _Problem(structure, only, free, dataclasses.replace(options, method="oe", x0_states=()))
    theta = problem.initial_theta()
    results = problem.evaluate(theta, sensitivities=True)
    m, _g = problem.information(results, np.ones(len(problem.outputs)) / problem.var_floor)
    diag = np.diag(m)[: problem.n_model]
    return diag > _UNEXCITED * max(float(np.max(diag)), 1e-300)


def amplitude_check(structure: ModelStructure, manoeuvres: Sequence[ManoeuvreData], free: Sequence[str], *,
                    options: EstimationOptions | None = None, threshold: float = DEFAULT_THRESHOLD,
                    tolerance: float = _TOLERANCE, mode: str = "leave-out",
                    full: Estimate | None = None) -> AmplitudeCheck:
    """Estimate ``free`` from the smallest and the largest amplitude of every input apart and compare.

    Parameters
    ----------
    structure : ModelStructure
        Start model of both halves (pass the full estimate's ``structure``: they start near it).
    manoeuvres : sequence of ManoeuvreData
        The data of the full estimate.
    free : sequence of str
        The elements of the full estimate.
    options : EstimationOptions, optional
        The full estimate's options (same method, hold, noise settings).
    threshold : float
        Combined σ beyond which two amplitudes' estimates disagree (default 3).
    tolerance : float
        See :func:`amplitude_groups`.
    mode : {"leave-out", "apart"}
        ``"leave-out"``: each amplitude estimated together with every other input's manoeuvres
        (the other amplitudes of the tested input left out), so the elements the tested input
        does not determine alone stay pinned; ``"apart"``: each amplitude's manoeuvres alone.
    full : Estimate, optional
        The full estimate (of a filter-error run: its process and measurement noise start the
        halves, which then converge in fewer iterations).

    Returns
    -------
    AmplitudeCheck
        Empty ``splits`` when no input was flown at two amplitudes.
    """
    opts = options or EstimationOptions()
    half_opts = opts
    if full is not None and full.method == "fem":  # the halves start from the full estimate's noise
        half_opts = dataclasses.replace(
            opts, process_noise_start={q.state: q.estimate for q in full.process_noise},
            measurement_noise_start={o: math.sqrt(v) for o, v in full.noise_variance.items()})
    labels = [_INPUT_LABELS.get(n, n) for n in structure.input_names]
    groups = amplitude_groups(manoeuvres, labels, tolerance=tolerance)
    by_name = {m.name: m for m in manoeuvres}
    splits: list[AmplitudeSplit] = []
    estimates: dict[str, Estimate] = {}
    names = tuple(dict.fromkeys(n.strip().lower() for n in free))
    for input_name, amplitudes in groups.items():
        if len(amplitudes) < 2:
            continue
        (amp_s, ids_s), (amp_l, ids_l) = amplitudes[0], amplitudes[-1]
        data_s, data_l = [by_name[m] for m in ids_s], [by_name[m] for m in ids_l]
        column = labels.index(input_name)
        excited = (_excited(structure, data_s, names, opts, column)
                   & _excited(structure, data_l, names, opts, column))
        if not excited.any():
            continue
        chosen = [n for n, e in zip(names, excited) if e]  # the others stay at the full estimate's values
        if mode == "leave-out":
            own = {m for _amp, ids in amplitudes for m in ids}
            others = [m for m in manoeuvres if m.name not in own]
            data_s, data_l = others + data_s, others + data_l
        elif mode != "apart":
            raise ValueError(f"mode must be 'leave-out' or 'apart', got {mode!r}")
        est_s = estimate(structure, data_s, chosen, options=half_opts)
        est_l = estimate(structure, data_l, chosen, options=half_opts)
        estimates[f"{input_name} {amp_s:g}°"] = est_s
        estimates[f"{input_name} {amp_l:g}°"] = est_l
        for name in chosen:
            ps, pl = est_s.parameter(name), est_l.parameter(name)
            ss, sl = ps.std_reported, pl.std_reported
            if not (math.isfinite(ss) and math.isfinite(sl)) or ss <= 0 or sl <= 0:
                continue
            distance = abs(ps.estimate - pl.estimate) / math.hypot(ss, sl)
            splits.append(AmplitudeSplit(name, input_name, AmplitudeHalf(amp_s, ids_s, ps.estimate, ss),
                                         AmplitudeHalf(amp_l, ids_l, pl.estimate, sl), distance, distance > threshold))
    return AmplitudeCheck(tuple(splits), groups, threshold, estimates)


def apply_amplitude_check(est: Estimate, check: AmplitudeCheck) -> Estimate:
    """The estimate with every element's comparisons attached and the amplitude-dependent ones flagged."""
    params = []
    for p in est.parameters:
        splits = check.for_element(p.name)
        note = p.note
        dependent = [s for s in splits if s.dependent]
        if dependent:
            text = "amplitude-dependent (non-linear): " + "; ".join(s.describe() for s in dependent)
            note = f"{note}; {text}" if note else text
        params.append(dataclasses.replace(p, amplitude=splits, note=note))
    return dataclasses.replace(est, parameters=tuple(params), amplitude_checked=True)
