"""Interface between the flight model (``sim_bridge.model``) and its users.

The autopilot emulator, the rehearsal runner and the tests drive the aircraft only through
:class:`Simulator`; they never reach into the model's matrices. All values SI unless the
name carries a unit; deflections are degrees relative to trim (LN 9300 sign convention).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

__all__ = ["SurfaceCommand", "AircraftState", "ChannelSpec", "ArraySpec", "Simulator", "TRIM"]


@dataclass(frozen=True, slots=True)
class SurfaceCommand:
    """Control-surface deflections relative to trim, degrees."""

    stabiliser_deg: float = 0.0
    aileron_deg: float = 0.0
    rudder_deg: float = 0.0


TRIM = SurfaceCommand()


@dataclass(frozen=True, slots=True)
class AircraftState:
    """True (noise-free) state of the simulated aircraft at time ``t_s``.

    Angles in rad, rates in rad/s, position in metres from the start point (NED origin),
    ``alt_m`` above mean sea level. ``nz`` is the vertical load factor at the c.g.
    (1.0 in trimmed level flight). ``ax_m_s2, ay_m_s2, az_m_s2`` are the specific forces at
    the c.g. in body axes (az ≈ −9.81 in level flight). ``eta``/``eta_dot`` are the three
    modal coordinates of Eq. (9). ``surfaces`` is the actual actuator position.
    ``load_ratio`` maps monitoring-station name → |load − 1 g load| / target load.
    """

    t_s: float
    v_tas_m_s: float
    alpha_rad: float
    beta_rad: float
    p_rad_s: float
    q_rad_s: float
    r_rad_s: float
    phi_rad: float
    theta_rad: float
    psi_rad: float
    north_m: float
    east_m: float
    alt_m: float
    eta: tuple[float, float, float]
    eta_dot: tuple[float, float, float]
    nz: float
    ax_m_s2: float
    ay_m_s2: float
    az_m_s2: float
    surfaces: SurfaceCommand
    load_ratio: Mapping[str, float]
    stalled: bool = False


@dataclass(frozen=True, slots=True)
class ChannelSpec:
    """One engineering channel inside a ``DEBUG_FLOAT_ARRAY`` array (see docs/protocol.md)."""

    index: int
    name: str
    unit: str
    location_m: tuple[float, float, float]
    description: str


@dataclass(frozen=True, slots=True)
class ArraySpec:
    """One ``DEBUG_FLOAT_ARRAY`` array: id, name and channels."""

    array_id: int
    name: str
    channels: Sequence[ChannelSpec]


class Simulator(Protocol):
    """A steppable aircraft. ``step`` advances exactly ``dt_s`` of simulated time."""

    dt_s: float

    def reset(self) -> AircraftState:
        """Return to the trim point (100 m, V_TAS 10 m/s, wings level) at t = 0."""

    def step(self, command: SurfaceCommand) -> AircraftState:
        """Apply ``command`` through the actuators (rate and position limits) for one step."""

    @property
    def state(self) -> AircraftState:
        """The current true state."""

    def sensors(self) -> Mapping[str, float]:
        """Measured channels (with noise and bias), keyed by the channel-map names."""

    def channel_map(self) -> Sequence[ArraySpec]:
        """The arrays and channels this vehicle publishes."""
