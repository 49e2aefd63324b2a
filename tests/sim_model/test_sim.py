"""FlexibleHapSim: trim, actuators, kinematics, q̄ scaling, stall, turbulence."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_bridge.api import AircraftState, SurfaceCommand
from sim_bridge.model import AircraftParams, FlexibleHapSim
from sim_bridge.model.dynamics import Dynamics


def test_reset_is_the_trim_point_and_trim_holds():
    sim = FlexibleHapSim()
    s0 = sim.reset()
    assert isinstance(s0, AircraftState) and s0.t_s == 0.0
    assert (s0.v_tas_m_s, s0.alt_m, s0.nz) == (10.0, 100.0, 1.0)
    assert s0.az_m_s2 == pytest.approx(-9.80665, abs=1e-12)
    for _ in range(6000):
        s = sim.step(SurfaceCommand())
    assert s.t_s == pytest.approx(60.0)
    assert s.v_tas_m_s == pytest.approx(10.0, abs=1e-9)
    assert s.alt_m == pytest.approx(100.0, abs=1e-6)
    assert s.north_m == pytest.approx(600.0, rel=1e-9)
    assert s.phi_rad == 0.0 and s.psi_rad == 0.0
    assert max(s.load_ratio.values()) == pytest.approx(0.0, abs=1e-9)


def test_reset_returns_to_trim_after_a_manoeuvre():
    sim = FlexibleHapSim()
    for _ in range(300):
        sim.step(SurfaceCommand(aileron_deg=10.0))
    s = sim.reset()
    assert s.t_s == 0.0 and s.phi_rad == 0.0 and s.surfaces == SurfaceCommand()


def test_actuators_rate_limit_30_deg_s_and_position_limit_15_deg():
    sim = FlexibleHapSim()
    positions = [sim.step(SurfaceCommand(20.0, -20.0, 5.0)).surfaces for _ in range(80)]
    stab = np.array([p.stabiliser_deg for p in positions])
    assert np.allclose(np.diff(stab)[:40], 0.3)  # 30 °/s at 100 Hz
    assert stab.max() == 15.0 and positions[-1].aileron_deg == -15.0
    assert positions[-1].rudder_deg == 5.0


def test_limits_are_parameters():
    params = AircraftParams(rate_limit_deg_s=10.0, rudder_limit_deg=4.0)
    sim = FlexibleHapSim(params=params, dt_s=0.02)
    s = sim.step(SurfaceCommand(rudder_deg=10.0))
    assert s.surfaces.rudder_deg == pytest.approx(0.2)
    for _ in range(50):
        s = sim.step(SurfaceCommand(rudder_deg=10.0))
    assert s.surfaces.rudder_deg == 4.0


def test_bad_dt_is_refused():
    with pytest.raises(ValueError, match="dt_s"):
        FlexibleHapSim(dt_s=0.0)


def test_aerodynamic_moments_scale_with_dynamic_pressure():
    dyn = Dynamics(AircraftParams())
    for speed, ratio in ((12.0, 1.44), (8.0, 0.64)):
        x = dyn.trim_state()
        x[0] = speed
        dyn.deriv(x, 0.0, math.radians(5.0), 0.0)
        pdot = dyn.aux[7]
        x[0] = 10.0
        dyn.deriv(x, 0.0, math.radians(5.0), 0.0)
        assert pdot / dyn.aux[7] == pytest.approx(ratio, rel=1e-9)


def test_bank_turns_the_aircraft_and_position_follows():
    sim = FlexibleHapSim()
    for _ in range(1000):
        s = sim.step(SurfaceCommand(aileron_deg=10.0))  # first left: roll left
    assert s.phi_rad < 0 and s.psi_rad < 0 and s.east_m < 0  # a left turn
    assert s.north_m == pytest.approx(100.0, rel=0.03)


def test_gravity_projection_nose_down_speeds_up_and_descends():
    sim = FlexibleHapSim()
    for _ in range(200):
        s = sim.step(SurfaceCommand(stabiliser_deg=5.0))
    assert s.theta_rad < math.radians(3.0) and s.v_tas_m_s > 10.2 and s.alt_m < 100.0


def test_no_level_flight_below_stall_speed():
    p = AircraftParams()
    dyn = Dynamics(p)
    weight = p.mass_kg * p.g_m_s2

    def best_lift(speed):
        best = 0.0
        for alpha in np.radians(np.linspace(-5, 40, 451)):
            x = dyn.trim_state()
            x[0], x[2] = speed * math.cos(alpha), speed * math.sin(alpha)
            dyn.deriv(x, 0.0, 0.0, 0.0)
            fx, fz = dyn.aux[4], dyn.aux[6]
            thrust = dyn.t0 + dyn.t_v * (speed - dyn.v0)
            lift = p.mass_kg * (fx * math.sin(alpha) - fz * math.cos(alpha)) - thrust * math.sin(alpha)
            best = max(best, lift)
        return best / weight

    assert best_lift(0.97 * p.v_stall_m_s) < 1.0
    assert best_lift(1.03 * p.v_stall_m_s) > 1.0


def test_full_nose_up_stalls_near_stall_speed_and_loses_lift():
    sim = FlexibleHapSim()
    states = [sim.step(SurfaceCommand(stabiliser_deg=-15.0)) for _ in range(800)]
    first = next(i for i, s in enumerate(states) if s.stalled)
    s = states[first]
    assert 5.5 < s.v_tas_m_s < 7.5  # close to V_S = 6.5 m/s
    assert s.alpha_rad > math.radians(3.0) + AircraftParams().alpha_stall_rad
    assert min(x.nz for x in states[first:first + 100]) < 0.9  # the lift break


def _gusty_run(seed, turbulence=True, n=2000):
    sim = FlexibleHapSim(turbulence=turbulence, seed=seed)
    v = []
    gusts = []
    for _ in range(n):
        v.append(sim.step(SurfaceCommand()).v_tas_m_s)
        gusts.append(sim.gust_m_s)
    return np.array(v), np.array(gusts)


def test_turbulence_is_seeded_and_reproducible():
    v1, g1 = _gusty_run(7)
    v2, g2 = _gusty_run(7)
    v3, _ = _gusty_run(8)
    np.testing.assert_array_equal(v1, v2)
    np.testing.assert_array_equal(g1, g2)
    assert not np.array_equal(v1, v3)
    assert 0.02 < np.std(v1) < 1.0  # light
    assert np.abs(g1).max() < 2.0


def test_turbulence_off_by_default_means_calm_air():
    v, g = _gusty_run(7, turbulence=False, n=500)
    assert np.all(g == 0.0) and np.allclose(v, 10.0)


def test_turbulence_intensity_matches_sigma():
    sim = FlexibleHapSim(turbulence=True, seed=1, turbulence_sigma_w_m_s=0.5)
    w = np.array([sim._turb.step()[2] for _ in range(200_000)])
    assert np.std(w) == pytest.approx(0.5, rel=0.15)


def test_violent_random_inputs_never_crash_and_stay_finite():
    rng = np.random.default_rng(11)
    sim = FlexibleHapSim(turbulence=True, seed=11)
    for i in range(6000):
        if i % 150 == 0:
            cmd = SurfaceCommand(*rng.uniform(-15.0, 15.0, 3))
        s = sim.step(cmd)
    values = [s.v_tas_m_s, s.alpha_rad, s.beta_rad, s.p_rad_s, s.q_rad_s, s.r_rad_s,
              s.phi_rad, s.theta_rad, s.psi_rad, s.nz, *s.eta, *s.load_ratio.values()]
    assert all(math.isfinite(v) for v in values)
    assert all(math.isfinite(v) for v in sim.sensors().values())
    assert -math.pi < s.psi_rad <= math.pi


def test_outboard_wing_stalls_first_with_aileron_near_the_stall_angle():
    p = AircraftParams()
    dyn = Dynamics(p)
    alpha = p.alpha_stall_rad - math.radians(2.0)  # symmetric wing still attached
    x = dyn.trim_state()
    x[0], x[2] = 8.0 * math.cos(alpha), 8.0 * math.sin(alpha)
    dyn.deriv(x, 0.0, math.radians(2.0), 0.0)
    assert dyn.aux[13] == 0.0
    pdot_small = dyn.aux[7]
    dyn.deriv(x, 0.0, math.radians(15.0), 0.0)
    assert dyn.aux[13] == 1.0  # the right outboard section (aileron down) stalls
    pdot_full = dyn.aux[7]
    # the wing drop eats the aileron's rolling moment: far less than 7.5 x the 2° value
    assert 0.0 > pdot_full > 7.5 * pdot_small * 0.6


def test_table5_manoeuvres_never_stall(flown, catalogue):
    assert not any(flown(mid).stalled.any() for mid in catalogue)
