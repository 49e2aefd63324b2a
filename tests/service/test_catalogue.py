"""Catalogue over the API: list, show, preview, propose, approve (four-eyes, content hash)."""

from __future__ import annotations

import numpy as np
from tests.service.conftest import Api

TABLE5_IDS = {
    "stab-13211-long-up", "stab-13211-long-down", "stab-13211-short-up", "stab-13211-short-down",
    "stab-doublet-up", "stab-doublet-down", "ail-121-left", "ail-121-right",
    "rud-doublet-long-left", "rud-doublet-long-right", "rud-doublet-short-left", "rud-doublet-short-right",
}


def _changed_spec(api: Api, manoeuvre_id: str = "stab-13211-long-down", **changes) -> dict:
    spec = api.get(f"/catalogue/{manoeuvre_id}").json()["spec"]
    spec.update(changes)
    return spec


def test_list_holds_all_20_table5_rows_approved(api: Api) -> None:
    rows = api.get("/catalogue").json()
    assert len(rows) == 20
    ids = {r["id"] for r in rows}
    assert TABLE5_IDS <= ids
    assert all(r["approved"] and r["source"] == "packaged" and r["content_hash"].startswith("sha256:") for r in rows)


def test_show_gives_spec_approval_and_properties(api: Api) -> None:
    body = api.get("/catalogue/stab-13211-long-down").json()
    assert body["spec"]["pattern"] == "13211"
    assert body["spec"]["amplitude_deg"] == 2.0 and body["spec"]["base_duration_s"] == 1.0
    assert body["approval"]["content_hash"] == body["content_hash"]
    assert body["properties"]["duration_s"] >= 8.0  # 8 Δt of 1 s (paper: long 13211 lasts 8 s)
    assert abs(body["properties"]["net_area_deg_s"]) < 1e-6


def test_preview_is_the_table_that_would_fly(api: Api) -> None:
    body = api.get("/catalogue/stab-doublet-down/preview", params={"rate_hz": 100}).json()
    assert body["columns"] == ["t_s", "stabiliser_deg", "aileron_deg", "rudder_deg"]
    t, u = np.array(body["t_s"]), np.array(body["stabiliser_deg"])
    assert np.allclose(np.diff(t), 0.01)
    assert u[0] == 0.0 and u[-1] == 0.0
    assert u.max() == 10.0 and u.min() == -10.0
    assert np.abs(np.diff(u)).max() <= 30.0 / 100 + 1e-6  # within the 30 deg/s rate limit
    assert first_nonzero_sign(u) == 1  # "first down" starts positive
    assert not any(np.array(body["aileron_deg"])) and not any(np.array(body["rudder_deg"]))


def first_nonzero_sign(u: np.ndarray) -> int:
    return int(np.sign(u[np.flatnonzero(u)[0]]))


def test_preview_rate_out_of_range_names_the_field(api: Api) -> None:
    for rate in (0, -5, 5000, "nan"):
        r = api.get("/catalogue/stab-doublet-down/preview", params={"rate_hz": rate})
        assert r.status_code == 422, (rate, r.text)
        assert r.json()["field"] == "query.rate_hz"


def test_unknown_id_is_404_naming_the_field(api: Api) -> None:
    r = api.get("/catalogue/stab-9999-up")
    assert r.status_code == 404
    assert r.json() == {"error": "not_found", "field": "path.manoeuvre_id",
                        "detail": "no manoeuvre with id 'stab-9999-up' in the catalogue"}


