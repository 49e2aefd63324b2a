"""Shared fixtures: rehearsals of the approved Table 5 catalogue, flown once per session."""

from __future__ import annotations

import numpy as np
import pytest

from manoeuvre_lib import load_catalogue, render_table
from sim_bridge.rehearsal import RehearsalResult, rehearse


@pytest.fixture(scope="session")
def catalogue():
    return load_catalogue()


@pytest.fixture(scope="session")
def flown(catalogue):
    """``flown(id, settle_s=10.0)`` -> RehearsalResult, cached (calm air, seed 0)."""
    cache: dict[tuple[str, float], RehearsalResult] = {}

    def fly(manoeuvre_id: str, settle_s: float = 10.0) -> RehearsalResult:
        key = (manoeuvre_id, settle_s)
        if key not in cache:
            table = render_table(catalogue[manoeuvre_id].spec, rate_hz=100.0)
            cache[key] = rehearse(table, settle_s=settle_s)
        return cache[key]

    return fly


def after_input(result: RehearsalResult) -> slice:
    """Samples after the last table row."""
    return slice(result.input_samples + 1, None)


def during_input(result: RehearsalResult) -> slice:
    """Samples from t = 0 to the last table row."""
    return slice(0, result.input_samples + 1)


def corr(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation of two histories."""
    return float(np.corrcoef(a, b)[0, 1])
