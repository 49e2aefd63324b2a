"""Black-box helpers for the acceptance suite: the product only through its documented surfaces.

Nothing here imports hapgs code. The suite drives the ``hapgs`` console script as a subprocess,
the HTTP API of a real ``hapgs serve`` process and the MAVLink contract of a real ``hapgs sitl``
process through plain pymavlink, exactly as README.md and docs/*.md describe them.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Sequence

ROOT = Path(__file__).resolve().parents[2]


def hapgs_executable() -> str:
    """The installed ``hapgs`` console script (next to the interpreter running the tests)."""
    candidate = Path(sys.executable).with_name("hapgs")
    if candidate.exists():
        return str(candidate)
    found = shutil.which("hapgs")
    if found is None:
        raise RuntimeError("the hapgs console script is not installed (pip install -e .)")
    return found


def child_env() -> dict[str, str]:
    env = dict(os.environ)
    env["MAVLINK20"] = "1"
    env.pop("HAPGS_MAVLINK", None)
    return env


def run_hapgs(*args: str, timeout: float = 60.0, cwd: Path | None = None,
              input_text: str | None = None) -> subprocess.CompletedProcess[str]:
    """Run ``hapgs ARGS`` to completion and return the finished process (text stdout/stderr)."""
    return subprocess.run([hapgs_executable(), *args], capture_output=True, text=True, timeout=timeout,
                          cwd=cwd, env=child_env(), input=input_text)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Background:
    """A long-running ``hapgs`` subprocess whose combined output is collected by a thread."""

    def __init__(self, args: Sequence[str], *, cwd: Path | None = None):
        self.args = list(args)
        self.proc = subprocess.Popen([hapgs_executable(), *self.args], stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, cwd=cwd, env=child_env(),
                                     start_new_session=True)
        self.lines: list[str] = []
        self._cv = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        try:
            for line in self.proc.stdout:
                with self._cv:
                    self.lines.append(line.rstrip("\n"))
                    self._cv.notify_all()
        except (ValueError, OSError):
            # stop() closes the pipe after its join timeout while a child of the process (the
            # safety or recorder process, same session) may still hold the write end open
            pass
        # the reader closes its own end: when a child outlived stop()'s join, the pipe was left
        # open, and the unclosed file surfaced as a ResourceWarning in whatever test ran later
        with contextlib.suppress(OSError, ValueError):
            self.proc.stdout.close()
        with self._cv:
            self._cv.notify_all()

    def wait_for_line(self, pattern: str, timeout_s: float = 20.0) -> re.Match[str]:
        """The first output line matching ``pattern`` (regex); RuntimeError with the output if none."""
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
                    raise RuntimeError(f"'{pattern}' not seen in the output of hapgs {' '.join(self.args)}:\n"
                                       + "\n".join(self.lines[-40:]))
                self._cv.wait(min(remaining, 0.2))

    def output(self) -> str:
        with self._cv:
            return "\n".join(self.lines)

    def stop(self, *, kill: bool = False) -> int | None:
        """SIGINT (Ctrl-C, the documented way to stop), then SIGTERM, then SIGKILL; returns the code.

        ``kill=True`` goes straight to SIGKILL (where the test is not about a clean shutdown)."""
        if kill and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        if self.proc.poll() is None:
            for sig, wait_s in ((signal.SIGINT, 5.0), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
                try:
                    self.proc.send_signal(sig)
                except ProcessLookupError:
                    break
                try:
                    self.proc.wait(wait_s)
                    break
                except subprocess.TimeoutExpired:
                    continue
        self._reader.join(2.0)
        # Close the pipe only once the reader has seen its end. A child of the process that
        # outlived it still holds the write end, and closing a file another thread is blocked
        # reading waits for that read: the test would hang where pytest-timeout cannot reach it.
        if self.proc.stdout is not None and not self._reader.is_alive():
            self.proc.stdout.close()
        return self.proc.returncode


def start_sitl(*extra: str) -> tuple[Background, int]:
    """``hapgs sitl --mavlink udpin:127.0.0.1:0``; returns the process and the port it printed."""
    sitl = Background(["sitl", "--mavlink", "udpin:127.0.0.1:0", *extra])
    try:
        found = sitl.wait_for_line(r"127\.0\.0\.1:(\d+)", timeout_s=20.0)
    except Exception:
        sitl.stop()
        raise
    return sitl, int(found.group(1))


def wait_http(url: str, timeout_s: float = 30.0) -> None:
    """Poll ``url`` until it answers 200."""
    import httpx

    deadline = time.monotonic() + timeout_s
    last: object = None
    while time.monotonic() < deadline:
        try:
            r = httpx.get(url, timeout=2.0)
            if r.status_code == 200:
                return
            last = r.status_code
        except httpx.HTTPError as exc:
            last = exc
        time.sleep(0.2)
    raise RuntimeError(f"{url} did not answer 200 within {timeout_s} s (last: {last})")


def assert_one_line_error(proc: subprocess.CompletedProcess[str]) -> str:
    """README: 'A user mistake prints one line naming the field, its value and the limit, exit 2'."""
    assert proc.returncode == 2, (proc.returncode, proc.stdout[-500:], proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr and "Traceback" not in proc.stdout, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    return lines[0]
