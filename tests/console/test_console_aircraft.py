"""The console names the aircraft the service flies (``hapgs serve --aircraft``) and shows its speed band.

A service with the ``arduplane-sitl`` profile (no vehicle needed for what is shown here) and the
default service of the console suite (HAP-alpha, embedded SITL): the top bar's aircraft pill
shows the profile's name and V_O band from ``GET /api/v1/aircraft``, its tooltip the rest of the
envelope and the start modes.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import pytest

from tests.console.conftest import _require_chromium, sign_in


@pytest.fixture(scope="module")
def plane_server(tmp_path_factory) -> Iterator[tuple[str, str]]:
    """The real app with ``aircraft="arduplane-sitl"`` in uvicorn on 127.0.0.1:<ephemeral>."""
    _require_chromium()
    import uvicorn

    from groundstation.app.core.config import Settings
    from groundstation.app.db import Database
    from groundstation.app.main import create_app
    from groundstation.app.services.tokens import TokenStore

    data = tmp_path_factory.mktemp("console-plane")
    settings = Settings(data_dir=data, vehicle_mode="off", aircraft="arduplane-sitl")
    db = Database(settings.db_path)
    token = TokenStore(db).create("dana", "director")
    db.close()
    server = uvicorn.Server(uvicorn.Config(create_app(settings), host="127.0.0.1", port=0, log_level="warning",
                                           lifespan="on", ws="websockets-sansio"))
    thread = threading.Thread(target=server.run, name="console-plane-uvicorn", daemon=True)
    thread.start()
    deadline = time.monotonic() + 60
    while not server.started:
        assert thread.is_alive() and time.monotonic() < deadline, "uvicorn did not start"
        time.sleep(0.05)
    port = server.servers[0].sockets[0].getsockname()[1]
    try:
        yield f"http://127.0.0.1:{port}", token
    finally:
        server.should_exit = True
        thread.join(timeout=30)


def _pill(page) -> tuple[str, str]:
    page.wait_for_selector("#aircraft-info[data-aircraft]")
    return page.inner_text("#aircraft-info"), page.get_attribute("#aircraft-info", "title") or ""


def test_the_console_shows_the_arduplane_profile_and_its_band(browser, plane_server):
    url, token = plane_server
    context = browser.new_context(viewport={"width": 1400, "height": 1000}, base_url=url)
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.set_default_timeout(15_000)
    try:
        page.goto("/")
        sign_in(page, token)
        text, title = _pill(page)
        assert text == "arduplane-sitl · V_O 18.0–27.0 m/s", text
        assert "V_S 9 m/s" in title and "V_NE 33 m/s" in title and "starts in FBWA, FBWB, CRUISE" in title, title
        mode = page.inner_text("#prestart li[data-check=mode]")
        assert "mode" in mode  # no vehicle: the check is unknown, not judged against HOLD
    finally:
        context.close()
    assert not errors, errors


def test_the_default_console_shows_hap_alpha_and_table_4(page, console_server):
    sign_in(page, console_server.tokens["viewer"])
    text, title = _pill(page)
    assert text == "hap-alpha · V_O 9.1–11.0 m/s", text
    assert "V_S 6.5 m/s" in title and "V_NE 14.5 m/s" in title and "starts in HOLD" in title, title
