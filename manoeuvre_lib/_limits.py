"""Position limits and sampled rate of a deflection signal."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._errors import ManoeuvreDefinitionError

__all__ = ["clip_to_position_limit", "check_position_limit", "peak_rate_deg_s"]

_FloatArray = NDArray[np.float64]


def _times(t_s: ArrayLike) -> _FloatArray:
    return np.asarray(t_s, dtype=np.float64)


def clip_to_position_limit(deflection_deg: ArrayLike, limit_deg: float) -> _FloatArray:
    """Saturate a deflection at ``±limit_deg`` about trim (what the actuator would do).

    Parameters
    ----------
    deflection_deg : array_like
        Deflection about trim, deg.
    limit_deg : float
        Position limit, deg.

    Examples
    --------
    >>> clip_to_position_limit([-20.0, 5.0, 20.0], 15.0).tolist()
    [-15.0, 5.0, 15.0]
    """
    return np.clip(np.asarray(deflection_deg, dtype=np.float64), -limit_deg, limit_deg)


def check_position_limit(deflection_deg: ArrayLike, limit_deg: float, *, field: str = "deflection_deg") -> None:
    """Raise :class:`ManoeuvreDefinitionError` if any ``|deflection| > limit_deg``.

    A designed manoeuvre is refused rather than clipped: clipping would change its net area.

    Parameters
    ----------
    deflection_deg : array_like
        Deflection about trim, deg.
    limit_deg : float
        Position limit, deg.
    field : str
        Name used in the error message.
    """
    u = np.asarray(deflection_deg, dtype=np.float64)
    if u.size == 0:
        return
    peak = float(np.max(np.abs(u)))
    if peak > limit_deg + 1e-9:
        raise ManoeuvreDefinitionError(
            f"{field} reaches {peak:.6g} deg, beyond the position limit of {limit_deg:g} deg",
            field=field,
        )


def peak_rate_deg_s(t_s: ArrayLike, deflection_deg: ArrayLike) -> float:
    """Largest ``|Δu/Δt|`` between consecutive samples, deg/s (0 for fewer than 2 samples).

    Parameters
    ----------
    t_s : array_like, shape (n_samples,)
        Sample times, s.
    deflection_deg : array_like, shape (n_samples,)
        Deflection, deg.

    Examples
    --------
    >>> peak_rate_deg_s([0.0, 0.1, 0.2], [0.0, 3.0, 2.0])
    30.0
    """
    t = _times(t_s)
    u = np.asarray(deflection_deg, dtype=np.float64)
    if u.size < 2:
        return 0.0
    return float(np.max(np.abs(np.diff(u)) / np.diff(t)))
