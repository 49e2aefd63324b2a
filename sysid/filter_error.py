"""Filter-error maximum-likelihood estimation: output error with process noise (a Kalman filter in the loop).

Output error (:mod:`sysid.estimate`) takes every deviation of the measured from the simulated
response for measurement noise. In turbulence most of it is not: the gusts drive the states,
the residuals are strongly coloured, the bounds must be corrected after the fact and the
estimates of the elements the gusts excite as much as the inputs do are biased. The
filter-error method (Maine & Iliff 1981; Jategaonkar, *Flight Vehicle System Identification*,
ch. 5; the method FITLAB also offers) models the gusts as white process noise F w on the
states they drive and runs the steady-state Kalman filter of the model (:mod:`sysid.riccati`)
inside the likelihood. Its innovations ν_k = z_k − ỹ_k (one-step prediction errors) are white
when the model is right, so the likelihood

    J(θ) = ½ Σ ν_kᵀ S⁻¹ ν_k + N/2 ln det S

and its Cramér-Rao bounds hold as they are (``std``). On the non-linear SITL they are still
coloured — by its non-linearities and in the channels held at their noise floor — so the
reported bound (``std_coloured``) is corrected for the whitened innovations' auto- and
cross-correlations between outputs (Morelli & Klein's sandwich with the cross-spectra; checked
against the scatter over turbulence seeds in docs/sysid.md).

Algorithm: Gauss-Newton (Fisher scoring, Levenberg-Marquardt damped, a step never increases
J) on all of θ = (model elements, the process-noise intensities f of F = diag(f), the
measurement-noise variances R = diag(exp ρ) + floor (f and R as logarithms: positive,
and the likelihood is closer to quadratic in them), each manoeuvre's initial state and
output biases) at once. S = C P Cᵀ + R follows from the Riccati equation, so the information
matrix has the covariance term beside the innovations' one,

    M_ij = Σ_k ∂ν_kᵀ/∂θ_i S⁻¹ ∂ν_k/∂θ_j + N/2 tr(S⁻¹ ∂S/∂θ_i S⁻¹ ∂S/∂θ_j).

This is the "natural" formulation (measurement and process noise both explicit). The
Maine-Iliff alternative — S by relaxation in closed form, F compensated after each S update,
R = S − C P Cᵀ implied and constrained positive — was built first and measured on the section
6.2 card: the SITL's c.g. air data and accelerations carry no sensor noise, so the relaxation
drives R towards singular in combinations of outputs (a_z against α), the constraint clips
every Gauss-Newton step, and 40 iterations (32-52 s) did not converge (docs/sysid.md).

Sensitivities are analytic: the Fréchet derivatives of Φ, Γ (:mod:`sysid.simulate`), of the
Van Loan process-noise covariance, and of the Riccati solution (one linear solve per parameter
with one factorised Stein operator, :mod:`sysid.riccati`) give ∂K/∂θ and ∂S/∂θ, and the
sensitivity equations of the filter run through the same kernel as the simulation, :func:`sysid.simulate.propagate`, with the
filter's closed-loop matrix Φ(I − K C): the steady-state predictor is an LTI system.
``gain_sensitivity="full"`` keeps ∂K/∂θ for the model elements; ``"fixed"`` drops it (the usual
simplification: the gain is held while the system elements move; ∂K/∂f is always kept, f acts
on nothing else).

Example
-------
>>> import numpy as np
>>> from sysid.structure import ModelStructure
>>> from sysid.data import ManoeuvreData
>>> s = ModelStructure(np.array([[-2.0]]), np.array([[3.0]]), np.eye(1), np.zeros((1, 1)), ("x",), ("u",), ("x",))
>>> rng = np.random.default_rng(0); t = np.arange(0, 20, 0.01); u = np.sign(np.sin(t))[:, None]
>>> x = np.zeros(t.size)
>>> for k in range(t.size - 1):  # Euler steps with process noise, 100 Hz
...     x[k + 1] = x[k] + 0.01 * (-2.0 * x[k] + 3.0 * u[k, 0]) + 0.3 * 0.1 * rng.standard_normal()
>>> data = ManoeuvreData("m", t, u, (x + 0.01 * rng.standard_normal(t.size))[:, None], ("x",))
>>> from sysid.estimate import EstimationOptions
>>> est = estimate_filter_error(s.with_values({"a_1_1": -1.0, "b_1_1": 1.0}), [data], ["a_1_1", "b_1_1"],
...                             options=EstimationOptions(method="fem", process_noise_states=("x",), hold="zoh"))
>>> round(est.value("a_1_1"), 0), round(est.value("b_1_1"), 0), est.converged, est.method
(-2.0, 3.0, True, 'fem')
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from types import MappingProxyType

import numpy as np
from threadpoolctl import threadpool_limits

from .data import ManoeuvreData
from .errors import DataError, SysidError
from .likelihood import (
    Estimate,
    EstimationOptions,
    ProcessNoiseEstimate,
    _coloured_covariance,
    _package,
    _Problem,
    information,
)
from .riccati import Gain, RiccatiError, gain_derivatives, process_noise_covariance, steady_gain
from .simulate import Discrete, discretise, propagate
from .structure import ModelStructure

__all__ = ["estimate_filter_error", "DEFAULT_NOISE_STATES", "DEFAULT_MEASUREMENT_FLOOR", "GAIN_SENSITIVITIES"]

#: the states the gusts drive (air-relative speed and flow angles): gusts add to the air-relative
#: velocity, so in the air-relative states they enter as u̇_g, ẇ_g/V, v̇_g/V (no rotational gusts)
DEFAULT_NOISE_STATES = ("V_TAS", "alpha", "beta")
GAIN_SENSITIVITIES = ("full", "fixed")
#: the least measurement noise the filter may assume per output (SI): the noise of the
#: instruments that measure it on the HAP (sim_bridge/model/sensors.py: five-hole probe 0.05 m/s
#: and 0.05°, IMU gyros 0.0005 rad/s and accelerometers 0.02 m/s²; 0.1° for the attitude, an
#: assumed AHRS). The SITL's c.g. quantities carry no noise at all, and without a floor the
#: likelihood grows without bound as the filter takes them as exact (R → 0; measured on the 6.2
#: card: R_Θ fell to 3·10⁻⁷ rad² and 40 iterations did not converge); a real flight's do.
DEFAULT_MEASUREMENT_FLOOR = MappingProxyType({
    "V_TAS": 0.05, "alpha": math.radians(0.05), "beta": math.radians(0.05),
    "p": 5e-4, "q": 5e-4, "r": 5e-4, "Phi": math.radians(0.1), "Theta": math.radians(0.1),
    "a_x": 0.02, "a_y": 0.02, "a_z": 0.02,
})
_START_SHARE = 0.2
# the likelihood has settled when two iterations in a row move it by less than this (nat): a
# one-σ move of one element changes it by ½ nat, so the elements then move by a fraction of σ
_SETTLED_NAT = 0.05  # start: process noise whose 1 s random walk is this share of the output's spread


class _FemProblem(_Problem):
    """θ = [model elements | process-noise intensities f | log measurement variances ρ | per manoeuvre: x0, biases]."""

    def __init__(self, structure: ModelStructure, manoeuvres: Sequence[ManoeuvreData], free: Sequence[str],
                 options: EstimationOptions) -> None:
        super().__init__(structure, manoeuvres, free, options)
        if options.gain_sensitivity not in GAIN_SENSITIVITIES:
            raise ValueError(f"gain_sensitivity must be one of {', '.join(GAIN_SENSITIVITIES)}, "
                             f"got {options.gain_sensitivity!r}")
        states = options.process_noise_states
        if states is None:
            states = tuple(s for s in DEFAULT_NOISE_STATES if s in structure.state_names) or tuple(
                s for s in structure.state_names if s in self.outputs)
        if not states:
            raise DataError("filter error: no state for the process noise (name process_noise_states)")
        self.noise_states = tuple(states)
        floor = DEFAULT_MEASUREMENT_FLOOR if options.measurement_floor is None else options.measurement_floor
        for o, out in enumerate(self.outputs):
            if out in floor and out not in options.min_noise_std:
                self.var_floor[o] = max(self.var_floor[o], float(floor[out]) ** 2)
        self.noise_idx = [structure.state_index(s) for s in self.noise_states]
        self.n_f = len(self.noise_idx)
        self.n_p = len(self.outputs)
        self.f_slice = slice(self.n_model, self.n_model + self.n_f)
        self.rho_slice = slice(self.n_model + self.n_f, self.n_model + self.n_f + self.n_p)
        self.n_glob = self.n_model + self.n_f + self.n_p
        self.n_total = self.n_glob + self.n_local * len(self.manoeuvres)
        self.a_dirs = [k for k in self.ab if self.locs[k][0] == "A"]
        self.full = options.gain_sensitivity == "full"
        self.n_samples = sum(m.n_samples for m in self.manoeuvres)

    def local_slice(self, k: int) -> slice:
        start = self.n_glob + k * self.n_local
        return slice(start, start + self.n_local)

    def local_index(self, k: int) -> np.ndarray:
        sl = self.local_slice(k)
        return np.concatenate([np.arange(self.n_glob), np.arange(sl.start, sl.stop)])

    def initial_theta(self) -> np.ndarray:
        theta = super().initial_theta()
        start = dict(self.options.process_noise_start)
        spread = np.sqrt(np.mean(np.concatenate([m.z - np.median(m.z, axis=0) for m in self.manoeuvres]) ** 2, axis=0))
        for l, state in enumerate(self.noise_states):
            if state in start:
                value = float(start[state])
            elif state in self.outputs:
                value = _START_SHARE * float(spread[self.outputs.index(state)])
            else:
                value = 1e-3
            theta[self.n_model + l] = math.log(value if value > 0 else 1e-6)
        # measurement noise: half the output error's residual variance at the start
        sims = self.simulate_outputs(theta)
        if not all(np.all(np.isfinite(y)) for y in sims):
            raise SysidError("the start model's response is not finite on these data (unstable start model?)")
        resid = np.concatenate([m.z - y for m, y in zip(self.manoeuvres, sims)])
        var = 0.5 * np.mean((resid - resid.mean(axis=0)) ** 2, axis=0)
        given = self.options.measurement_noise_start
        for o, out in enumerate(self.outputs):
            if out in given:
                var[o] = float(given[out]) ** 2 - self.var_floor[o]
        theta[self.rho_slice] = np.log(np.maximum(var, 4.0 * self.var_floor))
        return theta

    def process_noise(self, theta: np.ndarray) -> np.ndarray:
        """Intensities f (state unit per √s); θ holds their logarithms."""
        with np.errstate(over="ignore"):
            return np.exp(theta[self.f_slice])

    def measurement_variance(self, theta: np.ndarray) -> np.ndarray:
        with np.errstate(over="ignore"):
            return self.var_floor + np.exp(theta[self.rho_slice])

    # ------------------------------------------------------------------ the filter
    def gain(self, theta: np.ndarray, *, derivatives: bool):
        """(model, Discrete, [Discrete derivs], Gain, dK (n_glob, n, p), dS (n_glob, p, p)) or raises RiccatiError."""
        model = self.model_of(theta)
        a, b, c = model.A, model.B, model.C
        directions = [self.locs[k] for k in self.ab]
        if derivatives and directions:
            disc, ders = discretise(a, b, self.dt, hold=self.options.hold, directions=directions)
        else:
            disc, ders = discretise(a, b, self.dt, hold=self.options.hold), []
        assert isinstance(disc, Discrete)
        f = self.process_noise(theta)
        want_dq = derivatives and self.full and self.a_dirs
        parts, dq_a = process_noise_covariance(
            a, self.noise_idx, self.dt, f=f,
            directions=[(self.locs[k][1], self.locs[k][2]) for k in self.a_dirs] if want_dq else ())
        q = sum(fl * fl * part for fl, part in zip(f, parts))
        c_meas = c[self.out_idx]
        r_var = self.measurement_variance(theta)
        if not np.all(np.isfinite(r_var)) or not np.all(np.isfinite(q)):
            raise RiccatiError("noise covariances not finite")
        gain = steady_gain(disc.phi, c_meas, np.diag(r_var), q)
        if not derivatives:
            return model, disc, ders, gain, None, None
        d_phi, d_q, d_c, d_r, cols = [], [], [], [], []
        if self.full:
            dq_of = dict(zip(self.a_dirs, dq_a))
            for col, k in enumerate(self.ab):
                d_phi.append(ders[col].phi)
                d_q.append(dq_of.get(k))
                d_c.append(None)
                d_r.append(None)
                cols.append(k)
            for k in self.cd:
                mat, i, j = self.locs[k]
                rows = np.nonzero(self.out_idx == i)[0]
                if mat == "C" and rows.size:
                    dc = np.zeros_like(c_meas)
                    dc[rows[0], j] = 1.0
                    d_phi.append(None)
                    d_q.append(None)
                    d_c.append(dc)
                    d_r.append(None)
                    cols.append(k)
        for l in range(self.n_f):
            d_phi.append(None)
            d_q.append(2.0 * f[l] * f[l] * parts[l])  # Q = Σ f_l² Q_l, f_l = exp θ_l
            d_c.append(None)
            d_r.append(None)
            cols.append(self.n_model + l)
        for o in range(self.n_p):
            dr = np.zeros((self.n_p, self.n_p))
            dr[o, o] = r_var[o] - self.var_floor[o]  # R = floor + exp ρ
            d_phi.append(None)
            d_q.append(None)
            d_c.append(None)
            d_r.append(dr)
            cols.append(self.rho_slice.start + o)
        dk_cols, ds_cols = gain_derivatives(gain, d_phi=d_phi, d_q=d_q, d_c=d_c, d_r=d_r)
        n, p = gain.k.shape
        dk = np.zeros((self.n_glob, n, p))
        ds = np.zeros((self.n_glob, p, p))
        dk[cols] = dk_cols
        ds[cols] = ds_cols
        return model, disc, ders, gain, dk, ds

    def run(self, theta: np.ndarray, *, sensitivities: bool):
        """(per manoeuvre (ν_w, ỹ, ∂ỹ_w/∂θ or None, ν), Gain, dS or None); ν_w, ∂ỹ_w whitened with S."""
        model, disc, ders, gain, dk, ds = self.gain(theta, derivatives=sensitivities)
        c_meas, d_meas = model.C[self.out_idx], model.D[self.out_idx]
        l_w = np.linalg.cholesky(gain.s_inv)  # S⁻¹ = L Lᵀ: ν_w = Lᵀ ν
        phik = disc.phi @ gain.k
        phic = disc.phi - phik @ c_meas
        out = []
        with np.errstate(over="ignore", invalid="ignore"):
            for k, man in enumerate(self.manoeuvres):
                local = theta[self.local_slice(k)]
                n = disc.phi.shape[0]
                x0 = np.zeros(n)
                x0[self.x0_idx] = local[: len(self.x0_idx)]
                bias = np.zeros(self.n_p)
                bias[self.bias_cols] = local[len(self.x0_idx):]
                u = man.u
                u_next = np.vstack([u[1:], u[-1:]])
                e = man.z - u @ d_meas.T - bias
                forcing = e @ phik.T + u @ disc.g0.T + u_next @ disc.g1.T
                xt = propagate(phic, forcing[:, :, None], x0[:, None])[:, :, 0]
                nu = e - xt @ c_meas.T
                sens = None
                if sensitivities:
                    sens = self._sensitivities(xt, nu, u, u_next, disc, ders, gain, dk, phik, phic, c_meas, l_w)
                out.append((nu @ l_w, man.z - nu, sens, nu))
        return out, gain, ds

    def _sensitivities(self, xt, nu, u, u_next, disc, ders, gain, dk, phik, phic, c_meas, l_w):
        """Lᵀ ∂ỹ/∂θ (N, p, n_glob + n_local): the whitened sensitivities of the one-step prediction ỹ = z − ν."""
        n_samples, n = xt.shape
        p = self.n_p
        n_x0 = len(self.x0_idx)
        r = self.n_glob + self.n_local
        forcing = np.zeros((n_samples, r, n))  # (sample, parameter, state): filled by stacked products
        direct = []  # (column, output, samples or 1): ∂ỹ/∂θ other than through the state
        xh = xt + nu @ gain.k.T
        if self.ab:
            stack = lambda mats: np.concatenate([m.T for m in mats], axis=1)  # noqa: E731
            part = xh @ stack([d.phi for d in ders]) + u @ stack([d.g0 for d in ders])
            part += u_next @ stack([d.g1 for d in ders])
            forcing[:, self.ab, :] = part.reshape(n_samples, len(self.ab), n)
        for k in self.cd:
            mat, i, j = self.locs[k]
            rows = np.nonzero(self.out_idx == i)[0]
            if not rows.size:
                continue
            o = rows[0]
            source = xt[:, j] if mat == "C" else u[:, j]
            forcing[:, k, :] = -source[:, None] * phik[:, o][None, :]
            direct.append((k, o, source))
        moving = [k for k in range(self.n_glob) if np.any(dk[k])]
        if moving:
            phi_dk = disc.phi[None, :, :] @ dk[moving]  # (m, n, p)
            forcing[:, moving, :] += (nu @ np.concatenate([m.T for m in phi_dk], axis=1)).reshape(
                n_samples, len(moving), n)
        s0 = np.zeros((n, r))
        for i, state in enumerate(self.x0_idx):
            s0[state, self.n_glob + i] = 1.0
        for i, o in enumerate(self.bias_cols):
            col = self.n_glob + n_x0 + i
            forcing[:, col, :] = -phik[:, o][None, :]
            direct.append((col, o, 1.0))
        s = propagate(phic, np.ascontiguousarray(forcing.transpose(0, 2, 1)), s0)
        # ∂ỹ = −∂ν = C ∂x̃ + direct, whitened: Lᵀ C ∂x̃ + Lᵀ direct, as one product
        lt = l_w.T
        flat = s.transpose(1, 0, 2).reshape(n, n_samples * r)
        out = np.ascontiguousarray((lt @ c_meas @ flat).reshape(p, n_samples, r).transpose(1, 0, 2))
        for col, o, source in direct:
            out[:, :, col] += np.multiply.outer(source, lt[:, o]) if np.ndim(source) else lt[:, o][None, :]
        return out

    def simulate_outputs(self, theta: np.ndarray):
        """Deterministic response of the model (no filter), per manoeuvre (for fits, plots and the start)."""
        model = self.model_of(theta)
        disc = discretise(model.A, model.B, self.dt, hold=self.options.hold)
        c_meas, d_meas = model.C[self.out_idx], model.D[self.out_idx]
        ys = []
        with np.errstate(over="ignore", invalid="ignore"):
            for k, man in enumerate(self.manoeuvres):
                local = theta[self.local_slice(k)]
                x0 = np.zeros(model.A.shape[0])
                x0[self.x0_idx] = local[: len(self.x0_idx)]
                bias = np.zeros(len(self.outputs))
                bias[self.bias_cols] = local[len(self.x0_idx):]
                u = man.u
                u_next = np.vstack([u[1:], u[-1:]])
                forcing = u @ disc.g0.T + u_next @ disc.g1.T
                x = propagate(disc.phi, forcing[:, :, None], x0[:, None])[:, :, 0]
                ys.append(x @ c_meas.T + u @ d_meas.T + bias)
        return ys

    def cost(self, results, gain: Gain) -> float:
        """Negative log-likelihood ½ Σ νᵀ S⁻¹ ν + N/2 ln det S (constant dropped)."""
        with np.errstate(over="ignore", invalid="ignore"):
            quad = 0.5 * float(sum(np.sum(v_w * v_w) for v_w, _y, _s, _nu in results))
        return quad + 0.5 * self.n_samples * float(np.linalg.slogdet(gain.s)[1])

    def scoring(self, results, gain: Gain, ds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fisher information M and the descent direction g (−∂J/∂θ) over all of θ."""
        whitened = [(v_w, y, s) for v_w, y, s, _nu in results]
        m, g = self.information(whitened, np.ones(self.n_p))
        a = gain.s_inv @ ds  # (n_glob, p, p): S⁻¹ ∂S
        n = self.n_samples
        s_hat = sum(nu.T @ nu for _v, _y, _s, nu in results) / n
        m[: self.n_glob, : self.n_glob] += 0.5 * n * np.einsum("iab,jba->ij", a, a)
        g[: self.n_glob] += 0.5 * n * np.einsum("iab,ba->i", a, gain.s_inv @ s_hat - np.eye(self.n_p))
        return m, g


