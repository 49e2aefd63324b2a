"""End to end over UDP loopback against the embedded SITL (real time, real MAVLink, real MCAP)."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest
from tests.service.conftest import Api, TestClient
from mcap.reader import make_reader

from groundstation.app.core.config import Settings
from groundstation.app.main import create_app

pytestmark = pytest.mark.timeout(90)
REPO = Path(__file__).resolve().parents[2]


def free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def wait_state(api: Api, run_id: int, states: set[str], timeout_s: float = 30.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        run = api.get(f"/runs/{run_id}").json()
        if run["state"] in states:
            return run
        time.sleep(0.1)
    raise AssertionError(f"run {run_id} not in {states} after {timeout_s} s: {run}")


def approve_change(api: Api, manoeuvre_id: str, **changes) -> str:
    spec = api.get(f"/catalogue/{manoeuvre_id}").json()["spec"]
    spec.update(changes)
    proposal = api.post("/catalogue/proposals", "engineer", json={"spec": spec, "note": "e2e"}).json()
    r = api.post(f"/catalogue/proposals/{proposal['proposal_id']}/approve", "approver",
                 json={"basis": "e2e test approval", "content_hash": proposal["content_hash"]})
    assert r.status_code == 200, r.text
    return proposal["content_hash"]


@pytest.fixture
def sitl_settings(tmp_path) -> Settings:
    return Settings(data_dir=tmp_path / "data", vehicle_mode="embedded")


@pytest.fixture
def sitl_api(sitl_settings, tokens):
    with TestClient(create_app(sitl_settings)) as client:
        # the service answers at once; the SITL and the safety process come up behind it
        assert client.app.state.services.vehicle.wait_link(timeout_s=30.0)
        yield Api(client, tokens)


def test_approve_upload_verify_arm_start_complete_recorded(sitl_api: Api) -> None:
    api = sitl_api
    content_hash = approve_change(api, "stab-13211-short-up", amplitude_deg=4.0)
    flight = api.post("/flights", json={"name": "FT-e2e", "metadata": {"site": "loopback"}}).json()
    run = api.post("/runs", json={"manoeuvre_id": "stab-13211-short-up"}).json()
    assert run["content_hash"] == content_hash
    run = api.post(f"/runs/{run['id']}/upload").json()
    assert run["state"] == "verified", run
    assert run["upload"]["crc_verified"] is True  # the autopilot's CalcFileCRC32 matched our bytes
    assert run["upload"]["content_hash"] == content_hash
    assert [h["state"] for h in run["history"]] == ["planned", "uploading", "verified"]
    assert api.post(f"/runs/{run['id']}/arm").json()["state"] == "armed"
    with api.client.websocket_connect(f"/api/v1/live?token={api.tokens['viewer']}") as ws:
        started = api.post(f"/runs/{run['id']}/start")
        assert started.status_code == 200, started.text
        seen: dict[str, list] = {}
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            message = ws.receive_json()
            seen.setdefault(message["type"], []).append(message)
            if message["type"] == "run" and message["run"] and message["run"]["state"] in ("completed", "aborted", "failed"):
                break
    final = api.get(f"/runs/{run['id']}").json()
    assert final["state"] == "completed", final
    assert {"hello", "run", "telemetry", "envelope"} <= set(seen)
    v = [m["v_tas_m_s"] for m in seen["telemetry"] if m["v_tas_m_s"] is not None]
    assert v and 8.0 < min(v) and max(v) < 12.5
    assert all("margins" in m and "v_o_min" in m["margins"] for m in seen["envelope"])
    assert any(m["armed"] for m in seen["envelope"])  # the watch aborts while the run is running
    # telemetry is downsampled to the live rate (10 Hz), not the vehicle's 50-100 Hz
    stamps = [m["t_ns"] for m in seen["telemetry"]]
    span_s = (stamps[-1] - stamps[0]) / 1e9
    assert span_s > 2.0 and len(stamps) <= 12 * span_s + 5
    closed = api.post(f"/flights/{flight['id']}/close").json()
    assert closed["state"] == "closed" and closed["recording"]["messages"] > 500
    # the recording downloads and holds the flight metadata, MAVLink and the manoeuvre events
    blob = api.get(f"/flights/{flight['id']}/recording")
    assert blob.status_code == 200 and blob.headers["content-type"] == "application/octet-stream"
    reader = make_reader(io.BytesIO(blob.content))
    metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert metadata["flight"]["hapgs.flight_id"] == str(flight["id"]) and metadata["flight"]["site"] == "loopback"
    topics: dict[str, int] = {}
    events = []
    for _, channel, message in reader.iter_messages():
        topics[channel.topic] = topics.get(channel.topic, 0) + 1
        if channel.topic == "/events":
            events.append(message.data)
    assert topics.get("/mavlink/raw", 0) > 500
    assert any(b"manoeuvre.start" in e for e in events) and any(b"manoeuvre.end" in e for e in events)
    # every command sent to the vehicle is in the audit log
    sent = api.get("/audit", params={"action": "vehicle.command_sent", "limit": 1000}).json()
    commands = {e["detail"].get("command"): e["actor"] for e in sent}
    assert {"VERIFY", "ARM", "START"} <= set(commands)
    assert commands["START"] == "director"  # who caused it


def test_over_strong_stabiliser_input_is_aborted_by_the_envelope_watch(sitl_api: Api) -> None:
    from telemetry.recording.reading import Recording

    api = sitl_api
    services = api.client.app.state.services
    rules = services.vehicle.rules
    # stronger and longer than Table 5 allows (2 deg / 1 s is the long 13211): test-only approval
    approve_change(api, "stab-13211-long-up", amplitude_deg=4.0, base_duration_s=1.2)
    flight = api.post("/flights", json={"name": "FT-overstrong"}).json()
    run = api.post("/runs", json={"manoeuvre_id": "stab-13211-long-up"}).json()
    assert api.post(f"/runs/{run['id']}/upload").json()["state"] == "verified"
    assert api.post(f"/runs/{run['id']}/arm").json()["state"] == "armed"
    assert api.post(f"/runs/{run['id']}/start").status_code == 200
    final = wait_state(api, run["id"], {"completed", "aborted", "failed"}, timeout_s=30)
    time.sleep(3.0)  # keep recording the recovery after the abort
    assert final["state"] == "aborted", final
    assert final["reason"].startswith("envelope:"), final
    entries = api.get("/audit", params={"action": "envelope.abort"}).json()
    assert entries and entries[0]["actor"] == "envelope"
    decision = entries[0]["detail"]  # what the watch saw when it aborted (in the safety process)
    assert "V_TAS" in decision["reason"]
    low, high = rules.v_o_min_m_s - rules.band_tolerance_m_s, rules.v_o_max_m_s + rules.band_tolerance_m_s
    assert low < decision["values"]["v_tas_m_s"] < high
    closed = api.post(f"/flights/{flight['id']}/close").json()
    with Recording(services.settings.recordings_dir / closed["recording"]["files"][0]) as recording:
        v_tas = recording.read_channels(topics=["/eng/FHP"])["fhp.v_tas"]
    before = v_tas.values[v_tas.time_ns <= decision["t_ns"]]
    after = v_tas.values[v_tas.time_ns > decision["t_ns"]]
    # aborted before V_TAS left the band by more than the tolerance ...
    assert len(before) > 100 and low < before.min() and before.max() < high, (before.min(), before.max())
    # ... and the recovery never gets near V_S or V_NE
    assert len(after) > 100 and rules.v_s_m_s + 1.0 < after.min() and after.max() < rules.v_ne_m_s - 1.0, \
        (after.min(), after.max())
    aborts = [e for e in api.get("/audit", params={"action": "vehicle.command_sent", "limit": 1000}).json()
              if e["detail"].get("command") == "ABORT"]
    assert aborts and all(e["actor"] == "envelope" for e in aborts)


def test_start_refused_when_prestart_checks_fail_names_the_check(tmp_path, tokens) -> None:
    rules_file = tmp_path / "rules.json"
    # a band the trimmed aircraft (10 m/s) is not in: the V_TAS check must fail
    rules_file.write_text(json.dumps({"envelope": {"v_o_min_m_s": 10.5, "v_o_max_m_s": 12.0}}))
    settings = Settings(data_dir=tmp_path / "data", vehicle_mode="embedded", envelope_rules_path=rules_file)
    with TestClient(create_app(settings)) as client:
        api = Api(client, tokens)
        assert client.app.state.services.vehicle.wait_link(timeout_s=30.0)
        api.post("/flights", json={"name": "FT"})
        run_id = api.post("/runs", json={"manoeuvre_id": "ail-121-left"}).json()["id"]
        assert api.post(f"/runs/{run_id}/upload").json()["state"] == "verified"
        assert api.post(f"/runs/{run_id}/arm").json()["state"] == "armed"
        r = api.post(f"/runs/{run_id}/start")
        assert r.status_code == 409, r.text
        body = r.json()
        assert body["error"] == "prestart_failed"
        assert "v_tas_band" in [c["check"] for c in body["failed_checks"]]
        assert "v_tas_band" in body["detail"]
        assert api.get(f"/runs/{run_id}").json()["state"] == "armed"
        sent = [e["detail"].get("command") for e in api.get("/audit", params={"action": "vehicle.command_sent"}).json()]
        assert "START" not in sent


def _serve(data, port: int, log_path):
    log = open(log_path, "ab")
    proc = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "serve", "--data", str(data),
                             "--port", str(port)], cwd=REPO, env={**os.environ, "MAVLINK20": "1"},
                            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    log.close()
    deadline = time.monotonic() + 40
    while True:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/api/v1/health", timeout=1.0).json()["vehicle_link"]:
                return proc
        except httpx.TransportError:
            pass
        assert proc.poll() is None, log_path.read_text()
        assert time.monotonic() < deadline, "service did not come up"
        time.sleep(0.2)


@pytest.mark.parametrize("killed", ["service and recorder", "service only"])
def test_killed_mid_flight_restart_loses_nothing_and_shows_the_run_interrupted(tmp_path, killed) -> None:
    """SIGKILL the real `hapgs serve` while a manoeuvre runs, start it again on the same data.

    Killing the whole process group (a power cut of the tool) leaves a truncated segment that
    the restart repairs; killing the service alone leaves its recorder process, which finishes
    the segment itself, so there is nothing to repair."""
    data = tmp_path / "data"
    token = subprocess.run([sys.executable, "-m", "groundstation.cli", "token", "create", "--role", "director",
                            "--name", "dana", "--data", str(data)], cwd=REPO, capture_output=True, text=True,
                           check=True).stdout.strip()
    headers = {"Authorization": f"Bearer {token}"}
    port = free_port()
    base = f"http://127.0.0.1:{port}/api/v1"
    proc = _serve(data, port, tmp_path / "serve.log")
    try:
        with httpx.Client(base_url=base, headers=headers, timeout=30) as c:
            c.post("/flights", json={"name": "FT-crash"})
            run_id = c.post("/runs", json={"manoeuvre_id": "rud-doublet-long-left"}).json()["id"]
            assert c.post(f"/runs/{run_id}/upload").json()["state"] == "verified"
            assert c.post(f"/runs/{run_id}/arm").json()["state"] == "armed"
            started = c.post(f"/runs/{run_id}/start")
            assert started.json()["state"] == "running", started.text
            time.sleep(1.0)  # mid-manoeuvre (10 s long)
            before = c.get("/audit", params={"limit": 1000}).json()
    finally:
        if killed == "service only":
            proc.send_signal(signal.SIGKILL)
        else:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    proc = _serve(data, port, tmp_path / "serve.log")
    try:
        with httpx.Client(base_url=base, headers=headers, timeout=30) as c:
            run = c.get(f"/runs/{run_id}").json()
            assert run["state"] == "failed" and run["interrupted"] and run["reason"] == "interrupted by service restart"
            after = c.get("/audit", params={"limit": 1000}).json()
            assert {e["id"] for e in before} <= {e["id"] for e in after}  # nothing lost
            start = next(e for e in after if e["action"] == "service.start")
            assert start["detail"]["recovered_runs"] == [run_id]
            if killed == "service only":
                assert start["detail"]["repaired_recordings"] == []
            else:
                assert start["detail"]["repaired_recordings"][0]["file"] == "flight-1.mcap"
                assert start["detail"]["repaired_recordings"][0]["repaired"] is True
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline:  # the restarted service aborts whatever the vehicle does
                sent = [e for e in c.get("/audit", params={"action": "vehicle.command_sent"}).json()
                        if e["detail"].get("command") == "ABORT"]
                if sent:
                    break
                time.sleep(0.1)
            assert sent and sent[0]["actor"] == "system"
            flight = c.post("/flights/1/close").json()
            assert flight["recording"]["files"] == ["flight-1.mcap", "flight-1-1.mcap"]
            blob = c.get("/flights/1/recording", params={"segment": 0}).content
    finally:
        proc.terminate()
        proc.wait(timeout=20)
    reader = make_reader(io.BytesIO(blob))  # the killed segment is a complete, indexed MCAP again
    assert reader.get_summary() is not None
    events = [m.data for _, ch, m in reader.iter_messages() if ch.topic == "/events"]
    assert any(b"manoeuvre.start" in e for e in events)
    assert {m.name for m in reader.iter_metadata()} >= {"flight"}


def test_abort_during_upload_stops_before_the_vehicle_loads_anything(tmp_path, tokens) -> None:
    """The upload is held on the wire (a relay loses the ground station's FTP requests while the
    test says so), so the abort lands mid-transfer every time, not when a race lets it."""
    from sim_bridge.autopilot.runner import SitlVehicle
    from sim_bridge.model import FlexibleHapSim
    from tests.vehicle.relay import LossyUdpRelay

    hold_ftp = threading.Event()
    hold_ftp.set()
    is_ftp = lambda m: m.get_type() == "FILE_TRANSFER_PROTOCOL"  # noqa: E731
    is_load = lambda m: m.get_type() == "COMMAND_LONG" and m.command == 31010  # noqa: E731
    vehicle = SitlVehicle(FlexibleHapSim(seed=3), "udpin:127.0.0.1:0")
    vehicle.start()
    relay = LossyUdpRelay(vehicle.local_address, drop=lambda m: hold_ftp.is_set() and is_ftp(m) or is_load(m))
    settings = Settings(data_dir=tmp_path / "data", vehicle_mode="connect",
                        mavlink=f"udpout:127.0.0.1:{relay.address[1]}")
    try:
        with TestClient(create_app(settings)) as client:
            assert client.app.state.services.vehicle.wait_link(timeout_s=30.0)
            api = Api(client, tokens)
            api.post("/flights", json={"name": "FT"})
            run_id = api.post("/runs", json={"manoeuvre_id": "stab-13211-short-up"}).json()["id"]
            result: dict = {}
            uploader = threading.Thread(target=lambda: result.update(r=api.post(f"/runs/{run_id}/upload")))
            uploader.start()
            # the run is uploading and its transfer cannot finish: every FTP request is held
            wait_state(api, run_id, {"uploading"}, timeout_s=60.0)
            relay.wait_dropped(is_ftp, 1, timeout_s=60.0)
            assert api.get(f"/runs/{run_id}").json()["state"] == "uploading"
            aborted = api.post("/abort", "viewer", json={"reason": "stop the upload"}).json()
            assert aborted["run_state"] == "aborted" and aborted["acked"] is True, aborted
            hold_ftp.clear()
            uploader.join(timeout=120)
            assert not uploader.is_alive()
            r = result["r"]
            assert r.status_code == 409 and r.json()["state"] == "aborted", r.text
            sent = [e["detail"].get("command") for e in api.get("/audit", params={
                "action": "vehicle.command_sent", "limit": 1000}).json()]
            assert "VERIFY" not in sent and "ABORT" in sent
            assert api.get(f"/runs/{run_id}").json()["state"] == "aborted"
        # on the wire: the relay passes LOAD/VERIFY on to the vehicle never (it would drop and
        # count one), and the vehicle's player has no table
        assert not [m for m in relay.dropped if is_load(m)]
        assert vehicle.core.player.state.name in ("IDLE", "ABORTED"), vehicle.core.player.state
    finally:
        relay.close()
        vehicle.close()
