"""Full estimations over the API (issue 14 part 4): real uvicorn on loopback, real SQLite, real recordings.

The recording is the short card flown in the lockstep SITL through the real link and recorder
(once per module); the flight that holds it is a closed flight row in the service's database.
Every wait is for the job's own live event (``{"type": "identification"}``), never a sleep.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from groundstation.app.core.config import Settings
from groundstation.app.db import Database
from groundstation.app.main import create_app
from groundstation.app.services.tokens import TokenStore
from tests.service.conftest import LiveServer
from tests.service.identification_support import (TEST_FREE, LiveEvents, add_closed_flight,
                                                  identification_done, wait_for)

pytestmark = pytest.mark.timeout(900)  # niced estimation workers get a tenth of a core beside a CPU hog
REPO = Path(__file__).resolve().parents[2]
QUICK = {"free": TEST_FREE, "amplitude_check": False}


@pytest.fixture
def recording(short_recording) -> Path:
    return short_recording


def _service(tmp_path: Path, **settings) -> tuple[Settings, dict[str, str]]:
    config = Settings(data_dir=tmp_path / "data", vehicle_mode="off", **settings)
    db = Database(config.db_path)
    store = TokenStore(db)
    tokens = {role: store.create(role, role) for role in ("viewer", "engineer", "director")}
    db.close()
    return config, tokens


def _client(server: LiveServer, token: str) -> httpx.Client:
    return httpx.Client(base_url=server.base_url + "/api/v1", headers={"Authorization": f"Bearer {token}"},
                        timeout=60)


def test_estimation_runs_in_the_background_once_per_flight_and_keeps_table_and_plots(tmp_path, recording):
    config, tokens = _service(tmp_path)
    flight_id = add_closed_flight(config.data_dir, recording)
    with LiveServer(create_app(config)) as server, _client(server, tokens["engineer"]) as api, \
            LiveEvents(server.base_url, tokens["viewer"]) as events:
        first = api.post(f"/flights/{flight_id}/identification", json={**QUICK, "method": "fem"})
        assert first.status_code == 202, first.text
        job = first.json()
        assert job["state"] in ("queued", "running") and job["result"] is None
        assert job["options"]["method"] == "fem" and job["options"]["free"] == TEST_FREE
        # a second request while it is active answers with the same job, not a new one
        again = api.post(f"/flights/{flight_id}/identification", json={"method": "oe"})
        assert again.status_code == 200 and again.json()["id"] == job["id"], again.text
        # the service keeps answering while the estimation runs (it is in a worker process)
        assert api.get("/flights").status_code == 200
        done = events.wait(identification_done(job["id"]), timeout_s=600, what="estimation finished")
        assert done["identification"]["state"] == "completed", done
        seen = [m["identification"]["state"] for m in events.messages
                if m.get("type") == "identification" and m["identification"]["id"] == job["id"]]
        assert seen.index("running") < seen.index("completed")
        result = api.get(f"/flights/{flight_id}/identification").json()
        assert result["id"] == job["id"] and result["state"] == "completed" and result["error"] is None
        rows = result["result"]["rows"]
        assert [r["parameter"] for r in rows] == TEST_FREE
        for row in rows:  # the paper's Table 6 beside each estimate; σ finite for what the card excites
            assert row["paper_estimate"] is not None and row["paper_std"] is not None
            assert row["std"] is not None and row["std"] > 0 and row["flag"] == "ok"
            assert row["true_sitl"] is None  # no embedded SITL behind this service: no truth claimed
        estimate = result["result"]["estimate"]
        assert estimate["method"] == "fem" and estimate["converged"] is True
        assert set(result["result"]["manoeuvres"]) == {"stab-13211-short-up", "ail-121-left"}
        assert result["result"]["timings_s"]["estimate"] > 0
        assert len(result["plots"]) == 2
        for url in result["plots"]:
            png = api.get(url.removeprefix("/api/v1"))
            assert png.status_code == 200 and png.headers["content-type"] == "image/png"
            assert png.content[:8] == b"\x89PNG\r\n\x1a\n" and len(png.content) > 10_000
        assert api.get(f"/flights/{flight_id}/identification/{job['id']}/plots/fig13.png").status_code == 404
        listed = api.get(f"/flights/{flight_id}/identifications").json()
        assert [j["id"] for j in listed] == [job["id"]] and listed[0]["result"] is None
        # finished: a new request is a new job
        second = api.post(f"/flights/{flight_id}/identification", json={**QUICK, "method": "oe", "qbar_terms": ["r"]})
        assert second.status_code == 202 and second.json()["id"] != job["id"]
        assert second.json()["options"]["qbar_terms"] == ["r"]
        events.wait(identification_done(second.json()["id"]), timeout_s=600, what="second estimation")
        # with the yaw row's dynamic-pressure terms: five more elements, ṙ row, inputs 4-8 (dV*beta ... dV*zeta)
        rows = api.get(f"/flights/{flight_id}/identification").json()["result"]["rows"]
        terms = [f"b_6_{col}" for col in range(4, 9)]
        assert [r["parameter"] for r in rows] == TEST_FREE + terms
        assert rows[-1]["derivative"] == "∂r'/∂dV*zeta" and rows[-1]["paper_estimate"] is None
        audit = api.get("/audit", params={"action": "identification."}).json()
        assert [e["detail"]["identification_id"] for e in audit] == [second.json()["id"], job["id"]]


def test_refusals_name_the_reason(tmp_path, recording):
    config, tokens = _service(tmp_path, identification_queue=1)
    closed = add_closed_flight(config.data_dir, recording)
    other = add_closed_flight(config.data_dir, recording, name="FT-other")
    with LiveServer(create_app(config)) as server, _client(server, tokens["engineer"]) as api, \
            _client(server, tokens["viewer"]) as viewer, _client(server, tokens["director"]) as director, \
            LiveEvents(server.base_url, tokens["viewer"]) as events:
        r = viewer.post(f"/flights/{closed}/identification", json=QUICK)
        assert r.status_code == 403 and r.json()["error"] == "forbidden"
        r = api.post("/flights/999/identification", json=QUICK)
        assert r.status_code == 404 and r.json()["field"] == "path.flight_id"
        r = api.post(f"/flights/{closed}/identification", json={"free": ["a_99_1"]})
        assert r.status_code == 422 and r.json()["field"] == "body.free.0" and "14x14" in r.json()["detail"]
        r = api.post(f"/flights/{closed}/identification", json={"free": ["a_4_4; DROP"]})
        assert r.status_code == 422 and r.json()["field"].startswith("body.free")
        r = api.post(f"/flights/{closed}/identification", json={"method": "fitlab"})
        assert r.status_code == 422 and r.json()["field"] == "body.method"
        r = api.post(f"/flights/{closed}/identification", json={"qbar_terms": ["q"]})
        assert r.status_code == 422 and "qbar_terms" in r.text, r.text
        r = api.post(f"/flights/{closed}/identification", json={"methd": "oe"})
        assert r.status_code == 422
        r = api.get(f"/flights/{closed}/identification")
        assert r.status_code == 404 and "POST" in r.json()["detail"]
        opened = director.post("/flights", json={"name": "FT-open"}).json()
        r = api.post(f"/flights/{opened['id']}/identification", json=QUICK)
        assert r.status_code == 409 and r.json()["error"] == "wrong_state" and r.json()["allowed"] == ["closed"]
        # no vehicle, so the open flight has no recording: once closed that is a 404, not a failed job
        director.post(f"/flights/{opened['id']}/close")
        r = api.post(f"/flights/{opened['id']}/identification", json=QUICK)
        assert r.status_code == 404 and "no recording" in r.json()["detail"]
        # the queue holds one estimation (identification_queue=1): another flight's waits its turn
        job = api.post(f"/flights/{closed}/identification", json=QUICK).json()
        r = api.post(f"/flights/{other}/identification", json=QUICK)
        assert r.status_code == 503 and r.json()["error"] == "busy", r.text
        assert int(r.headers["Retry-After"]) >= 1 and r.json()["retry_after_s"] > 0
        events.wait(identification_done(job["id"]), timeout_s=600, what="estimation finished")
        # data the estimation cannot use: a failed job with a one-line reason, the service unharmed
        r = api.post(f"/flights/{other}/identification", json={**QUICK, "manoeuvres": ["rud-doublet-long-left"]})
        assert r.status_code == 202
        failed = events.wait(identification_done(r.json()["id"]), timeout_s=600, what="failed estimation")
        assert failed["identification"]["state"] == "failed"
        body = api.get(f"/flights/{other}/identification").json()
        assert "rud-doublet-long-left" in body["error"] and "\n" not in body["error"] and body["result"] is None


def _serve(data: Path, port: int, log: Path) -> subprocess.Popen:
    out = open(log, "ab")
    proc = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "serve", "--data", str(data), "--mavlink",
                             "none", "--port", str(port)], cwd=REPO, env={**os.environ, "MAVLINK20": "1"},
                            stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    out.close()
    wait_for(lambda: _health(port, proc, log), bool, timeout_s=60, what="service up")
    return proc


def _health(port: int, proc: subprocess.Popen, log: Path) -> bool:
    assert proc.poll() is None, log.read_text()
    try:
        return httpx.get(f"http://127.0.0.1:{port}/api/v1/health", timeout=1.0).status_code == 200
    except httpx.TransportError:
        return False


def test_an_estimation_cut_off_by_a_killed_service_is_failed_interrupted_after_restart(tmp_path, recording):
    from tests.service.test_e2e_sitl import free_port

    config, tokens = _service(tmp_path)
    flight_id = add_closed_flight(config.data_dir, recording)
    port = free_port()
    base = f"http://127.0.0.1:{port}/api/v1"
    headers = {"Authorization": f"Bearer {tokens['engineer']}"}
    proc = _serve(config.data_dir, port, tmp_path / "serve.log")
    try:
        with httpx.Client(base_url=base, headers=headers, timeout=30) as api, \
                LiveEvents(f"http://127.0.0.1:{port}", tokens["viewer"]) as events:
            # all 20 Table 6 elements with the amplitude check: far longer than it takes to kill it
            job = api.post(f"/flights/{flight_id}/identification", json={}).json()
            events.wait(lambda m: m.get("type") == "identification" and m["identification"]["id"] == job["id"]
                        and m["identification"]["state"] == "running", timeout_s=60, what="estimation running")
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the service and its worker processes, as a power cut
        proc.wait(timeout=10)
    db = Database(config.db_path)
    assert db.query_value("SELECT state FROM identifications WHERE id=?", (job["id"],)) == "running"
    db.close()
    proc = _serve(config.data_dir, port, tmp_path / "serve.log")
    try:
        with httpx.Client(base_url=base, headers=headers, timeout=30) as api:
            after = api.get(f"/flights/{flight_id}/identification").json()
            assert after["id"] == job["id"] and after["state"] == "failed" and after["interrupted"] is True
            assert "interrupted" in after["error"]
            start = next(e for e in api.get("/audit", params={"action": "service.start"}).json())
            assert start["detail"]["interrupted_identifications"]["identifications"] == [job["id"]]
            again = api.post(f"/flights/{flight_id}/identification", json=QUICK)
            assert again.status_code == 202 and again.json()["id"] != job["id"]  # not blocked by the dead one
    finally:
        proc.terminate()
        proc.wait(timeout=30)
