"""Health of the vehicle side (issue 11, item 5; issue 12, A-12), with real processes and signals.

- ``hapgs serve`` answers at once while the vehicle is silent and says so (A-12).
- A killed recorder process is reported (alert, audit, flight, run) and refuses new starts.
- A killed or hung safety process is reported, restarted at once with the link re-established,
  the run in flight is aborted, and the recording continues in a new segment.
"""

from __future__ import annotations

import io
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from mcap.reader import make_reader

from groundstation.app.core.config import Settings
from groundstation.app.main import create_app
from tests.service.conftest import Api, TestClient
from tests.service.fake_vehicle import wait_for

pytestmark = pytest.mark.timeout(150)
REPO = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def audit(api: Api, action: str) -> list[dict]:
    return api.get("/audit", params={"action": action, "limit": 100}).json()


def test_serve_answers_at_once_and_reports_a_silent_vehicle(tmp_path) -> None:
    """A-12: with nobody on the vehicle link the service answers and says the vehicle is silent."""
    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    silent.bind(("127.0.0.1", 0))  # takes our datagrams, never answers
    port = free_port()
    log = open(tmp_path / "serve.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "serve", "--data", str(tmp_path / "data"),
                             "--port", str(port), "--mavlink", f"udpout:127.0.0.1:{silent.getsockname()[1]}"],
                            cwd=REPO, env={**os.environ, "MAVLINK20": "1"}, stdout=log, stderr=subprocess.STDOUT)
    try:
        def first_answer():
            assert proc.poll() is None, (tmp_path / "serve.log").read_text()
            try:
                return httpx.get(f"http://127.0.0.1:{port}/api/v1/health", timeout=2.0)
            except httpx.TransportError:
                return None

        first = wait_for(first_answer, timeout_s=60, what="the first answer of hapgs serve")
        body = first.json()
        assert first.status_code == 200 and body["vehicle_link"] is False
        assert body["vehicle"]["state"] in ("starting", "silent"), body
        # the safety process is up and has heard nothing: the status says so
        silent_state = wait_for(lambda: (b := httpx.get(f"http://127.0.0.1:{port}/api/v1/health", timeout=5).json())
                                ["vehicle"]["state"] == "silent" and b, timeout_s=30, what="vehicle state silent")
        assert silent_state["vehicle"]["safety_process"]["alive"] is True
        assert silent_state["vehicle"]["heartbeat_age_s"] is None
        assert silent_state["vehicle"]["identity"]["system_id"] is None  # nobody pinned yet
        assert silent.recv(4096)  # the safety process's GCS heartbeat reaches the (silent) vehicle
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        log.close()
        silent.close()


@pytest.fixture
def sitl_service(tmp_path, tokens):
    settings = Settings(data_dir=tmp_path / "data", vehicle_mode="embedded", safety_stall_s=1.5)
    with TestClient(create_app(settings)) as client:
        api = Api(client, tokens)
        vehicle = client.app.state.services.vehicle
        assert vehicle.wait_link(timeout_s=30.0)
        yield api, vehicle


def test_a_killed_recorder_is_reported_and_refuses_new_starts(sitl_service) -> None:
    api, vehicle = sitl_service
    flight = api.post("/flights", json={"name": "FT-recorder"}).json()
    pid = wait_for(lambda: (vehicle.status.get("recorder") or {}).get("pid"), what="the recorder process")
    with api.client.websocket_connect(f"/api/v1/live?token={api.tokens['viewer']}") as ws:
        os.kill(pid, signal.SIGKILL)
        deadline = time.monotonic() + 15
        while True:  # the console gets an alert
            message = ws.receive_json()
            if message["type"] == "alert" and message["alert"]["rule"] == "recording":
                break
            assert time.monotonic() < deadline, "no recording alert on the live stream"
    assert "RECORDING STOPPED" in message["alert"]["message"] and message["alert"]["severity"] == "abort"
    entry = wait_for(lambda: audit(api, "recorder.error"), what="recorder.error audit entry")[0]
    assert "recorder process" in entry["detail"]["error"] and entry["detail"]["file"] == "flight-1.mcap"
    shown = api.get(f"/flights/{flight['id']}").json()["recording"]
    assert shown["error"] and shown["truncated"] is True and "hapgs mcap recover" in shown["recover"]
    assert api.get("/health").json()["vehicle"]["recorder"]["error"]
    run_id = api.post("/runs", json={"manoeuvre_id": "ail-121-left"}).json()["id"]
    assert api.get(f"/runs/{run_id}").json()["recording_error"] == shown["error"]  # the run shows it too
    refused = api.post(f"/runs/{run_id}/upload")  # nothing flies unrecorded (and start checks `recorder`)
    assert refused.status_code == 409 and refused.json()["error"] == "not_recording", refused.text
    assert "recorder process" in refused.json()["detail"]
    closed = api.post("/abort")
    assert closed.status_code == 200
    closed = api.post(f"/flights/{flight['id']}/close").json()
    assert closed["recording"]["truncated"] is True and "hapgs mcap recover" in closed["recording"]["recover"]


