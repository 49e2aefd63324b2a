"""Shared fixtures for the manoeuvre_lib tests."""

from __future__ import annotations

import pytest

import manoeuvre_lib
from manoeuvre_lib import Catalogue, load_catalogue


@pytest.fixture(scope="session")
def catalogue() -> Catalogue:
    return load_catalogue()


@pytest.fixture(autouse=True)
def _defaults_unchanged():
    """Guard global state: no test may change the library's limits or defaults."""
    before = (dict(manoeuvre_lib.SURFACE_LIMITS_DEG), manoeuvre_lib.DEFAULT_RATE_LIMIT_DEG_S,
              manoeuvre_lib.DEFAULT_TABLE_RATE_HZ)
    yield
    after = (dict(manoeuvre_lib.SURFACE_LIMITS_DEG), manoeuvre_lib.DEFAULT_RATE_LIMIT_DEG_S,
             manoeuvre_lib.DEFAULT_TABLE_RATE_HZ)
    assert after == before
