"""Rerun view (save to .rrd, read back) and replay of a recording into Rerun and onto a link."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
import rerun as rr

from telemetry.channels import ChannelMap
from telemetry.link import open_link
from telemetry.link.api import ReceivedMessage
from protocol.mavlink import mavlink, new_codec
from telemetry.recording.reading import Recording
from telemetry.recording.recorder import McapRecorder
from telemetry.replay import replay_recording
from telemetry.rerun_view import RerunMode, RerunModeError, RerunView, parse_rerun_mode
from telemetry.stream import EngineeringStream
from telemetry.synthetic import ManoeuvreWindow, write_synthetic_flight
from tm_traffic import Vehicle, attitude, fhp_message

pytestmark = pytest.mark.timeout(90)


def _rows(path: Path) -> tuple[Counter, dict[str, list]]:
    rows: Counter = Counter()
    scalars: dict[str, list] = {}
    texts: list[str] = []
    for chunk in rr.chunk.RrdReader(path).stream():
        if chunk.is_static:
            continue
        rows[chunk.entity_path] += chunk.num_rows
        batch = chunk.to_record_batch()
        if "Scalars:scalars" in batch.schema.names:
            scalars.setdefault(chunk.entity_path, []).extend(v[0] for v in batch.column("Scalars:scalars").to_pylist())
        if "TextLog:text" in batch.schema.names:
            texts.extend(v[0] for v in batch.column("TextLog:text").to_pylist())
    scalars["__texts__"] = texts
    return rows, scalars


def test_rerun_modes_parse_and_reject_nonsense():
    assert parse_rerun_mode(["spawn"]) == RerunMode("spawn")
    assert parse_rerun_mode(["serve"]) == RerunMode("serve", "9876", "127.0.0.1")
    assert parse_rerun_mode(["connect", "rerun+http://127.0.0.1:9876/proxy"]).kind == "connect"
    for bad in [[], ["save"], ["save", "x.mcap"], ["serve", "port"], ["connect", "http://x"], ["show"]]:
        with pytest.raises(RerunModeError):
            parse_rerun_mode(bad)


def test_live_link_to_rrd_with_envelope_lines_surfaces_and_events(tmp_path):
    path = tmp_path / "live.rrd"
    link = open_link("udpin:127.0.0.1:0")
    cmap = ChannelMap.protocol_default()
    stream = EngineeringStream(link, cmap)
    view = RerunView(RerunMode("save", str(path)), units=cmap.units, batch_interval_s=0.05)
    view.attach(stream, link)
    vehicle = Vehicle(link.local_address)
    try:
        for i in range(120):
            vehicle.send(mavlink.MAVLink_debug_float_array_message(i * 10_000, b"FHP", 1, [9.0 + i / 100, 2.0, 0.0, 1e5, 1e5] + [0.0] * 53))
            vehicle.send(mavlink.MAVLink_debug_float_array_message(i * 10_000, b"SURF", 2, [3.0, 0, 0, 2.5, 0, 0] + [0.0] * 52))
            vehicle.send(attitude(i * 10, roll=0.2))
            if i % 40 == 0:
                time.sleep(0.06)  # let a few batches go out while data flows
        vehicle.send(mavlink.MAVLink_statustext_message(6, b"HPG: verified stab-13211", 0, 0))
        link.flush()
        view.log_event("warning", "envelope.alert", "V_TAS below V_O,min", v_tas_m_s=9.0)
    finally:
        vehicle.close()
        link.close()
        view.close()
    rows, scalars = _rows(path)
    assert rows["/channels/fhp/v_tas"] == 120 and rows["/speed/v_tas"] == 120
    assert scalars["/channels/fhp/v_tas"][:3] == pytest.approx([9.0, 9.01, 9.02], abs=1e-5)
    assert set(scalars["/speed/V_S"]) == {6.5} and set(scalars["/speed/V_NE"]) == {14.5}
    assert set(scalars["/speed/V_O_min"]) == {9.1} and set(scalars["/speed/V_O_max"]) == {11.0}
    assert set(scalars["/surfaces/stabiliser/cmd"]) == {3.0} and set(scalars["/surfaces/stabiliser/act"]) == {2.5}
    assert rows["/aircraft"] > 0 and rows["/channels/att/phi"] == 120
    assert any("HPG: verified" in t for t in scalars["__texts__"]) and any("envelope.alert" in t for t in scalars["__texts__"])
    assert view.samples_sent >= 120 * 3
    assert any(r.blueprints() for r in [rr.chunk.RrdReader(path)])  # the layout travels with the data


def test_replay_sends_exact_frames_to_a_link_and_fills_rerun(tmp_path):
    flight = tmp_path / "short.mcap"
    write_synthetic_flight(flight, 3.0, windows=[ManoeuvreWindow("ail-121-left", 1.0, 1.5, 4.0)])
    with Recording(flight) as rec:
        recorded = [frame for _t, frame in rec.iter_raw()]
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 * 1024 * 1024)
    sink.settimeout(2.0)
    link = open_link(f"udpout:127.0.0.1:{sink.getsockname()[1]}")
    rrd = tmp_path / "replay.rrd"
    view = RerunView(RerunMode("save", str(rrd)))
    try:
        report = replay_recording(flight, view=view, link=link, speed=0)
        received = []
        while len(received) < len(recorded):
            received.append(sink.recvfrom(2048)[0])
    finally:
        link.close()
        view.close()
        sink.close()
    assert report.frames == len(recorded) and report.undecodable == 0 and report.events == 2
    assert received == recorded
    assert report.duration_s == pytest.approx(3.0, abs=0.05)
    rows, scalars = _rows(rrd)
    assert rows["/channels/fhp/v_tas"] == 300
    assert any("ail-121-left" in t for t in scalars["__texts__"])


def test_replay_is_paced_by_speed(tmp_path):
    flight = tmp_path / "paced.mcap"
    write_synthetic_flight(flight, 1.0)
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 * 1024 * 1024)
    link = open_link(f"udpout:127.0.0.1:{sink.getsockname()[1]}")
    try:
        t0 = time.monotonic()
        replay_recording(flight, link=link, speed=2.0)
        elapsed = time.monotonic() - t0
    finally:
        link.close()
        sink.close()
    assert 0.45 < elapsed < 3.0  # 1 s of flight at 2x is about 0.5 s


def test_serve_binds_loopback_only(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    view = RerunView(parse_rerun_mode(["serve", str(port)]))
    try:
        assert view.where == f"rerun+http://127.0.0.1:{port}/proxy"
        assert _listening_on(port) == ["0100007F:%04X" % port]  # 127.0.0.1 only, not 0.0.0.0
        view.add_samples(time.time_ns(), {"fhp.v_tas": 10.0})
        server_session = view._server.pid
        assert _session_members(server_session)  # the server runs in a session of its own
    finally:
        view.close()
    # The server and everything it started end with the view: the pip `rerun` wrapper used to be
    # terminated alone, leaving the native server orphaned and holding the port.
    assert _session_members(server_session) == []
    assert _listening_on(port) == []


def _listening_on(port: int) -> list[str]:
    listening = [line.split()[1] for line in Path("/proc/net/tcp").read_text().splitlines()[1:] if line.split()[3] == "0A"]
    return [addr for addr in listening if int(addr.split(":")[1], 16) == port]


def _session_members(session_id: int) -> list[int]:
    members = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rpartition(")")[2].split()
        except OSError:  # the process ended while we looked
            continue
        if int(fields[3]) == session_id and fields[0] != "Z":
            members.append(int(stat.parent.name))
    return members


def test_rerun_mcap_convert_decodes_the_recording_field_by_field(tmp_path):
    # The requirement on the encoding: not opaque blobs in Rerun, but one typed field
    # per MAVLink field and per engineering channel.
    path = tmp_path / "flight.mcap"
    rec = McapRecorder(path, channel_map=ChannelMap.protocol_default())
    codec, dec = new_codec(1, 1), new_codec(2, 2)
    for i in range(20):
        for msg in (attitude(10 * i, roll=0.25), fhp_message(10_000 * i, 11.5)):
            frame = bytes(msg.pack(codec))
            rec.record(ReceivedMessage(dec.parse_buffer(frame)[0], 1_700_000_000_000_000_000 + i * 10_000_000, frame, i * 10_000_000))
    rec.close()
    rerun_cli = Path(sys.executable).with_name("rerun")
    out = tmp_path / "flight.rrd"
    result = subprocess.run([str(rerun_cli), "mcap", "convert", str(path), "-o", str(out), "-d", "protobuf", "--disable-raw-fallback"],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    rows: dict[str, list[dict]] = {}
    for chunk in rr.chunk.RrdReader(out).stream():
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name.endswith(":message"):
                rows.setdefault(chunk.entity_path, []).extend(v[0] for v in batch.column(name).to_pylist())
    attitude_rows = rows["/mavlink/ATTITUDE"]
    assert len(attitude_rows) == 20
    assert sorted(r["time_boot_ms"] for r in attitude_rows) == [10 * i for i in range(20)]
    assert {r["roll"] for r in attitude_rows} == {0.25} and {r["mav_sysid"] for r in attitude_rows} == {1}
    fhp_rows = rows["/eng/FHP"]
    assert len(fhp_rows) == 20 and {r["v_tas"] for r in fhp_rows} == {11.5}
    assert sorted(r["vehicle_time_ns"] for r in fhp_rows) == [i * 10_000_000 for i in range(20)]
