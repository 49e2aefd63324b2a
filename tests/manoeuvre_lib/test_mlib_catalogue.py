"""The approved catalogue: all 20 rows of Table 5, in order, each approved by content hash."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from datetime import datetime

import pytest

from manoeuvre_lib import (
    Approval,
    CatalogueEntry,
    ManoeuvreDefinitionError,
    Surface,
    UnknownManoeuvreError,
    load_catalogue,
    make_approval,
)

# Table 5 of the paper: surface, manoeuvre, base duration or frequency, magnitude, direction.
TABLE5 = [
    ("stab-13211-long-up", Surface.STABILISER, "13211", 1.0, 2.0, "up"),
    ("stab-13211-long-down", Surface.STABILISER, "13211", 1.0, 2.0, "down"),
    ("stab-13211-short-up", Surface.STABILISER, "13211", 0.5, 5.0, "up"),
    ("stab-13211-short-down", Surface.STABILISER, "13211", 0.5, 5.0, "down"),
    ("stab-doublet-up", Surface.STABILISER, "11", 1.0, 10.0, "up"),
    ("stab-doublet-down", Surface.STABILISER, "11", 1.0, 10.0, "down"),
    ("stab-sweep-up", Surface.STABILISER, "sweep", (0.2, 10.0), 1.0, "up"),
    ("stab-sweep-down", Surface.STABILISER, "sweep", (0.2, 10.0), 1.0, "down"),
    ("ail-121-left", Surface.AILERON, "121", 5.0, 10.0, "left"),
    ("ail-121-right", Surface.AILERON, "121", 5.0, 10.0, "right"),
    ("ail-sine-left", Surface.AILERON, "sine", 1.0, 4.5, "left"),
    ("ail-sine-right", Surface.AILERON, "sine", 1.0, 4.5, "right"),
    ("ail-sweep-left", Surface.AILERON, "sweep", (0.2, 10.0), 1.0, "left"),
    ("ail-sweep-right", Surface.AILERON, "sweep", (0.2, 10.0), 1.0, "right"),
    ("rud-doublet-long-left", Surface.RUDDER, "11", 5.0, 5.0, "left"),
    ("rud-doublet-long-right", Surface.RUDDER, "11", 5.0, 5.0, "right"),
    ("rud-doublet-short-left", Surface.RUDDER, "11", 1.0, 10.0, "left"),
    ("rud-doublet-short-right", Surface.RUDDER, "11", 1.0, 10.0, "right"),
    ("rud-sweep-left", Surface.RUDDER, "sweep", (0.2, 10.0), 1.0, "left"),
    ("rud-sweep-right", Surface.RUDDER, "sweep", (0.2, 10.0), 1.0, "right"),
]


def test_catalogue_holds_table5_in_order(catalogue):
    assert list(catalogue) == [row[0] for row in TABLE5]
    assert len(catalogue) == 20
    for manoeuvre_id, surface, what, base, magnitude, direction in TABLE5:
        spec = catalogue[manoeuvre_id].spec
        assert spec.id == manoeuvre_id
        assert spec.surface is surface
        assert spec.amplitude_deg == magnitude
        assert spec.direction == direction
        assert spec.rate_limit_deg_s == 30.0
        assert spec.label
        if what == "sweep":
            assert spec.kind == "sweep"
            assert (spec.f_start_hz, spec.f_end_hz) == base
            assert spec.sweep_law == "flight-test"
            assert spec.sweep_duration_s and spec.sweep_duration_s > 0
        elif what == "sine":
            assert spec.kind == "sine"
            assert spec.frequency_hz == base
            assert isinstance(spec.cycles, int) and spec.cycles >= 1
        else:
            assert spec.kind == "multistep"
            assert spec.pattern == what
            assert spec.base_duration_s == base
            assert spec.step_factors is None


def test_every_entry_is_approved_with_its_content_hash(catalogue):
    for entry in catalogue.values():
        assert entry.is_approved, entry.spec.id
        approval = entry.approval
        assert approval is not None
        assert approval.content_hash == entry.spec.content_hash
        assert re.fullmatch(r"sha256:[0-9a-f]{64}", approval.content_hash)
        assert "Table 5" in approval.basis and "section 5" in approval.basis
        assert approval.approved_by
        assert datetime.fromisoformat(approval.approved_at.replace("Z", "+00:00")).utcoffset().total_seconds() == 0
    assert len(catalogue.approved()) == 20


def test_content_hashes_are_distinct_and_stable(catalogue):
    hashes = [e.spec.content_hash for e in catalogue.values()]
    assert len(set(hashes)) == 20
    assert [e.spec.content_hash for e in load_catalogue().values()] == hashes
    assert load_catalogue().content_hash == catalogue.content_hash


@pytest.mark.parametrize(
    "change",
    [{"amplitude_deg": 2.5}, {"rate_limit_deg_s": 40.0}, {"direction": "up"}, {"base_duration_s": 1.1},
     {"label": "renamed"}, {"pattern": "3211"}],
)
def test_changing_a_definition_voids_its_approval(catalogue, change):
    entry = catalogue["stab-13211-long-down"]
    changed = CatalogueEntry(dataclasses.replace(entry.spec, **change), entry.approval)
    assert changed.spec.content_hash != entry.spec.content_hash
    assert not changed.is_approved
    assert entry.is_approved


def test_missing_approval_is_not_approved(catalogue):
    assert not CatalogueEntry(catalogue["ail-121-left"].spec, None).is_approved


def test_reapproval_restores(catalogue):
    spec = dataclasses.replace(catalogue["ail-121-left"].spec, amplitude_deg=8.0)
    approval = make_approval(spec, approved_by="test director", basis="unit test")
    assert CatalogueEntry(spec, approval).is_approved
    assert approval.approved_at.endswith("Z")


def test_spec_round_trips_through_dict(catalogue):
    for entry in catalogue.values():
        d = entry.spec.to_dict()
        assert list(d) == list(type(entry.spec).__dataclass_fields__)
        again = type(entry.spec).from_dict(d)
        assert again == entry.spec
        assert again.content_hash == entry.spec.content_hash


def test_unknown_id_lists_close_ids(catalogue):
    with pytest.raises(UnknownManoeuvreError) as info:
        catalogue.get_entry("stab-13211-long-dwn")
    message = str(info.value)
    assert "stab-13211-long-dwn" in message and "stab-13211-long-down" in message
    assert isinstance(info.value, LookupError)
    assert "nope" not in catalogue
    assert catalogue.get("nope") is None
    with pytest.raises(UnknownManoeuvreError, match="rud-"):
        catalogue["rud-dublet-short-left"]


def _write(tmp_path, text):
    path = tmp_path / "catalogue.toml"
    path.write_text(text, encoding="utf-8")
    return path


GOOD = """
[catalogue]
version = "t1"
[[manoeuvre]]
id = "x-doublet-down"
surface = "stabiliser"
kind = "multistep"
direction = "down"
amplitude_deg = 3.0
pattern = "11"
base_duration_s = 1.0
"""


def test_load_from_path_without_approval(tmp_path):
    cat = load_catalogue(_write(tmp_path, GOOD))
    assert cat.version == "t1"
    entry = cat["x-doublet-down"]
    assert entry.approval is None and not entry.is_approved
    assert entry.spec.rate_limit_deg_s == 30.0


@pytest.mark.parametrize(
    ("text", "field"),
    [
        (GOOD.replace('amplitude_deg = 3.0', 'amplitude_deg = 30.0'), "amplitude_deg"),
        (GOOD.replace('pattern = "11"', 'pattern = "1x1"'), "pattern"),
        (GOOD.replace('version = "t1"', ''), "version"),
        (GOOD + "colour = 'red'\n", "colour"),
        (GOOD + "[manoeuvre.approval]\napproved_by = 'a'\napproved_at = '2026-01-01T00:00:00+02:00'\n"
         "basis = 'b'\ncontent_hash = 'sha256:" + "0" * 64 + "'\n", "approved_at"),
        (GOOD + "[manoeuvre.approval]\napproved_by = 'a'\napproved_at = '2026-01-01T00:00:00Z'\n"
         "basis = 'b'\ncontent_hash = 'abc'\n", "content_hash"),
        (GOOD + GOOD.split("[[manoeuvre]]")[0].replace("[catalogue]\nversion = \"t1\"", "")
         + "[[manoeuvre]]" + GOOD.split("[[manoeuvre]]")[1], "id"),
        ("[catalogue\nversion=1", "catalogue"),
    ],
)
def test_bad_catalogue_files_name_the_field(tmp_path, text, field):
    with pytest.raises(ManoeuvreDefinitionError) as info:
        load_catalogue(_write(tmp_path, text))
    assert info.value.field == field
    assert field in str(info.value) or field == "catalogue"


def test_missing_catalogue_file(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_catalogue(tmp_path / "absent.toml")


def test_approval_dict_round_trip(catalogue):
    approval = catalogue["rud-sweep-left"].approval
    assert Approval.from_dict(approval.to_dict()) == approval


def test_catalogue_to_toml_round_trip(tmp_path, catalogue):
    from manoeuvre_lib import ManoeuvreSpec, catalogue_to_toml
    from manoeuvre_lib._catalogue import _FIELD_ORDER

    assert set(_FIELD_ORDER) == set(ManoeuvreSpec.__dataclass_fields__)
    text = catalogue_to_toml(catalogue, header_comment="regenerated")
    again = load_catalogue(_write(tmp_path, text))
    assert again.content_hash == catalogue.content_hash
    assert list(again) == list(catalogue)
    # the packaged file is exactly what the writer produces (so re-approval tooling is lossless)
    packaged = (Path(__file__).resolve().parents[2] / "manoeuvre_lib" / "catalogue.toml").read_text()
    body = packaged[packaged.index("[catalogue]"):]
    assert catalogue_to_toml(catalogue) == body


def test_reapproved_catalogue_written_and_read_back(tmp_path, catalogue):
    from manoeuvre_lib import Catalogue, catalogue_to_toml

    entries = []
    for entry in catalogue.values():
        spec = dataclasses.replace(entry.spec, rate_limit_deg_s=25.0)
        entries.append(CatalogueEntry(spec, entry.approval))  # old approvals: now void
    voided = load_catalogue(_write(tmp_path, catalogue_to_toml(Catalogue(entries, version="v2"))))
    assert voided.approved() == []
    renewed = Catalogue(
        [CatalogueEntry(e.spec, make_approval(e.spec, approved_by="TD", basis="re-cleared")) for e in entries],
        version="v3",
    )
    assert len(load_catalogue(_write(tmp_path, catalogue_to_toml(renewed))).approved()) == 20


def test_spec_built_with_plain_strings_equals_the_catalogue_one(catalogue):
    spec = catalogue["ail-121-left"].spec
    plain = type(spec)(**{**spec.to_dict(), "surface": "aileron"})
    assert plain.surface is Surface.AILERON
    assert plain == spec and plain.content_hash == spec.content_hash
    factors = type(spec)(id="m-3211-down", surface="stabiliser", kind="multistep", amplitude_deg=2.0,
                         direction="down", pattern="3211", base_duration_s=1.0, step_factors=[0.8, -1.2, 1.1, -1.1])
    assert factors.step_factors == (0.8, -1.2, 1.1, -1.1)
    hash(factors)


def test_catalogue_path_that_is_a_folder(tmp_path):
    with pytest.raises(ManoeuvreDefinitionError) as info:
        load_catalogue(tmp_path)
    assert info.value.field == "catalogue" and str(tmp_path) in str(info.value)
