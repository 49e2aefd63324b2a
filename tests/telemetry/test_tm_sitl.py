"""End to end with helper C's SITL autopilot: channel map over MAVLink FTP, live channels, recording."""

from __future__ import annotations

import time

import pytest
from mcap.reader import make_reader

from telemetry.ftp import load_channel_map
from telemetry.link import open_link
from telemetry.recording.io import decoder_factories
from telemetry.recording.recorder import McapRecorder
from telemetry.stream import EngineeringStream

runner = pytest.importorskip("sim_bridge.autopilot.runner", reason="SITL autopilot not in the tree yet")
model = pytest.importorskip("sim_bridge.model", reason="SITL flight model not in the tree yet")
pytestmark = pytest.mark.timeout(90)


@pytest.mark.parametrize("scheme", ["udpin", "tcpin"])
def test_sitl_channel_map_stream_and_recording(tmp_path, scheme):
    vehicle = runner.SitlVehicle(model.FlexibleHapSim(dt_s=0.01, seed=0, turbulence=False), f"{scheme}:127.0.0.1:0")
    vehicle.start()
    host, port = vehicle.local_address
    link = open_link(f"{'udpout' if scheme == 'udpin' else 'tcp'}:{host}:{port}", heartbeat=True)
    try:
        link.wait_for("HEARTBEAT", timeout_s=10.0)
        cmap = load_channel_map(link)
        assert {"FHP", "SURF", "STRUCT", "LOADS", "AIR"} <= {a.name for a in cmap.arrays.values()}
        assert cmap.unit("fhp.v_tas") == "m/s"
        stream = EngineeringStream(link, cmap)
        samples = []
        stream.subscribe_channels(lambda t, v: samples.append((t, v)), channels=["fhp.v_tas", "air.v_tas"])
        rec = McapRecorder(tmp_path / "sitl.mcap", channel_map=cmap, metadata={"flight": {"flight_id": "sitl"}})
        rec.attach(link)
        rec.log_event("info", "manoeuvre.start", "trim hold", manoeuvre_id="none")
        time.sleep(2.0)
        link.flush()
        rec.close()
        stats = link.stats()
    finally:
        link.close()
        vehicle.close()
    assert stats.bad_crc == 0 and stats.malformed == 0 and stats.seq_lost == 0
    assert stats.by_type.get("ATTITUDE", 0) > 40 and stats.by_type.get("DEBUG_FLOAT_ARRAY", 0) > 100
    v_tas = [v["fhp.v_tas"] for _t, v in samples if "fhp.v_tas" in v]
    assert len(v_tas) > 50 and all(7.0 < v < 13.0 for v in v_tas)  # trimmed at 10 m/s (paper 6.2)
    assert link.clock_offset() is not None
    with open(tmp_path / "sitl.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=decoder_factories())
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()}
        assert {"/eng/FHP", "/eng/STRUCT", "/eng/LOADS", "/mavlink/ATTITUDE", "/mavlink/raw"} <= topics
        struct_fields = next(d for _s, c, _m, d in reader.iter_decoded_messages(topics=["/eng/STRUCT"]))
        assert len(struct_fields.ListFields()) > 3


def test_sync_clock_counts_answers_that_beat_the_wait():
    """TIMESYNC against the SITL when every answer is decoded before the sender waits for it (what a
    CPU hog does to the sending thread; forced here by a send that returns only after its answer)."""
    import threading

    vehicle = runner.SitlVehicle(model.FlexibleHapSim(dt_s=0.01, seed=0, turbulence=False), "tcpin:127.0.0.1:0")
    vehicle.start()
    host, port = vehicle.local_address
    link = open_link(f"tcp:{host}:{port}")
    try:
        answers = threading.Semaphore(0)
        asked: set[int] = set()
        # an answer carries the request's ts1
        link.subscribe(lambda r: answers.release() if r.msg.ts1 in asked else None, types=("TIMESYNC",))
        real_send = link.send
        caller = threading.current_thread()

        def sender_that_loses_the_cpu(msg):
            # only sync_clock's own requests: the link's decoder thread also sends (it answers the
            # vehicle's TIMESYNC requests), and must not wait for anything
            ours = msg.get_type() == "TIMESYNC" and msg.tc1 == 0 and threading.current_thread() is caller
            if ours:
                asked.add(msg.ts1)
            real_send(msg)
            if ours:
                assert answers.acquire(timeout=30.0), "the SITL did not answer TIMESYNC"

        link.send = sender_that_loses_the_cpu
        offset = link.sync_clock(timeout_s=1.0)  # raised "no TIMESYNC answer" before
        assert offset.method == "timesync"
    finally:
        link.close()
        vehicle.close()
