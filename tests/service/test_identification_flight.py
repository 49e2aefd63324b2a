"""The whole chain in the service: fly a manoeuvre (embedded SITL, real time, UDP loopback), its
quick-look verdict stored with the run, then the full estimation of the closed flight.

Real uvicorn on loopback, real SQLite, the recording written by the recorder process while the
verdict reads it. Waits are for the service's live events (``verdict``, ``identification``).
"""

from __future__ import annotations

import httpx
import pytest

from groundstation.app.core.config import Settings
from groundstation.app.db import Database
from groundstation.app.main import create_app
from groundstation.app.services.tokens import TokenStore
from tests.service.conftest import LiveServer
from tests.service.identification_support import LiveEvents, identification_done, wait_for

pytestmark = pytest.mark.timeout(900)  # niced estimation workers get a tenth of a core beside a CPU hog
MANOEUVRE = "ail-121-left"  # 4 s of input: the shortest catalogue entry with a class target


def test_a_completed_run_gets_its_verdict_and_the_closed_flight_its_estimate(tmp_path):
    config = Settings(data_dir=tmp_path / "data", vehicle_mode="embedded")
    db = Database(config.db_path)
    store = TokenStore(db)
    tokens = {"director": store.create("dana", "director"), "engineer": store.create("erin", "engineer"),
              "viewer": store.create("vera", "viewer")}
    db.close()
    with LiveServer(create_app(config)) as server, \
            httpx.Client(base_url=server.base_url + "/api/v1", timeout=60,
                         headers={"Authorization": f"Bearer {tokens['director']}"}) as api, \
            LiveEvents(server.base_url, tokens["viewer"]) as events:
        wait_for(lambda: api.get("/health").json()["vehicle_link"], bool, timeout_s=30, what="vehicle link")
        flight = api.post("/flights", json={"name": "FT-verdict"}).json()
        run = api.post("/runs", json={"manoeuvre_id": MANOEUVRE}).json()
        assert run["verdict"] is None
        assert api.post(f"/runs/{run['id']}/upload").json()["state"] == "verified"
        assert api.post(f"/runs/{run['id']}/arm").json()["state"] == "armed"
        started = wait_for(lambda: api.post(f"/runs/{run['id']}/start"), lambda r: r.status_code == 200,
                           timeout_s=60, what="pre-start checks pass")
        assert started.json()["state"] == "running"
        message = events.wait(lambda m: m.get("type") == "verdict" and m["run_id"] == run["id"]
                              and m["verdict"]["status"] != "pending", timeout_s=300, what="verdict of the run")
        verdict = message["verdict"]
        assert verdict["status"] == "done", verdict
        stored = api.get(f"/runs/{run['id']}").json()
        assert stored["state"] == "completed" and stored["verdict"] == verdict  # kept with the run
        assert verdict["manoeuvre_id"] == MANOEUVRE and verdict["manoeuvre_class"] == "aileron-121"
        assert verdict["verdict"] in ("adequate", "repeat") and verdict["reason"]
        checks = {c["name"]: c for c in verdict["checks"]}
        assert set(checks) == {"a_4_4", "b_4_2"}  # the roll targets of a 121 (catalogue [[identification]])
        for check in checks.values():
            assert check["threshold"] == pytest.approx(0.05)
            assert check["ok"] == (check["relative_std"] is not None and check["relative_std"] <= check["threshold"])
        assert verdict["duration_s"] > 3.0 and verdict["computed_in_s"] > 0
        # the verdict is in the run list too, and a planned run has none
        assert api.get("/runs", params={"flight_id": flight["id"]}).json()[0]["verdict"] == verdict

        assert api.post(f"/flights/{flight['id']}/close").json()["state"] == "closed"
        engineer = {"Authorization": f"Bearer {tokens['engineer']}"}
        job = api.post(f"/flights/{flight['id']}/identification", headers=engineer,
                       json={"free": ["a_4_4", "b_4_2"], "amplitude_check": False}).json()
        events.wait(identification_done(job["id"]), timeout_s=600, what="estimation of the flight")
        result = api.get(f"/flights/{flight['id']}/identification").json()
        assert result["state"] == "completed", result
        rows = {r["parameter"]: r for r in result["result"]["rows"]}
        assert set(rows) == {"a_4_4", "b_4_2"} and result["result"]["estimate"]["method"] == "fem"
        for row in rows.values():  # the service flies the embedded SITL: its true values are beside
            assert row["true_sitl"] is not None and row["distance_sigma"] is not None
            assert row["paper_estimate"] is not None
