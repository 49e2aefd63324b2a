"""The steady-state Kalman filter of the filter-error method: process noise, Riccati equation, gain.

The filter runs on the exact discretisation of the model (:mod:`sysid.simulate`) with white
process noise of intensity F Fᵀ on chosen states (F diagonal, ``f`` its entries), discretised
exactly by Van Loan's method,

    Q = ∫₀^Δt e^{Aτ} F Fᵀ e^{Aᵀτ} dτ,

and measurement noise of covariance R. The a-priori (one-step prediction) covariance P solves
the discrete algebraic Riccati equation

    P = Φ P⁺ Φᵀ + Q,   P⁺ = P − K C P,   K = P Cᵀ S⁻¹,   S = C P Cᵀ + R,

(:func:`scipy.linalg.solve_discrete_are`, its stabilising solution). Differentiating it at the
solution gives, for any parameter ψ that moves Φ, Q, C or R, a Stein equation for ∂P/∂ψ,

    ∂P − Φ_c ∂P Φ_cᵀ = ∂Φ P⁺ Φᵀ + Φ P⁺ ∂Φᵀ + Φ (K ∂R Kᵀ − K ∂C P⁺ᵀ... ) Φᵀ + ∂Q,   Φ_c = Φ (I − K C)

(the Joseph form of P⁺ is stationary in K, so K's own change drops out), solved for all
parameters at once with one factorisation of I − Φ_c ⊗ Φ_c (196 unknowns for the 14-state
model); then ∂S and ∂K follow. This is the full gain sensitivity of the filter-error method.

Example
-------
>>> import numpy as np
>>> a, c = np.array([[-1.0]]), np.array([[1.0]])
>>> q = process_noise_covariance(a, [0], 0.01)[0][0]
>>> g = steady_gain(expm_phi(a, 0.01), c, np.array([[1e-4]]), 0.04 * q)
>>> round(float(g.k[0, 0]), 3), round(float(g.s[0, 0] / 1e-4), 3)
(0.827, 5.771)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm, expm_frechet, lu_factor, lu_solve, solve_discrete_are

__all__ = ["Gain", "RiccatiError", "process_noise_covariance", "steady_gain", "gain_derivatives", "expm_phi"]


class RiccatiError(ArithmeticError):
    """The Riccati equation has no usable stabilising solution for these Φ, C, Q, R."""


@dataclass(frozen=True, eq=False)
class Gain:
    """Steady-state Kalman filter for one (Φ, C, Q, R).

    Attributes
    ----------
    p : ndarray (n, n)
        A-priori (one-step prediction) state covariance.
    k : ndarray (n, p)
        Correction gain: x̂ = x̃ + K ν.
    s : ndarray (p, p)
        Innovation covariance C P Cᵀ + R.
    s_inv : ndarray (p, p)
        S⁻¹.
    """

    p: np.ndarray
    k: np.ndarray
    s: np.ndarray
    s_inv: np.ndarray
    _lu: tuple
    _post: np.ndarray  # P⁺ = (I − K C) P, the a-posteriori covariance
    _phi: np.ndarray
    _c: np.ndarray


def expm_phi(a: np.ndarray, dt: float) -> np.ndarray:
    """Φ = e^{A Δt} (a convenience for examples and tests)."""
    return expm(np.asarray(a, dtype=float) * dt)


def _van_loan(a: np.ndarray, qc: np.ndarray, dt: float) -> np.ndarray:
    n = a.shape[0]
    v = np.zeros((2 * n, 2 * n))
    v[:n, :n], v[:n, n:], v[n:, n:] = -a, qc, a.T
    return v * dt


def process_noise_covariance(a: np.ndarray, states: Sequence[int], dt: float, *, f: Sequence[float] | None = None,
                             directions: Sequence[tuple[int, int]] = ()) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Discrete process-noise covariances Q_l of unit white noise on each of ``states`` (Van Loan).

    Parameters
    ----------
    a : ndarray (n, n)
        Continuous-time system matrix (1/s).
    states : sequence of int
        State indices the noise drives (one unit-intensity noise each): Q = Σ f_l² Q_l.
    dt : float
        Sample time (s).
    f : sequence of float, optional
        Noise intensities (state unit per √s) of ``states``; needed with ``directions``.
    directions : sequence of (row, col)
        Elements of A to differentiate Q = Σ f_l² Q_l with respect to (Fréchet derivative of
        the Van Loan exponential).

    Returns
    -------
    (list of ndarray, list of ndarray)
        Q_l per state (n, n), and ∂Q/∂a_ij per direction (n, n).
    """
    a = np.asarray(a, dtype=float)
    n = a.shape[0]
    parts = []
    for s in states:
        qc = np.zeros((n, n))
        qc[s, s] = 1.0
        e = expm(_van_loan(a, qc, dt))
        parts.append(e[n:, n:].T @ e[:n, n:])
    derivs: list[np.ndarray] = []
    if directions:
        if f is None:
            raise ValueError("f is needed for the derivatives of Q")
        qc = np.zeros((n, n))
        for s, fl in zip(states, f):
            qc[s, s] += float(fl) ** 2
        v = _van_loan(a, qc, dt)
        e = None
        for i, j in directions:
            dv = np.zeros_like(v)
            dv[i, j] = -dt
            dv[n + j, n + i] = dt
            if e is None:
                e, de = expm_frechet(v, dv, compute_expm=True)
            else:
                de = expm_frechet(v, dv, compute_expm=False)
            derivs.append(de[n:, n:].T @ e[:n, n:] + e[n:, n:].T @ de[:n, n:])
    return parts, derivs


