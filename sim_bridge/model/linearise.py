"""Numerical linearisation of the non-linear SITL in the paper's 14 states (Eq. 9).

Used to check that the SITL and :func:`~sim_bridge.model.linear.linear_model` agree at trim
and to read the SITL's eigenvalues. Central differences, pure numpy.
"""

from __future__ import annotations

import math

import numpy as np

from .dynamics import N_STATES, Dynamics
from .params import AircraftParams, default_params

__all__ = ["linearise_sitl"]


def _full_state(x14: np.ndarray, v0: float) -> list[float]:
    vv, alpha, beta = v0 + x14[0], x14[1], x14[2]
    x = [0.0] * N_STATES
    x[0] = vv * math.cos(alpha) * math.cos(beta)
    x[1] = vv * math.sin(beta)
    x[2] = vv * math.sin(alpha) * math.cos(beta)
    x[3], x[4], x[5], x[6], x[7] = x14[3], x14[4], x14[5], x14[6], x14[7]
    x[12], x[13], x[14], x[15], x[16], x[17] = x14[8:14]
    return x


def _rhs(dyn: Dynamics, x14: np.ndarray, u3: np.ndarray) -> np.ndarray:
    x = _full_state(x14, dyn.v0)
    xd = dyn.deriv(x, float(u3[0]), float(u3[1]), float(u3[2]))
    u, v, w = x[0], x[1], x[2]
    ud, vd, wd = xd[0], xd[1], xd[2]
    vv = math.sqrt(u * u + v * v + w * w)
    vdot = (u * ud + v * vd + w * wd) / vv
    adot = (u * wd - w * ud) / (u * u + w * w)
    bdot = (vv * vd - v * vdot) / (vv * vv * math.cos(math.asin(v / vv)))
    aux = dyn.aux
    g = dyn.g
    phi, th = x[6], x[7]
    acc = (aux[4] - g * math.sin(th), aux[5] + g * math.cos(th) * math.sin(phi),
           aux[6] + g * math.cos(th) * math.cos(phi))
    return np.array([vdot, adot, bdot, xd[3], xd[4], xd[5], xd[6], xd[7],
                     xd[12], xd[13], xd[14], xd[15], xd[16], xd[17], *acc])


def linearise_sitl(params: AircraftParams | None = None, *, eps: float = 1e-6):
    """Return (A, B, C, D) of the SITL at trim by central differences.

    C and D cover the 17 outputs (states and the kinematic accelerations a_x, a_y, a_z).
    """
    dyn = Dynamics(params if params is not None else default_params())
    x0 = np.zeros(14)
    u0 = np.zeros(3)
    base = _rhs(dyn, x0, u0)
    a = np.zeros((14, 14))
    c = np.zeros((17, 14))
    for j in range(14):
        dx = np.zeros(14)
        dx[j] = eps
        col = (_rhs(dyn, x0 + dx, u0) - _rhs(dyn, x0 - dx, u0)) / (2 * eps)
        a[:, j] = col[:14]
        c[14:, j] = col[14:]
    c[:14, :14] = np.eye(14)
    b = np.zeros((14, 3))
    d = np.zeros((17, 3))
    for j in range(3):
        du = np.zeros(3)
        du[j] = eps
        col = (_rhs(dyn, x0, u0 + du) - _rhs(dyn, x0, u0 - du)) / (2 * eps)
        b[:, j] = col[:14]
        d[14:, j] = col[14:]
    del base
    return a, b, c, d
