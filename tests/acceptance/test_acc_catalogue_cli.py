"""Acceptance: the approved catalogue through the ``hapgs catalogue`` CLI only (README, docs/catalogue.md).

Facts from the paper (Table 5, sections 4.1-4.5) checked on what a user sees: ``list --json``,
``show --json``, ``table`` CSV and the upload file format of docs/protocol.md.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
from concurrent.futures import ThreadPoolExecutor

import pytest

from acc_support import assert_one_line_error, run_hapgs

pytestmark = pytest.mark.timeout(120)

# Table 5 of the paper, in its order: id, surface, kind, base duration s or (f0, f1) Hz or f Hz,
# magnitude deg, first direction.
TABLE5 = [
    ("stab-13211-long-up", "stabiliser", "multistep", 1.0, 2.0, "up"),
    ("stab-13211-long-down", "stabiliser", "multistep", 1.0, 2.0, "down"),
    ("stab-13211-short-up", "stabiliser", "multistep", 0.5, 5.0, "up"),
    ("stab-13211-short-down", "stabiliser", "multistep", 0.5, 5.0, "down"),
    ("stab-doublet-up", "stabiliser", "multistep", 1.0, 10.0, "up"),
    ("stab-doublet-down", "stabiliser", "multistep", 1.0, 10.0, "down"),
    ("stab-sweep-up", "stabiliser", "sweep", (0.2, 10.0), 1.0, "up"),
    ("stab-sweep-down", "stabiliser", "sweep", (0.2, 10.0), 1.0, "down"),
    ("ail-121-left", "aileron", "multistep", 5.0, 10.0, "left"),
    ("ail-121-right", "aileron", "multistep", 5.0, 10.0, "right"),
    ("ail-sine-left", "aileron", "sine", 1.0, 4.5, "left"),
    ("ail-sine-right", "aileron", "sine", 1.0, 4.5, "right"),
    ("ail-sweep-left", "aileron", "sweep", (0.2, 10.0), 1.0, "left"),
    ("ail-sweep-right", "aileron", "sweep", (0.2, 10.0), 1.0, "right"),
    ("rud-doublet-long-left", "rudder", "multistep", 5.0, 5.0, "left"),
    ("rud-doublet-long-right", "rudder", "multistep", 5.0, 5.0, "right"),
    ("rud-doublet-short-left", "rudder", "multistep", 1.0, 10.0, "left"),
    ("rud-doublet-short-right", "rudder", "multistep", 1.0, 10.0, "right"),
    ("rud-sweep-left", "rudder", "sweep", (0.2, 10.0), 1.0, "left"),
    ("rud-sweep-right", "rudder", "sweep", (0.2, 10.0), 1.0, "right"),
]
PATTERNS = {"13211": "13211", "doublet": "11", "121": "121"}
SURFACE_COLUMN = {"stabiliser": "stabiliser_deg", "aileron": "aileron_deg", "rudder": "rudder_deg"}

# Issue 2 / docs/catalogue.md: ideal durations of the multisteps.
DURATIONS_S = {"stab-13211-long-down": 8.0, "stab-13211-short-down": 4.0, "stab-doublet-down": 2.0,
               "ail-121-left": 20.0, "rud-doublet-long-left": 10.0, "rud-doublet-short-left": 2.0}
ZERO_AREA_IDS = ["stab-13211-long-up", "stab-13211-short-up", "stab-doublet-up", "ail-121-right",
                 "rud-doublet-long-right", "rud-doublet-short-right", "ail-sine-left"]


def _json(*args: str):
    proc = run_hapgs(*args)
    assert proc.returncode == 0, (args, proc.stderr[-2000:])
    return json.loads(proc.stdout)


def _parallel(fn, items):
    with ThreadPoolExecutor(max_workers=4) as pool:
        return dict(zip(items, pool.map(fn, items)))


@pytest.fixture(scope="module")
def listing():
    return _json("catalogue", "list", "--json")


@pytest.fixture(scope="module")
def shows():
    ids = sorted(set(DURATIONS_S) | set(ZERO_AREA_IDS) | {"stab-sweep-up", "ail-sine-left"})
    return _parallel(lambda i: _json("catalogue", "show", i, "--json"), ids)


def _table(*args: str) -> list[dict[str, float]]:
    proc = run_hapgs("catalogue", "table", *args)
    assert proc.returncode == 0, (args, proc.stderr[-2000:])
    reader = csv.DictReader(io.StringIO(proc.stdout))
    assert reader.fieldnames == ["t_s", "stabiliser_deg", "aileron_deg", "rudder_deg"], reader.fieldnames
    return [{k: float(v) for k, v in row.items()} for row in reader]


@pytest.fixture(scope="module")
def tables():
    keys = [("stab-13211-long-down",), ("stab-13211-long-up",), ("stab-13211-long-down", "--ideal"),
            ("ail-121-left",), ("ail-121-right",), ("rud-doublet-short-left",), ("ail-sine-left",),
            ("ail-sine-left", "--ideal"), ("stab-doublet-down",), ("stab-doublet-up", "--rate", "50"),
            ("stab-sweep-up",)]
    return _parallel(lambda k: _table(*k), keys)


def _by_id(listing):
    entries = listing["manoeuvres"] if isinstance(listing, dict) else listing
    return {e["spec"]["id"] if "spec" in e else e["id"]: e for e in entries}


def test_list_json_holds_the_20_rows_of_table5_in_order(listing):
    entries = listing["manoeuvres"] if isinstance(listing, dict) else listing
    ids = [(e["spec"] if "spec" in e else e)["id"] for e in entries]
    assert ids == [row[0] for row in TABLE5]


@pytest.mark.parametrize("row", TABLE5, ids=[r[0] for r in TABLE5])
def test_list_json_row_matches_table5(listing, row):
    manoeuvre_id, surface, kind, base, magnitude, direction = row
    entry = _by_id(listing)[manoeuvre_id]
    spec = entry["spec"]
    assert (spec["surface"], spec["kind"], spec["direction"]) == (surface, kind, direction)
    assert spec["amplitude_deg"] == pytest.approx(magnitude)
    assert spec["rate_limit_deg_s"] == pytest.approx(30.0)  # section 4.1, every manoeuvre
    if kind == "multistep":
        assert spec["base_duration_s"] == pytest.approx(base)
        token = next(t for t in PATTERNS if t in manoeuvre_id)
        assert spec["pattern"] == PATTERNS[token]
    elif kind == "sweep":
        assert (spec["f_start_hz"], spec["f_end_hz"]) == pytest.approx(base)
    else:
        assert spec["frequency_hz"] == pytest.approx(base)
        assert spec["cycles"] == 5  # docs/catalogue.md: 5 whole cycles
    assert entry["approved"] is True
    assert entry["content_hash"].startswith("sha256:") and len(entry["content_hash"]) == 7 + 64
    assert entry["approval"]["content_hash"] == entry["content_hash"]
    for key in ("approved_by", "approved_at", "basis"):
        assert entry["approval"][key]


def test_list_text_shows_every_id_approved():
    proc = run_hapgs("catalogue", "list")
    assert proc.returncode == 0, proc.stderr
    for manoeuvre_id, *_ in TABLE5:
        line = next(line for line in proc.stdout.splitlines() if line.split() and line.split()[0] == manoeuvre_id)
        assert "yes" in line.split(), line


@pytest.mark.parametrize("manoeuvre_id", sorted(DURATIONS_S))
def test_ideal_durations_from_the_paper(shows, manoeuvre_id):
    ideal = shows[manoeuvre_id]["properties"]["ideal"]
    assert ideal["duration_s"] == pytest.approx(DURATIONS_S[manoeuvre_id], abs=1e-6)


@pytest.mark.parametrize("manoeuvre_id", ZERO_AREA_IDS)
def test_zero_net_area_ideal_and_executed(shows, manoeuvre_id):
    props = shows[manoeuvre_id]["properties"]
    assert abs(props["ideal"]["net_area_deg_s"]) < 1e-9
    assert abs(props["executed"]["net_area_deg_s"]) < 1e-9


def test_aileron_sine_peaks_at_28_3_deg_s_and_passes_the_limiter_unchanged(shows, tables):
    props = shows["ail-sine-left"]["properties"]
    # 2 pi * 1 Hz * 4.5 deg = 28.27 deg/s (sampled at 100 Hz a hair lower)
    assert props["ideal"]["peak_rate_deg_s"] == pytest.approx(2 * math.pi * 4.5, abs=0.1)
    assert props["executed"]["peak_rate_deg_s"] == pytest.approx(props["ideal"]["peak_rate_deg_s"], abs=1e-9)
    assert tables[("ail-sine-left",)] == tables[("ail-sine-left", "--ideal")]


def test_sweep_end_is_rate_limited(shows):
    props = shows["stab-sweep-up"]["properties"]
    assert props["ideal"]["peak_rate_deg_s"] > 50.0  # 2 pi * 10 Hz * 1 deg = 62.8 deg/s
    assert props["executed"]["peak_rate_deg_s"] <= 30.0 + 1e-6
    assert 60.0 <= props["ideal"]["duration_s"] < 60.1  # 60 s (+ < 0.05 s to the next zero crossing)


@pytest.mark.parametrize("key", [("stab-13211-long-down",), ("ail-121-left",), ("rud-doublet-short-left",),
                                 ("stab-doublet-down",), ("stab-doublet-up", "--rate", "50"), ("stab-sweep-up",)],
                         ids=lambda k: "-".join(k))
def test_executed_tables_start_and_end_at_trim_and_respect_30_deg_s(tables, key):
    rows = tables[key]
    rate_hz = 50.0 if "--rate" in key else 100.0
    for i, row in enumerate(rows):
        assert row["t_s"] == pytest.approx(i / rate_hz, abs=1e-6)
    for column in ("stabiliser_deg", "aileron_deg", "rudder_deg"):
        values = [row[column] for row in rows]
        assert values[0] == 0.0 and values[-1] == 0.0
        steps = [abs(b - a) * rate_hz for a, b in zip(values, values[1:])]
        assert max(steps) <= 30.0 + 1e-6 * rate_hz + 1e-9, (key, column, max(steps))


def test_ideal_table_jumps_executed_does_not(tables):
    ideal = [r["stabiliser_deg"] for r in tables[("stab-13211-long-down", "--ideal")]]
    assert max(abs(b - a) for a, b in zip(ideal, ideal[1:])) == pytest.approx(4.0, abs=1e-6)  # +2 -> -2 in one row
    assert max(abs(v) for v in ideal) == pytest.approx(2.0)


@pytest.mark.parametrize("key,column", [(("stab-13211-long-down",), "stabiliser_deg"),
                                        (("ail-121-left",), "aileron_deg"),
                                        (("rud-doublet-short-left",), "rudder_deg"),
                                        (("stab-doublet-down",), "stabiliser_deg"),
                                        (("ail-sine-left",), "aileron_deg")])
def test_first_down_and_first_left_start_positive(tables, key, column):
    first = next(r[column] for r in tables[key] if r[column] != 0.0)
    assert first > 0.0


@pytest.mark.parametrize("a,b,column", [("stab-13211-long-down", "stab-13211-long-up", "stabiliser_deg"),
                                        ("ail-121-left", "ail-121-right", "aileron_deg")])
def test_both_directions_are_mirror_images(tables, a, b, column):
    first, second = tables[(a,)], tables[(b,)]
    assert len(first) == len(second)
    assert all(x[column] == -y[column] for x, y in zip(first, second))


def test_file_format_matches_protocol(listing):
    proc = run_hapgs("catalogue", "table", "rud-doublet-short-left", "--file-format")
    assert proc.returncode == 0, proc.stderr
    data = proc.stdout.encode("utf-8")
    lines = proc.stdout.splitlines()
    assert lines[0] == "# hapgs-table 1"
    header = dict(line[2:].split(": ", 1) for line in lines[1:] if line.startswith("# "))
    column_row = lines.index("t_s,stabiliser_deg,aileron_deg,rudder_deg")
    body = data[data.index(b"t_s,stabiliser_deg"):]
    assert header["manoeuvre_id"] == "rud-doublet-short-left"
    assert header["content_hash"] == _by_id(listing)["rud-doublet-short-left"]["content_hash"]
    assert header["table_sha256"] == hashlib.sha256(body).hexdigest()
    assert float(header["rate_hz"]) == 100.0 and float(header["rate_limit_deg_s"]) == 30.0
    assert int(header["samples"]) == len(lines) - column_row - 1


def test_plot_writes_a_png(tmp_path):
    out = tmp_path / "sine.png"
    proc = run_hapgs("catalogue", "plot", "ail-sine-left", "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("args,needle", [
    (("catalogue", "show", "stab-13211-long"), "stab-13211-long"),
    (("catalogue", "table", "nope"), "nope"),
    (("catalogue", "table", "stab-13211-long-down", "--rate", "-1"), "rate"),
    (("catalogue", "table", "stab-13211-short-down", "--rate", "25"), "25"),
    (("catalogue", "table", "stab-sweep-up", "--rate", "15"), "Nyquist"),
    (("rehearse", "nope", "--json"), "nope"),
])
def test_user_mistakes_are_one_line_exit_2(args, needle):
    line = assert_one_line_error(run_hapgs(*args))
    assert needle in line
