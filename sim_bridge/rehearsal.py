"""Rehearse a manoeuvre table on the SITL aircraft in lockstep and report the peaks.

A rehearsal starts at trim, plays the table sample-exact (one table row per model step,
deflections relative to trim, open loop as in the paper), then holds trim for
``settle_s`` and returns the time histories and the peaks a test director checks.

Peak conventions (``RehearsalResult.peaks``):

- ``v_tas_min_m_s``, ``v_tas_max_m_s``: absolute true airspeed.
- ``beta_max_deg, p_max_deg_s, q_max_deg_s, r_max_deg_s, phi_max_deg``: largest magnitude
  (all are zero at trim).
- ``alpha_max_deg``, ``theta_max_deg``: largest magnitude of the deviation from trim
  (their trim values are the fuselage datum angle, not zero).
- ``nz_min``, ``nz_max``: vertical load factor at the c.g. (1 in trimmed level flight).
- ``load_ratio_max``: largest |load − 1 g load| / target over all monitoring stations.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Protocol

import numpy as np

from .api import SurfaceCommand
from .model import AircraftParams, FlexibleHapSim

__all__ = ["PEAK_KEYS", "RehearsalResult", "TableLike", "rehearse", "peaks_of"]

PEAK_KEYS = (
    "v_tas_min_m_s",
    "v_tas_max_m_s",
    "alpha_max_deg",
    "beta_max_deg",
    "p_max_deg_s",
    "q_max_deg_s",
    "r_max_deg_s",
    "phi_max_deg",
    "theta_max_deg",
    "nz_min",
    "nz_max",
    "load_ratio_max",
)


class TableLike(Protocol):
    """What :func:`rehearse` needs of a table (``manoeuvre_lib.Table`` has it)."""

    rate_hz: float
    stabiliser_deg: Any
    aileron_deg: Any
    rudder_deg: Any


@dataclass(frozen=True, eq=False)
class RehearsalResult:
    """Time histories (one sample per model step, first sample = trim at t = 0) and peaks.

    Arrays have shape ``(n,)`` except ``eta`` ``(n, 3)`` and ``surfaces_deg`` ``(n, 3)``
    (actual stabiliser, aileron, rudder deflection relative to trim). Angles in degrees,
    rates in deg/s, ``alpha_deg``/``theta_deg`` are absolute (fuselage datum).
    """

    manoeuvre_id: str
    rate_hz: float
    input_samples: int
    peaks: Mapping[str, float]
    t_s: np.ndarray
    v_tas_m_s: np.ndarray
    alpha_deg: np.ndarray
    beta_deg: np.ndarray
    p_deg_s: np.ndarray
    q_deg_s: np.ndarray
    r_deg_s: np.ndarray
    phi_deg: np.ndarray
    theta_deg: np.ndarray
    psi_deg: np.ndarray
    alt_m: np.ndarray
    nz: np.ndarray
    eta: np.ndarray
    load_ratio_max: np.ndarray
    surfaces_deg: np.ndarray
    stalled: np.ndarray


def peaks_of(
    *,
    v_tas_m_s: np.ndarray,
    alpha_deg: np.ndarray,
    beta_deg: np.ndarray,
    p_deg_s: np.ndarray,
    q_deg_s: np.ndarray,
    r_deg_s: np.ndarray,
    phi_deg: np.ndarray,
    theta_deg: np.ndarray,
    nz: np.ndarray,
    load_ratio_max: np.ndarray,
    alpha_trim_deg: float,
    theta_trim_deg: float,
) -> dict[str, float]:
    """The peak dictionary (keys :data:`PEAK_KEYS`) of time histories (conventions above)."""
    return {
        "v_tas_min_m_s": float(v_tas_m_s.min()),
        "v_tas_max_m_s": float(v_tas_m_s.max()),
        "alpha_max_deg": float(np.abs(alpha_deg - alpha_trim_deg).max()),
        "beta_max_deg": float(np.abs(beta_deg).max()),
        "p_max_deg_s": float(np.abs(p_deg_s).max()),
        "q_max_deg_s": float(np.abs(q_deg_s).max()),
        "r_max_deg_s": float(np.abs(r_deg_s).max()),
        "phi_max_deg": float(np.abs(phi_deg).max()),
        "theta_max_deg": float(np.abs(theta_deg - theta_trim_deg).max()),
        "nz_min": float(nz.min()),
        "nz_max": float(nz.max()),
        "load_ratio_max": float(load_ratio_max.max()),
    }


def rehearse(
    table: TableLike,
    *,
    turbulence: bool = False,
    seed: int = 0,
    settle_s: float = 10.0,
    params: AircraftParams | None = None,
) -> RehearsalResult:
    """Fly ``table`` on :class:`~sim_bridge.model.FlexibleHapSim` from trim, in lockstep.

    Parameters
    ----------
    table : TableLike
        Rows of deflections relative to trim (deg) at ``table.rate_hz``; the model steps at
        ``1 / rate_hz`` so every row is applied for exactly one step.
    turbulence : bool
        Light Dryden turbulence (seeded by ``seed``); calm air by default.
    seed : int
        Seed of turbulence and sensor noise.
    settle_s : float
        Trim held after the last row (s), >= 0.
    params : AircraftParams, optional
        Aircraft data (default: the calibrated SITL).

    Returns
    -------
    RehearsalResult
        Time histories and ``peaks`` (keys :data:`PEAK_KEYS`).
    """
    rate_hz = float(table.rate_hz)
    if not (rate_hz > 0.0 and math.isfinite(rate_hz)):
        raise ValueError(f"table.rate_hz must be a positive number, got {rate_hz}")
    if not settle_s >= 0.0:
        raise ValueError(f"settle_s must be >= 0 s, got {settle_s}")
    cols = [np.asarray(getattr(table, n), dtype=float) for n in
            ("stabiliser_deg", "aileron_deg", "rudder_deg")]
    n_in = len(cols[0])
    if any(len(c) != n_in for c in cols):
        raise ValueError("table columns stabiliser_deg, aileron_deg, rudder_deg differ in length")
    sim = FlexibleHapSim(dt_s=1.0 / rate_hz, seed=seed, turbulence=turbulence, params=params,
                         sensor_noise=False)
    n_settle = int(round(settle_s * rate_hz))
    n = 1 + n_in + n_settle
    hist = np.empty((n, 19))
    state = sim.reset()
    rows = np.column_stack(cols).tolist()
    trim = SurfaceCommand()

    def record(i: int, s) -> None:
        hist[i, :12] = (
            s.t_s, s.v_tas_m_s, s.alpha_rad, s.beta_rad, s.p_rad_s, s.q_rad_s, s.r_rad_s,
            s.phi_rad, s.theta_rad, s.psi_rad, s.alt_m, s.nz,
        )
        hist[i, 12:15] = s.eta
        hist[i, 15] = max(s.load_ratio.values())
        hist[i, 16:19] = (s.surfaces.stabiliser_deg, s.surfaces.aileron_deg, s.surfaces.rudder_deg)

    stalled = np.zeros(n, dtype=bool)
    record(0, state)
    for i, (de, da, dr) in enumerate(rows, start=1):
        state = sim.step(SurfaceCommand(de, da, dr))
        record(i, state)
        stalled[i] = state.stalled
    for i in range(1 + n_in, n):
        state = sim.step(trim)
        record(i, state)
        stalled[i] = state.stalled
    deg = np.degrees
    alpha_trim = sim.params.alpha_trim_deg
    series = {
        "v_tas_m_s": hist[:, 1].copy(),
        "alpha_deg": deg(hist[:, 2]),
        "beta_deg": deg(hist[:, 3]),
        "p_deg_s": deg(hist[:, 4]),
        "q_deg_s": deg(hist[:, 5]),
        "r_deg_s": deg(hist[:, 6]),
        "phi_deg": deg(hist[:, 7]),
        "theta_deg": deg(hist[:, 8]),
        "nz": hist[:, 11].copy(),
        "load_ratio_max": hist[:, 15].copy(),
    }
    peaks = peaks_of(**series, alpha_trim_deg=alpha_trim, theta_trim_deg=alpha_trim)
    return RehearsalResult(
        manoeuvre_id=str(getattr(table, "manoeuvre_id", "") or ""),
        rate_hz=rate_hz,
        input_samples=n_in,
        peaks=MappingProxyType(peaks),
        t_s=hist[:, 0].copy(),
        psi_deg=deg(hist[:, 9]),
        alt_m=hist[:, 10].copy(),
        eta=hist[:, 12:15].copy(),
        surfaces_deg=hist[:, 16:19].copy(),
        stalled=stalled,
        **series,
    )
