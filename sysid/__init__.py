"""sysid: system identification of the HAP-alpha model from flight data (paper section 6).

A pure numerical core on numpy/scipy and a thin shell that reads recordings:

    structure   ModelStructure, sitl_structure, parse_parameter, table6_names   (the model, names)
    data        ManoeuvreData                                                   (checked measurements)
    simulate    discretise, simulate                                            (exact ZOH/FOH, Fréchet derivatives)
    estimate    estimate, EstimationOptions, Estimate, ParameterEstimate        (ML: output error, or ...)
    filter_error estimate_filter_error                                          (... filter error: process noise)
    riccati     steady_gain, process_noise_covariance                           (its steady-state Kalman filter)
    amplitude   amplitude_check, apply_amplitude_check                          (amplitude-dependent elements)
    qbar        DynamicPressureTerms, augment_structure, augment_manoeuvres     (second-order q̄ terms)
    paper       PAPER_TABLE6, initial_values                                    (the paper's Table 6 columns)
    sources     load_manoeuvres, slices_from_recording, slices_from_export_dir  (shell: MCAP / CSV → data)
    flight      fly_card                                                        (shell: lockstep SITL → MCAP)

Error tree: see :mod:`sysid.errors` (``SysidError(ValueError)`` and below).
"""

from .data import ManoeuvreData
from .errors import DataError, MissingChannelError, ParameterNameError, SysidError
from .amplitude import AmplitudeCheck, amplitude_check, apply_amplitude_check
from .estimate import METHODS, Estimate, EstimationOptions, OutputFit, ParameterEstimate, ProcessNoiseEstimate, estimate
from .filter_error import estimate_filter_error
from .paper import PAPER_TABLE6, initial_values
from .qbar import DynamicPressureTerms, augment_manoeuvres, augment_structure
from .simulate import discretise, simulate
from .structure import ModelStructure, parse_parameter, sitl_structure, table6_names

__all__ = [
    "ManoeuvreData",
    "SysidError", "DataError", "MissingChannelError", "ParameterNameError",
    "Estimate", "EstimationOptions", "OutputFit", "ParameterEstimate", "ProcessNoiseEstimate", "estimate", "METHODS",
    "estimate_filter_error", "AmplitudeCheck", "amplitude_check", "apply_amplitude_check",
    "PAPER_TABLE6", "initial_values",
    "DynamicPressureTerms", "augment_structure", "augment_manoeuvres",
    "discretise", "simulate",
    "ModelStructure", "parse_parameter", "sitl_structure", "table6_names",
]
