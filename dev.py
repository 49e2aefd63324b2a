#!/usr/bin/env python3
"""Self-bootstrapping entry point for the two README commands.

``python3 dev.py run``   sets up ``.venv`` (when missing or stale) and runs the main job.
``python3 dev.py test``  sets up ``.venv`` and runs the whole test suite.

Both are idempotent: the virtual environment is rebuilt only when ``pyproject.toml``
changes (a stamp file records the hash of the last install). Only the Python standard
library is used here, because on a fresh machine nothing else exists yet.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
STAMP = VENV / ".hapgs-install-stamp"
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")
PYTHON = BIN / ("python.exe" if os.name == "nt" else "python")
CHROMIUM = Path("/usr/bin/chromium")


def _run(cmd: list[str], **kwargs) -> None:
    print("+", " ".join(str(c) for c in cmd), flush=True)
    subprocess.run(cmd, check=True, **kwargs)


def _wanted_stamp() -> str:
    digest = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    return f"{digest} {sys.version_info[:2]}"


def ensure_venv() -> None:
    """Create ``.venv`` and install hapgs with its test extras unless already current."""
    if sys.version_info < (3, 11):
        sys.exit(f"hapgs needs Python 3.11 or newer; this is {sys.version.split()[0]}")
    if not PYTHON.exists():
        _run([sys.executable, "-m", "venv", str(VENV)])
    if STAMP.exists() and STAMP.read_text() == _wanted_stamp():
        return
    _run([str(PYTHON), "-m", "pip", "install", "--quiet", "--upgrade", "pip"])
    _run([str(PYTHON), "-m", "pip", "install", "--quiet", "-e", f"{ROOT}[test]"])
    STAMP.write_text(_wanted_stamp())


def ensure_browser() -> None:
    """Install Debian's chromium for the web-console tests when it is missing and we may."""
    if CHROMIUM.exists() or shutil.which("apt-get") is None:
        return
    if hasattr(os, "geteuid") and os.geteuid() != 0:
        print("note: /usr/bin/chromium is missing and we are not root; browser tests will skip")
        return
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    try:
        _run(["apt-get", "update", "-qq"], env=env)
        _run(["apt-get", "install", "-y", "-qq", "chromium"], env=env)
    except subprocess.CalledProcessError as exc:
        print(f"note: could not install chromium ({exc}); browser tests will skip")


def main(argv: list[str]) -> int:
    if len(argv) < 1 or argv[0] not in {"run", "test", "setup"}:
        print(__doc__)
        return 2
    os.chdir(ROOT)
    ensure_venv()
    env = dict(os.environ, MAVLINK20="1")
    if argv[0] == "setup":
        return 0
    if argv[0] == "test":
        ensure_browser()
        cmd = [str(PYTHON), "-m", "pytest", *argv[1:]]
    else:
        cmd = [str(BIN / "hapgs"), "demo", *argv[1:]]
    print("+", " ".join(cmd), flush=True)
    return subprocess.run(cmd, env=env).returncode


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
