"""Exported names, the Simulator protocol, and the docstring examples of sim_bridge.model."""

from __future__ import annotations

import doctest
import inspect

import pytest

import sim_bridge.model as model
from sim_bridge import api
from sim_bridge.model import linear, recovery, sim


def test_exported_names():
    assert set(model.__all__) == {
        "AircraftParams", "default_params", "TABLE6", "CALIBRATION", "FlexibleHapSim",
        "linear_model", "LinearModel", "STATE_NAMES", "INPUT_NAMES", "OUTPUT_NAMES",
        "RecoveryController",
    }
    for name in model.__all__:
        assert getattr(model, name) is not None


def test_flexible_hap_sim_implements_the_simulator_protocol():
    s = model.FlexibleHapSim()
    for name, member in inspect.getmembers(api.Simulator):
        if name.startswith("_"):
            continue
        assert hasattr(s, name), name
        if callable(member):
            ours = inspect.signature(getattr(type(s), name))
            theirs = inspect.signature(member)
            assert list(ours.parameters) == list(theirs.parameters), name
    assert isinstance(s.dt_s, float)
    assert isinstance(s.state, api.AircraftState)
    assert set(s.state.load_ratio) >= {"root_bending_right", "root_torsion_right"}
    assert all(isinstance(a, api.ArraySpec) for a in s.channel_map())


@pytest.mark.parametrize("module", [sim, linear, recovery])
def test_docstring_examples_run(module):
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
