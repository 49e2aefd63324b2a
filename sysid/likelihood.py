"""What output error and filter error share: options, results, bookkeeping, bounds.

:class:`EstimationOptions` and the result types (:class:`Estimate`, :class:`ParameterEstimate`,
:class:`OutputFit`, :class:`ProcessNoiseEstimate`, :class:`ManoeuvreFit`); ``_Problem``, the
layout of θ (free model elements, then per manoeuvre its initial state and output biases) and
the deterministic model's response with its analytic sensitivities; :func:`information`, the
damped normal equations and M⁻¹ with rank-deficiency bookkeeping; the coloured-residual
correction of the bounds (Morelli & Klein); and the packaging of an estimate with its flags.
:mod:`sysid.estimate` (output error, and the public :func:`~sysid.estimate.estimate`) and
:mod:`sysid.filter_error` both build on it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from .data import ManoeuvreData
from .errors import DataError, ParameterNameError
from .simulate import Discrete, discretise, propagate
from .structure import ModelStructure

__all__ = ["EstimationOptions", "ParameterEstimate", "OutputFit", "ManoeuvreFit", "Estimate", "ProcessNoiseEstimate",
           "RIGID_STATES", "METHODS", "information", "fit_metrics"]

#: the rigid-body states whose initial values are estimated per manoeuvre by default
RIGID_STATES = ("V_TAS", "alpha", "beta", "p", "q", "r", "Phi", "Theta")
#: ``"oe"`` output error (this module), ``"fem"`` filter error (:mod:`sysid.filter_error`)
METHODS = ("oe", "fem")
_UNEXCITED = 1e-14  # relative size of a diagonal information entry that counts as zero
_RANK_TOL = 1e-10  # eigenvalue of the scaled information matrix below which a direction is unidentifiable
_NULL_SHARE = 0.3  # a parameter whose share of a null direction exceeds this is unidentifiable


@dataclass(frozen=True)
class EstimationOptions:
    """Settings of :func:`estimate`.

    Attributes
    ----------
    x0_states : tuple of str or None
        States whose initial value is estimated per manoeuvre (others start at trim, 0);
        ``None`` = the rigid-body states :data:`RIGID_STATES` the model has, or, for a model
        without them, every state that is measured.
    bias_outputs : tuple of str or None
        Outputs with a bias per manoeuvre; ``None`` = every measured output.
    hold : {"foh", "zoh", "zoh-end"}
        Input interpolation between samples (:mod:`sysid.simulate`).
    max_iterations : int
        Gauss-Newton / relaxation iterations before giving up (``converged=False``).
    step_tolerance : float
        Converged when no parameter moves by more than this many of its σ in an iteration...
    cost_tolerance : float
        ... and the ML cost (N/2) ln det R changes by less than this fraction of itself.
    colour_lag_s : float
        Bartlett lag window of the residual autocorrelation for the coloured-residual
        correction of the bounds, s (0 switches the correction off).
    min_noise_std : dict
        Floor per output for √R (SI), so a noise-free channel cannot take all the weight.
    noise_floor_fraction : float
        A floor for every output's √R as a fraction of the rms of its measured variation: with
        noise-free data R would go to zero and the weights to infinity; 1e-6 keeps them finite
        while the estimates still converge to numerical precision.
    method : {"oe", "fem"}
        Output error, or the filter-error method (process noise, a Kalman filter in the loop;
        :mod:`sysid.filter_error`). The settings below are the filter error's.
    process_noise_states : tuple of str or None
        States driven by white process noise of estimated intensity (F diagonal on them);
        ``None`` = the air-relative states the gusts drive, V_TAS, alpha, beta.
    process_noise_start : dict
        Start of the process-noise intensity per state (SI per √s); missing states start at
        0.2 × the measured spread of that output per √s.
    measurement_noise_start : dict
        Start of the measurement-noise standard deviation per output (SI); missing outputs
        start at √½ of output error's residual rms at the start model.
    gain_sensitivity : {"full", "fixed"}
        ``"full"``: the Kalman gain's dependence on the model elements is in the sensitivities
        (differentiated Riccati equation); ``"fixed"``: held while they move (the usual
        simplification; its dependence on the process noise is always kept).
    measurement_floor : dict or None
        The least measurement-noise standard deviation per output the filter may assume (SI);
        ``None`` = :data:`sysid.filter_error.DEFAULT_MEASUREMENT_FLOOR` (the HAP's instruments),
        ``{}`` = none beyond ``noise_floor_fraction``; ``min_noise_std`` overrides per output.
    """

    x0_states: tuple[str, ...] | None = None
    bias_outputs: tuple[str, ...] | None = None
    hold: str = "foh"
    max_iterations: int = 40
    step_tolerance: float = 0.02
    cost_tolerance: float = 1e-6
    colour_lag_s: float = 5.0
    min_noise_std: Mapping[str, float] = field(default_factory=dict)
    noise_floor_fraction: float = 1e-6
    method: str = "oe"
    process_noise_states: tuple[str, ...] | None = None
    process_noise_start: Mapping[str, float] = field(default_factory=dict)
    measurement_noise_start: Mapping[str, float] = field(default_factory=dict)
    gain_sensitivity: str = "full"
    measurement_floor: Mapping[str, float] | None = None


@dataclass(frozen=True)
class ParameterEstimate:
    """One estimated element.

    ``std`` is the Cramér-Rao bound for white residuals, ``std_coloured`` the bound corrected
    for coloured residuals (None when the correction is off); ``relative_error`` is
    ``std / |estimate|`` in the paper's sense (its Table 6 column). ``identifiable`` is False
    for elements the data do not excite or that sit in a rank-deficient direction (then
    ``std`` is ∞) or whose σ exceeds their magnitude; ``note`` says which. ``amplitude`` holds
    the amplitude check's comparisons of this element (:mod:`sysid.amplitude`), and
    :attr:`flag` sums it all up: only ``"ok"`` is a confident number.
    """

    name: str
    start: float
    estimate: float
    std: float
    std_coloured: float | None
    identifiable: bool
    note: str = ""
    amplitude: tuple = ()

    @property
    def flag(self) -> str:
        """``"ok"``, ``"unidentifiable"`` or ``"amplitude-dependent"`` (the linear model cannot
        represent it over the flown amplitudes; the note gives both amplitudes' estimates)."""
        if not self.identifiable:
            return "unidentifiable"
        if any(split.dependent for split in self.amplitude):
            return "amplitude-dependent"
        return "ok"

    @property
    def relative_error(self) -> float:
        """σ / |estimate| (∞ when the estimate is 0 or σ is ∞)."""
        if not math.isfinite(self.std) or self.estimate == 0.0:
            return math.inf
        return self.std / abs(self.estimate)

    @property
    def std_reported(self) -> float:
        """The σ to quote: the coloured-residual bound when computed, else the white one."""
        return self.std_coloured if self.std_coloured is not None else self.std

    @property
    def relative_error_reported(self) -> float:
        """:attr:`std_reported` / |estimate| (∞ when the estimate is 0 or σ is ∞)."""
        s = self.std_reported
        if not math.isfinite(s) or self.estimate == 0.0:
            return math.inf
        return s / abs(self.estimate)


@dataclass(frozen=True)
class OutputFit:
    """Fit of one output: residual rms (SI), Theil coefficient, R² of the model's response, √R.

    For the filter-error method the response is the identified model simulated without the
    filter (comparable with output error), ``noise_std`` the implied measurement noise and
    ``innovation_std`` the rms of the filter's one-step prediction errors (None for output error).
    """

    output: str
    rms: float
    theil: float
    r2: float
    noise_std: float
    innovation_std: float | None = None


@dataclass(frozen=True)
class ProcessNoiseEstimate:
    """Estimated white process-noise intensity on one state (SI per √s) and its σ."""

    state: str
    estimate: float
    std: float


@dataclass(frozen=True, eq=False)
class ManoeuvreFit:
    """Per manoeuvre: estimated initial state and biases, measured and model outputs."""

    name: str
    x0: dict[str, float]
    bias: dict[str, float]
    t_s: np.ndarray
    u: np.ndarray
    z: np.ndarray
    y: np.ndarray
    outputs: tuple[str, ...]
    fits: tuple[OutputFit, ...]


@dataclass(frozen=True, eq=False)
class Estimate:
    """Result of :func:`estimate`."""

    parameters: tuple[ParameterEstimate, ...]
    correlation: np.ndarray
    fits: tuple[OutputFit, ...]
    iterations: int
    converged: bool
    message: str
    cost_history: tuple[float, ...]
    structure: ModelStructure
    manoeuvres: tuple[ManoeuvreFit, ...]
    noise_variance: dict[str, float]
    options: EstimationOptions
    method: str = "oe"
    process_noise: tuple[ProcessNoiseEstimate, ...] = ()
    amplitude_checked: bool = False

    def parameter(self, name: str) -> ParameterEstimate:
        """The estimate of one element by name."""
        for p in self.parameters:
            if p.name == name:
                return p
        raise ParameterNameError(f"{name!r} was not estimated (free: {', '.join(p.name for p in self.parameters)})")

    def value(self, name: str) -> float:
        """Estimated value of one element."""
        return self.parameter(name).estimate

    @property
    def names(self) -> tuple[str, ...]:
        """Names of the estimated elements, in order."""
        return tuple(p.name for p in self.parameters)

    def to_dict(self) -> dict:
        """JSON-able summary: parameters, fit, iterations, converged (+ message, noise, correlation)."""

        def num(x: float | None) -> float | None:
            return None if x is None or not math.isfinite(x) else float(x)

        return {
            "parameters": [
                {"name": p.name, "start": p.start, "estimate": p.estimate, "std": num(p.std_reported),
                 "std_white": num(p.std), "relative_error": num(p.relative_error_reported),
                 "identifiable": p.identifiable, "flag": p.flag, "note": p.note,
                 **({"amplitude": [split.to_dict() for split in p.amplitude]} if self.amplitude_checked else {})}
                for p in self.parameters
            ],
            "fit": {f.output: {"rms": f.rms, "theil": f.theil, "r2": f.r2, "noise_std": f.noise_std,
                               **({"innovation_std": f.innovation_std} if f.innovation_std is not None else {})}
                    for f in self.fits},
            "method": self.method,
            "amplitude_checked": self.amplitude_checked,
            **({"process_noise": [{"state": q.state, "estimate": q.estimate, "std": num(q.std)}
                                  for q in self.process_noise]} if self.method == "fem" else {}),
            "iterations": self.iterations,
            "converged": self.converged,
            "message": self.message,
            "manoeuvres": [m.name for m in self.manoeuvres],
            "correlation": {"names": list(self.names),
                            "matrix": [[round(float(x), 6) if math.isfinite(x) else None for x in row]
                                       for row in self.correlation]},
        }


def fit_metrics(z: np.ndarray, y: np.ndarray, bias: np.ndarray | None = None) -> tuple[float, float, float]:
    """(rms, Theil inequality coefficient, R²) of measured ``z`` against model ``y`` (1-D).

    Both are taken as perturbations (``bias`` removed from both) so a constant offset such as
    the trim angle of attack does not make the fit look better than it is.
    """
    b = 0.0 if bias is None else bias
    zz, yy = z - b, y - b
    err = zz - yy
    rms = float(np.sqrt(np.mean(err**2)))
    denom = float(np.sqrt(np.mean(zz**2)) + np.sqrt(np.mean(yy**2)))
    theil = rms / denom if denom > 0 else math.nan
    var = float(np.sum((zz - zz.mean()) ** 2))
    r2 = 1.0 - float(np.sum(err**2)) / var if var > 0 else math.nan
    return rms, theil, r2


class _Problem:
    """Bookkeeping of one estimation: where each θ entry goes and how to evaluate it."""

    def __init__(self, structure: ModelStructure, manoeuvres: Sequence[ManoeuvreData], free: Sequence[str],
                 options: EstimationOptions) -> None:
        if not manoeuvres:
            raise DataError("no manoeuvres to identify from")
        self.structure = structure
        self.options = options
        self.free = tuple(dict.fromkeys(n.strip().lower() for n in free))
        if not self.free:
            raise ParameterNameError("no free parameters: name at least one element, e.g. a_4_4")
        self.locs = [structure.locate(n) for n in self.free]
        self.ab = [k for k, (m, _, _) in enumerate(self.locs) if m in "AB"]
        self.cd = [k for k, (m, _, _) in enumerate(self.locs) if m in "CD"]
        outputs = manoeuvres[0].outputs
        for man in manoeuvres:
            if man.outputs != outputs:
                raise DataError(f"manoeuvre {man.name!r} measures {', '.join(man.outputs)}, "
                                f"the first one {', '.join(outputs)}: all must measure the same outputs")
            if man.u.shape[1] != structure.B.shape[1]:
                raise DataError(f"manoeuvre {man.name!r} has {man.u.shape[1]} inputs, the model "
                                f"{structure.B.shape[1]} ({', '.join(structure.input_names)})")
        dts = {man.dt_s for man in manoeuvres}
        if len(dts) > 1:
            raise DataError(f"manoeuvres have different sample times {sorted(dts)} s; resample to one")
        self.dt = dts.pop()
        self.manoeuvres = list(manoeuvres)
        self.outputs = outputs
        self.out_idx = np.array([structure.output_index(o) for o in outputs])
        x0_states = options.x0_states
        if x0_states is None:
            x0_states = tuple(s for s in RIGID_STATES if s in structure.state_names) or tuple(
                s for s in structure.state_names if s in outputs)
        self.x0_idx = [structure.state_index(s) for s in x0_states]
        bias_outputs = outputs if options.bias_outputs is None else options.bias_outputs
        for o in bias_outputs:
            if o not in outputs:
                raise DataError(f"bias requested for output {o!r}, which is not measured ({', '.join(outputs)})")
        self.bias_cols = [outputs.index(o) for o in bias_outputs]
        self.n_model = len(self.free)
        self.n_local = len(self.x0_idx) + len(self.bias_cols)
        self.n_total = self.n_model + self.n_local * len(manoeuvres)
        floors = np.array([float(options.min_noise_std.get(o, 0.0)) for o in outputs])
        spread = np.sqrt(np.mean(np.concatenate([m.z - np.median(m.z, axis=0) for m in manoeuvres]) ** 2, axis=0))
        floors = np.maximum(floors, options.noise_floor_fraction * spread)
        self.var_floor = np.maximum(floors**2, 1e-30)

    # ------------------------------------------------------------------ layout of θ
    def local_slice(self, k: int) -> slice:
        start = self.n_model + k * self.n_local
        return slice(start, start + self.n_local)

    def initial_theta(self) -> np.ndarray:
        theta = np.zeros(self.n_total)
        theta[: self.n_model] = [self.structure.matrix(m)[i, j] for m, i, j in self.locs]
        for k, man in enumerate(self.manoeuvres):
            sl = self.local_slice(k)
            head = man.z[: max(3, man.n_samples // 100)]
            local = np.zeros(self.n_local)
            local[len(self.x0_idx):] = np.median(head[:, self.bias_cols], axis=0) if self.bias_cols else []
            theta[sl] = local
        return theta

    def model_of(self, theta: np.ndarray) -> ModelStructure:
        return self.structure.with_values(dict(zip(self.free, theta[: self.n_model])))

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, theta: np.ndarray, *, sensitivities: bool):
        """Residuals per manoeuvre (and local sensitivities (N, p, n_model + n_local))."""
        model = self.model_of(theta)
        a, b, c, d = model.A, model.B, model.C, model.D
        n = a.shape[0]
        directions = [self.locs[k] for k in self.ab]
        if sensitivities and directions:
            disc, ders = discretise(a, b, self.dt, hold=self.options.hold, directions=directions)
        else:
            disc, ders = discretise(a, b, self.dt, hold=self.options.hold), []
        assert isinstance(disc, Discrete)
        c_meas, d_meas = c[self.out_idx], d[self.out_idx]
        results = []
        with np.errstate(over="ignore", invalid="ignore"):
            for k, man in enumerate(self.manoeuvres):
                local = theta[self.local_slice(k)]
                x0 = np.zeros(n)
                x0[self.x0_idx] = local[: len(self.x0_idx)]
                bias = np.zeros(len(self.outputs))
                bias[self.bias_cols] = local[len(self.x0_idx):]
                u = man.u
                u_next = np.vstack([u[1:], u[-1:]])
                forcing = u @ disc.g0.T + u_next @ disc.g1.T
                x = propagate(disc.phi, forcing[:, :, None], x0[:, None])[:, :, 0]
                y = x @ c_meas.T + u @ d_meas.T + bias
                v = man.z - y
                if not sensitivities:
                    results.append((v, y, None))
                    continue
                results.append((v, y, self._sensitivities(man, x, u, u_next, disc, ders, c_meas, n)))
        return results

    def _sensitivities(self, man, x, u, u_next, disc, ders, c_meas, n):
        n_samples = man.n_samples
        p = len(self.outputs)
        n_x0 = len(self.x0_idx)
        r = len(ders) + n_x0
        sens = np.zeros((n_samples, p, self.n_model + self.n_local))
        if r:
            forcing = np.zeros((n_samples, n, r))
            for col, der in enumerate(ders):
                forcing[:, :, col] = x @ der.phi.T + u @ der.g0.T + u_next @ der.g1.T
            s0 = np.zeros((n, r))
            for col, state in enumerate(self.x0_idx):
                s0[state, len(ders) + col] = 1.0
            s = propagate(disc.phi, forcing, s0)  # (N, n, r)
            ys = np.matmul(c_meas, s)  # (N, p, r)
            for col, k in enumerate(self.ab):
                sens[:, :, k] = ys[:, :, col]
            sens[:, :, self.n_model:self.n_model + n_x0] = ys[:, :, len(ders):]
        for k in self.cd:
            mat, i, j = self.locs[k]
            rows = np.nonzero(self.out_idx == i)[0]
            if rows.size:
                sens[:, rows[0], k] = x[:, j] if mat == "C" else u[:, j]
        for col, out in enumerate(self.bias_cols):
            sens[:, out, self.n_model + n_x0 + col] = 1.0
        return sens

    # ------------------------------------------------------------------ information
    def local_index(self, k: int) -> np.ndarray:
        sl = self.local_slice(k)
        return np.concatenate([np.arange(self.n_model), np.arange(sl.start, sl.stop)])

    def information(self, results, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m = np.zeros((self.n_total, self.n_total))
        g = np.zeros(self.n_total)
        unit = bool(np.all(weights == 1.0))
        for k, (v, _y, s) in enumerate(results):
            idx = self.local_index(k)
            flat = s.reshape(-1, s.shape[2])
            sw = flat if unit else (s * weights[None, :, None]).reshape(-1, s.shape[2])
            m_loc = sw.T @ flat
            g_loc = sw.T @ v.reshape(-1)
            m[np.ix_(idx, idx)] += m_loc
            g[idx] += g_loc
        return m, g


@dataclass(frozen=True)
class _Solve:
    step: np.ndarray
    cov: np.ndarray
    unexcited: np.ndarray  # bool per parameter
    null_share: np.ndarray  # share of rank-deficient directions per parameter
    rank_deficient: bool


def information(m: np.ndarray, g: np.ndarray | None = None, *, damping: float = 0.0) -> _Solve:
    """Solve the (damped) normal equations and invert M with rank-deficiency bookkeeping.

    Parameters that the data do not excite (zero diagonal) get no step and infinite variance;
    directions of the scaled information matrix with eigenvalue below 1e-10 of the largest are
    treated as unidentifiable (no step along them; their parameters get infinite variance).
    """
    diag = np.diag(m).copy()
    scale_ref = float(np.max(diag)) if diag.size else 0.0
    unexcited = ~(diag > _UNEXCITED * max(scale_ref, 1e-300))
    active = np.nonzero(~unexcited)[0]
    n = m.shape[0]
    cov = np.full((n, n), np.nan)
    step = np.zeros(n)
    null_share = np.zeros(n)
    rank_deficient = bool(unexcited.any())
    if active.size:
        dinv = 1.0 / np.sqrt(diag[active])
        ms = m[np.ix_(active, active)] * dinv[:, None] * dinv[None, :]
        lam, q = np.linalg.eigh(ms)
        keep = lam > _RANK_TOL * max(float(lam[-1]), 1e-300)
        if not keep.all():
            rank_deficient = True
            null_share[active] = np.max(q[:, ~keep] ** 2, axis=1)
        inv_lam = np.where(keep, 1.0 / np.where(keep, lam, 1.0), 0.0)
        cov_s = (q * inv_lam[None, :]) @ q.T
        cov[np.ix_(active, active)] = cov_s * dinv[:, None] * dinv[None, :]
        if g is not None:
            gs = g[active] * dinv
            damped = (q * (1.0 / np.where(keep, lam + damping, np.inf))[None, :]) @ (q.T @ gs)
            step[active] = damped * dinv
    return _Solve(step, cov, unexcited, null_share, rank_deficient)


def _coloured_covariance(problem: _Problem, results, weights: np.ndarray, cov: np.ndarray, *,
                         cross: bool = False) -> np.ndarray | None:
    """Morelli-Klein covariance of the model parameters for coloured residuals (Bartlett lag window).

    With ``cross`` the residuals' cross-correlations between outputs at non-zero lags count
    too (the filter-error method's whitened innovations: the channels it cannot follow share
    one slow error); without, each output's autocorrelation only (output error, as measured
    against the seed scatter, docs/sysid.md).
    """
    lag_s = problem.options.colour_lag_s
    if not lag_s > 0:
        return None
    if cross:
        return _coloured_covariance_cross(problem, results, weights, cov)
    nm = problem.n_model
    total = np.zeros((nm, nm))
    finite_cov = np.where(np.isfinite(cov), cov, 0.0)
    for k, (v, _y, s) in enumerate(results):
        idx = problem.local_index(k)
        w_rows = finite_cov[np.ix_(np.arange(nm), idx)]  # (nm, n_loc)
        n_samples = v.shape[0]
        max_lag = int(min(n_samples - 1, round(lag_s / problem.dt)))
        nfft = 1 << int(math.ceil(math.log2(n_samples + max_lag + 1)))
        lags = np.arange(max_lag + 1)
        taper = 1.0 - lags / (max_lag + 1)
        for o in range(v.shape[1]):
            a = s[:, o, :] * weights[o]  # (N, n_loc): sensitivity / R
            b = a @ w_rows.T  # (N, nm)
            spec_b = np.fft.rfft(b, n=nfft, axis=0)
            r = np.correlate(v[:, o], v[:, o], mode="full")[n_samples - 1:n_samples + max_lag] / n_samples
            acf = np.zeros(nfft)
            acf[: max_lag + 1] = r * taper
            acf[nfft - max_lag:] = (r * taper)[1:][::-1]
            phi = np.fft.rfft(acf).real  # the tapered autocorrelation's spectrum
            wts = np.full(phi.shape, 2.0)
            wts[0] = 1.0
            if nfft % 2 == 0:
                wts[-1] = 1.0
            total += ((spec_b * (phi * wts)[:, None]).T @ spec_b.conj()).real / nfft
    return total


def _package(problem: _Problem, theta, results, variance, final: _Solve, coloured, iterations, converged,
             message, history) -> Estimate:
    nm = problem.n_model
    cov = final.cov[:nm, :nm]
    diag = np.diag(cov)
    params = []
    for k, name in enumerate(problem.free):
        start = float(problem.structure.matrix(problem.locs[k][0])[problem.locs[k][1], problem.locs[k][2]])
        value = float(theta[k])
        notes = []
        if final.unexcited[k]:
            std = math.inf
            notes.append("not excited by these data (zero sensitivity): left at its start value")
        elif final.null_share[k] > _NULL_SHARE:
            std = math.inf
            partners = _null_partners(problem, final, k)
            notes.append("rank-deficient information: not identifiable separately"
                         + (f" from {', '.join(partners)}" if partners else ""))
        else:
            std = float(math.sqrt(abs(diag[k]))) if math.isfinite(diag[k]) else math.inf
        std_c = None
        if coloured is not None and math.isfinite(std):
            std_c = float(math.sqrt(max(coloured[k, k], 0.0)))
            std_c = max(std_c, std)  # a correction never makes the bound tighter than white
        elif coloured is not None:
            std_c = math.inf
        reported = std_c if std_c is not None else std
        identifiable = math.isfinite(reported) and reported < abs(value)
        if math.isfinite(reported) and not identifiable:
            notes.append(f"σ {reported:.3g} exceeds |estimate| {abs(value):.3g}: the data cannot fix it")
        params.append(ParameterEstimate(name, start, value, std, std_c, identifiable, "; ".join(notes)))
    with np.errstate(invalid="ignore", divide="ignore"):
        sd = np.sqrt(np.abs(diag))
        corr = cov / (sd[:, None] * sd[None, :])
    for k, p in enumerate(params):
        if not math.isfinite(p.std):
            corr[k, :] = np.nan
            corr[:, k] = np.nan
    man_fits = []
    z_all = [[] for _ in problem.outputs]
    y_all = [[] for _ in problem.outputs]
    b_all = [[] for _ in problem.outputs]
    n_x0 = len(problem.x0_idx)
    for k, ((v, y, _s), man) in enumerate(zip(results, problem.manoeuvres)):
        local = theta[problem.local_slice(k)]
        bias = np.zeros(len(problem.outputs))
        bias[problem.bias_cols] = local[n_x0:]
        fits = []
        for o, out in enumerate(problem.outputs):
            rms, theil, r2 = fit_metrics(man.z[:, o], y[:, o], bias[o])
            fits.append(OutputFit(out, rms, theil, r2, float(math.sqrt(variance[o]))))
            z_all[o].append(man.z[:, o] - bias[o])
            y_all[o].append(y[:, o] - bias[o])
            b_all[o].append(np.zeros(man.n_samples))
        x0 = {problem.structure.state_names[s]: float(local[i]) for i, s in enumerate(problem.x0_idx)}
        biases = {problem.outputs[c]: float(local[n_x0 + i]) for i, c in enumerate(problem.bias_cols)}
        man_fits.append(ManoeuvreFit(man.name, x0, biases, man.t_s, man.u, man.z, y, problem.outputs, tuple(fits)))
    overall = []
    for o, out in enumerate(problem.outputs):
        rms, theil, r2 = fit_metrics(np.concatenate(z_all[o]), np.concatenate(y_all[o]))
        overall.append(OutputFit(out, rms, theil, r2, float(math.sqrt(variance[o]))))
    model_deficient = bool(final.unexcited[:nm].any() or (final.null_share[:nm] > _NULL_SHARE).any())
    if model_deficient and converged:
        message += "; information matrix rank-deficient (see the flagged parameters)"
    return Estimate(tuple(params), corr, tuple(overall), iterations, converged, message, tuple(history),
                    problem.model_of(theta), tuple(man_fits),
                    {o: float(variance[i]) for i, o in enumerate(problem.outputs)}, problem.options)


def _null_partners(problem: _Problem, final: _Solve, k: int) -> list[str]:
    """Other model parameters with a large share in the same unidentifiable directions."""
    return [problem.free[j] for j in range(problem.n_model)
            if j != k and final.null_share[j] > _NULL_SHARE]


def _coloured_covariance_cross(problem: _Problem, results, weights: np.ndarray, cov: np.ndarray) -> np.ndarray | None:
    """:func:`_coloured_covariance` with the cross-correlations: Σ_f B(f)ᵀ R(f) B̄(f) over the lag-windowed cross-spectra."""
    lag_s = problem.options.colour_lag_s
    nm = problem.n_model
    total = np.zeros((nm, nm))
    finite_cov = np.where(np.isfinite(cov), cov, 0.0)
    for k, (v, _y, s) in enumerate(results):
        idx = problem.local_index(k)
        w_rows = finite_cov[np.ix_(np.arange(nm), idx)]  # (nm, n_loc)
        n_samples, p = v.shape
        max_lag = int(min(n_samples - 1, round(lag_s / problem.dt)))
        nfft = 1 << int(math.ceil(math.log2(n_samples + max_lag + 1)))
        b = (s * weights[None, :, None]) @ w_rows.T  # (N, p, nm)
        spec_b = np.fft.rfft(b, n=nfft, axis=0)  # (F, p, nm)
        spec_v = np.fft.rfft(v, n=nfft, axis=0)  # (F, p)
        cross = np.fft.irfft(spec_v[:, :, None] * spec_v[:, None, :].conj(), n=nfft, axis=0) / n_samples
        lag = np.minimum(np.arange(nfft), nfft - np.arange(nfft))
        taper = np.where(lag <= max_lag, 1.0 - lag / (max_lag + 1), 0.0)
        spec_r = np.fft.rfft(cross * taper[:, None, None], axis=0)  # (F, p, p)
        wts = np.full(spec_r.shape[0], 2.0)
        wts[0] = 1.0
        if nfft % 2 == 0:
            wts[-1] = 1.0
        terms = np.transpose(spec_b, (0, 2, 1)) @ spec_r @ spec_b.conj()  # (F, nm, nm)
        total += np.tensordot(wts, terms, axes=1).real / nfft
    return total
