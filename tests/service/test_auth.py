"""Bearer tokens, roles, constant-time checks, CORS closed by default."""

from __future__ import annotations

import sqlite3

import pytest
from tests.service.conftest import Api, TestClient

from groundstation.app.core.config import Settings
from groundstation.app.core.security import split_token
from groundstation.app.main import create_app


def test_no_token_is_401_with_error_shape(api: Api) -> None:
    r = api.client.get("/api/v1/catalogue")
    assert r.status_code == 401
    assert r.json()["error"] == "unauthenticated"
    r = api.client.post("/api/v1/abort")
    assert r.status_code == 401


@pytest.mark.parametrize("token", ["nonsense", "hapgs_1_wrongsecret", "hapgs_999_x", "hapgs__", ""])
def test_bad_tokens_are_refused(api: Api, token: str) -> None:
    r = api.client.get("/api/v1/me", headers={"Authorization": f"Bearer {token}"})
    assert r.status_code == 401, r.text


def test_me_names_the_holder(api: Api) -> None:
    assert api.get("/me", "approver2").json() == {"name": "alex", "role": "approver"}


def test_tokens_are_stored_hashed(api: Api, settings: Settings) -> None:
    conn = sqlite3.connect(settings.db_path)
    dump = "\n".join(conn.iterdump())
    conn.close()
    for token in api.tokens.values():
        _, secret = split_token(token)
        assert secret not in dump
        assert token not in dump


def test_revoked_token_is_refused(api: Api) -> None:
    services = api.client.app.state.services
    token_id, _ = split_token(api.tokens["viewer"])
    assert api.get("/me").status_code == 200
    services.tokens.revoke(token_id)
    assert api.get("/me").status_code == 401


ROLE_MATRIX = [
    # (method, path, body, lowest role allowed)
    ("post", "/catalogue/proposals", {"spec": {}}, "engineer"),
    ("post", "/cards", {"id": "c1", "name": "c", "entries": ["ail-121-left"]}, "engineer"),
    ("post", "/catalogue/proposals/1/approve", {"basis": "b", "content_hash": "x"}, "approver"),
    ("post", "/flights", {"name": "FT"}, "director"),
    ("post", "/runs", {"manoeuvre_id": "ail-121-left"}, "director"),
    ("post", "/runs/1/upload", None, "director"),
    ("post", "/runs/1/arm", None, "director"),
    ("post", "/runs/1/start", None, "director"),
    ("post", "/rehearsals", {"manoeuvre_ids": ["ail-121-left"], "seed": -1}, "engineer"),  # 422 past the role check
]
ORDER = ["viewer", "engineer", "approver", "director"]


@pytest.mark.parametrize("method,path,body,lowest", ROLE_MATRIX)
def test_roles_below_the_needed_one_get_403(api: Api, method: str, path: str, body, lowest: str) -> None:
    for role in ORDER[: ORDER.index(lowest)]:
        r = getattr(api, method)(path, role, json=body) if body is not None else getattr(api, method)(path, role)
        assert r.status_code == 403, (role, path, r.text)
        assert r.json()["error"] == "forbidden"
        assert lowest in r.json()["detail"]
    # the needed role passes the role check (whatever the request then says)
    r = getattr(api, method)(path, lowest, json=body) if body is not None else getattr(api, method)(path, lowest)
    assert r.status_code != 403, r.text


def test_every_role_may_abort(api: Api) -> None:
    for role in ORDER:
        r = api.post("/abort", role)
        assert r.status_code == 200, r.text
        assert r.json()["run_id"] is None


def test_cors_closed_by_default(api: Api) -> None:
    r = api.client.options("/api/v1/catalogue", headers={"Origin": "http://evil.example",
                                                         "Access-Control-Request-Method": "GET"})
    assert "access-control-allow-origin" not in r.headers
    r = api.get("/catalogue", headers={"Origin": "http://evil.example", **api.h("viewer")}) \
        if False else api.client.get("/api/v1/catalogue", headers={"Origin": "http://evil.example", **api.h("viewer")})
    assert "access-control-allow-origin" not in r.headers


def test_cors_opens_only_for_configured_origins(tmp_path, tokens) -> None:
    settings = Settings(data_dir=tmp_path / "data", vehicle_mode="off", cors_origins=("http://console.local",))
    with TestClient(create_app(settings)) as client:
        ok = client.get("/api/v1/health", headers={"Origin": "http://console.local"})
        assert ok.headers.get("access-control-allow-origin") == "http://console.local"
        other = client.get("/api/v1/health", headers={"Origin": "http://evil.example"})
        assert "access-control-allow-origin" not in other.headers


def test_live_socket_refuses_missing_or_bad_token(api: Api) -> None:
    from starlette.websockets import WebSocketDisconnect

    for url in ("/api/v1/live", "/api/v1/live?token=hapgs_1_nope"):
        with pytest.raises(WebSocketDisconnect) as info:
            with api.client.websocket_connect(url) as ws:
                ws.receive_text()
        assert info.value.code == 4401


def test_live_socket_greets_a_viewer(api: Api) -> None:
    with api.client.websocket_connect(f"/api/v1/live?token={api.tokens['viewer']}") as ws:
        hello = ws.receive_json()
        assert hello["type"] == "hello" and hello["user"] == {"name": "viewer", "role": "viewer"}
        assert ws.receive_json()["type"] == "run"
        ws.send_json({"type": "ping"})
        for _ in range(20):
            message = ws.receive_json()
            if message["type"] == "pong":
                break
        else:
            pytest.fail("no pong")