def test_proposal_needs_a_second_person_and_the_reviewed_hash(api: Api) -> None:
    before = api.get("/catalogue/stab-13211-long-down").json()
    spec = _changed_spec(api, amplitude_deg=2.5)
    r = api.post("/catalogue/proposals", "engineer", json={"spec": spec, "note": "more excitation"})
    assert r.status_code == 201, r.text
    proposal = r.json()
    assert proposal["kind"] == "change" and proposal["status"] == "pending"
    assert proposal["content_hash"] != before["content_hash"]
    # pending changes never alter what flies
    now = api.get("/catalogue/stab-13211-long-down").json()
    assert now["content_hash"] == before["content_hash"] and now["pending_proposals"] == 1

    pid = proposal["proposal_id"]
    ok = {"basis": "loads memo 7", "content_hash": proposal["content_hash"]}
    # the author cannot approve (even when they hold the approver role)
    api.tokens["self"] = api.client.app.state.services.tokens.create("engineer", "approver")
    r = api.post(f"/catalogue/proposals/{pid}/approve", "self", json=ok)
    assert r.status_code == 403 and r.json()["error"] == "self_approval"
    # a hash other than the proposal's is refused
    r = api.post(f"/catalogue/proposals/{pid}/approve", "approver", json={**ok, "content_hash": before["content_hash"]})
    assert r.status_code == 409 and r.json()["error"] == "hash_mismatch" and r.json()["field"] == "body.content_hash"

    r = api.post(f"/catalogue/proposals/{pid}/approve", "approver", json=ok)
    assert r.status_code == 200, r.text
    assert r.json()["approval"]["approved_by"] == "approver"
    assert r.json()["approval"]["content_hash"] == proposal["content_hash"]
    after = api.get("/catalogue/stab-13211-long-down").json()
    assert after["source"] == "proposal" and after["approved"]
    assert after["content_hash"] == proposal["content_hash"] and after["spec"]["amplitude_deg"] == 2.5
    # approved once only
    r = api.post(f"/catalogue/proposals/{pid}/approve", "approver2", json=ok)
    assert r.status_code == 409 and r.json()["error"] == "wrong_state"


def test_new_manoeuvre_is_visible_but_not_flyable_until_approved(api: Api) -> None:
    spec = _changed_spec(api, id="stab-13211-long-down-3deg", amplitude_deg=3.0, label="test")
    proposal = api.post("/catalogue/proposals", "engineer", json={"spec": spec}).json()
    assert proposal["kind"] == "new"
    shown = api.get("/catalogue/stab-13211-long-down-3deg").json()
    assert shown["approved"] is False and shown["approval"] is None
    api.post("/flights", json={"name": "FT"})
    r = api.post("/runs", json={"manoeuvre_id": "stab-13211-long-down-3deg"})
    assert r.status_code == 409 and r.json()["error"] == "not_approved"
    assert r.json()["field"] == "body.manoeuvre_id"


def test_bad_spec_is_422_naming_the_spec_field(api: Api) -> None:
    r = api.post("/catalogue/proposals", "engineer", json={"spec": _changed_spec(api, amplitude_deg=40.0)})
    assert r.status_code == 422
    assert r.json()["field"] == "body.spec.amplitude_deg"
    assert "15" in r.json()["detail"]  # names the limit
    r = api.post("/catalogue/proposals", "engineer", json={"spec": _changed_spec(api, pattern="13x11")})
    assert r.status_code == 422 and r.json()["field"] == "body.spec.pattern"
    r = api.post("/catalogue/proposals", "engineer", json={"spec": {**_changed_spec(api), "colour": "red"}})
    assert r.status_code == 422 and r.json()["field"] == "body.spec.colour"
    assert api.get("/catalogue/proposals").json() == []


def test_cards_first_flight_is_seeded_in_section_6_2_order(api: Api) -> None:
    card = api.get("/cards/first-flight").json()
    ids = [e["manoeuvre_id"] for e in card["entries"]]
    assert ids == ["stab-13211-long-up", "stab-13211-long-down", "stab-13211-short-up", "stab-13211-short-down",
                   "ail-121-left", "ail-121-right", "rud-doublet-long-left", "rud-doublet-long-right",
                   "rud-doublet-short-left", "rud-doublet-short-right"]
    assert card["builtin"]


def test_create_card_validates_entries(api: Api) -> None:
    r = api.post("/cards", "engineer", json={"id": "lat", "name": "lateral", "entries": ["ail-121-left", "nope"]})
    assert r.status_code == 422 and r.json()["field"] == "body.entries.1"
    r = api.post("/cards", "engineer", json={"id": "Bad Id", "name": "x", "entries": ["ail-121-left"]})
    assert r.status_code == 422 and r.json()["field"] == "body.id"
    r = api.post("/cards", "engineer", json={"id": "lat", "name": "lateral", "entries": ["ail-121-left"]})
    assert r.status_code == 201 and r.json()["created_by"] == "engineer"
    r = api.post("/cards", "engineer", json={"id": "lat", "name": "again", "entries": ["ail-121-left"]})
    assert r.status_code == 409
