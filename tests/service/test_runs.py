"""Run state machine, one entry at a time, abort, audit and restart recovery (no vehicle)."""

from __future__ import annotations

import pytest
from tests.service.conftest import Api, TestClient

from groundstation.app.main import create_app
from groundstation.app.services.runs import ACTIVE, TERMINAL, TRANSITIONS, allowed_from


def test_transition_table_is_the_documented_machine() -> None:
    happy = ["planned", "uploading", "verified", "armed", "running", "completed"]
    for a, b in zip(happy, happy[1:]):
        assert b in TRANSITIONS[a]
    assert TERMINAL == {"completed", "aborted", "failed"}
    for state in set(TRANSITIONS) - TERMINAL:
        assert {"aborted", "failed"} <= TRANSITIONS[state]
    assert "running" not in TRANSITIONS["verified"] and "armed" not in TRANSITIONS["planned"]
    assert allowed_from("running") == ["armed"]
    assert ACTIVE == {"uploading", "verified", "armed", "running"}


def test_run_needs_an_open_flight(api: Api) -> None:
    r = api.post("/runs", json={"manoeuvre_id": "ail-121-left"})
    assert r.status_code == 409 and r.json()["error"] == "no_open_flight"


def test_one_flight_open_at_a_time(api: Api) -> None:
    assert api.post("/flights", json={"name": "FT-01"}).status_code == 201
    r = api.post("/flights", json={"name": "FT-02"})
    assert r.status_code == 409 and r.json()["error"] == "flight_open"


def test_card_entry_run_and_one_entry_at_a_time(api: Api) -> None:
    api.post("/flights", json={"name": "FT-01"})
    r = api.post("/runs", json={"card_id": "first-flight", "card_index": 4})
    assert r.status_code == 201, r.text
    run = r.json()
    assert run["manoeuvre_id"] == "ail-121-left" and run["state"] == "planned" and run["flight_id"] == 1
    assert run["history"][0]["by"] == "director"
    r = api.post("/runs", json={"manoeuvre_id": "ail-121-right"})
    assert r.status_code == 409 and r.json()["error"] == "run_active" and r.json()["run_id"] == run["id"]
    r = api.post("/runs", json={"card_id": "first-flight", "card_index": 10})
    assert r.status_code in (409, 422)
    card = api.get("/cards/first-flight").json()
    assert card["entries"][4]["last_run_id"] == run["id"] and card["entries"][4]["last_run_state"] == "planned"
    assert card["next_index"] == 0
    services = api.client.app.state.services
    api.post("/abort")
    first = api.post("/runs", json={"card_id": "first-flight", "card_index": 0}).json()["id"]
    for state in ("uploading", "verified", "armed", "running", "completed"):
        services.runs.transition(first, state, "director")
    assert api.get("/cards/first-flight").json()["next_index"] == 1


def test_wrong_states_are_409_naming_the_needed_state(api: Api) -> None:
    api.post("/flights", json={"name": "FT-01"})
    run_id = api.post("/runs", json={"manoeuvre_id": "stab-doublet-up"}).json()["id"]
    for step, needed in (("start", "armed"), ("arm", "verified")):
        r = api.post(f"/runs/{run_id}/{step}")
        assert r.status_code == 409, r.text
        body = r.json()
        assert body["error"] == "wrong_state" and body["allowed"] == [needed] and body["state"] == "planned"
        assert needed in body["detail"]
    # no vehicle: upload is refused and the run stays planned, nothing sent
    r = api.post(f"/runs/{run_id}/upload")
    assert r.status_code == 409 and r.json()["error"] == "vehicle_unavailable"
    assert api.get(f"/runs/{run_id}").json()["state"] == "planned"
    assert not api.get("/audit", params={"action": "vehicle."}).json()


def test_abort_ends_the_active_run_and_is_audited(api: Api) -> None:
    api.post("/flights", json={"name": "FT-01"})
    run_id = api.post("/runs", json={"manoeuvre_id": "stab-doublet-up"}).json()["id"]
    r = api.post("/abort", "viewer", json={"reason": "traffic"})
    assert r.status_code == 200
    assert r.json()["run_id"] == run_id and r.json()["run_state"] == "aborted"
    run = api.get(f"/runs/{run_id}").json()
    assert run["state"] == "aborted" and "traffic" in run["reason"] and "viewer" in run["reason"]
    assert [h["state"] for h in run["history"]] == ["planned", "aborted"]
    # the abort is in the audit log with who and the result, newest first
    entries = api.get("/audit").json()
    assert entries[0]["action"] == "http.POST" and entries[0]["target"] == "/api/v1/abort"
    assert entries[0]["actor"] == "viewer" and entries[0]["result"] == "ok"
    assert any(e["action"] == "run.aborted" and e["actor"] == "viewer" for e in entries)
    # a finished run cannot be restarted
    assert api.post(f"/runs/{run_id}/upload").json()["error"] == "wrong_state"


