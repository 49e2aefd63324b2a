"""Exact discretisation of x' = A x + B u and its parameter derivatives, and fast propagation.

The model is discretised once per iteration with the matrix exponential: for a first-order
hold (inputs linear between samples, the natural reading of sampled surface positions)

    x[k+1] = Φ x[k] + G0 u[k] + G1 u[k+1]

from ``expm([[A, B, 0], [0, 0, I], [0, 0, 0]] dt)``; for a zero-order hold G1 = 0 and G0 is
the usual Γ (``"zoh"``: the sample u[k] holds over the interval it starts); ``"zoh-end"`` holds
u[k+1] over the interval it ends (G0 = 0, G1 = Γ), which is how the hapgs SITL publishes its
surface positions: the deflection reported with a sample is the one the last step flew. The derivatives of Φ, G0, G1 with respect to one element of A or B are the
Fréchet derivative of the same exponential in the direction of that element
(:func:`scipy.linalg.expm_frechet`): exact, no finite-difference step to choose. The state
recursion runs on stacked right-hand sides (all sensitivities at once), one small matrix
product per sample.

Example
-------
>>> import numpy as np
>>> d = discretise(np.array([[-1.0]]), np.array([[1.0]]), 0.1, hold="zoh")
>>> round(float(d.phi[0, 0]), 6), round(float(d.g0[0, 0]), 6)
(0.904837, 0.095163)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import math

import numpy as np
from scipy.linalg import expm, expm_frechet

__all__ = ["Discrete", "discretise", "propagate", "simulate", "HOLDS"]

HOLDS = ("foh", "zoh", "zoh-end")
_BLOCKED_FROM = 64  # shorter recursions run sample by sample
# with many stacked columns each sample's product is already big enough that the loop costs
# little beyond the arithmetic, which the blocks double (measured: 1700 samples, 53 columns:
# 31 ms looped, 57 ms blocked; 1 column: 23-29 ms looped, 1.4 ms blocked)
_BLOCKED_MAX_COLUMNS = 6


@dataclass(frozen=True, eq=False)
class Discrete:
    """x[k+1] = phi x[k] + g0 u[k] + g1 u[k+1]; arrays (n, n), (n, m), (n, m)."""

    phi: np.ndarray
    g0: np.ndarray
    g1: np.ndarray


def _augmented(a: np.ndarray, b: np.ndarray, hold: str) -> np.ndarray:
    n, m = b.shape
    if hold in ("zoh", "zoh-end"):
        f = np.zeros((n + m, n + m))
        f[:n, :n], f[:n, n:] = a, b
        return f
    f = np.zeros((n + 2 * m, n + 2 * m))
    f[:n, :n], f[:n, n:n + m] = a, b
    f[n:n + m, n + m:] = np.eye(m)
    return f


def _split(e: np.ndarray, n: int, m: int, dt: float, hold: str) -> Discrete:
    if hold == "zoh":
        return Discrete(e[:n, :n], e[:n, n:n + m], np.zeros((n, m)))
    if hold == "zoh-end":
        return Discrete(e[:n, :n], np.zeros((n, m)), e[:n, n:n + m])
    gamma1, gamma2 = e[:n, n:n + m], e[:n, n + m:]
    return Discrete(e[:n, :n], gamma1 - gamma2 / dt, gamma2 / dt)


def discretise(a: np.ndarray, b: np.ndarray, dt: float, *, hold: str = "foh",
               directions: Sequence[tuple[str, int, int]] = ()) -> Discrete | tuple[Discrete, list[Discrete]]:
    """Discretise (A, B) at ``dt`` seconds; optionally the derivatives along matrix elements.

    Parameters
    ----------
    a, b : ndarray
        (n, n) and (n, m), continuous time (1/s).
    dt : float
        Sample time (s), > 0.
    hold : {"foh", "zoh", "zoh-end"}
        Input between samples: linear (first-order hold), constant from the sample that starts
        the interval (zero-order hold) or from the one that ends it.
    directions : sequence of (matrix, row, col)
        Elements of ``"A"`` or ``"B"`` (0-based) to differentiate with respect to.

    Returns
    -------
    Discrete, or (Discrete, list of Discrete)
        With ``directions``, also ∂(phi, g0, g1)/∂element for each direction.
    """
    if hold not in HOLDS:
        raise ValueError(f"hold must be one of {', '.join(HOLDS)}, got {hold!r}")
    if not dt > 0:
        raise ValueError(f"dt must be > 0 s, got {dt}")
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    n, m = b.shape
    f = _augmented(a, b, hold) * dt
    if not directions:
        return _split(expm(f), n, m, dt, hold)
    e = None
    derivs = []
    for matrix, i, j in directions:
        if matrix not in ("A", "B"):
            raise ValueError(f"directions are elements of A or B, got {matrix!r}")
        direction = np.zeros_like(f)
        direction[i, j if matrix == "A" else n + j] = dt
        if e is None:
            e, de = expm_frechet(f, direction, compute_expm=True)
        else:
            de = expm_frechet(f, direction, compute_expm=False)
        derivs.append(_split(de, n, m, dt, hold))
    return _split(e, n, m, dt, hold), derivs


def propagate(phi: np.ndarray, forcing: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """Run x[k+1] = phi x[k] + forcing[k] from x[0] = x0 for stacked right-hand sides.

    The recursion is linear and time-invariant, so for a few stacked columns (a simulation,
    the filter itself) it is evaluated in blocks of B ≈ √N samples instead of sample by
    sample: every block first runs from a zero state, all blocks at once (one product per
    step in the block); the block start states follow by the same recursion with Φ^B (one
    product per block); and each block adds Φ^(i+1) times its start state (one product).
    About 2√N Python-level steps instead of N, the same result as the plain loop to rounding.
    Many columns (the sensitivities) run the plain loop, whose per-sample product is then big
    enough to cost little beyond its arithmetic. (A modal formulation with compiled
    first-order filters was tried and was slower at these sizes, because of the
    transformations in and out.)

    Parameters
    ----------
    phi : ndarray (n, n)
    forcing : ndarray (N, n, r)
        Forcing of each of ``r`` stacked systems; ``forcing[N-1]`` is not used.
    x0 : ndarray (n, r)

    Returns
    -------
    ndarray (N, n, r)
    """
    n_samples, n, r = forcing.shape
    out = np.empty((n_samples, n, r))
    x = np.array(x0, dtype=float)
    out[0] = x
    steps = n_samples - 1
    if steps <= _BLOCKED_FROM or r > _BLOCKED_MAX_COLUMNS:
        matmul = np.matmul
        for k in range(steps):
            x = matmul(phi, x)
            x += forcing[k]
            out[k + 1] = x
        return out
    block = int(math.ceil(math.sqrt(steps)))
    n_blocks = int(math.ceil(steps / block))
    width = n_blocks * r
    # layout (step in block, state, block and column): each step of all blocks is one product
    f = np.zeros((n_blocks * block, n, r))
    f[:steps] = forcing[:steps]
    f = f.reshape(n_blocks, block, n, r).transpose(1, 2, 0, 3).reshape(block, n, width)
    local = np.empty_like(f)  # each block from a zero state
    acc = f[0].copy()
    local[0] = acc
    for i in range(1, block):
        acc = phi @ acc
        acc += f[i]
        local[i] = acc
    powers = np.empty((block, n, n))
    powers[0] = phi
    for i in range(1, block):
        powers[i] = phi @ powers[i - 1]
    ends = local[-1].reshape(n, n_blocks, r)
    starts = np.empty((n, n_blocks, r))
    starts[:, 0] = x
    for b in range(1, n_blocks):
        starts[:, b] = powers[-1] @ starts[:, b - 1] + ends[:, b - 1]
    local += (powers.reshape(block * n, n) @ starts.reshape(n, width)).reshape(block, n, width)
    full = local.reshape(block, n, n_blocks, r).transpose(2, 0, 1, 3).reshape(n_blocks * block, n, r)
    out[1:] = full[:steps]
    return out


def simulate(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, u: np.ndarray, dt: float, *,
             x0: np.ndarray | None = None, hold: str = "foh") -> tuple[np.ndarray, np.ndarray]:
    """States and outputs of the linear model for one input history.

    Parameters
    ----------
    a, b, c, d : ndarray
        Model matrices.
    u : ndarray (N, m)
        Inputs at the sample times.
    dt : float
        Sample time (s).
    x0 : ndarray (n,), optional
        Initial state (default zero: trim).
    hold : {"foh", "zoh", "zoh-end"}

    Returns
    -------
    x : ndarray (N, n)
    y : ndarray (N, p)
    """
    disc = discretise(a, b, dt, hold=hold)
    assert isinstance(disc, Discrete)
    u = np.asarray(u, dtype=float)
    forcing = u @ disc.g0.T
    forcing[:-1] += u[1:] @ disc.g1.T
    x_init = np.zeros(a.shape[0]) if x0 is None else np.asarray(x0, dtype=float)
    x = propagate(disc.phi, forcing[:, :, None], x_init[:, None])[:, :, 0]
    return x, x @ np.asarray(c).T + u @ np.asarray(d).T
