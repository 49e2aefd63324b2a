"""Recovery autopilot: wings level, trim airspeed, altitude hold (the emulator's HOLD mode).

A small PD/PI law on the true state, returning deflections relative to trim. The throttle
stays at trim, so speed and altitude are held together through the pitch attitude: a
pitch-attitude inner loop (stabiliser) follows a reference made of the airspeed error and
the altitude error. Rolling: bank and roll-rate feedback on the ailerons, a yaw damper and
sideslip feedback on the rudder. During a manoeuvre the surfaces are open loop.

Example
-------
>>> from sim_bridge.model import FlexibleHapSim
>>> sim = FlexibleHapSim()
>>> ctl = RecoveryController(dt_s=sim.dt_s)
>>> state = sim.reset()
>>> ctl.command(state)
SurfaceCommand(stabiliser_deg=0.0, aileron_deg=0.0, rudder_deg=0.0)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..api import AircraftState, SurfaceCommand

__all__ = ["RecoveryGains", "RecoveryController"]

_DEG = 180.0 / math.pi


@dataclass(frozen=True)
class RecoveryGains:
    """Gains of :class:`RecoveryController` (deflection in deg per unit shown)."""

    bank_deg_per_deg: float = 1.5
    roll_rate_deg_per_deg_s: float = 1.0
    yaw_rate_deg_per_deg_s: float = 1.0
    sideslip_deg_per_deg: float = 0.5
    pitch_deg_per_deg: float = 2.0
    pitch_rate_deg_per_deg_s: float = 0.4
    speed_deg_theta_per_m_s: float = 1.5  # pitch-attitude reference per m/s of speed error
    alt_deg_theta_per_m: float = 0.08  # pitch-attitude reference per m of altitude error
    alt_integral_deg_theta_per_m_s: float = 0.01
    theta_ref_limit_deg: float = 6.0


class RecoveryController:
    """Wings-level, trim-airspeed, altitude-hold law; call :meth:`command` every ``dt_s``.

    Parameters
    ----------
    dt_s : float
        Call interval (s), used by the altitude integrator.
    v_ref_m_s : float
        Airspeed to hold (m/s), default trim 10 m/s.
    alt_ref_m : float, optional
        Altitude to hold (m); ``None`` captures the altitude at the first call after
        construction or :meth:`reset`.
    theta_trim_deg : float
        Pitch angle of the trim point in the state's convention (deg).
    limit_deg : float
        Largest deflection commanded about trim (deg) on every surface.
    gains : RecoveryGains, optional
        Controller gains.
    """

    def __init__(
        self,
        *,
        dt_s: float = 0.01,
        v_ref_m_s: float = 10.0,
        alt_ref_m: float | None = None,
        theta_trim_deg: float = 3.0,
        limit_deg: float = 10.0,
        gains: RecoveryGains | None = None,
    ) -> None:
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be > 0 s, got {dt_s}")
        if not limit_deg > 0.0:
            raise ValueError(f"limit_deg must be > 0 deg, got {limit_deg}")
        self.dt_s = float(dt_s)
        self.v_ref_m_s = float(v_ref_m_s)
        self.theta_trim_deg = float(theta_trim_deg)
        self._theta_trim_rad = math.radians(theta_trim_deg)
        self.limit_deg = float(limit_deg)
        self.gains = gains if gains is not None else RecoveryGains()
        self._alt_ref_init = alt_ref_m
        self.reset()

    def reset(self, *, alt_ref_m: float | None = None) -> None:
        """Clear the integrator; hold ``alt_ref_m`` (or capture it at the next call)."""
        self.alt_ref_m = alt_ref_m if alt_ref_m is not None else self._alt_ref_init
        self._alt_int = 0.0

    def _clip(self, value: float) -> float:
        lim = self.limit_deg
        return lim if value > lim else (-lim if value < -lim else value)

    def command(self, state: AircraftState) -> SurfaceCommand:
        """Surface command relative to trim (deg) for the true ``state``."""
        g = self.gains
        if self.alt_ref_m is None:
            self.alt_ref_m = state.alt_m
        phi = state.phi_rad * _DEG
        p, q, r = state.p_rad_s * _DEG, state.q_rad_s * _DEG, state.r_rad_s * _DEG
        beta = state.beta_rad * _DEG
        aileron = g.bank_deg_per_deg * phi + g.roll_rate_deg_per_deg_s * p
        rudder = g.yaw_rate_deg_per_deg_s * r - g.sideslip_deg_per_deg * beta
        alt_err = self.alt_ref_m - state.alt_m
        theta_ref = (
            g.speed_deg_theta_per_m_s * (state.v_tas_m_s - self.v_ref_m_s)
            + g.alt_deg_theta_per_m * alt_err
            + self._alt_int
        )
        lim = g.theta_ref_limit_deg
        saturated = abs(theta_ref) >= lim
        theta_ref = max(-lim, min(lim, theta_ref))
        if not saturated:
            self._alt_int += g.alt_integral_deg_theta_per_m_s * alt_err * self.dt_s
        theta = (state.theta_rad - self._theta_trim_rad) * _DEG
        stab = g.pitch_deg_per_deg * (theta - theta_ref) + g.pitch_rate_deg_per_deg_s * q
        return SurfaceCommand(self._clip(stab), self._clip(aileron), self._clip(rudder))

    __call__ = command
