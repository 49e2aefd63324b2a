"""Bad input: a 4xx with a reason naming the field, never a 5xx, never a command to the vehicle."""

from __future__ import annotations

import itertools

import pytest
from tests.service.conftest import Api

ENDPOINTS = [
    ("post", "/catalogue/proposals", "engineer"),
    ("post", "/catalogue/proposals/1/approve", "approver"),
    ("post", "/cards", "engineer"),
    ("post", "/flights", "director"),
    ("post", "/flights/1/close", "director"),
    ("post", "/runs", "director"),
    ("post", "/runs/1/upload", "director"),
    ("post", "/runs/1/arm", "director"),
    ("post", "/runs/1/start", "director"),
    ("post", "/abort", "viewer"),
    ("post", "/rehearsals", "engineer"),
]
BODIES = [b"{", b"[1,2", b"null", b"[]", b'"text"', b"123", b'{"spec": 5}', b'{"name": ""}',
          b'{"manoeuvre_id": "../../etc"}', b'{"card_id": "first-flight", "card_index": -1}',
          b'{"reason": ' + b'"x"' * 3 + b"}", b"\xff\xfe", b'{"name": "a", "unexpected": 1}',
          b'{"flight_id": 99999999999999999999999}', b'{"manoeuvre_ids": []}',
          b'{"manoeuvre_id": "ail-121-left", "flight_id": 99999999999999999999999}',
          b'{"manoeuvre_ids": ["ail-121-left"], "seed": 1e999}', b'{"name": "x", "metadata": {"a": NaN}}']


def test_malformed_json_is_400_malformed_json(api: Api) -> None:
    r = api.post("/flights", content=b'{"name": ', headers={**api.h("director"), "Content-Type": "application/json"})
    assert r.status_code == 400
    assert r.json()["error"] == "malformed_json" and r.json()["field"] == "body"


def test_unknown_field_is_named(api: Api) -> None:
    r = api.post("/flights", json={"name": "FT", "pilot": "x"})
    assert r.status_code == 422
    assert r.json()["field"] == "body.pilot" and "unknown field" in r.json()["detail"]


def test_missing_and_out_of_range_fields_are_named(api: Api) -> None:
    r = api.post("/flights", json={})
    assert r.status_code == 422 and r.json()["field"] == "body.name"
    r = api.post("/runs", json={"card_id": "first-flight", "card_index": 500})
    assert r.status_code == 422 and r.json()["field"] == "body.card_index"
    r = api.post("/rehearsals", "engineer", json={"manoeuvre_ids": ["ail-121-left"], "seed": -1})
    assert r.status_code == 422 and r.json()["field"] == "body.seed"


def test_unknown_ids_are_404_naming_the_path(api: Api) -> None:
    for path, field in (("/runs/77", "path.run_id"), ("/flights/9", "path.flight_id"),
                        ("/cards/nope", "path.card_id"), ("/catalogue/proposals/5", "path.proposal_id")):
        r = api.get(path)
        assert r.status_code == 404 and r.json()["field"] == field, (path, r.text)
    r = api.get("/runs/0")
    assert r.status_code == 422 and r.json()["field"] == "path.run_id"
    r = api.get("/runs/abc")
    assert r.status_code == 422 and r.json()["field"] == "path.run_id"


def test_unknown_route_and_method_keep_the_error_shape(api: Api) -> None:
    r = api.get("/nothing-here")
    assert r.status_code == 404 and set(r.json()) == {"error", "detail", "field"}
    r = api.client.delete("/api/v1/runs/1", headers=api.h("director"))
    assert r.status_code == 405 and r.json()["error"] == "method_not_allowed"


@pytest.mark.timeout(60)
def test_garbage_never_yields_a_5xx_or_a_vehicle_command(api: Api) -> None:
    api.post("/flights", json={"name": "FT"})
    api.post("/runs", json={"manoeuvre_id": "ail-121-left"})
    for (method, path, who), body in itertools.product(ENDPOINTS, BODIES):
        r = getattr(api, method)(path, who, content=body, headers={**api.h(who), "Content-Type": "application/json"})
        assert 400 <= r.status_code < 500 or r.status_code in (200, 201), (path, body, r.status_code, r.text)
        if r.status_code >= 400:
            data = r.json()
            assert data["error"] and data["detail"], (path, body, data)
    assert not api.get("/audit", params={"action": "vehicle.", "limit": 1000}).json()


def test_non_finite_numbers_are_refused_by_name(api: Api) -> None:
    headers = {"Content-Type": "application/json"}
    r = api.post("/flights", content=b'{"name": "x", "metadata": {"wind": NaN}}', headers=headers)
    assert r.status_code == 422 and r.json()["field"] == "body.metadata", r.text
    assert "metadata.wind is not a finite number" in r.json()["detail"]
    r = api.post("/catalogue/proposals", "engineer", headers=headers,
                 content=b'{"spec": {"id": "x", "amplitude_deg": Infinity}}')
    assert 400 <= r.status_code < 500
    assert api.get("/flights").json() == []
