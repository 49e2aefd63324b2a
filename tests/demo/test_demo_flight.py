"""``hapgs demo``: the README's main job, run as a user runs it (a subprocess), products read back."""

from __future__ import annotations

import csv
import os
import subprocess
import sys

import pytest
from mcap.reader import make_reader

pytestmark = pytest.mark.timeout(240)


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "flight"
    env = dict(os.environ, MAVLINK20="1")
    proc = subprocess.run(
        [sys.executable, "-m", "groundstation.cli", "demo", "--out", str(out),
         "--manoeuvre", "stab-doublet-down", "--manoeuvre", "rud-doublet-short-left"],
        capture_output=True, text=True, env=env, timeout=220,
    )
    return out, proc


def test_demo_flies_through_the_real_path_and_exits_zero(demo_run):
    out, proc = demo_run
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    text = proc.stdout
    # progress of every step of the real path, in order
    for step in ("uploading over MAVLink FTP", "verified by the autopilot", "running", "completed"):
        assert step in text
    assert text.index("uploading over MAVLink FTP") < text.index("verified by the autopilot") < text.index(": running")
    assert "HPG_FREE_S = 8 s" in text


def test_summary_table_has_every_manoeuvre_within_the_paper_limits(demo_run):
    _out, proc = demo_run
    rows = {line.split()[0]: line.split() for line in proc.stdout.splitlines()
            if line.startswith(("stab-", "rud-", "ail-"))}
    assert set(rows) == {"stab-doublet-down", "rud-doublet-short-left"}
    for name, cells in rows.items():
        assert cells[1] == "completed", name
        v_min, v_max, phi, nz_min, nz_max, load = map(float, cells[2:8])
        assert 9.1 - 0.3 < v_min <= 10.0 <= v_max < 11.0 + 0.3  # Table 4 band, touched at most briefly
        assert phi < 7.0 and 0.75 <= nz_min <= 1.0 <= nz_max <= 1.25 and load < 0.5  # sec. 4.3, sec. 5
        assert cells[8] in ("adequate", "repeat"), cells  # the service's quick-look verdict of the run


def test_summary_gives_the_quick_look_verdict_with_its_reason(demo_run):
    _out, proc = demo_run
    text = proc.stdout
    assert "quick-look verdicts" in text
    block = text[text.index("quick-look verdicts"):]
    # the rudder doublet's class targets (Dutch roll / yaw) are judged by name against the threshold
    line = next(line for line in block.splitlines() if line.strip().startswith("rud-doublet-short-left:"))
    assert "b_6_3" in line or "a_6_6" in line, line


def test_recording_is_an_indexed_mcap_with_events_and_raw_frames(demo_run):
    out, _proc = demo_run
    recording = out / "data" / "recordings" / "flight-1.mcap"
    with open(recording, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes  # fully indexed
        topics = {channel.topic for channel in summary.channels.values()}
        counts = summary.statistics.channel_message_counts
    assert "/mavlink/raw" in topics and "/events" in topics
    assert sum(counts.values()) > 5000


def test_products_exist_slices_plots_and_rrd(demo_run):
    out, proc = demo_run
    plots = sorted((out / "plots").glob("*.png"))
    assert [p.name.split("_", 1)[1] for p in plots] == ["stab-doublet-down.png", "rud-doublet-short-left.png"]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 20_000 for p in plots)
    assert (out / "flight.rrd").stat().st_size > 10_000
    with open(out / "export" / "summary.csv", newline="") as f:
        summary = list(csv.DictReader(f))
    assert len(summary) == 2
    slices = sorted((out / "export").glob("0*_*.csv"))
    assert len(slices) == 2
    with open(slices[0], newline="") as f:
        header = next(row for row in csv.reader(f) if row and not row[0].startswith("#"))
    assert header[0] == "t_s" and "u_stabiliser_deg" in header and "z_v_tas_m_s" in header
    assert str(out / "flight.rrd") in proc.stdout


def test_demo_refuses_an_output_folder_that_already_holds_a_flight(demo_run):
    out, _proc = demo_run
    proc = subprocess.run([sys.executable, "-m", "groundstation.cli", "demo", "--out", str(out)],
                          capture_output=True, text=True, timeout=60, env=dict(os.environ, MAVLINK20="1"))
    assert proc.returncode == 2
    assert "already holds a demo flight" in proc.stderr and "Traceback" not in proc.stderr
