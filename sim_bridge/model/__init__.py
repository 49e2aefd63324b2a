"""Flight model of the SITL aircraft: linear model of the paper and the non-linear SITL.

Public surface::

    AircraftParams, default_params, TABLE6, CALIBRATION   (params)
    linear_model, LinearModel, STATE_NAMES, INPUT_NAMES, OUTPUT_NAMES   (linear)
    FlexibleHapSim                                        (sim, implements sim_bridge.api.Simulator)
    RecoveryController                                    (recovery)

Errors: bad arguments raise ``ValueError`` with the field and the limit; no own error tree.
"""

from .params import CALIBRATION, TABLE6, AircraftParams, default_params
from .sim import FlexibleHapSim

__all__ = [
    "AircraftParams",
    "default_params",
    "TABLE6",
    "CALIBRATION",
    "FlexibleHapSim",
]

try:  # modules that land in later commits
    from .linear import INPUT_NAMES, OUTPUT_NAMES, STATE_NAMES, LinearModel, linear_model

    __all__ += ["linear_model", "LinearModel", "STATE_NAMES", "INPUT_NAMES", "OUTPUT_NAMES"]
except ImportError:  # pragma: no cover
    pass
try:
    from .recovery import RecoveryController

    __all__ += ["RecoveryController"]
except ImportError:  # pragma: no cover
    pass
