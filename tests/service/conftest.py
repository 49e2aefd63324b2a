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


class LiveServer:
    """The app in a real uvicorn server on 127.0.0.1 (port 0), in a thread: real sockets, keep-alive."""

    def __init__(self, app) -> None:
        import threading

        import uvicorn

        self.app = app
        self._server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning",
                                                     lifespan="on", ws="websockets-sansio"))
        self._thread = threading.Thread(target=self._server.run, name="service-test-uvicorn", daemon=True)

    def __enter__(self) -> "LiveServer":
        import time

        self._thread.start()
        deadline = time.monotonic() + 60
        while not self._server.started:  # uvicorn offers no event; it sets this flag once listening
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError("uvicorn did not start")
            time.sleep(0.02)
        self.port = self._server.servers[0].sockets[0].getsockname()[1]
        self.base_url = f"http://127.0.0.1:{self.port}"
        return self

    def __exit__(self, *exc) -> None:
        self._server.should_exit = True
        self._thread.join(timeout=30)

    def connection(self):
        """A fresh keep-alive HTTP/1.1 connection (``http.client``) to the server."""
        import http.client

        return http.client.HTTPConnection("127.0.0.1", self.port, timeout=30)


@pytest.fixture
def live(settings: Settings, tokens: dict[str, str]) -> Iterator[LiveServer]:
    with LiveServer(create_app(settings)) as server:
        server.tokens = tokens
        yield server


@pytest.fixture(scope="session")
def short_recording(tmp_path_factory) -> Path:
    """The identification tests' short card flown in the lockstep SITL (light turbulence), as MCAP."""
    from tests.service.identification_support import fly_short_recording

    return fly_short_recording(tmp_path_factory.mktemp("short-flight") / "short.mcap")
