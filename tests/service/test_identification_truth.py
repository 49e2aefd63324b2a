"""The SITL's true values are claimed only for a flight its recording says was flown against the
embedded SITL, whatever the service that estimates it flies now."""

from __future__ import annotations

from pathlib import Path

from mcap.writer import Writer

from groundstation.app.services.flights import EMBEDDED_SITL
from groundstation.app.services.identification_jobs import flown_against_embedded_sitl


def segment(path: Path, flown_against: str | None) -> str:
    with path.open("wb") as stream:
        writer = Writer(stream)
        writer.start(profile="", library="test")
        meta = {"hapgs.flight_id": "1"}
        if flown_against is not None:
            meta["hapgs.flown_against"] = flown_against
        writer.add_metadata("flight", meta)
        writer.finish()
    return str(path)


def test_truth_only_for_segments_flown_against_the_embedded_sitl(tmp_path) -> None:
    sitl = segment(tmp_path / "a.mcap", EMBEDDED_SITL)
    sitl2 = segment(tmp_path / "b.mcap", EMBEDDED_SITL)
    real = segment(tmp_path / "c.mcap", "tcp:127.0.0.1:5760")
    unknown = segment(tmp_path / "d.mcap", None)  # recorded outside the service, or before this field
    broken = tmp_path / "e.mcap"
    broken.write_bytes(b"\x89MCAP0\r\n garbage")
    assert flown_against_embedded_sitl([sitl, sitl2]) is True
    assert flown_against_embedded_sitl([sitl, real]) is False  # one segment from a real aircraft: no truth
    assert flown_against_embedded_sitl([real]) is False
    assert flown_against_embedded_sitl([unknown]) is False
    assert flown_against_embedded_sitl([sitl, str(broken)]) is False
    assert flown_against_embedded_sitl([]) is False
