"""Signal primitives: pure numpy functions, degrees and seconds in, degrees out.

This module gathers them from ``_multistep``, ``_oscillation`` and ``_limits``.

Every function takes the sample times ``t_s`` (shape ``(n_samples,)``, seconds) and returns
the deflection about trim at those instants (point samples, degrees). The sign argument
``first_sign`` is +1 for a first positive deflection ("first down" / "first left" in the
LN 9300 convention) and -1 for the mirror image.

Two rate limiters keep the net area and the centre of the ideal input:

* :func:`centred_ramp_limit` for multisteps: every jump of the ideal becomes a ramp at the
  rate limit *centred on the ideal switching time*, so the area lost before the switch is
  gained after it and ``∫u dt`` is unchanged.
* :func:`rate_limited_oscillation` for sines and sweeps: wherever the local peak rate
  ``A·ω`` would exceed the limit, the local amplitude is reduced to ``R/ω``. The oscillation
  stays centred on trim with its phase and frequency unchanged (a slew-rate limiter would
  instead produce a lagging triangle wave).
"""

from __future__ import annotations

from ._limits import check_position_limit, clip_to_position_limit, peak_rate_deg_s
from ._multistep import centred_ramp_limit, multistep_deg, multistep_levels
from ._oscillation import (
    FLIGHT_TEST_C1,
    FLIGHT_TEST_C2,
    SWEEP_LAWS,
    rate_limited_oscillation,
    sine_deg,
    sweep_deg,
    sweep_end_s,
    sweep_frequency_hz,
    sweep_phase_rad,
)

__all__ = [
    "FLIGHT_TEST_C1",
    "FLIGHT_TEST_C2",
    "SWEEP_LAWS",
    "multistep_levels",
    "multistep_deg",
    "sine_deg",
    "sweep_frequency_hz",
    "sweep_phase_rad",
    "sweep_end_s",
    "sweep_deg",
    "centred_ramp_limit",
    "rate_limited_oscillation",
    "clip_to_position_limit",
    "check_position_limit",
    "peak_rate_deg_s",
]
