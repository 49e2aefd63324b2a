"""Fixtures: a service over a real SQLite file in tmp_path, tokens for every role."""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from pathlib import Path

import pytest

with warnings.catch_warnings():  # starlette warns once at import that it prefers httpx2
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

from groundstation.app.core.config import Settings
from groundstation.app.db import Database
from groundstation.app.main import create_app
from groundstation.app.services.tokens import TokenStore

ROLES = ("viewer", "engineer", "approver", "director")


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    return Settings(data_dir=tmp_path / "data", vehicle_mode="off")


@pytest.fixture
def tokens(settings: Settings) -> dict[str, str]:
    """One token per role (named after the role) plus a second engineer and approver."""
    db = Database(settings.db_path)
    store = TokenStore(db)
    out = {role: store.create(role, role) for role in ROLES}
    out["engineer2"] = store.create("erin", "engineer")
    out["approver2"] = store.create("alex", "approver")
    db.close()
    return out


class Api:
    """A TestClient with a per-role header helper."""

    def __init__(self, client: TestClient, tokens: dict[str, str]) -> None:
        self.client = client
        self.tokens = tokens

    def h(self, who: str) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.tokens[who]}"}

    def get(self, path: str, who: str = "viewer", **kw):
        headers = {**self.h(who), **kw.pop("headers", {})}
        return self.client.get("/api/v1" + path, headers=headers, **kw)

    def post(self, path: str, who: str = "director", **kw):
        headers = {**self.h(who), **kw.pop("headers", {})}
        return self.client.post("/api/v1" + path, headers=headers, **kw)


@pytest.fixture
def api(settings: Settings, tokens: dict[str, str]) -> Iterator[Api]:
    with TestClient(create_app(settings)) as client:
        yield Api(client, tokens)
