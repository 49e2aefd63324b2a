"""`hapgs token` / `hapgs serve` as a user runs them, and docs/api.md kept honest against OpenAPI."""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from tests.service.conftest import Api

REPO = Path(__file__).resolve().parents[2]


def hapgs(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    env = {**os.environ, "MAVLINK20": "1"}
    return subprocess.run([sys.executable, "-m", "groundstation.cli", *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=timeout)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_token_create_prints_a_working_token_once(tmp_path) -> None:
    result = hapgs("token", "create", "--role", "approver", "--name", "alex", "--data", str(tmp_path))
    assert result.returncode == 0, result.stderr
    token = result.stdout.strip()
    assert re.fullmatch(r"hapgs_\d+_[A-Za-z0-9_-]{40,}", token)
    assert "approver" in result.stderr and "alex" in result.stderr
    listing = hapgs("token", "list", "--data", str(tmp_path))
    assert "alex" in listing.stdout and token.split("_", 2)[2] not in listing.stdout
    bad = hapgs("token", "create", "--role", "pilot", "--name", "x", "--data", str(tmp_path))
    assert bad.returncode == 2 and "role" in bad.stderr
    missing = hapgs("token", "revoke", "99", "--data", str(tmp_path))
    assert missing.returncode == 2 and missing.stderr.startswith("hapgs: error: no active token with id 99")


@pytest.mark.timeout(60)
def test_serve_runs_uvicorn_on_loopback_with_the_api(tmp_path) -> None:
    token = hapgs("token", "create", "--role", "viewer", "--name", "val", "--data", str(tmp_path)).stdout.strip()
    port = free_port()
    log = (tmp_path / "serve.log").open("wb")
    proc = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "serve", "--mavlink", "none",
                             "--data", str(tmp_path), "--port", str(port)], cwd=REPO,
                            env={**os.environ, "MAVLINK20": "1"}, stdout=log, stderr=subprocess.STDOUT)
    try:
        base = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 40
        while True:
            try:
                health = httpx.get(base + "/api/v1/health", timeout=1.0)
                break
            except httpx.TransportError:
                assert proc.poll() is None, (tmp_path / "serve.log").read_text()
                assert time.monotonic() < deadline, "service did not come up"
                time.sleep(0.2)
        assert health.json()["status"] == "ok" and health.json()["vehicle_link"] is False
        me = httpx.get(base + "/api/v1/me", headers={"Authorization": f"Bearer {token}"})
        assert me.json() == {"name": "val", "role": "viewer"}
        assert httpx.get(base + "/api/v1/catalogue").status_code == 401
        assert "paths" in httpx.get(base + "/api/v1/openapi.json").json()
        console = httpx.get(base + "/")
        assert console.status_code == 200 and "<html" in console.text.lower()
        from websockets.sync.client import connect

        from websockets.exceptions import ConnectionClosed

        with connect(f"ws://127.0.0.1:{port}/api/v1/live?token={token}") as ws:
            assert '"hello"' in ws.recv(timeout=10)
        with connect(f"ws://127.0.0.1:{port}/api/v1/live?token=hapgs_1_wrong") as ws:
            with pytest.raises(ConnectionClosed) as closed:
                ws.recv(timeout=10)
        assert closed.value.rcvd.code == 4401  # what a browser sees too (not a bare 403)
    finally:
        proc.terminate()
        proc.wait(timeout=20)
        log.close()
    log_text = (tmp_path / "serve.log").read_text()
    assert "serving on http://127.0.0.1" in log_text
    assert "/api/v1/live?token=***" in log_text and token.split("_", 2)[2] not in log_text  # no secret in logs
    assert (tmp_path / "hapgs.sqlite3").exists()


def test_serve_refuses_a_bad_port() -> None:
    result = hapgs("serve", "--port", "70000", "--mavlink", "none")
    assert result.returncode == 2 and "--port" in result.stderr


def test_every_openapi_path_is_in_docs_api_md_and_back(api: Api) -> None:
    doc = (REPO / "docs" / "api.md").read_text()
    spec = api.client.get("/api/v1/openapi.json").json()
    for path, methods in spec["paths"].items():
        for method in methods:
            pattern = re.escape(f"{method.upper()} {path}")
            assert re.search(pattern, doc), f"{method.upper()} {path} is not documented in docs/api.md"
    documented = set(re.findall(r"`(GET|POST) (/api/v1/[^`?\[ ]*)", doc))
    served = {(m.upper(), p) for p, ms in spec["paths"].items() for m in ms}
    served.add(("GET", "/api/v1/live"))  # the WebSocket is not in OpenAPI
    assert documented <= served, documented - served


def test_openapi_documents_roles_and_error_shape(api: Api) -> None:
    spec = api.client.get("/api/v1/openapi.json").json()
    assert "HTTPBearer" in spec["components"]["securitySchemes"]
    assert {"error", "detail", "field"} <= set(spec["components"]["schemas"]["ErrorBody"]["properties"])


def test_openapi_names_the_role_of_every_endpoint(api: Api) -> None:
    spec = api.client.get("/api/v1/openapi.json").json()
    expected = {("post", "/api/v1/catalogue/proposals/{proposal_id}/approve"): "approver",
                ("post", "/api/v1/runs/{run_id}/start"): "director",
                ("post", "/api/v1/abort"): "viewer", ("post", "/api/v1/rehearsals"): "engineer",
                ("get", "/api/v1/audit"): "viewer"}
    for (method, path), role in expected.items():
        assert f"Role: **{role}** or higher." in spec["paths"][path][method]["description"]
    for path, methods in spec["paths"].items():
        for method, op in methods.items():
            assert "Role: **" in op["description"] or path == "/api/v1/health", (method, path)
