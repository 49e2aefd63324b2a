"""``hapgs identify`` / ``identifiability`` through a real ``hapgs`` subprocess, on a real lockstep recording."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from sysid.flight import fly_card

pytestmark = pytest.mark.timeout(300)
HAPGS = [sys.executable, "-m", "groundstation.cli"]
SHORT_CARD = ("stab-13211-short-up", "ail-sine-left", "rud-doublet-short-left")


def hapgs(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    env = dict(os.environ, MAVLINK20="1")
    return subprocess.run([*HAPGS, *args], capture_output=True, text=True, timeout=240, env=env, cwd=cwd)


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("flight") / "short.mcap"
    report = fly_card(SHORT_CARD, path, turbulence=True, seed=2, settle_s=3.0, free_response_s=5.0)
    assert [e.state for e in report.entries] == ["completed"] * 3 and report.link_errors == 0
    return path


def test_identify_json_from_a_recording(recording):
    run = hapgs("identify", str(recording), "--free", "a_5_2,b_5_1,a_4_4,b_4_2,b_6_3", "--start", "initial",
                "--json", "--verdicts")
    assert run.returncode == 0, run.stderr
    doc = json.loads(run.stdout)
    assert set(doc) >= {"parameters", "fit", "iterations", "converged"}
    assert [p["name"] for p in doc["parameters"]] == ["a_5_2", "b_5_1", "a_4_4", "b_4_2", "b_6_3"]
    for p in doc["parameters"]:
        assert set(p) >= {"name", "start", "estimate", "std", "relative_error"}
        assert p["estimate"] != p["start"] and p["std"] > 0 and p["relative_error"] == pytest.approx(
            p["std"] / abs(p["estimate"]))
    assert doc["converged"] is True and doc["iterations"] >= 1
    assert {"q", "a_z", "V_TAS"} <= set(doc["fit"]) and 0 <= doc["fit"]["q"]["theil"] < 1
    assert [v["manoeuvre_id"] for v in doc["verdicts"]] == list(SHORT_CARD)
    start = {p["name"]: p["start"] for p in doc["parameters"]}
    assert start["b_5_1"] == -22.1814  # the paper's "Initial mod. value"


def test_identify_writes_tables_and_plots_and_reads_export_csv_slices(recording, tmp_path):
    out = tmp_path / "out"
    run = hapgs("identify", str(recording), "--free", "a_5_2,b_5_1", "--manoeuvres", "stab-13211-short-up",
                "--out", str(out))
    assert run.returncode == 0, run.stderr
    assert "a_5_2" in run.stdout and "1 manoeuvres" in run.stdout
    with open(out / "table.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["parameter"] for r in rows] == ["a_5_2", "b_5_1"]
    assert (out / "table.md").read_text().startswith("| param")
    assert (out / "fig11_longitudinal.png").stat().st_size > 10_000
    from_mcap = {p["name"]: p["estimate"] for p in json.loads((out / "estimate.json").read_text())["parameters"]}
    # the same flight through `hapgs export` CSV slices (SI columns) gives the same estimates
    export = tmp_path / "export"
    run = hapgs("export", str(recording), "--out", str(export), "--format", "csv")
    assert run.returncode == 0, run.stderr
    run = hapgs("identify", str(export), "--free", "a_5_2,b_5_1", "--manoeuvres", "stab-13211-short-up", "--json")
    assert run.returncode == 0, run.stderr
    from_csv = {p["name"]: p["estimate"] for p in json.loads(run.stdout)["parameters"]}
    for name, value in from_mcap.items():
        assert from_csv[name] == pytest.approx(value, rel=0.02), name


def test_identify_start_from_a_previous_json(recording, tmp_path):
    first = hapgs("identify", str(recording), "--free", "a_5_2,b_5_1", "--json")
    path = tmp_path / "prev.json"
    path.write_text(first.stdout)
    again = hapgs("identify", str(recording), "--free", "a_5_2,b_5_1", "--start", str(path), "--json")
    assert again.returncode == 0, again.stderr
    prev = {p["name"]: p["estimate"] for p in json.loads(first.stdout)["parameters"]}
    doc = json.loads(again.stdout)
    assert {p["name"]: p["start"] for p in doc["parameters"]} == prev


def test_an_unexcited_element_is_flagged_not_confident(recording):
    run = hapgs("identify", str(recording), "--free", "b_5_1,b_6_3", "--manoeuvres", "stab-13211-short-up", "--json")
    assert run.returncode == 0, run.stderr
    rudder = next(p for p in json.loads(run.stdout)["parameters"] if p["name"] == "b_6_3")
    assert rudder["identifiable"] is False and rudder["std"] is None and "not excited" in rudder["note"]
    text = hapgs("identify", str(recording), "--free", "b_5_1,b_6_3", "--manoeuvres", "stab-13211-short-up")
    assert "UNIDENTIFIABLE" in text.stdout


@pytest.mark.parametrize(("args", "message"), [
    (["--free", "a_99_1"], "A is 14x14"),
    (["--free", "q_1_1"], "not a matrix element"),
    (["--manoeuvres", "stab-doublet-up"], "not in the sources"),
    (["--start", "nowhere.json"], "neither linear, initial, estimated nor an existing JSON file"),
    (["--qbar-terms", "q"], "--qbar-terms: rows are comma-separated moment states out of p, r"),
])
def test_user_mistakes_are_one_line_and_exit_2(recording, args, message):
    run = hapgs("identify", str(recording), *args)
    assert run.returncode == 2, run.stdout + run.stderr
    assert run.stderr.startswith("hapgs: error:") and message in run.stderr
    assert len(run.stderr.strip().splitlines()) == 1 and "Traceback" not in run.stderr


def test_bad_sources_are_one_line_errors(recording, tmp_path):
    missing = hapgs("identify", str(tmp_path / "none.mcap"))
    assert missing.returncode == 2 and "does not exist" in missing.stderr
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap at all")
    run = hapgs("identify", str(junk))
    assert run.returncode == 2 and "not an MCAP file" in run.stderr
    # a CSV slice with a gap (NaN) in a measured column
    export = tmp_path / "export"
    assert hapgs("export", str(recording), "--out", str(export)).returncode == 0
    slice_path = sorted(export.glob("00_*.csv"))[0]
    lines = slice_path.read_text().splitlines()
    header_at = next(i for i, line in enumerate(lines) if line.startswith("t_s,"))
    names = lines[header_at].split(",")
    columns = [names.index("z_q_rad_s"), names.index("imu.q")]  # the z column and the gyro channel behind it
    for i in range(header_at + 200, header_at + 210):  # 1.0 s into the manoeuvre (the slice starts 1 s early)
        cells = lines[i].split(",")
        for column in columns:
            cells[column] = ""
        lines[i] = ",".join(cells)
    slice_path.write_text("\n".join(lines) + "\n")
    run = hapgs("identify", str(export), "--free", "b_5_1")
    assert run.returncode == 2 and "'q' has 10 NaN" in run.stderr and len(run.stderr.strip().splitlines()) == 1


def test_identifiability_before_flight():
    run = hapgs("identifiability", "stab-13211-short-up", "--free", "a_5_2,b_5_1,b_6_3", "--json")
    assert run.returncode == 0, run.stderr
    bounds = {b["name"]: b for b in json.loads(run.stdout)["bounds"]}
    assert bounds["b_6_3"]["identifiable"] is False and bounds["b_6_3"]["std"] is None
    assert bounds["b_5_1"]["identifiable"] and 0 < bounds["b_5_1"]["relative_std"] < 0.05
    unknown = hapgs("identifiability", "stab-13211-sideways")
    assert unknown.returncode == 2 and "unknown manoeuvre id" in unknown.stderr


def test_identify_method_fem_or_oe_and_the_amplitude_check_switch(recording):
    free = ["--free", "a_4_4,b_4_2,a_6_6,b_6_3", "--manoeuvres", "ail-sine-left,rud-doublet-short-left"]
    fem = hapgs("identify", str(recording), *free, "--json")  # the filter-error method is the default
    oe = hapgs("identify", str(recording), *free, "--method", "oe", "--json", "--no-amplitude-check")
    assert fem.returncode == 0 and oe.returncode == 0, fem.stderr + oe.stderr
    doc_fem, doc_oe = json.loads(fem.stdout), json.loads(oe.stdout)
    assert doc_fem["method"] == "fem" and doc_oe["method"] == "oe"
    assert doc_fem["converged"] and doc_oe["converged"]
    assert [q["state"] for q in doc_fem["process_noise"]] == ["V_TAS", "alpha", "beta"] and "process_noise" not in doc_oe
    assert "innovation_std" in doc_fem["fit"]["beta"] and "innovation_std" not in doc_oe["fit"]["beta"]
    assert doc_fem["amplitude_checked"] is True and doc_oe["amplitude_checked"] is False
    for p in doc_fem["parameters"]:
        assert p["flag"] == "ok" and p["amplitude"] == []  # one amplitude per input here: nothing to compare
    est_fem = {p["name"]: p["estimate"] for p in doc_fem["parameters"]}
    est_oe = {p["name"]: p["estimate"] for p in doc_oe["parameters"]}
    assert est_fem != est_oe  # two estimators, two answers
    text = hapgs("identify", str(recording), *free)
    assert text.returncode == 0 and "filter error" in text.stdout and "process noise on beta" in text.stdout
    bad = hapgs("identify", str(recording), "--method", "ekf")
    assert bad.returncode == 2 and "invalid choice: 'ekf'" in bad.stderr


def test_identify_with_the_yaw_rows_dynamic_pressure_terms(recording, tmp_path):
    out = tmp_path / "qbar"
    run = hapgs("identify", str(recording), "--free", "a_6_4,a_6_6,b_6_3", "--manoeuvres",
                "ail-sine-left,rud-doublet-short-left", "--qbar-terms", "r", "--no-amplitude-check", "--json",
                "--out", str(out))
    assert run.returncode == 0, run.stderr
    doc = json.loads(run.stdout)
    terms = ["b_6_4", "b_6_5", "b_6_6", "b_6_7", "b_6_8"]  # ṙ row, inputs 4-8: dV*beta ... dV*zeta
    assert [p["name"] for p in doc["parameters"]] == ["a_6_4", "a_6_6", "b_6_3", *terms]
    assert doc["converged"] is True
    for p in doc["parameters"]:
        assert p["start"] == (0.0 if p["name"] in terms else p["start"]) and p["std"] > 0
    with open(out / "table.csv") as f:
        derivative = {r["parameter"]: r["derivative"] for r in csv.DictReader(f)}
    assert derivative["b_6_8"] == "∂r'/∂dV*zeta" and derivative["b_6_4"] == "∂r'/∂dV*beta"
