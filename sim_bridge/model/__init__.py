"""Flight model of the SITL aircraft: linear model of the paper and the non-linear SITL.

Public surface::

    AircraftParams, default_params, TABLE6, CALIBRATION               (params)
    linear_model, LinearModel, STATE_NAMES, INPUT_NAMES, OUTPUT_NAMES  (linear)
    FlexibleHapSim            (sim: implements sim_bridge.api.Simulator)
    RecoveryController        (recovery: wings level, trim speed, altitude hold)

Submodules: ``dynamics`` (equations of motion), ``sensors`` (channel map, sensor models),
``loads`` (monitoring stations), ``turbulence`` (Dryden), ``linearise`` (numerical
linearisation of the SITL). See ``docs/model.md``.

Errors: no own error tree; bad arguments raise ``ValueError`` naming the field and the limit.
"""

from .linear import INPUT_NAMES, OUTPUT_NAMES, STATE_NAMES, LinearModel, linear_model
from .params import CALIBRATION, TABLE6, AircraftParams, default_params
from .recovery import RecoveryController
from .sim import FlexibleHapSim

__all__ = [
    "AircraftParams",
    "default_params",
    "TABLE6",
    "CALIBRATION",
    "FlexibleHapSim",
    "linear_model",
    "LinearModel",
    "STATE_NAMES",
    "INPUT_NAMES",
    "OUTPUT_NAMES",
    "RecoveryController",
]