def test_a_killed_safety_process_is_restarted_and_the_run_in_flight_aborted(sitl_service) -> None:
    api, vehicle = sitl_service
    flight = api.post("/flights", json={"name": "FT-safety"}).json()
    run_id = api.post("/runs", json={"manoeuvre_id": "ail-121-left"}).json()["id"]
    assert api.post(f"/runs/{run_id}/upload").json()["state"] == "verified"
    assert api.post(f"/runs/{run_id}/arm").json()["state"] == "armed"
    old = api.get("/health").json()["vehicle"]["safety_process"]
    assert old["alive"] and old["restarts"] == 0
    os.kill(old["pid"], signal.SIGKILL)
    down = wait_for(lambda: audit(api, "safety.down"), what="safety.down audit entry")[0]
    assert str(old["pid"]) in down["detail"]["reason"] and "exit code -9" in down["detail"]["reason"]
    run = wait_for(lambda: (r := api.get(f"/runs/{run_id}").json())["state"] == "aborted" and r, what="run aborted")
    assert run["reason"].startswith("safety process stopped")
    wait_for(lambda: audit(api, "safety.restart"), what="safety.restart audit entry")
    assert vehicle.wait_link(timeout_s=20.0)  # the link is re-established by the new process
    now = api.get("/health").json()["vehicle"]["safety_process"]
    assert now["alive"] and now["restarts"] == 1 and now["pid"] != old["pid"]
    # the new safety process sent the abort the old one could not: the player is ABORTED
    wait_for(lambda: vehicle.status["player_state"] == "ABORTED", what="player ABORTED")
    # the recording goes on in a new segment; the old one was finished by its recorder
    def two_segments():
        files = api.get(f"/flights/{flight['id']}").json()["recording"]["files"]
        return files if len(files) == 2 else None

    files = wait_for(two_segments, what="a second recording segment")
    closed = api.post(f"/flights/{flight['id']}/close").json()
    assert closed["recording"]["truncated"] is False, closed
    recordings = vehicle.settings.recordings_dir
    for name in files:
        with open(recordings / name, "rb") as f:
            assert make_reader(io.BytesIO(f.read())).get_summary() is not None, name


def test_a_hung_safety_process_is_killed_and_restarted(sitl_service) -> None:
    api, vehicle = sitl_service
    old = api.get("/health").json()["vehicle"]["safety_process"]
    os.kill(old["pid"], signal.SIGSTOP)
    try:
        down = wait_for(lambda: audit(api, "safety.down"), timeout_s=20, what="safety.down audit entry")[0]
    finally:
        try:
            os.kill(old["pid"], signal.SIGCONT)
        except ProcessLookupError:
            pass
    assert "sent no status" in down["detail"]["reason"]
    refused_while_down = api.get("/health").json()["vehicle"]["safety_process"]
    assert refused_while_down["restarts"] == 1
    assert vehicle.wait_link(timeout_s=20.0)
    assert json.dumps(api.get("/health").json()["vehicle"]["safety_process"]["alive"]) == "true"


def _policies(pid: int) -> dict[int, int]:
    policies = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            policies[int(tid)] = os.sched_getscheduler(int(tid))
        except OSError:
            pass  # a thread that just ended
    return policies


def test_the_receive_path_and_the_abort_run_real_time_where_permitted(sitl_service) -> None:
    """The decoder, abort and watch-timer threads (and the UDP pump) are SCHED_FIFO, the other
    threads of the safety process time-shared at nice -10; the service itself is never real-time."""
    try:  # permitted here? (root, CAP_SYS_NICE or an rtprio limit)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except PermissionError:
        pytest.skip("real-time scheduling is not permitted for this user (the nice levels apply instead)")
    api, vehicle = sitl_service
    pid = vehicle.safety.pid
    policies = wait_for(lambda: _policies(pid) if list(_policies(pid).values()).count(os.SCHED_FIFO) >= 3 else None,
                        what="three real-time threads in the safety process")
    main_tid = pid
    assert policies[main_tid] == os.SCHED_OTHER and os.getpriority(os.PRIO_PROCESS, main_tid) == -10
    time_shared = [tid for tid, p in policies.items() if p == os.SCHED_OTHER]
    assert len(time_shared) >= 3  # status, commands, worker, events, heartbeat: not real-time
    assert os.sched_getparam(next(t for t, p in policies.items() if p == os.SCHED_FIFO)).sched_priority == 10
    pumps = [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    fifo_children = [c for c in pumps if os.sched_getscheduler(c) == os.SCHED_FIFO]
    assert len(fifo_children) == 1  # the UDP pump; the recorder process keeps the ordinary priority
    assert os.SCHED_FIFO not in _policies(os.getpid()).values()
