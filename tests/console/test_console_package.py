"""The console ships inside the package: no build step, every file covered by package data."""

from __future__ import annotations

import fnmatch
import re
import tomllib
from pathlib import Path

from groundstation.web import WEB_ROOT

ROOT = Path(__file__).resolve().parents[2]


def test_every_console_file_is_package_data():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    patterns = project["tool"]["setuptools"]["package-data"]["*"]
    assert (WEB_ROOT / "__init__.py").is_file(), "groundstation/web must be a package to carry its data"
    files = [p for p in WEB_ROOT.iterdir() if p.is_file() and p.suffix != ".py" and p.name != "__pycache__"]
    assert {p.name for p in files} >= {"index.html", "app.js", "plot.js", "style.css"}
    for path in files:
        assert any(fnmatch.fnmatch(path.name, pat) for pat in patterns), f"{path.name} would not be installed"


def test_index_references_only_shipped_same_origin_assets():
    index = (WEB_ROOT / "index.html").read_text()
    refs = re.findall(r'(?:src|href)="([^"#]+)"', index)
    assert refs, "no assets referenced"
    for ref in refs:
        if ref.startswith("data:"):
            continue
        assert "//" not in ref, f"{ref}: the console loads nothing from elsewhere"
        assert (WEB_ROOT / ref).is_file(), ref

