"""The public surface of groundstation.app, and no import-time side effects."""

from __future__ import annotations

import subprocess
import sys


def test_exported_names() -> None:
    import groundstation.app as app

    assert sorted(app.__all__) == ["Settings", "create_app", "get_settings"]
    for name in app.__all__:
        assert getattr(app, name) is not None


def test_importing_the_package_imports_no_web_framework() -> None:
    code = "import sys, groundstation.app; print('fastapi' in sys.modules, 'uvicorn' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]