def _finite(results) -> bool:
    return all(np.all(np.isfinite(v)) for v, _y, _s, _nu in results)


def estimate_filter_error(structure: ModelStructure, manoeuvres: Sequence[ManoeuvreData], free: Sequence[str], *,
                          options: EstimationOptions | None = None) -> Estimate:
    """Estimate the ``free`` elements of ``structure`` by the filter-error method.

    Same inputs, outputs and errors as :func:`sysid.estimate.estimate` (which calls this for
    ``options.method == "fem"``); the result also carries the process-noise intensities
    (``Estimate.process_noise``), the measurement-noise variances (``noise_variance``,
    ``OutputFit.noise_std``) and the innovations' standard deviation per output
    (``OutputFit.innovation_std``). ``fits`` and the manoeuvre responses are those of the
    identified model simulated without the filter (comparable with output error, and what
    Figures 11/12 show).
    """
    opts = options or EstimationOptions(method="fem")
    with threadpool_limits(limits=1, user_api="blas"):
        problem = _FemProblem(structure, manoeuvres, free, opts)
        return _estimate(problem, opts)


def _trial(problem: _FemProblem, theta: np.ndarray):
    try:
        results, gain, _ds = problem.run(theta, sensitivities=False)
    except (RiccatiError, np.linalg.LinAlgError):
        return None
    if not _finite(results):
        return None
    return results, gain


