"""docs/catalogue.md states the catalogue's open choices; keep those numbers honest."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from manoeuvre_lib import FLIGHT_TEST_C2, SURFACE_LIMITS_DEG, render_table

DOC = (Path(__file__).resolve().parents[2] / "docs" / "catalogue.md").read_text(encoding="utf-8")


def test_every_id_is_in_the_doc_table(catalogue):
    for manoeuvre_id in catalogue:
        stem, _, direction = manoeuvre_id.rpartition("-")
        assert f"`{manoeuvre_id}`" in DOC or f"`{stem}-" in DOC and f"`-{direction}`" in DOC, manoeuvre_id


def test_open_choices_match_the_catalogue(catalogue):
    sweeps = [e.spec for e in catalogue.values() if e.spec.kind == "sweep"]
    sines = [e.spec for e in catalogue.values() if e.spec.kind == "sine"]
    assert {s.sweep_duration_s for s in sweeps} == {60.0} and "T = 60 s" in DOC
    assert {s.sweep_law for s in sweeps} == {"flight-test"} and "**Law `flight-test`**" in DOC
    assert {s.fade_s for s in sweeps} == {None} and "No fade" in DOC
    assert {s.cycles for s in sines} == {5} and "5 cycles" in DOC
    assert set(SURFACE_LIMITS_DEG.values()) == {15.0} and "15° about trim" in DOC
    assert f"{FLIGHT_TEST_C2:.6f}" in DOC
    assert catalogue["stab-doublet-up"].spec.nominal_duration_s == 2.0 and "`11` × 1 s = 2 s" in DOC


def test_quoted_table_size(catalogue):
    table = render_table(catalogue["stab-sweep-up"].spec)
    rows = int(re.search(r"\(([\d,]+) rows, about (\d+) kB\)", DOC).group(1).replace(",", ""))
    kilobytes = int(re.search(r"rows, about (\d+) kB\)", DOC).group(1))
    assert rows == table.n_samples
    assert len(table.to_file_bytes()) / 1000 == pytest.approx(kilobytes, rel=0.02)
