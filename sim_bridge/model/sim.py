"""The SITL aircraft: :class:`FlexibleHapSim` implements :class:`sim_bridge.api.Simulator`."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from types import MappingProxyType

from ..api import AircraftState, ArraySpec, SurfaceCommand
from .dynamics import Dynamics
from .loads import LoadModel
from .params import AircraftParams, default_params
from .sensors import SensorModel, build_channel_map
from .turbulence import DrydenTurbulence

__all__ = ["FlexibleHapSim"]

_DEG = math.pi / 180.0
_MAX_SUBSTEP_S = 0.01


class FlexibleHapSim:
    """Non-linear flexible HAP-alpha at the 100 m / 10 m/s trim point, stepped at ``dt_s``.

    Parameters
    ----------
    dt_s : float
        Step of simulated time (s); steps longer than 10 ms are sub-stepped.
    seed : int
        Seed for turbulence and sensor noise/bias (same seed, same run).
    turbulence : bool
        Light Dryden turbulence (σ_w = ``turbulence_sigma_w_m_s``) on or off.
    params : AircraftParams, optional
        Aircraft data; default :func:`~sim_bridge.model.params.default_params`.
    sensor_noise : bool
        Noise and bias on the measured channels of :meth:`sensors`.
    turbulence_sigma_w_m_s : float
        Vertical gust intensity (m/s) when ``turbulence`` is on.

    Examples
    --------
    >>> from sim_bridge.api import SurfaceCommand
    >>> sim = FlexibleHapSim()
    >>> round(sim.reset().v_tas_m_s, 3)
    10.0
    >>> s = sim.step(SurfaceCommand(aileron_deg=10.0))
    >>> round(s.surfaces.aileron_deg, 2)  # 30 °/s rate limit: 0.3° per 10 ms step
    0.3
    """

    def __init__(
        self,
        *,
        dt_s: float = 0.01,
        seed: int = 0,
        turbulence: bool = False,
        params: AircraftParams | None = None,
        sensor_noise: bool = True,
        turbulence_sigma_w_m_s: float = 0.3,
    ) -> None:
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be > 0 s, got {dt_s}")
        self.dt_s = float(dt_s)
        self.seed = int(seed)
        self.turbulence = bool(turbulence)
        self.params = params if params is not None else default_params()
        self.sensor_noise = bool(sensor_noise)
        self._sigma_w = float(turbulence_sigma_w_m_s)
        self._dyn = Dynamics(self.params)
        self._loads = LoadModel(self.params)
        self._n_sub = max(1, math.ceil(self.dt_s / _MAX_SUBSTEP_S - 1e-9))
        self._h = self.dt_s / self._n_sub
        p = self.params
        self._rate = p.rate_limit_deg_s * self.dt_s
        self._limits = (p.stab_limit_deg, p.aileron_limit_deg, p.rudder_limit_deg)
        self._alpha_trim = p.alpha_trim_deg * _DEG
        self._channel_map = build_channel_map()
        self.reset()

    # ------------------------------------------------------------------ Simulator API
    def reset(self) -> AircraftState:
        """Return to the trim point (100 m, V_TAS 10 m/s, wings level, surfaces at trim), t = 0."""
        self._x = self._dyn.trim_state()
        self._t = 0.0
        self._k = 0
        self._act = [0.0, 0.0, 0.0]
        self._cmd = [0.0, 0.0, 0.0]
        self._gust = (0.0, 0.0, 0.0)
        self._turb = (
            DrydenTurbulence(
                self.dt_s, self.params.v_trim_m_s, self.params.alt_trim_m,
                sigma_w_m_s=self._sigma_w, seed=self.seed,
            )
            if self.turbulence
            else None
        )
        self._sensors = SensorModel(self.params, seed=self.seed, noise=self.sensor_noise)
        self._evaluate_outputs()
        return self._state

    def step(self, command: SurfaceCommand) -> AircraftState:
        """Advance ``dt_s``: actuators (rate, position limits) then the equations of motion."""
        cmd = (command.stabiliser_deg, command.aileron_deg, command.rudder_deg)
        act = self._act
        rate = self._rate
        for i in range(3):
            lim = self._limits[i]
            c = cmd[i]
            if c != c:  # NaN: hold the current position
                c = act[i]
            c = lim if c > lim else (-lim if c < -lim else c)
            self._cmd[i] = c
            d = c - act[i]
            act[i] = act[i] + (rate if d > rate else (-rate if d < -rate else d))
        de, da, dr = act[0] * _DEG, act[1] * _DEG, act[2] * _DEG
        if self._turb is not None:
            self._gust = self._turb.step()
        ug, vg, wg = self._gust
        x = self._x
        h = self._h
        f = self._dyn.deriv
        n = len(x)
        inputs = (de, da, dr, ug, vg, wg)
        # the output evaluation of the last step is this step's k1 when nothing changed
        k1 = self._xdot if inputs == self._xdot_inputs else None
        for _ in range(self._n_sub):
            if k1 is None:
                k1 = f(x, de, da, dr, ug, vg, wg)
            xp = [x[i] + h * k1[i] for i in range(n)]
            k2 = f(xp, de, da, dr, ug, vg, wg)
            hh = 0.5 * h
            x = [x[i] + hh * (k1[i] + k2[i]) for i in range(n)]
            k1 = None
        for i in (6, 8):  # bank and heading in (-π, π]
            ang = x[i]
            if ang > math.pi or ang <= -math.pi:
                x[i] = math.pi - (math.pi - ang) % (2.0 * math.pi)
        self._x = x
        self._k += 1
        self._t = self._k * self.dt_s
        self._evaluate_outputs()
        return self._state

    @property
    def state(self) -> AircraftState:
        """The current true state."""
        return self._state

    def sensors(self) -> Mapping[str, float]:
        """Measured channels at the current state (noise and bias unless ``sensor_noise=False``)."""
        act = self._act
        exact = self._sensors.exact(
            self._x,
            self._aux,
            cmd_deg=tuple(self._cmd),
            act_deg=tuple(act),
            loads=self._load_values,
            ratios=self._load_ratio,
        )
        return self._sensors.measure(exact)

    def channel_map(self) -> Sequence[ArraySpec]:
        """The DEBUG_FLOAT_ARRAY arrays and channels of docs/protocol.md "Channel map"."""
        return self._channel_map

    # ------------------------------------------------------------------ extras
    @property
    def gust_m_s(self) -> tuple[float, float, float]:
        """Gust velocity of the current step in body axes (m/s); zeros without turbulence."""
        return self._gust

    @property
    def loads_n_m(self) -> Mapping[str, float]:
        """Monitoring-station loads at the current state (N·m)."""
        return MappingProxyType(self._load_values)

    # ------------------------------------------------------------------ internals
    def _evaluate_outputs(self) -> None:
        x = self._x
        act = self._act
        de, da, dr = act[0] * _DEG, act[1] * _DEG, act[2] * _DEG
        ug, vg, wg = self._gust
        self._xdot = self._dyn.deriv(x, de, da, dr, ug, vg, wg)
        self._xdot_inputs = (de, da, dr, ug, vg, wg)
        aux = self._dyn.aux
        self._aux = aux
        loads = self._loads.loads(x, aux, de, da, dr)
        self._load_values = loads
        self._load_ratio = self._loads.ratios(loads)
        self._state = AircraftState(
            t_s=self._t,
            v_tas_m_s=aux[0],
            alpha_rad=aux[1] + self._alpha_trim,
            beta_rad=aux[2],
            p_rad_s=x[3],
            q_rad_s=x[4],
            r_rad_s=x[5],
            phi_rad=x[6],
            theta_rad=x[7] + self._alpha_trim,
            psi_rad=x[8],
            north_m=x[9],
            east_m=x[10],
            alt_m=self.params.alt_trim_m - x[11],
            eta=(x[12], x[14], x[16]),
            eta_dot=(x[13], x[15], x[17]),
            nz=-aux[6] / self.params.g_m_s2,
            ax_m_s2=aux[4],
            ay_m_s2=aux[5],
            az_m_s2=aux[6],
            surfaces=SurfaceCommand(act[0], act[1], act[2]),
            load_ratio=MappingProxyType(self._load_ratio),
            stalled=aux[13] > 0.5,
        )
