"""Output-error maximum-likelihood estimation of state-space elements (paper section 6.2).

The free elements θ of A, B, C, D (any mask), one initial state per manoeuvre for the chosen
states and one bias per manoeuvre for the chosen outputs are estimated together from several
manoeuvres at once, by minimising the negative log-likelihood of the output error

    J(θ, R) = ½ Σ_k v_kᵀ R⁻¹ v_k + N/2 ln det R,    v_k = z_k − y_k(θ)

with the *relaxation* used by FITLAB and SIDPAC: for fixed R one Gauss-Newton step on θ
(Levenberg-Marquardt damped, so a step never increases the cost), then R re-estimated in
closed form from the residuals, R = diag(Σ v vᵀ / N), until both settle.

Sensitivities ∂y/∂θ are **analytic**: the discretised model's derivatives are Fréchet
derivatives of the matrix exponential (:mod:`sysid.simulate`), propagated through the same
recursion as the states (the sensitivity equations). Finite differences would need a step
per parameter that is neither swamped by rounding nor by curvature, cost one simulation per
parameter per iteration, and give an information matrix whose small eigenvalues — the very
thing that tells an unidentifiable parameter — are dominated by their error.

Uncertainty: the Cramér-Rao bounds σ = √diag(M⁻¹) with M = Σ Sᵀ R⁻¹ S, the correlation
matrix, and, because residuals of flight data are coloured (turbulence, model error), the
bounds corrected for coloured residuals after Morelli & Klein (1997), with the residual
autocorrelation tapered by a Bartlett lag window. Parameters the data do not excite, or that
lie in a rank-deficient direction of M, are reported with σ = ∞ and a note, never as a
confident number. Fit: per output the Theil inequality coefficient and R².

Example
-------
>>> import numpy as np
>>> from sysid.structure import ModelStructure
>>> from sysid.data import ManoeuvreData
>>> from sysid.simulate import simulate
>>> s = ModelStructure(np.array([[-2.0]]), np.array([[3.0]]), np.eye(1), np.zeros((1, 1)), ("x",), ("u",), ("x",))
>>> t = np.arange(0, 5, 0.01); u = np.sign(np.sin(t))[:, None]
>>> _, y = simulate(s.A, s.B, s.C, s.D, u, 0.01)
>>> data = ManoeuvreData("m", t, u, y + 0.01 * np.random.default_rng(0).standard_normal(y.shape), ("x",))
>>> est = estimate(s.with_values({"a_1_1": -1.0, "b_1_1": 1.0}), [data], ["a_1_1", "b_1_1"])
>>> round(est.value("a_1_1"), 1), round(est.value("b_1_1"), 1), est.converged
(-2.0, 3.0, True)
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from threadpoolctl import threadpool_limits

from .data import ManoeuvreData
from .errors import SysidError
from .filter_error import estimate_filter_error
from .likelihood import (
    METHODS,
    RIGID_STATES,
    Estimate,
    EstimationOptions,
    ManoeuvreFit,
    OutputFit,
    ParameterEstimate,
    ProcessNoiseEstimate,
    _coloured_covariance,
    _package,
    _Problem,
    fit_metrics,
    information,
)
from .structure import ModelStructure

__all__ = ["EstimationOptions", "ParameterEstimate", "OutputFit", "ManoeuvreFit", "Estimate", "estimate",
           "ProcessNoiseEstimate", "RIGID_STATES", "METHODS", "information", "fit_metrics"]


def _cost(results, weights: np.ndarray) -> float:
    with np.errstate(over="ignore", invalid="ignore"):  # a diverging trial step: inf, rejected
        return 0.5 * float(sum(np.sum(v * v * weights[None, :]) for v, _y, _s in results))


def _noise_variance(results, floor: np.ndarray) -> np.ndarray:
    with np.errstate(over="ignore", invalid="ignore"):
        total = sum(np.sum(v * v, axis=0) for v, _y, _s in results)
    count = sum(v.shape[0] for v, _y, _s in results)
    return np.maximum(total / count, floor)


def estimate(structure: ModelStructure, manoeuvres: Sequence[ManoeuvreData], free: Sequence[str], *,
             options: EstimationOptions | None = None) -> Estimate:
    """Estimate the ``free`` elements of ``structure`` from ``manoeuvres`` by output error or filter error.

    ``options.method`` chooses: ``"oe"`` (default here) output error, ``"fem"`` the
    filter-error method with process noise (:func:`sysid.filter_error.estimate_filter_error`).

    Parameters
    ----------
    structure : ModelStructure
        The a-priori model; the free elements start from its values.
    manoeuvres : sequence of ManoeuvreData
        All measuring the same outputs, at one sample time.
    free : sequence of str
        Element names (``a_4_4``, ``b_2_1``, ``c_17_2``, ...).
    options : EstimationOptions, optional

    Returns
    -------
    Estimate
        Never raises for a poor fit: ``converged`` is False with a ``message`` when the
        iterations did not settle, and unidentifiable elements are flagged.

    Raises
    ------
    ParameterNameError
        A free name outside the model.
    DataError
        Manoeuvres that cannot be combined (different outputs or sample times).
    """
    opts = options or EstimationOptions()
    if opts.method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {opts.method!r}")
    if opts.method == "fem":
        return estimate_filter_error(structure, manoeuvres, free, options=opts)
    problem = _Problem(structure, manoeuvres, free, opts)
    # The matrices here are small: OpenBLAS's worker threads only contend for the cores (on the
    # shared 2-core machine a 28-column Gram matrix took 50x longer threaded than on one thread).
    with threadpool_limits(limits=1, user_api="blas"):
        return _estimate(problem, opts)


def _estimate(problem: _Problem, opts: EstimationOptions) -> Estimate:
    theta = problem.initial_theta()
    results = problem.evaluate(theta, sensitivities=True)
    if not all(np.all(np.isfinite(v)) for v, _y, _s in results):
        raise SysidError("the start model's response is not finite on these data (unstable start model?)")
    variance = _noise_variance(results, problem.var_floor)
    history = [0.5 * sum(v.shape[0] for v, _y, _s in results) * float(np.sum(np.log(variance)))]
    converged = False
    message = f"no convergence in {opts.max_iterations} iterations"
    damping = 1e-4
    iterations = 0
    for iterations in range(1, opts.max_iterations + 1):
        weights = 1.0 / variance
        m, g = problem.information(results, weights)
        cost = _cost(results, weights)
        accepted = False
        for _attempt in range(14):
            solve = information(m, g, damping=damping)
            trial = theta + solve.step
            trial_results = problem.evaluate(trial, sensitivities=False)
            if all(np.all(np.isfinite(v)) for v, _y, _s in trial_results):
                if _cost(trial_results, weights) <= cost * (1.0 + 1e-12):
                    accepted = True
                    break
            damping = max(damping * 10.0, 1e-6)
        if not accepted:
            message = f"iteration {iterations}: no step reduces the cost (a local minimum or a diverging model)"
            break
        damping = max(damping / 10.0, 1e-9)
        sigma = np.sqrt(np.abs(np.diag(solve.cov)))
        with np.errstate(divide="ignore", invalid="ignore"):
            moved = np.where(np.isfinite(sigma) & (sigma > 0), np.abs(solve.step) / sigma, 0.0)
        theta = trial
        results = problem.evaluate(theta, sensitivities=True)
        variance = _noise_variance(results, problem.var_floor)
        n_total = sum(v.shape[0] for v, _y, _s in results)
        history.append(0.5 * n_total * float(np.sum(np.log(variance))))
        small_step = (float(np.max(moved)) < opts.step_tolerance
                      and abs(history[-1] - history[-2]) <= opts.cost_tolerance * max(1.0, abs(history[-1])))
        # the likelihood itself stopped moving (two iterations under 0.01 nat): with coloured
        # residuals the white σ is far too small a yardstick for the steps, and the linear
        # convergence of the relaxation would otherwise crawl on for dozens of iterations
        settled = len(history) >= 3 and max(abs(history[-1] - history[-2]), abs(history[-2] - history[-3])) < 1e-2
        if small_step or settled:
            converged = True
            message = f"converged in {iterations} iterations"
            break
    weights = 1.0 / variance
    m, _g = problem.information(results, weights)
    final = information(m)
    coloured = _coloured_covariance(problem, results, weights, final.cov)
    return _package(problem, theta, results, variance, final, coloured, iterations, converged, message, history)


