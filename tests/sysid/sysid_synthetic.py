"""Synthetic flight data of a known linear model: the card's real inputs through the model itself."""

from __future__ import annotations

import numpy as np

from manoeuvre_lib import load_catalogue, render_table
from sysid.data import ManoeuvreData
from sysid.simulate import simulate
from sysid.structure import ModelStructure

OUTPUTS = ("V_TAS", "alpha", "beta", "p", "q", "r", "Phi", "Theta", "a_x", "a_y", "a_z")
# white measurement noise per output (SI), of the order of the SITL's sensors
NOISE_STD = np.array([0.05, 0.0017, 0.0017, 0.0005, 0.0005, 0.0005, 0.002, 0.002, 0.02, 0.02, 0.02])
_CATALOGUE = load_catalogue()


def card_inputs(ids, *, pre_s: float = 0.5, free_s: float = 3.0) -> list[tuple[str, np.ndarray]]:
    """(id, u (N, 3) rad) of catalogue manoeuvres at 100 Hz with trim before and after."""
    out = []
    for mid in ids:
        table = render_table(_CATALOGUE[mid].spec, rate_hz=100.0)
        u = np.radians(np.column_stack([table.stabiliser_deg, table.aileron_deg, table.rudder_deg]))
        out.append((mid, np.vstack([np.zeros((int(pre_s * 100), 3)), u, np.zeros((int(free_s * 100), 3))])))
    return out


def synthetic_card(truth: ModelStructure, ids, *, seed: int | None = None, pre_s: float = 0.5,
                   free_s: float = 3.0, outputs=OUTPUTS, hold: str = "foh") -> list[ManoeuvreData]:
    """Manoeuvres flown by ``truth`` (from trim), with white noise of NOISE_STD when ``seed`` is given."""
    rng = None if seed is None else np.random.default_rng(seed)
    idx = [truth.output_index(o) for o in outputs]
    std = NOISE_STD[[OUTPUTS.index(o) for o in outputs]]
    data = []
    for mid, u in card_inputs(ids, pre_s=pre_s, free_s=free_s):
        _x, y = simulate(truth.A, truth.B, truth.C, truth.D, u, 0.01, hold=hold)
        z = y[:, idx]
        if rng is not None:
            z = z + std * rng.standard_normal(z.shape)
        data.append(ManoeuvreData(mid, np.arange(len(u)) * 0.01, u, z, outputs))
    return data


#: white process noise of the SITL's light Dryden turbulence on the air-relative states, per √s:
#: the high-frequency asymptotes of u̇_g, ẇ_g/V, v̇_g/V (q = 2σ_u²V/L_u, 3σ_w²/(L_w V), 3σ_v²/(L_v V))
GUST_PROCESS_STD = {"V_TAS": 0.113, "alpha": 0.0164, "beta": 0.0138}


def _process_noise_covariance(a: np.ndarray, intensity: np.ndarray, dt: float) -> np.ndarray:
    """∫₀^dt e^{Aτ} Qc e^{Aᵀτ} dτ by Van Loan's exponential (written here, independent of sysid.riccati)."""
    from scipy.linalg import expm

    n = a.shape[0]
    block = np.zeros((2 * n, 2 * n))
    block[:n, :n], block[:n, n:], block[n:, n:] = -a, intensity, a.T
    e = expm(block * dt)
    return e[n:, n:].T @ e[:n, n:]


def synthetic_card_with_process_noise(truth: ModelStructure, ids, *, seed: int, pre_s: float = 0.5,
                                      free_s: float = 3.0, outputs=OUTPUTS, hold: str = "zoh-end",
                                      process_std=GUST_PROCESS_STD, noise_std=NOISE_STD,
                                      input_map=None) -> list[ManoeuvreData]:
    """Manoeuvres flown by ``truth`` from trim with white process noise on some states and white measurement noise.

    ``input_map`` (optional) turns the recorded deflections into the ones the "aircraft" flies
    (a saturation, say); the data carry the recorded ones, as a flight would.
    """
    from sysid.simulate import discretise

    rng = np.random.default_rng(seed)
    idx = [truth.output_index(o) for o in outputs]
    std = np.asarray(noise_std)[[OUTPUTS.index(o) for o in outputs]]
    n = truth.A.shape[0]
    intensity = np.zeros((n, n))
    for state, value in process_std.items():
        i = truth.state_index(state)
        intensity[i, i] = value**2
    disc = discretise(truth.A, truth.B, 0.01, hold=hold)
    q = _process_noise_covariance(truth.A, intensity, 0.01)
    lam, vec = np.linalg.eigh(0.5 * (q + q.T))
    q_chol = vec * np.sqrt(np.maximum(lam, 0.0))[None, :]  # q = q_chol q_cholᵀ (q is only semi-definite)
    data = []
    for mid, u in card_inputs(ids, pre_s=pre_s, free_s=free_s):
        flown = u if input_map is None else input_map(u)
        x = np.zeros((len(u), n))
        for k in range(len(u) - 1):
            x[k + 1] = disc.phi @ x[k] + disc.g0 @ flown[k] + disc.g1 @ flown[k + 1] + q_chol @ rng.standard_normal(n)
        y = x @ truth.C.T + flown @ truth.D.T
        z = y[:, idx] + std * rng.standard_normal((len(u), len(idx)))
        data.append(ManoeuvreData(mid, np.arange(len(u)) * 0.01, u, z, outputs))
    return data
