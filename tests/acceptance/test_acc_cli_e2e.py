"""Acceptance: the bench-test and post-flight commands of the README against a real ``hapgs sitl``.

``hapgs upload``, ``hapgs record``, ``hapgs mcap recover``, ``hapgs export`` and the one-command
``hapgs demo`` (README "Quick start": the main job), all as subprocesses.
"""

from __future__ import annotations

import json
import re

import pytest

from acc_support import assert_one_line_error, run_hapgs, start_sitl

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def sitl_port():
    process, port = start_sitl()
    yield port
    process.stop()


def test_upload_verifies_on_the_player(sitl_port):
    proc = run_hapgs("upload", "rud-doublet-short-left", "--mavlink", f"udpout:127.0.0.1:{sitl_port}", "--json")
    assert proc.returncode == 0, proc.stderr[-1500:]
    report = json.loads(proc.stdout)
    assert report["verified"] is True and report["remote_path"] == "/hapgs/manoeuvre.csv"
    assert report["manoeuvre_id"] == "rud-doublet-short-left"
    assert report["content_hash"].startswith("sha256:")
    assert report.get("player") == "VERIFIED"


def test_upload_to_a_remote_path_checks_the_crc_only(sitl_port):
    proc = run_hapgs("upload", "ail-sine-left", "--mavlink", f"udpout:127.0.0.1:{sitl_port}",
                     "--remote-path", "/hapgs/bench.csv")
    assert proc.returncode == 0, proc.stderr[-1500:]
    assert "/hapgs/bench.csv" in proc.stdout and "match" in proc.stdout


@pytest.mark.parametrize("args,needle", [
    (("upload", "nope", "--mavlink", "udpout:127.0.0.1:9"), "nope"),
    (("upload", "ail-sine-left", "--mavlink", "udpout:127.0.0.1:9", "--timeout", "1"), "heartbeat"),
    (("sitl", "--mavlink", "bogus"), "bogus"),
    (("sitl", "--mavlink", "udpin:8.8.8.8:5"), "loopback"),
    (("mcap", "recover", "/nonexistent/x.mcap"), "x.mcap"),
])
def test_cli_user_mistakes_are_one_line_exit_2(args, needle):
    assert needle in assert_one_line_error(run_hapgs(*args, timeout=30))


@pytest.fixture(scope="module")
def recording(sitl_port, tmp_path_factory):
    out = tmp_path_factory.mktemp("acc-record") / "bench.mcap"
    proc = run_hapgs("record", "--mavlink", f"udpout:127.0.0.1:{sitl_port}", "--out", str(out),
                     "--duration", "3", "--heartbeat", "--flight-id", "ACC-7", "--aircraft", "HAP-alpha",
                     "--operator", "acceptance", timeout=40)
    assert proc.returncode == 0, proc.stderr[-1500:]
    assert str(out) in proc.stdout + proc.stderr  # it says where the file is
    return out


