"""The verdict read from a segment still being written: a real recording cut where the recorder
may be (no summary, no footer) and grown in place, read incrementally, gives the same verdict as
the finished file; before the manoeuvre is in it, a one-line reason."""

from __future__ import annotations

import json
from pathlib import Path

from groundstation.app.services.identification_jobs import _scans, verdict_job
from telemetry.recording import Recording

MANOEUVRE = "ail-121-left"


def _verdict(path: Path, scratch: Path, started_ns: int, ended_ns: int) -> dict:
    ok, data = verdict_job(str(path), MANOEUVRE, ended_ns, str(scratch), started_ns, wait_s=0.0)
    assert ok == "ok"
    return json.loads(data)


def test_a_growing_segment_is_read_incrementally_and_gives_the_finished_files_verdict(short_recording, tmp_path):
    with Recording(short_recording) as rec:
        flown = next(m for m in rec.manoeuvres() if m.manoeuvre_id == MANOEUVRE)
    data = short_recording.read_bytes()
    # the footer (opcode, length, summary_start, ...) sits before the closing magic: where the data ends
    footer = data[-8 - 29:-8]
    assert footer[0] == 0x02
    summary_start = int.from_bytes(footer[9:17], "little")
    assert 0 < summary_start < len(data)
    finished = _verdict(short_recording, tmp_path / "scratch", flown.start_ns, flown.end_ns)
    assert finished["ok"] and finished["verdict"]["manoeuvre_id"] == MANOEUVRE

    growing = tmp_path / "flight-1.mcap"
    growing.write_bytes(data[: len(data) // 4])  # the first manoeuvre only: the 121 is not flown yet
    early = _verdict(growing, tmp_path / "scratch", flown.start_ns, flown.end_ns)
    assert early["ok"] is False and MANOEUVRE in early["error"] and "\n" not in early["error"]
    scan = next(s for (p, _d, _i), s in _scans.items() if p == str(growing))
    read_before = scan.offset
    assert 0 < read_before <= len(data) // 4
    with open(growing, "ab") as f:  # the recorder writes on, in place (a cut record at the end included)
        f.write(data[len(data) // 4: summary_start - 7])
    with open(growing, "ab") as f:
        f.write(data[summary_start - 7: summary_start])
    later = _verdict(growing, tmp_path / "scratch", flown.start_ns, flown.end_ns)
    assert scan.offset > read_before  # the same scan went on from where it stopped
    assert later["ok"], later
    assert later["verdict"] == finished["verdict"]  # the window copy holds exactly the manoeuvre's data
    assert not any((tmp_path / "scratch").iterdir())  # the copies are gone