def _estimate(problem: _FemProblem, opts: EstimationOptions) -> Estimate:
    theta = problem.initial_theta()
    start = _trial(problem, theta)
    if start is None:
        raise SysidError("filter error: no stable Kalman filter for the start model on these data "
                         "(is the model detectable from these outputs?)")
    history = [problem.cost(*start)]
    converged = False
    message = f"no convergence in {opts.max_iterations} iterations"
    damping = 1e-4
    iterations = 0
    for iterations in range(1, opts.max_iterations + 1):
        results, gain, ds = problem.run(theta, sensitivities=True)
        m, g = problem.scoring(results, gain, ds)
        cost = problem.cost(results, gain)
        accepted = None
        for _attempt in range(14):
            solve = information(m, g, damping=damping)
            trial = theta + solve.step
            attempt = _trial(problem, trial)
            if attempt is not None and problem.cost(*attempt) <= cost + 1e-12 * abs(cost):
                accepted = attempt
                break
            damping = max(damping * 10.0, 1e-6)
        if accepted is None:
            message = f"iteration {iterations}: no step reduces the cost (a local minimum or a diverging model)"
            break
        damping = max(damping / 10.0, 1e-9)
        step = solve.step
        # the Fisher information is not the Hessian where the noise model is off (a channel
        # held at its floor): the full step then overshoots and zig-zags along the noise
        # parameters; a quadratic line search along the step takes the minimum instead
        slope = -float(g @ step)
        curvature = problem.cost(*accepted) - cost - slope
        if slope < 0 and curvature > 0:
            t_best = min(max(-slope / (2.0 * curvature), 0.1), 2.0)
            if abs(t_best - 1.0) > 0.25:
                other = _trial(problem, theta + t_best * step)
                if other is not None and problem.cost(*other) < problem.cost(*accepted):
                    accepted, step = other, t_best * step
                    trial = theta + step
        sigma = np.sqrt(np.abs(np.diag(solve.cov)))
        with np.errstate(divide="ignore", invalid="ignore"):
            moved = np.where(np.isfinite(sigma) & (sigma > 0), np.abs(step) / sigma, 0.0)
        theta = trial
        history.append(problem.cost(*accepted))
        small_step = (float(np.max(moved[: problem.n_glob])) < opts.step_tolerance
                      and abs(history[-1] - history[-2]) <= opts.cost_tolerance * max(1.0, abs(history[-1])))
        settled = len(history) >= 3 and max(abs(history[-1] - history[-2]), abs(history[-2] - history[-3])) < _SETTLED_NAT
        if small_step or settled:
            converged = True
            message = f"converged in {iterations} iterations (filter error)"
            break
    results, gain, ds = problem.run(theta, sensitivities=True)
    m, _g = problem.scoring(results, gain, ds)
    final = information(m)
    whitened = [(v_w, y, sens) for v_w, y, sens, _nu in results]
    coloured = _coloured_covariance(problem, whitened, np.ones(problem.n_p), final.cov, cross=True)
    sims = problem.simulate_outputs(theta)
    meas_var = problem.measurement_variance(theta)
    packed = [(man.z - y, y, sens) for man, y, (_v, _yp, sens, _nu) in zip(problem.manoeuvres, sims, results)]
    est = _package(problem, theta, packed, meas_var, final, coloured, iterations, converged, message, history)
    nu_all = np.concatenate([nu for _v, _y, _s, nu in results])
    innov = np.sqrt(np.mean(nu_all**2, axis=0))
    fits = tuple(dataclasses.replace(f, innovation_std=float(innov[i])) for i, f in enumerate(est.fits))
    man_fits = []
    for mf, (_v, _y, _s, nu) in zip(est.manoeuvres, results):
        per = np.sqrt(np.mean(nu * nu, axis=0))
        man_fits.append(dataclasses.replace(mf, fits=tuple(dataclasses.replace(f, innovation_std=float(per[i]))
                                                              for i, f in enumerate(mf.fits))))
    noise = []
    f = problem.process_noise(theta)
    for l, state in enumerate(problem.noise_states):
        k = problem.n_model + l
        var = final.cov[k, k]
        std = float(f[l] * math.sqrt(abs(var))) if math.isfinite(var) else math.inf  # σ of log f times f
        noise.append(ProcessNoiseEstimate(state, float(f[l]), std))
    return dataclasses.replace(est, fits=fits, manoeuvres=tuple(man_fits), method="fem", process_noise=tuple(noise))