def test_refused_requests_are_audited_with_their_error(api: Api) -> None:
    api.post("/runs", "viewer", json={"manoeuvre_id": "ail-121-left"})
    api.post("/runs", "director", json={"manoeuvre_id": "ail-121-left"})
    api.client.post("/api/v1/abort")
    entries = api.get("/audit", params={"action": "http."}).json()
    results = [(e["actor"], e["result"]) for e in entries]
    assert ("anonymous", "unauthenticated") in results
    assert ("viewer", "forbidden") in results
    assert ("director", "no_open_flight") in results


def test_restart_marks_the_interrupted_run_and_keeps_everything(settings, tokens) -> None:
    with TestClient(create_app(settings)) as client:
        api = Api(client, tokens)
        api.post("/flights", json={"name": "FT-01"})
        done = api.post("/runs", json={"manoeuvre_id": "ail-121-left"}).json()["id"]
        api.post("/abort")
        run_id = api.post("/runs", json={"manoeuvre_id": "ail-121-right"}).json()["id"]
        services = client.app.state.services
        # walk it as the vehicle would have (upload → verified → armed → running)
        for state in ("uploading", "verified", "armed", "running"):
            services.runs.transition(run_id, state, "director")
        audit_before = len(api.get("/audit", params={"limit": 1000}).json())
    with TestClient(create_app(settings)) as client:  # the service restarts
        api = Api(client, tokens)
        run = api.get(f"/runs/{run_id}").json()
        assert run["state"] == "failed" and run["interrupted"] is True
        assert run["reason"] == "interrupted by service restart"
        assert [h["state"] for h in run["history"]][-2:] == ["running", "failed"]
        assert api.get(f"/runs/{done}").json()["state"] == "aborted"
        assert api.get("/flights/1").json()["state"] == "open"
        entries = api.get("/audit", params={"limit": 1000}).json()
        assert len(entries) > audit_before
        start = next(e for e in entries if e["action"] == "service.start")
        assert start["detail"]["recovered_runs"] == [run_id]
        # and the director can carry on with the card
        assert api.post("/runs", json={"manoeuvre_id": "ail-121-right"}).status_code == 201


@pytest.mark.parametrize("state", ["planned", "running", "bogus"])
def test_run_list_filters(api: Api, state: str) -> None:
    r = api.get("/runs", params={"state": state})
    if state == "bogus":
        assert r.status_code == 422 and r.json()["field"] == "query.state"
    else:
        assert r.status_code == 200 and r.json() == []


def test_flight_close_waits_for_the_active_run_and_download_needs_a_closed_flight(api: Api) -> None:
    flight = api.post("/flights", json={"name": "FT-01", "metadata": {"site": "A"}}).json()
    r = api.get(f"/flights/{flight['id']}/recording")
    assert r.status_code == 409 and r.json()["allowed"] == ["closed"]
    run_id = api.post("/runs", json={"manoeuvre_id": "ail-121-left"}).json()["id"]
    api.client.app.state.services.runs.transition(run_id, "uploading", "director")
    r = api.post(f"/flights/{flight['id']}/close")
    assert r.status_code == 409 and r.json()["error"] == "run_active" and r.json()["run_id"] == run_id
    api.post("/abort")
    closed = api.post(f"/flights/{flight['id']}/close").json()
    assert closed["state"] == "closed" and closed["closed_at"] and closed["metadata"] == {"site": "A"}
    r = api.get(f"/flights/{flight['id']}/recording")  # no vehicle, so nothing was recorded
    assert r.status_code == 404 and r.json()["field"] == "path.flight_id"
    assert api.post(f"/flights/{flight['id']}/close").status_code == 409
    assert api.post("/runs", json={"manoeuvre_id": "ail-121-left", "flight_id": flight["id"]}).json()["error"] \
        == "no_open_flight"


def test_upload_refuses_a_definition_changed_after_planning(api: Api) -> None:
    api.post("/flights", json={"name": "FT-01"})
    run = api.post("/runs", json={"manoeuvre_id": "stab-doublet-up"}).json()
    spec = api.get("/catalogue/stab-doublet-up").json()["spec"]
    spec["amplitude_deg"] = 8.0
    proposal = api.post("/catalogue/proposals", "engineer", json={"spec": spec}).json()
    api.post(f"/catalogue/proposals/{proposal['proposal_id']}/approve", "approver",
             json={"basis": "memo", "content_hash": proposal["content_hash"]})
    r = api.post(f"/runs/{run['id']}/upload")
    assert r.status_code == 409 and r.json()["error"] == "not_approved"
    assert run["content_hash"] in r.json()["detail"] and proposal["content_hash"] in r.json()["detail"]
    assert api.get(f"/runs/{run['id']}").json()["state"] == "planned"
