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


def _own_parameters(func):
    return [p for p in inspect.signature(func).parameters if p not in ("self", "cls")]


def test_every_public_argument_is_documented():
    """A meta-test that keeps the docs honest (python-control's docstrings_test)."""
    missing = []
    for name in manoeuvre_lib.__all__:
        obj = getattr(manoeuvre_lib, name)
        functions = []
        if inspect.isfunction(obj):
            functions.append((name, obj))
        elif inspect.isclass(obj) and obj.__module__.startswith("manoeuvre_lib"):
            for member, func in vars(obj).items():
                func = func.__func__ if isinstance(func, classmethod) else func
                if inspect.isfunction(func) and not member.startswith("_") and member != "compare":
                    functions.append((f"{name}.{member}", func))
        for label, func in functions:
            doc = inspect.getdoc(func) or ""
            missing += [f"{label}({p})" for p in _own_parameters(func) if p not in doc]
    assert missing == []


def test_arguments_after_the_third_are_keyword_only():
    for name in manoeuvre_lib.__all__:
        obj = getattr(manoeuvre_lib, name)
        if not inspect.isfunction(obj):
            continue
        positional = [p for p in inspect.signature(obj).parameters.values()
                      if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
        assert len(positional) <= 3, name
