"""STAND-IN aircraft for protocol development only (used until/unless sim_bridge.model exists).

A first-order point-mass toy, NOT the flight model: the final tests run against
``sim_bridge.model.FlexibleHapSim``; this only lets the protocol tests run when the model
package is missing.
"""

from __future__ import annotations

import math

from sim_bridge.api import AircraftState, ArraySpec, ChannelSpec, SurfaceCommand


class StandInSim:
    """Toy Simulator: surfaces rate-limited at 30 °/s, V_TAS driven by the stabiliser."""

    def __init__(self, *, dt_s: float = 0.01) -> None:
        self.dt_s = dt_s
        self._state = self.reset()

    def reset(self) -> AircraftState:
        self._t = 0
        self._v = 10.0
        self._surf = SurfaceCommand()
        self._state = self._make()
        return self._state

    def _make(self) -> AircraftState:
        return AircraftState(self._t * self.dt_s, self._v, 0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.05, 0.0,
                             self._v * self._t * self.dt_s, 0.0, 100.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                             1.0, 0.0, 0.0, -9.81, self._surf, {"root_bending": 0.1})

    def step(self, command: SurfaceCommand) -> AircraftState:
        limit = 30.0 * self.dt_s

        def move(a: float, b: float) -> float:
            return a + max(-limit, min(limit, b - a))

        s = self._surf
        self._surf = SurfaceCommand(move(s.stabiliser_deg, command.stabiliser_deg),
                                    move(s.aileron_deg, command.aileron_deg), move(s.rudder_deg, command.rudder_deg))
        self._v += self.dt_s * (0.3 * self._surf.stabiliser_deg - 0.2 * (self._v - 10.0))
        self._t += 1
        self._state = self._make()
        return self._state

    @property
    def state(self) -> AircraftState:
        return self._state

    def sensors(self) -> dict[str, float]:
        return {"fhp.v_tas": self._v, "fhp.alpha": math.degrees(0.05), "fhp.beta": 0.0,
                "fhp.p_static": 100125.0, "fhp.p_total": 100125.0 + 0.5 * 1.2 * self._v ** 2}

    def channel_map(self) -> list[ArraySpec]:
        fhp = [ChannelSpec(i, f"fhp.{n}", u, (0.0, 4.0, 0.0), n) for i, (n, u) in
               enumerate([("v_tas", "m/s"), ("alpha", "deg"), ("beta", "deg"), ("p_static", "Pa"), ("p_total", "Pa")])]
        surf = [ChannelSpec(i, f"surf.{n}", "deg", (0.0, 0.0, 0.0), n) for i, n in
                enumerate(["cmd_stabiliser", "cmd_aileron", "cmd_rudder", "act_stabiliser", "act_aileron", "act_rudder"])]
        return [ArraySpec(1, "FHP", fhp), ArraySpec(2, "SURF", surf)]


def stand_in_recovery(state: AircraftState) -> SurfaceCommand:
    """Toy holder: stabiliser proportional to the speed error."""
    return SurfaceCommand(max(-5.0, min(5.0, -2.0 * (state.v_tas_m_s - 10.0))), 0.0, 0.0)
