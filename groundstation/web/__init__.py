"""The test director's console: static files (index.html, app.js, plot.js, style.css).

No build step: the service serves this directory at ``/`` (see docs/console.md).
:data:`WEB_ROOT` is the directory to mount.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["WEB_ROOT"]

#: Directory holding ``index.html`` and its assets.
WEB_ROOT: Path = Path(__file__).resolve().parent
