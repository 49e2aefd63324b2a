"""The public surface of manoeuvre_lib is exactly what __all__ says, and documented."""

from __future__ import annotations

import doctest
import inspect

import manoeuvre_lib
from manoeuvre_lib import _catalogue, _design, _limits, _multistep, _oscillation, _properties, _spec, _table

CONTRACT = {
    "ManoeuvreDefinitionError", "UnknownManoeuvreError", "TableFormatError", "Surface",
    "SURFACE_LIMITS_DEG", "DEFAULT_RATE_LIMIT_DEG_S", "DEFAULT_TABLE_RATE_HZ", "ManoeuvreSpec",
    "validate_spec", "Signal", "Manoeuvre", "LimiterReport", "design", "Table", "render_table",
    "SignalProperties", "signal_properties", "Approval", "CatalogueEntry", "Catalogue",
    "load_catalogue",
}


def test_all_names_exist_and_contract_is_exported():
    for name in manoeuvre_lib.__all__:
        assert hasattr(manoeuvre_lib, name), name
    assert CONTRACT <= set(manoeuvre_lib.__all__)
    assert len(set(manoeuvre_lib.__all__)) == len(manoeuvre_lib.__all__)


def test_every_public_callable_has_a_docstring():
    for name in manoeuvre_lib.__all__:
        obj = getattr(manoeuvre_lib, name)
        if inspect.isfunction(obj) or inspect.isclass(obj):
            assert inspect.getdoc(obj), f"{name} has no docstring"


def test_error_tree():
    assert issubclass(manoeuvre_lib.ManoeuvreDefinitionError, ValueError)
    assert issubclass(manoeuvre_lib.TableFormatError, manoeuvre_lib.ManoeuvreDefinitionError)
    assert issubclass(manoeuvre_lib.UnknownManoeuvreError, LookupError)


def test_docstring_examples_run():
    failures = 0
    for module in (_multistep, _oscillation, _limits, _spec, _design, _table, _properties, _catalogue):
        failures += doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE).failed
    assert failures == 0


def test_surface_limits_are_read_only():
    import pytest

    with pytest.raises(TypeError):
        manoeuvre_lib.SURFACE_LIMITS_DEG[manoeuvre_lib.Surface.RUDDER] = 90.0  # type: ignore[index]
