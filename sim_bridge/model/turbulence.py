"""Seeded light Dryden turbulence (MIL-F-8785C low-altitude form), frozen at the trim speed.

The longitudinal gust is the first-order Dryden filter, lateral and vertical gusts the
second-order ones, each discretised exactly at construction (matrix exponential and the
Van Loan noise covariance), so a step costs a few float multiplications. White noise comes
from a seeded ``numpy.random.Generator`` in blocks; the same seed gives the same gusts.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

__all__ = ["DrydenTurbulence", "dryden_scales"]

_FT = 0.3048
_BLOCK = 4096


def dryden_scales(alt_m: float) -> tuple[float, float]:
    """Low-altitude Dryden length scales (L_u = L_v, L_w) in metres at ``alt_m``.

    MIL-F-8785C: L_w = h, L_u = L_v = h / (0.177 + 0.000823 h)^1.2 with h in feet
    (h clipped to 10 ft ... 1000 ft).
    """
    h_ft = min(max(alt_m / _FT, 10.0), 1000.0)
    l_uv = h_ft / (0.177 + 0.000823 * h_ft) ** 1.2
    return l_uv * _FT, h_ft * _FT


class DrydenTurbulence:
    """Body-axis gust velocities (u_g, v_g, w_g) in m/s, one sample per ``step()``.

    Parameters
    ----------
    dt_s : float
        Sample time (s).
    v_m_s : float
        Airspeed the frozen-turbulence field is flown through (m/s).
    alt_m : float
        Altitude for the length scales (m).
    sigma_w_m_s : float
        Vertical gust intensity (m/s); σ_u = σ_v = σ_w / (0.177 + 0.000823 h)^0.4.
    seed : int
        Seed of the white-noise generator.
    """

    def __init__(
        self, dt_s: float, v_m_s: float, alt_m: float, *, sigma_w_m_s: float = 0.3, seed: int = 0
    ) -> None:
        l_uv, l_w = dryden_scales(alt_m)
        h_ft = min(max(alt_m / _FT, 10.0), 1000.0)
        sigma_uv = sigma_w_m_s / (0.177 + 0.000823 * h_ft) ** 0.4
        self.sigmas = (sigma_uv, sigma_uv, sigma_w_m_s)
        self._rng = np.random.default_rng(seed)
        self._noise: list[float] = []
        self._i = 0
        # u: exact first-order Gauss-Markov with correlation time L/V.
        a_u = math.exp(-v_m_s * dt_s / l_uv)
        self._a_u = a_u
        self._b_u = sigma_uv * math.sqrt(1.0 - a_u * a_u)
        self._u = 0.0
        self._lat = self._second_order(dt_s, v_m_s, l_uv, sigma_uv)
        self._vert = self._second_order(dt_s, v_m_s, l_w, sigma_w_m_s)
        self._xv = [0.0, 0.0]
        self._xw = [0.0, 0.0]

    @staticmethod
    def _second_order(dt: float, v: float, length: float, sigma: float) -> tuple[float, ...]:
        """Discretise H(s) = σ √(L/πV) (1 + √3 L s / V) / (1 + L s / V)² (white-noise input)."""
        tau = length / v
        a = np.array([[0.0, 1.0], [-1.0 / tau**2, -2.0 / tau]])
        bmat = np.array([[0.0], [1.0 / tau**2]])
        gain = sigma * math.sqrt(length / (math.pi * v))
        cmat = gain * np.array([1.0, math.sqrt(3.0) * tau])
        n = 2
        van_loan = np.zeros((2 * n, 2 * n))
        van_loan[:n, :n] = -a
        van_loan[:n, n:] = bmat @ bmat.T
        van_loan[n:, n:] = a.T
        e = expm(van_loan * dt)
        ad = e[n:, n:].T
        qd = ad @ e[:n, n:]
        qd = 0.5 * (qd + qd.T)
        # Unit-intensity white noise (PSD 1 two-sided in this normalisation: scale so that
        # the continuous output variance is σ²).
        pss = _lyap_discrete(ad, qd)
        var = float(cmat @ pss @ cmat)
        scale = sigma / math.sqrt(var) if var > 0 else 0.0
        lq = np.linalg.cholesky(qd + 1e-18 * np.eye(2))
        c0, c1 = (cmat * scale).tolist()
        return (ad[0, 0], ad[0, 1], ad[1, 0], ad[1, 1], lq[0, 0], lq[1, 0], lq[1, 1], c0, c1)

    def _randn(self) -> float:
        if self._i >= len(self._noise):
            self._noise = self._rng.standard_normal(_BLOCK).tolist()
            self._i = 0
        val = self._noise[self._i]
        self._i += 1
        return val

    @staticmethod
    def _advance(coef: tuple[float, ...], xs: list[float], n0: float, n1: float) -> float:
        a00, a01, a10, a11, l00, l10, l11, c0, c1 = coef
        x0, x1 = xs
        y = c0 * x0 + c1 * x1
        xs[0] = a00 * x0 + a01 * x1 + l00 * n0
        xs[1] = a10 * x0 + a11 * x1 + l10 * n0 + l11 * n1
        return y

    def step(self) -> tuple[float, float, float]:
        """Return the gust (u_g, v_g, w_g) for this sample (m/s) and advance one step."""
        ug = self._u
        self._u = self._a_u * ug + self._b_u * self._randn()
        vg = self._advance(self._lat, self._xv, self._randn(), self._randn())
        wg = self._advance(self._vert, self._xw, self._randn(), self._randn())
        return ug, vg, wg


def _lyap_discrete(ad: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """Steady-state covariance P = A P Aᵀ + Q (2x2, by Kronecker solve)."""
    n = ad.shape[0]
    lhs = np.eye(n * n) - np.kron(ad, ad)
    vec = np.linalg.solve(lhs, qd.reshape(-1))
    return vec.reshape(n, n)
