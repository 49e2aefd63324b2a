"""Sensor-level data corrected to the c.g., the public surface, and the docstring examples."""

from __future__ import annotations

import doctest
import math

import numpy as np
import pytest

import sysid
from sim_bridge.api import SurfaceCommand
from sim_bridge.model import FlexibleHapSim
from sim_bridge.model.sensors import FHP_POSITION_M, IMU_POSITION_M
from sysid.sources import ChannelSlice, to_manoeuvre_data


def _sitl_slice() -> ChannelSlice:
    """A rudder-and-aileron input on the noise-free SITL, every channel as the recording names it."""
    sim = FlexibleHapSim(sensor_noise=False)
    state = sim.reset()
    cols: dict[str, list[float]] = {}
    t = []
    for k in range(800):
        if k:
            rud = 6.0 if 50 <= k < 150 else (-6.0 if 150 <= k < 250 else 0.0)
            ail = 8.0 if 300 <= k < 400 else 0.0
            state = sim.step(SurfaceCommand(2.0 if 450 <= k < 520 else 0.0, ail, rud))
        s = dict(sim.sensors())
        s.update({"imu.p": s["imu.xgyro"], "imu.q": s["imu.ygyro"], "imu.r": s["imu.zgyro"], "imu.ax": s["imu.xacc"],
                  "imu.ay": s["imu.yacc"], "imu.az": s["imu.zacc"], "att.phi": state.phi_rad,
                  "att.theta": state.theta_rad})
        for name, value in s.items():
            cols.setdefault(name, []).append(value)
        t.append(state.t_s)
    return ChannelSlice("rud-doublet-long-left", "completed", np.array(t), {k: np.array(v) for k, v in cols.items()},
                        locations_m={"fhp.v_tas": FHP_POSITION_M})


def test_sensor_level_data_corrected_to_the_cg_match_the_cg_quantities():
    slice_ = _sitl_slice()
    cg = to_manoeuvre_data(slice_, level="cg")
    sensor = to_manoeuvre_data(slice_, level="sensor", imu_position_m=IMU_POSITION_M)
    raw_v = slice_.columns["fhp.v_tas"]
    raw_beta = np.radians(slice_.columns["fhp.beta"])
    raw_az = slice_.columns["imu.az"]
    for name, raw, tol in (("V_TAS", raw_v, 0.005), ("beta", raw_beta, math.radians(0.02))):
        err_corrected = np.max(np.abs(sensor.column(name) - cg.column(name)))
        err_raw = np.max(np.abs(raw - cg.column(name)))
        assert err_corrected < tol and err_raw > 5 * err_corrected, (name, err_corrected, err_raw)
    # the IMU 2 m ahead sees q-dot and r-dot; the Savitzky-Golay derivative removes most of it
    kin_raw = raw_az + 9.80665 * np.cos(slice_.columns["att.theta"] - slice_.columns["att.theta"][0]) * np.cos(
        slice_.columns["att.phi"])
    err_corrected = np.max(np.abs(sensor.column("a_z") - cg.column("a_z")))
    assert err_corrected < 0.3 * np.max(np.abs(kin_raw - cg.column("a_z")))
    for name in ("a_y", "alpha"):  # alpha keeps the probe's wing-bending term, which needs η̇1
        assert np.sqrt(np.mean((sensor.column(name) - cg.column(name)) ** 2)) < 0.2 * np.std(cg.column(name))


def test_the_public_surface_exists_and_the_examples_run():
    for name in sysid.__all__:
        assert hasattr(sysid, name), name
    import importlib

    modules = [importlib.import_module(f"sysid.{name}") for name in ("structure", "simulate", "data", "estimate",
                                                                      "quicklook", "riccati", "filter_error",
                                                                      "amplitude", "qbar")]
    failures = sum(doctest.testmod(m, optionflags=doctest.NORMALIZE_WHITESPACE).failed for m in modules)
    assert failures == 0


def test_sensor_level_needs_the_probe_position():
    slice_ = _sitl_slice()
    bare = ChannelSlice(slice_.manoeuvre_id, slice_.status, slice_.t_s, slice_.columns)
    with pytest.raises(sysid.MissingChannelError, match="probe position"):
        to_manoeuvre_data(bare, level="sensor")
