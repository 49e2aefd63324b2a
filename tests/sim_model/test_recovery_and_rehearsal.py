"""RecoveryController, rehearse() and the ``hapgs rehearse`` CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from groundstation.cli import main
from manoeuvre_lib import render_table
from sim_bridge.api import SurfaceCommand
from sim_bridge.model import FlexibleHapSim, RecoveryController
from sim_bridge.rehearsal import PEAK_KEYS, rehearse


def _fly_then_recover(catalogue, manoeuvre_id, seconds=60.0):
    table = render_table(catalogue[manoeuvre_id].spec, rate_hz=100.0)
    sim = FlexibleHapSim(sensor_noise=False)
    for row in zip(table.stabiliser_deg, table.aileron_deg, table.rudder_deg):
        state = sim.step(SurfaceCommand(*map(float, row)))
    ctl = RecoveryController(dt_s=sim.dt_s, alt_ref_m=100.0)
    worst = 0.0
    for _ in range(int(seconds / sim.dt_s)):
        cmd = ctl.command(state)
        worst = max(worst, abs(cmd.stabiliser_deg), abs(cmd.aileron_deg), abs(cmd.rudder_deg))
        state = sim.step(cmd)
    return state, worst


@pytest.mark.parametrize("manoeuvre_id", ["ail-121-left", "stab-doublet-up", "rud-doublet-long-right"])
def test_recovery_returns_to_wings_level_trim_speed_and_altitude(catalogue, manoeuvre_id):
    state, worst = _fly_then_recover(catalogue, manoeuvre_id)
    assert abs(math.degrees(state.phi_rad)) < 0.2
    assert abs(state.v_tas_m_s - 10.0) < 0.1
    assert abs(state.alt_m - 100.0) < 1.0
    assert abs(math.degrees(state.p_rad_s)) < 0.1
    assert worst <= 10.0


def test_recovery_at_trim_commands_trim():
    sim = FlexibleHapSim()
    assert RecoveryController().command(sim.reset()) == SurfaceCommand()


def test_recovery_captures_altitude_when_not_given():
    sim = FlexibleHapSim()
    ctl = RecoveryController()
    ctl.command(sim.reset())
    assert ctl.alt_ref_m == 100.0


def test_rehearse_plays_the_table_sample_exact_from_trim(catalogue):
    table = render_table(catalogue["ail-121-left"].spec, rate_hz=100.0)
    r = rehearse(table, settle_s=5.0)
    n = len(table.t_s)
    assert r.input_samples == n and len(r.t_s) == 1 + n + 500
    np.testing.assert_allclose(np.diff(r.t_s), 0.01)
    assert r.v_tas_m_s[0] == 10.0 and r.phi_deg[0] == 0.0
    # the table respects the rate limit, so the actuator follows it exactly
    np.testing.assert_allclose(r.surfaces_deg[1 : n + 1, 1], table.aileron_deg, atol=1e-9)
    assert np.all(r.surfaces_deg[n + 1 :] == 0.0)
    assert tuple(r.peaks) == PEAK_KEYS
    assert r.peaks["phi_max_deg"] == pytest.approx(np.abs(r.phi_deg).max())
    assert r.peaks["alpha_max_deg"] == pytest.approx(np.abs(r.alpha_deg - 3.0).max())


def test_rehearse_is_reproducible_with_turbulence(catalogue):
    table = render_table(catalogue["stab-doublet-up"].spec, rate_hz=100.0)
    a = rehearse(table, turbulence=True, seed=2, settle_s=2.0)
    b = rehearse(table, turbulence=True, seed=2, settle_s=2.0)
    c = rehearse(table, settle_s=2.0)
    assert dict(a.peaks) == dict(b.peaks)
    assert dict(a.peaks) != dict(c.peaks)


def test_rehearse_refuses_bad_settle(catalogue):
    table = render_table(catalogue["ail-sine-left"].spec, rate_hz=100.0)
    with pytest.raises(ValueError, match="settle_s"):
        rehearse(table, settle_s=-1.0)


def test_cli_rehearse_json(capsys):
    assert main(["rehearse", "ail-sine-left", "rud-doublet-short-right", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["id"] for r in rows] == ["ail-sine-left", "rud-doublet-short-right"]
    assert all(set(r) == {"id", *PEAK_KEYS} for r in rows)
    assert 0.6 <= rows[0]["p_max_deg_s"] <= 1.3


def test_cli_rehearse_table_and_turbulence(capsys):
    assert main(["rehearse", "ail-sine-right", "--turbulence", "--seed", "4"]) == 0
    out = capsys.readouterr().out
    assert "ail-sine-right" in out and "seed 4" in out


def test_cli_rehearse_unknown_id_is_a_user_error(capsys):
    assert main(["rehearse", "ail-122-left", "--json"]) == 2
    err = capsys.readouterr().err
    assert "ail-122-left" in err and "Traceback" not in err