def steady_gain(phi: np.ndarray, c: np.ndarray, r: np.ndarray, q: np.ndarray) -> Gain:
    """The steady-state Kalman filter of x[k+1] = Φ x[k] + w, z = C x + v (Cov w = Q, Cov v = R).

    Parameters
    ----------
    phi : ndarray (n, n)
        Discrete state transition.
    c : ndarray (p, n)
        Output matrix of the measured outputs.
    r : ndarray (p, p)
        Measurement-noise covariance (positive definite).
    q : ndarray (n, n)
        Discrete process-noise covariance (positive semi-definite).

    Raises
    ------
    RiccatiError
        No stabilising solution (the filter would not be stable) or a non-finite one.
    """
    n = phi.shape[0]
    try:
        x = solve_discrete_are(phi.T, c.T, q, r)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise RiccatiError(f"no stabilising solution of the Riccati equation ({exc})") from exc
    if not np.all(np.isfinite(x)):
        raise RiccatiError("Riccati solution not finite")
    x = 0.5 * (x + x.T)
    s = c @ x @ c.T + r
    s = 0.5 * (s + s.T)
    try:
        s_inv = np.linalg.inv(s)
    except np.linalg.LinAlgError as exc:
        raise RiccatiError("innovation covariance singular") from exc
    s_inv = 0.5 * (s_inv + s_inv.T)
    k = x @ c.T @ s_inv
    post = x - k @ (c @ x)
    phic = phi @ (np.eye(n) - k @ c)
    if float(np.max(np.abs(np.linalg.eigvals(phic)))) >= 1.0:
        raise RiccatiError("the filter is not stable (no stabilising Riccati solution)")
    lu = lu_factor(np.eye(n * n) - np.kron(phic, phic))
    return Gain(x, k, s, s_inv, lu, post, phi, c)


def gain_derivatives(gain: Gain, *, d_phi: Sequence[np.ndarray | None] = (), d_q: Sequence[np.ndarray | None] = (),
                     d_c: Sequence[np.ndarray | None] = (), d_r: Sequence[np.ndarray | None] = ()
                     ) -> tuple[np.ndarray, np.ndarray]:
    """∂K/∂ψ and ∂S/∂ψ for parameters that move Φ, Q, C and/or R.

    Parameter ``i`` is entry ``i`` of each given sequence (``None`` where it does not act; an
    empty sequence for a matrix no parameter moves).

    Returns
    -------
    dk : ndarray (r, n, p)
    ds : ndarray (r, p, p)
    """
    r = max(len(d_phi), len(d_q), len(d_c), len(d_r))
    n, p = gain.k.shape
    if r == 0:
        return np.zeros((0, n, p)), np.zeros((0, p, p))
    phi, c, x, post, k = gain._phi, gain._c, gain.p, gain._post, gain.k
    eye_kc = np.eye(n) - k @ c

    def entry(seq, i):
        return seq[i] if seq and seq[i] is not None else None

    rhs = np.zeros((n * n, r))
    for i in range(r):
        term = np.zeros((n, n))
        dp_, dq_, dc_, dr_ = entry(d_phi, i), entry(d_q, i), entry(d_c, i), entry(d_r, i)
        if dp_ is not None:
            term += dp_ @ post @ phi.T + phi @ post @ dp_.T
        inner = np.zeros((n, n))
        if dr_ is not None:
            inner += k @ dr_ @ k.T
        if dc_ is not None:
            m = k @ dc_ @ x @ eye_kc.T
            inner -= m + m.T
        if dr_ is not None or dc_ is not None:
            term += phi @ inner @ phi.T
        if dq_ is not None:
            term += dq_
        rhs[:, i] = term.reshape(-1)
    dx = lu_solve(gain._lu, rhs).T.reshape(r, n, n)
    dx = 0.5 * (dx + np.transpose(dx, (0, 2, 1)))
    ds = c @ dx @ c.T  # (r, p, p)
    for i in range(r):
        dc_, dr_ = entry(d_c, i), entry(d_r, i)
        if dc_ is not None:
            m = dc_ @ x @ c.T
            ds[i] += m + m.T
        if dr_ is not None:
            ds[i] += dr_
    dk = (dx @ c.T - k @ ds) @ gain.s_inv
    for i in range(r):
        dc_ = entry(d_c, i)
        if dc_ is not None:
            dk[i] += x @ dc_.T @ gain.s_inv
    return dk, ds