def test_record_writes_an_indexed_mcap_with_raw_frames_and_channels(recording):
    from mcap.reader import make_reader

    with open(recording, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count > 500
        topics = {c.topic for c in summary.channels.values()}
        attachments = [a.name for a in reader.iter_attachments()]
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    flight = metadata.get("flight", {})
    assert (flight.get("flight_id"), flight.get("aircraft"), flight.get("operator")) == \
        ("ACC-7", "HAP-alpha", "acceptance"), metadata
    assert {"/mavlink/raw", "/mavlink/HEARTBEAT", "/mavlink/ATTITUDE", "/eng/FHP"} <= topics, sorted(topics)
    assert any("channel_map" in name for name in attachments), attachments


def test_mcap_recover_rewrites_a_truncated_recording(recording, tmp_path):
    truncated = tmp_path / "cut.mcap"
    truncated.write_bytes(recording.read_bytes()[: recording.stat().st_size // 2])
    fixed = tmp_path / "fixed.mcap"
    proc = run_hapgs("mcap", "recover", str(truncated), "--out", str(fixed))
    assert proc.returncode == 0, proc.stderr[-1500:]
    from mcap.reader import make_reader

    with open(fixed, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count > 100


def test_export_of_a_recording_without_manoeuvres_says_so(recording, tmp_path):
    line = assert_one_line_error(run_hapgs("export", str(recording), "--out", str(tmp_path / "x")))
    assert "manoeuvre.start" in line


def test_export_of_an_empty_but_complete_recording_does_not_claim_truncation(sitl_port, tmp_path):
    """No --heartbeat on udpout: the udpin vehicle never hears us, so 0 messages, closed cleanly."""
    empty = tmp_path / "empty.mcap"
    proc = run_hapgs("record", "--mavlink", f"udpout:127.0.0.1:{sitl_port}", "--out", str(empty),
                     "--duration", "1", "--no-download", timeout=30)
    assert proc.returncode == 0, proc.stderr[-800:]
    from mcap.reader import make_reader

    with open(empty, "rb") as f:
        assert make_reader(f).get_summary() is not None  # the file has its summary and index
    line = assert_one_line_error(run_hapgs("export", str(empty), "--out", str(tmp_path / "x")))
    assert "recover" not in line and "truncated" not in line, line


def test_demo_flies_one_manoeuvre_and_writes_every_product(tmp_path):
    """README: `hapgs demo [--out DIR]` flies through the real path and writes MCAP, .rrd, slices, plots."""
    out = tmp_path / "demo"
    proc = run_hapgs("demo", "--out", str(out), "--manoeuvre", "rud-doublet-short-left", timeout=110)
    text = proc.stdout + proc.stderr
    assert proc.returncode == 0, text[-2500:]
    assert re.search(r"rud-doublet-short-left.*completed", text), text[-2500:]
    assert list((out / "data" / "recordings").glob("flight-*.mcap"))
    assert (out / "flight.rrd").exists()
    exported = [p.name for p in (out / "export").rglob("*") if p.is_file()]
    assert any("rud-doublet-short-left" in name for name in exported), exported
    assert any(name.startswith("summary") for name in exported), exported
    plots = list((out / "plots").glob("*.png"))
    assert plots and plots[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _listener():
    import socket

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.5)
    return sock


def _drain(sock) -> list[bytes]:
    import socket

    got = []
    try:
        while True:
            got.append(sock.recv(65536))
    except socket.timeout:
        return got


def test_replay_onto_a_link_is_byte_for_byte(recording):
    """docs/telemetry.md: `hapgs replay FLIGHT.mcap --mavlink CONNECTION --speed 0`, the raw channel."""
    from mcap.reader import make_reader

    sock = _listener()
    try:
        port = sock.getsockname()[1]
        proc = run_hapgs("replay", str(recording), "--mavlink", f"udpout:127.0.0.1:{port}", "--speed", "0")
        assert proc.returncode == 0, proc.stderr[-1000:]
        received = _drain(sock)
    finally:
        sock.close()
    with open(recording, "rb") as f:
        raw = [bytes(msg.data) for _, _, msg in make_reader(f).iter_messages(topics=["/mavlink/raw"])]
    assert received == raw


RC_MAP = {"mode": "rc_override", "surfaces": {
    name: {"channel": ch, "pwm_trim": 1500, "pwm_per_deg": 20.0, "pwm_min": 1000, "pwm_max": 2000}
    for name, ch in (("stabiliser", 2), ("aileron", 1), ("rudder", 4))}}


def test_stream_dry_run_prints_the_plan_and_sends_nothing(tmp_path):
    rc_map = tmp_path / "rc.json"
    rc_map.write_text(json.dumps(RC_MAP))
    sock = _listener()
    try:
        port = sock.getsockname()[1]
        proc = run_hapgs("stream", "rud-doublet-short-left", "--mavlink", f"udpout:127.0.0.1:{port}",
                         "--rc-map", str(rc_map), "--dry-run")
        received = _drain(sock)
    finally:
        sock.close()
    assert proc.returncode == 0, proc.stderr[-1000:]
    assert "1300" in proc.stdout and "1700" in proc.stdout  # rudder +-10 deg * 20 us/deg about 1500
    assert received == []


def test_stream_refuses_a_map_the_table_would_leave_before_sending(tmp_path):
    too_steep = json.loads(json.dumps(RC_MAP))
    too_steep["surfaces"]["rudder"]["pwm_per_deg"] = 60.0  # 10 deg -> 2100 us > pwm_max 2000
    rc_map = tmp_path / "rc.json"
    rc_map.write_text(json.dumps(too_steep))
    sock = _listener()
    try:
        port = sock.getsockname()[1]
        proc = run_hapgs("stream", "rud-doublet-short-left", "--mavlink", f"udpout:127.0.0.1:{port}",
                         "--rc-map", str(rc_map), "--dry-run")
        received = _drain(sock)
    finally:
        sock.close()
    line = assert_one_line_error(proc)
    assert "rudder" in line and "2000" in line, line
    assert received == []


@pytest.fixture(scope="module")
def edited_catalogue(tmp_path_factory):
    """The packaged catalogue (docs/catalogue.md: manoeuvre_lib/catalogue.toml) with one definition changed."""
    from acc_support import ROOT

    text = (ROOT / "manoeuvre_lib" / "catalogue.toml").read_text()
    start = text.index('id = "stab-doublet-up"')
    end = text.index("[manoeuvre.approval]", start)
    block = text[start:end]
    assert "amplitude_deg = 10.0" in block
    edited = text[:start] + block.replace("amplitude_deg = 10.0", "amplitude_deg = 11.0") + text[end:]
    path = tmp_path_factory.mktemp("acc-catalogue") / "edited.toml"
    path.write_text(edited)
    return path


def test_changing_a_definition_voids_its_approval(edited_catalogue):
    proc = run_hapgs("catalogue", "--catalogue", str(edited_catalogue), "list", "--json")
    assert proc.returncode == 0, proc.stderr
    entries = {e["spec"]["id"]: e for e in json.loads(proc.stdout)["manoeuvres"]}
    assert entries["stab-doublet-up"]["approved"] is False
    assert entries["stab-doublet-up"]["content_hash"] != entries["stab-doublet-up"]["approval"]["content_hash"]
    assert all(e["approved"] for i, e in entries.items() if i != "stab-doublet-up")


def test_upload_refuses_a_definition_whose_approval_is_void(edited_catalogue, sitl_port):
    line = assert_one_line_error(run_hapgs("upload", "stab-doublet-up", "--catalogue", str(edited_catalogue),
                                           "--mavlink", f"udpout:127.0.0.1:{sitl_port}", timeout=30))
    assert "stab-doublet-up" in line and "approv" in line, line


def test_replay_into_a_rerun_file(recording, tmp_path):
    rrd = tmp_path / "flight.rrd"
    proc = run_hapgs("replay", str(recording), "--rerun", "save", str(rrd), "--speed", "0")
    assert proc.returncode == 0, proc.stderr[-1000:]
    assert rrd.read_bytes()[:4] == b"RRF2" and rrd.stat().st_size > 10_000


def test_serve_with_a_bad_connection_string_is_one_line_exit_2(tmp_path):
    """README: a user mistake prints one line naming the field, exit 2 (finding A-9)."""
    from acc_support import free_port

    proc = run_hapgs("serve", "--mavlink", "bogus", "--port", str(free_port()), "--data", str(tmp_path / "d"),
                     timeout=40)
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-600:])
    assert "Traceback" not in proc.stderr + proc.stdout, proc.stderr[-1500:]
    assert "bogus" in proc.stderr


def test_demo_with_an_unknown_manoeuvre_is_one_line_exit_2(tmp_path):
    """README: a user mistake prints one line naming the field, exit 2 (finding A-10)."""
    proc = run_hapgs("demo", "--out", str(tmp_path / "demo"), "--manoeuvre", "nope", timeout=90)
    line = assert_one_line_error(proc)
    assert "nope" in line


def test_serve_flies_an_external_vehicle(sitl_port, tmp_path):
    """README / docker: `hapgs serve --mavlink CONNECTION` against a separate autopilot process."""
    import time

    import httpx

    from acc_support import Background, free_port, wait_http

    data = tmp_path / "ext"
    token = run_hapgs("token", "create", "--role", "director", "--name", "acc_ext", "--data", str(data))
    assert token.returncode == 0, token.stderr
    port = free_port()
    serve = Background(["serve", "--data", str(data), "--port", str(port),
                        "--mavlink", f"udpout:127.0.0.1:{sitl_port}"])
    try:
        base = f"http://127.0.0.1:{port}/api/v1"
        wait_http(f"{base}/health", timeout_s=30)
        headers = {"Authorization": f"Bearer {token.stdout.strip().splitlines()[-1]}"}
        with httpx.Client(base_url=base, headers=headers, timeout=30) as api:
            deadline = time.monotonic() + 15
            while not api.get("/health").json()["vehicle_link"] and time.monotonic() < deadline:
                time.sleep(0.2)
            assert api.get("/health").json()["vehicle_link"] is True
            assert api.post("/flights", json={"name": "external"}).status_code == 201
            run = api.post("/runs", json={"manoeuvre_id": "rud-doublet-short-left"}).json()
            upload = api.post(f"/runs/{run['id']}/upload")
            assert upload.status_code == 200, upload.text
            assert api.post(f"/runs/{run['id']}/arm").status_code == 200
            deadline = time.monotonic() + 20
            while (start := api.post(f"/runs/{run['id']}/start")).status_code != 200:
                assert start.json()["error"] == "prestart_failed" and time.monotonic() < deadline, start.text
                time.sleep(0.5)
            deadline = time.monotonic() + 15
            while (state := api.get(f"/runs/{run['id']}").json()["state"]) not in {"completed", "aborted", "failed"}:
                assert time.monotonic() < deadline, state
                time.sleep(0.3)
            assert state == "completed"
    finally:
        serve.stop(kill=True)
