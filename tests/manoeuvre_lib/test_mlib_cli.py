"""``hapgs catalogue ...`` run as a real subprocess: output, exit codes, one-line errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from manoeuvre_lib import Table, render_table

ROOT = Path(__file__).resolve().parents[2]


def hapgs(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, MAVLINK20="1", PYTHONPATH=str(ROOT))
    return subprocess.run(
        [sys.executable, "-m", "groundstation.cli", "catalogue", *args],
        capture_output=True, text=True, cwd=ROOT, env=env, timeout=timeout,
    )


def test_list_text_shows_all_20_approved():
    result = hapgs("list")
    assert result.returncode == 0, result.stderr
    rows = [line for line in result.stdout.splitlines() if line.split() and line.split()[0].count("-") >= 2]
    assert len(rows) == 20
    assert all(row.rstrip().endswith("yes") for row in rows)
    assert rows[0].split()[0] == "stab-13211-long-up" and rows[-1].split()[0] == "rud-sweep-right"


def test_list_json(catalogue):
    result = hapgs("list", "--json")
    assert result.returncode == 0, result.stderr
    data = json.loads(result.stdout)
    assert data["content_hash"] == catalogue.content_hash
    assert [m["spec"]["id"] for m in data["manoeuvres"]] == list(catalogue)
    assert all(m["approved"] for m in data["manoeuvres"])
    durations = {m["spec"]["id"]: m["nominal_duration_s"] for m in data["manoeuvres"]}
    assert durations["ail-121-left"] == 20.0 and durations["rud-doublet-long-right"] == 10.0


def test_show_json_has_parameters_approval_and_properties(catalogue):
    result = hapgs("show", "ail-sine-left", "--json")
    assert result.returncode == 0, result.stderr
    data = json.loads(result.stdout)
    assert data["spec"]["frequency_hz"] == 1.0 and data["spec"]["amplitude_deg"] == 4.5
    assert data["approved"] is True
    assert data["approval"]["content_hash"] == catalogue["ail-sine-left"].spec.content_hash
    assert data["properties"]["ideal"]["peak_rate_deg_s"] == pytest.approx(28.3, abs=0.1)
    assert data["limiter_change"]["changed"] is False
    bands = data["properties"]["executed"]["band_energy"]
    assert sum(b[2] for b in bands) == pytest.approx(1.0)


def test_show_text():
    result = hapgs("show", "stab-13211-long-down")
    assert result.returncode == 0, result.stderr
    assert "content_hash: sha256:" in result.stdout
    assert "approval: approved" in result.stdout
    assert "net_area_deg_s" in result.stdout and "first down" in result.stdout


def test_table_csv_matches_the_library(catalogue):
    result = hapgs("table", "rud-doublet-short-right", "--rate", "50")
    assert result.returncode == 0, result.stderr
    assert result.stdout == render_table(catalogue["rud-doublet-short-right"].spec, rate_hz=50.0).to_csv()
    lines = result.stdout.splitlines()
    assert lines[0] == "t_s,stabiliser_deg,aileron_deg,rudder_deg"
    rudder = np.array([float(l.split(",")[3]) for l in lines[1:]])
    assert rudder[0] == 0.0 and rudder[-1] == 0.0 and rudder[np.flatnonzero(rudder)[0]] < 0  # first right
    assert np.max(np.abs(np.diff(rudder))) <= 30.0 / 50.0 + 1e-6


def test_table_ideal_and_file_format():
    ideal = hapgs("table", "stab-doublet-down", "--ideal")
    assert ideal.returncode == 0
    values = np.array([float(l.split(",")[1]) for l in ideal.stdout.splitlines()[1:]])
    assert set(np.unique(values)) == {-10.0, 0.0, 10.0}
    upload = hapgs("table", "stab-doublet-down", "--file-format")
    assert upload.returncode == 0
    table = Table.from_file_bytes(upload.stdout.encode())
    table.check_limits()
    assert table.manoeuvre_id == "stab-doublet-down"


def test_plot_writes_a_png(tmp_path):
    out = tmp_path / "doublet.png"
    result = hapgs("plot", "rud-doublet-long-left", "-o", str(out))
    assert result.returncode == 0, result.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert out.stat().st_size > 20_000


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (("show", "stab-dublet-up"), ["unknown manoeuvre id 'stab-dublet-up'", "stab-doublet-up"]),
        (("table", "nope"), ["unknown manoeuvre id 'nope'"]),
        (("table", "stab-sweep-up", "--rate", "20"), ["rate_hz = 20", "Nyquist", "10 Hz"]),
        (("table", "ail-121-left", "--rate", "0"), ["rate_hz = 0", "> 0"]),
        (("table", "stab-13211-short-up", "--rate", "25"), ["rate_hz = 25", "multiple of 2 Hz"]),
        (("plot", "ail-121-left", "-o", "/nonexistent-dir/x.png"), ["does not exist"]),
        (("plot", "ail-121-left", "-o", "x.txt"), ["output", ".png"]),
    ],
)
def test_user_mistakes_give_one_line_and_exit_2(args, words):
    result = hapgs(*args)
    assert result.returncode == 2
    assert result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("hapgs: error: ")
    assert "Traceback" not in result.stderr
    for word in words:
        assert word in lines[0]


def test_bad_catalogue_file_and_unapproved_entry(tmp_path):
    path = tmp_path / "cat.toml"
    path.write_text(
        '[catalogue]\nversion = "x"\n[[manoeuvre]]\nid = "t-doublet-down"\nsurface = "stabiliser"\n'
        'kind = "multistep"\ndirection = "down"\namplitude_deg = 40.0\npattern = "11"\nbase_duration_s = 1.0\n'
    )
    bad = hapgs("--catalogue", str(path), "list")
    assert bad.returncode == 2
    assert "amplitude_deg = 40.0" in bad.stderr and "15 deg" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
    path.write_text(path.read_text().replace("40.0", "4.0"))
    listed = hapgs("--catalogue", str(path), "list")
    assert listed.returncode == 0 and listed.stdout.rstrip().endswith("NO")
    table = hapgs("--catalogue", str(path), "table", "t-doublet-down")
    assert table.returncode == 0
    assert "not approved" in table.stderr
    missing = hapgs("--catalogue", str(tmp_path / "missing.toml"), "list")
    assert missing.returncode == 2 and "missing.toml" in missing.stderr


def test_write_catalogue_plots(tmp_path, catalogue):
    from groundstation.cli.catalogue import write_catalogue_plots
    from manoeuvre_lib import Catalogue

    subset = Catalogue([catalogue["stab-doublet-up"], catalogue["ail-sine-right"]], version="t")
    paths = write_catalogue_plots(tmp_path / "plots", catalogue=subset)
    assert [p.name for p in paths] == ["stab-doublet-up.png", "ail-sine-right.png"]
    assert all(p.stat().st_size > 20_000 for p in paths)


def test_reader_closing_the_pipe_early_gives_no_traceback():
    """Like ``hapgs catalogue table ... | true``: the reader is gone before the first write."""
    env = dict(os.environ, MAVLINK20="1", PYTHONPATH=str(ROOT))
    read_end, write_end = os.pipe()
    proc = subprocess.Popen(
        [sys.executable, "-m", "groundstation.cli", "catalogue", "table", "stab-doublet-up"],
        stdout=write_end, stderr=subprocess.PIPE, cwd=ROOT, env=env,
    )
    os.close(write_end)
    os.close(read_end)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1
    assert b"Traceback" not in err and err == b""
