"""manoeuvre_lib: the pure signal-design core of hapgs (no I/O except reading the catalogue).

Designs the system-identification manoeuvres of the DLR HAP-alpha paper (sections 4.1-4.6,
Table 5): multisteps (13211, 3211, 121, doublets), sines and frequency sweeps, their
area-preserving rate limiting, time-indexed tables and the approved catalogue.

Error tree::

    ValueError
    └── ManoeuvreDefinitionError      a spec, signal or table breaks a rule (names field, value, limit)
        └── TableFormatError          a table file is malformed or its table_sha256 does not match
    LookupError
    └── KeyError
        └── UnknownManoeuvreError     no catalogue entry with that id (lists the closest ids)
"""

from __future__ import annotations

from ._catalogue import (
    Approval,
    Catalogue,
    CatalogueEntry,
    IdentificationTarget,
    catalogue_to_toml,
    load_catalogue,
    make_approval,
    manoeuvre_class,
)
from ._scaling import CatalogueScale, scaled_catalogue, scaled_spec
from ._design import LimiterReport, Manoeuvre, Signal, design
from ._errors import ManoeuvreDefinitionError, TableFormatError, UnknownManoeuvreError
from ._properties import DEFAULT_BANDS_HZ, SignalProperties, excitation_spectrum, signal_properties
from ._signals import (
    FLIGHT_TEST_C1,
    FLIGHT_TEST_C2,
    SWEEP_LAWS,
    centred_ramp_limit,
    check_position_limit,
    clip_to_position_limit,
    multistep_deg,
    multistep_levels,
    peak_rate_deg_s,
    rate_limited_oscillation,
    sine_deg,
    sweep_deg,
    sweep_end_s,
    sweep_frequency_hz,
    sweep_phase_rad,
)
from ._spec import (
    DEFAULT_RATE_LIMIT_DEG_S,
    DEFAULT_TABLE_RATE_HZ,
    KINDS,
    SURFACE_LIMITS_DEG,
    ManoeuvreSpec,
    Surface,
    validate_spec,
)
from ._table import TABLE_FORMAT_LINE, TABLE_HEADER, Table, render_table

__all__ = [
    # errors
    "ManoeuvreDefinitionError",
    "TableFormatError",
    "UnknownManoeuvreError",
    # definitions
    "Surface",
    "SURFACE_LIMITS_DEG",
    "DEFAULT_RATE_LIMIT_DEG_S",
    "DEFAULT_TABLE_RATE_HZ",
    "KINDS",
    "ManoeuvreSpec",
    "validate_spec",
    # design
    "Signal",
    "LimiterReport",
    "Manoeuvre",
    "design",
    # tables
    "Table",
    "render_table",
    "TABLE_HEADER",
    "TABLE_FORMAT_LINE",
    # properties
    "SignalProperties",
    "signal_properties",
    "excitation_spectrum",
    "DEFAULT_BANDS_HZ",
    # catalogue
    "Approval",
    "CatalogueEntry",
    "Catalogue",
    "load_catalogue",
    "make_approval",
    "catalogue_to_toml",
    "IdentificationTarget",
    "manoeuvre_class",
    "CatalogueScale",
    "scaled_spec",
    "scaled_catalogue",
    # signal primitives
    "FLIGHT_TEST_C1",
    "FLIGHT_TEST_C2",
    "SWEEP_LAWS",
    "multistep_levels",
    "multistep_deg",
    "sine_deg",
    "sweep_frequency_hz",
    "sweep_phase_rad",
    "sweep_end_s",
    "sweep_deg",
    "centred_ramp_limit",
    "rate_limited_oscillation",
    "clip_to_position_limit",
    "check_position_limit",
    "peak_rate_deg_s",
]
