"""Post-flight export from a synthetic recording made of real MAVLink frames."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from telemetry.channels import ChannelMap
from telemetry.export import SPEED_ENVELOPE_M_S, export_recording
from telemetry.recording.reading import Recording
from telemetry.recording.errors import ManoeuvreNotFound, RecordingError
from telemetry.synthetic import ManoeuvreWindow, write_synthetic_flight

pytestmark = pytest.mark.timeout(120)
ROOT = Path(__file__).resolve().parents[2]
WINDOWS = [ManoeuvreWindow("stab-13211-long-down", 8.0, 7.0, 5.0), ManoeuvreWindow("rud-doublet-short-left", 22.0, 3.0, 2.0, aborted=True)]


@pytest.fixture(scope="module")
def flight(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("flight") / "flight.mcap"
    write_synthetic_flight(path, 32.0, windows=WINDOWS)
    return path


def test_manoeuvres_are_found_from_events(flight):
    with Recording(flight) as rec:
        flown = rec.manoeuvres()
    assert [(m.manoeuvre_id, m.status) for m in flown] == [("stab-13211-long-down", "completed"), ("rud-doublet-short-left", "aborted")]
    assert flown[0].duration_s == pytest.approx(7.0, abs=0.02)


def test_csv_slices_are_resampled_with_u_and_z_and_a_peaks_table(flight, tmp_path):
    result = export_recording(flight, tmp_path, fmt="csv", rate_hz=50.0)
    assert [p.name for p in result.files] == ["00_stab-13211-long-down.csv", "01_rud-doublet-short-left.csv"]
    table = result.slices[0]
    assert np.allclose(np.diff(table.t_s), 0.02)
    assert table.t_s[0] == pytest.approx(-1.0) and table.t_s[-1] == pytest.approx(10.0, abs=0.02)  # 1 s before, 3 s after
    u = table.columns["u_stabiliser_deg"]
    inside = (table.t_s > 0.1) & (table.t_s < 2.9)  # first "3" block of the 3-2-1-1 at +amplitude
    assert np.allclose(u[inside], 5.0 * 0.98, atol=1e-4)
    assert table.sources["z_v_tas_m_s"] == "air.v_tas" and table.sources["u_stabiliser_deg"] == "surf.act_stabiliser"
    assert np.all(np.isfinite(table.columns["z_q_rad_s"]))
    # the measured outputs are SI like the model's: air-data angles in rad, not the channels' degrees
    assert table.units["z_alpha_rad"] == "rad" and table.units["z_beta_rad"] == "rad"
    assert np.allclose(table.columns["z_alpha_rad"][inside], np.radians(2.0 + 0.3 * 5.0), atol=2e-3)
    assert np.allclose(table.columns["z_beta_rad"][inside], np.radians(0.1), atol=1e-6)
    assert "z_alpha_deg" not in table.columns
    with open(tmp_path / "summary.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["status"] for r in rows] == ["completed", "aborted"]
    assert float(rows[0]["u_stabiliser_peak_deg"]) == pytest.approx(4.9, abs=1e-3)
    assert float(rows[1]["u_stabiliser_peak_deg"]) == pytest.approx(1.96, abs=1e-3)
    v_min = float(rows[0]["v_tas_min_m_s"])
    assert float(rows[0]["margin_to_v_s_m_s"]) == pytest.approx(v_min - SPEED_ENVELOPE_M_S["V_S"], abs=1e-4)
    with open(result.files[0]) as f:
        header = [line for line in f if not line.startswith("#")][0].strip().split(",")
    assert header[:4] == ["t_s", "u_stabiliser_deg", "u_aileron_deg", "u_rudder_deg"] and "z_alpha_rad" in header
    assert float(rows[0]["alpha_max_deg"]) == pytest.approx(2.0 + 0.3 * 5.0, abs=0.1)  # the summary keeps degrees


def test_parquet_and_mcap_slices_and_manoeuvre_filter(flight, tmp_path):
    import pyarrow.parquet as pq
    from mcap.reader import make_reader

    result = export_recording(flight, tmp_path / "pq", fmt="parquet", manoeuvre_id="rud-doublet-short-left")
    assert len(result.files) == 1
    table = pq.read_table(result.files[0])
    assert table.schema.field("z_v_tas_m_s").metadata[b"unit"] == b"m/s"
    assert table.schema.metadata[b"status"] == b"aborted"
    result = export_recording(flight, tmp_path / "mc", fmt="mcap", manoeuvre_id="stab-13211-long-down")
    with open(result.files[0], "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()}
        assert {"/mavlink/raw", "/eng/FHP", "/events", "/mavlink/ATTITUDE"} <= topics
        man = result.slices[0].manoeuvre
        assert summary.statistics.message_start_time >= man.start_ns - 1_000_000_000
        assert summary.statistics.message_end_time <= man.end_ns + 3_000_000_000
    with pytest.raises(ManoeuvreNotFound, match="stab-13211-long-down"):
        export_recording(flight, tmp_path / "none", manoeuvre_id="never-flown")


def test_a_slice_reads_only_the_chunks_it_needs(flight):
    with Recording(flight) as rec:
        man = rec.manoeuvres()[1]
        rec.read_channels(man.start_ns, man.end_ns)
        assert 0 < rec._index.bytes_read < 0.5 * flight.stat().st_size


def test_bad_recordings_are_reported(tmp_path, flight):
    notes = tmp_path / "notes.mcap"
    notes.write_text("not a recording")
    with pytest.raises(RecordingError, match="not an MCAP"):
        export_recording(notes, tmp_path / "o")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(flight.read_bytes()[: flight.stat().st_size // 2])
    with pytest.raises(RecordingError, match="recover"):
        export_recording(cut, tmp_path / "o")


def test_cli_export_prints_where_the_files_are(flight, tmp_path):
    out = tmp_path / "cli"
    result = subprocess.run([sys.executable, "-m", "groundstation.cli", "export", str(flight), "--out", str(out), "--format", "csv"],
                            cwd=ROOT, capture_output=True, text=True, env=dict(os.environ, MAVLINK20="1"))
    assert result.returncode == 0, result.stderr
    assert str(out / "00_stab-13211-long-down.csv") in result.stdout and "summary.csv" in result.stdout
    assert "[0/2]" in result.stderr  # progress
    bad = subprocess.run([sys.executable, "-m", "groundstation.cli", "export", str(flight), "--out", str(out), "--manoeuvre", "nope"],
                         cwd=ROOT, capture_output=True, text=True, env=dict(os.environ, MAVLINK20="1"))
    assert bad.returncode == 2 and "not flown" in bad.stderr


def test_demo_plots_still_get_degrees_from_the_si_slices(flight, tmp_path):
    from groundstation.demo import slice_plot_channels

    table = export_recording(flight, tmp_path, fmt="csv").slices[0]
    channels = slice_plot_channels(table.columns)
    assert np.allclose(channels["alpha_deg"], np.degrees(table.columns["z_alpha_rad"]), equal_nan=True)
    inside = (table.t_s > 0.1) & (table.t_s < 2.9)
    assert np.allclose(channels["alpha_deg"][inside], 2.0 + 0.3 * 5.0, atol=0.1)
    assert np.allclose(channels["q_deg_s"], np.degrees(table.columns["z_q_rad_s"]), equal_nan=True)


def test_the_fallback_layout_names_the_sitls_own_channels():
    """docs/protocol.md's FHP, SURF and AIR arrays, used when the vehicle's map cannot be read,
    carry the names and units the SITL publishes (the export looks them up by name)."""
    from sim_bridge.model import FlexibleHapSim

    fallback = ChannelMap.protocol_default()
    published = {a.array_id: a for a in FlexibleHapSim(seed=1).channel_map()}
    for array in fallback.arrays.values():
        theirs = published[array.array_id]
        assert [(c.name, c.unit) for c in array.channels] == [(c.name, c.unit) for c in theirs.channels], array.name


def test_the_summary_gives_the_load_factor_range(flight, tmp_path):
    export_recording(flight, tmp_path, fmt="csv", rate_hz=50.0)
    with open(tmp_path / "summary.csv") as f:
        rows = list(csv.DictReader(f))
    # the synthetic AIR array: n_z = 1 + 0.02 * commanded stabiliser (deg), the 13211 at 5 deg both ways
    assert float(rows[0]["n_z_max"]) == pytest.approx(1.0 + 0.02 * 5.0, abs=1e-4)
    assert float(rows[0]["n_z_min"]) == pytest.approx(1.0 - 0.02 * 5.0, abs=1e-4)
