"""A real ``hapgs serve`` process for the ArduPlane tests, driven only through docs/api.md.

:class:`Serve` runs the ``hapgs`` console script as a subprocess (its own process group), reads
the port it printed (``--port 0``), and :class:`Api` is a thin httpx client over ``/api/v1``
with a bearer token made by ``hapgs token create`` — exactly the documented surfaces.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Sequence

import httpx

from .arduplane import REPO


def hapgs_command() -> list[str]:
    """The installed ``hapgs`` console script next to the interpreter (else ``python -m``)."""
    script = Path(sys.executable).with_name("hapgs")
    return [str(script)] if script.exists() else [sys.executable, "-m", "groundstation.cli"]


def child_env() -> dict[str, str]:
    env = dict(os.environ, MAVLINK20="1")
    env.pop("HAPGS_MAVLINK", None)
    return env


def run_hapgs(*argv: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    """``hapgs ARGV`` to completion (text output)."""
    return subprocess.run([*hapgs_command(), *argv], capture_output=True, text=True, timeout=timeout_s,
                          cwd=REPO, env=child_env())


def make_token(data: Path, name: str, role: str = "director") -> str:
    """``hapgs token create --role ROLE --name NAME --data DIR``: the token it printed once."""
    proc = run_hapgs("token", "create", "--role", role, "--name", name, "--data", str(data))
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.strip().splitlines()[-1]


class Serve:
    """``hapgs serve ARGS --port 0``; :attr:`url` once it printed where it serves."""

    def __init__(self, args: Sequence[str], *, timeout_s: float = 60.0) -> None:
        self.args = ["serve", *args, "--port", "0"]
        self.proc = subprocess.Popen([*hapgs_command(), *self.args], stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, cwd=REPO, env=child_env(),
                                     start_new_session=True)
        self.lines: list[str] = []
        self._cv = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        found = self.wait_for_line(r"serving on (http://127\.0\.0\.1:\d+)/", timeout_s=timeout_s)
        self.url = found.group(1)

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._cv:
                self.lines.append(line.rstrip("\n"))
                self._cv.notify_all()
        # the reader closes its own end (a child that outlived stop()'s join kept it open, and
        # the unclosed file would surface as a ResourceWarning in a later test)
        with contextlib.suppress(OSError, ValueError):
            self.proc.stdout.close()
        with self._cv:
            self._cv.notify_all()

    def wait_for_line(self, pattern: str, timeout_s: float) -> re.Match[str]:
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while True:
                for line in self.lines:
                    found = regex.search(line)
                    if found:
                        return found
                remaining = deadline - time.monotonic()
                if remaining <= 0 or (self.proc.poll() is not None and not self._reader.is_alive()):
                    raise AssertionError(f"{pattern!r} not seen in the output of hapgs serve:\n" + self.output())
                self._cv.wait(min(remaining, 0.2))

    def output(self, last: int = 60) -> str:
        with self._cv:
            return "\n".join(self.lines[-last:])

    def stop(self) -> int | None:
        """Ctrl-C (the documented way), then SIGTERM, then SIGKILL."""
        for sig, wait_s in ((signal.SIGINT, 15.0), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
            if self.proc.poll() is not None:
                break
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                break
            try:
                self.proc.wait(wait_s)
            except subprocess.TimeoutExpired:
                continue
        self._reader.join(2.0)
        # only once the reader saw the end: closing under a blocked read (a child still holding
        # the pipe) waits for that read, out of pytest-timeout's reach
        if self.proc.stdout is not None and not self._reader.is_alive():
            self.proc.stdout.close()
        return self.proc.returncode


class Api:
    """``/api/v1`` with a bearer token; :meth:`ok` raises AssertionError on a 4xx/5xx."""

    def __init__(self, url: str, token: str) -> None:
        self.token = token
        self.client = httpx.Client(base_url=f"{url}/api/v1", timeout=120.0,
                                   headers={"Authorization": f"Bearer {token}"})

    def call(self, method: str, path: str, **kwargs: Any) -> tuple[int, Any]:
        response = self.client.request(method, path, **kwargs)
        ctype = response.headers.get("content-type", "")
        if ctype.startswith("application/json"):
            return response.status_code, response.json()
        return response.status_code, response.content

    def ok(self, method: str, path: str, **kwargs: Any) -> Any:
        status, body = self.call(method, path, **kwargs)
        assert status < 400, f"{method} {path}: {status} {body if not isinstance(body, bytes) else body[:200]!r}"
        return body

    def wait(self, condition, *, timeout_s: float, what: str, poll_s: float = 0.1) -> Any:
        """Poll ``condition()`` until truthy (its value); AssertionError naming ``what`` on timeout."""
        deadline = time.monotonic() + timeout_s
        while True:
            value = condition()
            if value:
                return value
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
            time.sleep(poll_s)

    def health(self) -> dict[str, Any] | None:
        """``GET /health``, or None while the service does not listen yet (it prints its port first)."""
        try:
            status, body = self.call("GET", "/health")
        except httpx.TransportError:
            return None
        return body if status == 200 and isinstance(body, dict) else None

    def close(self) -> None:
        self.client.close()


def dumps(value: Any) -> str:
    return json.dumps(value, indent=1, default=str)[:3000]


@contextlib.contextmanager
def configured_player(plane: Any, connection: str, profile: Any):
    """``hapgs ardupilot configure --mavlink CONNECTION --aircraft NAME`` (the documented way), and
    afterwards the player parameters as they were (other tests of the session rely on theirs),
    CRUISE and steady flight."""
    wanted = profile.player_parameters()
    before = {name: plane.get_param(name) for name in wanted}
    configured = run_hapgs("ardupilot", "configure", "--mavlink", connection, "--aircraft", profile.name)
    assert configured.returncode == 0, configured.stdout + configured.stderr
    try:
        yield configured
    finally:
        for name, value in before.items():
            plane.set_param(name, value)
        if plane.mode != 7:  # CRUISE
            plane.set_mode(7)
        plane.wait_steady(timeout_s=120)
