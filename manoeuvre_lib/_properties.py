"""Properties of a signal: duration, net area, peaks and excitation spectrum."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ._design import Signal

__all__ = ["SignalProperties", "signal_properties", "excitation_spectrum", "DEFAULT_BANDS_HZ"]

#: Band edges of :attr:`SignalProperties.band_energy`, Hz (the last band runs to Nyquist).
#: Roughly octave-wide bands with no catalogue frequency on an edge: below 0.1 Hz airspeed
#: drift and phugoid; 0.1-0.3 Hz the long multisteps and the sweep start (0.2 Hz); 0.3-0.7 Hz
#: the short multisteps and rigid-body responses (0.5 Hz is the paper's flight-shape blending
#: cutoff); 0.7-1.5 Hz the 1 Hz aileron sine and the lowest structural modes; 1.5-3, 3-6 and
#: 6-10 Hz the structural modes only the sweeps reach; above 10 Hz beyond every input.
DEFAULT_BANDS_HZ = (0.0, 0.1, 0.3, 0.7, 1.5, 3.0, 6.0, 10.0)
_NONZERO_DEG = 1e-12


@dataclass(frozen=True)
class SignalProperties:
    """Summary numbers of a signal.

    Attributes
    ----------
    duration_s : float
        Time the input is away from trim, s: from the first to the last non-zero sample,
        each held one interval.
    net_area_deg_s : float
        ``∫u dt = Σ u·dt``, deg·s.
    peak_deg : float
        Largest ``|u|``, deg.
    peak_rate_deg_s : float
        Largest sample-to-sample ``|Δu/Δt|``, deg/s.
    band_energy : tuple of (f_lo_hz, f_hi_hz, fraction)
        Fraction of the signal energy ``∫u² dt`` in each frequency band; fractions sum to 1.
    """

    duration_s: float
    net_area_deg_s: float
    peak_deg: float
    peak_rate_deg_s: float
    band_energy: tuple[tuple[float, float, float], ...]


def excitation_spectrum(
    signal: Signal, *, min_resolution_hz: float = 0.005
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """One-sided energy spectral density of a signal.

    ``E(f) = 2 |dt · FFT(u)|²`` (``E(0)`` and ``E(f_Nyquist)`` not doubled), zero-padded so
    the bins are at most ``min_resolution_hz`` apart. ``Σ E · df = Σ u² dt`` (Parseval).

    Parameters
    ----------
    signal : Signal
    min_resolution_hz : float
        Largest bin spacing wanted, Hz.

    Returns
    -------
    frequency_hz : ndarray, shape (n_bins,)
    energy_density_deg2_s_per_hz : ndarray, shape (n_bins,)
    """
    u = signal.deflection_deg
    dt = signal.dt_s
    n_fft = max(u.size, int(math.ceil(signal.rate_hz / min_resolution_hz)), 2)
    n_fft = 1 << (n_fft - 1).bit_length()
    spectrum = np.fft.rfft(u, n=n_fft) * dt
    density = np.asarray(np.abs(spectrum) ** 2, dtype=np.float64)
    density[1:] *= 2.0
    if n_fft % 2 == 0:
        density[-1] /= 2.0
    return np.asarray(np.fft.rfftfreq(n_fft, dt), dtype=np.float64), density


def signal_properties(signal: Signal, *, bands_hz: tuple[float, ...] = DEFAULT_BANDS_HZ) -> SignalProperties:
    """Duration, net area, peak deflection, peak rate and band energies of a signal.

    Parameters
    ----------
    signal : Signal
    bands_hz : tuple of float
        Increasing band edges, Hz; the last band runs from the last edge to Nyquist.

    Returns
    -------
    SignalProperties

    Examples
    --------
    >>> import numpy as np
    >>> s = Signal(np.arange(5) / 10.0, [0.0, 2.0, -2.0, 0.0, 0.0], 10.0)
    >>> p = signal_properties(s)
    >>> round(p.duration_s, 6), p.net_area_deg_s, p.peak_deg, round(p.peak_rate_deg_s, 6)
    (0.2, 0.0, 2.0, 40.0)
    """
    u = signal.deflection_deg
    dt = signal.dt_s
    moving = np.flatnonzero(np.abs(u) > _NONZERO_DEG)
    duration_s = float((moving[-1] - moving[0] + 1) * dt) if moving.size else 0.0
    rates = np.abs(np.diff(u)) / dt if u.size > 1 else np.zeros(1)
    frequency, density = excitation_spectrum(signal)
    total = float(np.sum(density))
    nyquist = signal.rate_hz / 2.0
    edges = [e for e in bands_hz if e < nyquist] + [nyquist]
    bands = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        last = hi == nyquist
        in_band = (frequency >= lo) & ((frequency <= hi) if last else (frequency < hi))
        fraction = float(np.sum(density[in_band]) / total) if total > 0 else 0.0
        bands.append((float(lo), float(hi), fraction))
    return SignalProperties(
        duration_s=duration_s,
        net_area_deg_s=float(np.sum(u) * dt),
        peak_deg=float(np.max(np.abs(u))) if u.size else 0.0,
        peak_rate_deg_s=float(np.max(rates)),
        band_energy=tuple(bands),
    )
