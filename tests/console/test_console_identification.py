"""The identification screen in the real browser: a run flown against the SITL shows its quick-look
verdict (run panel and identification screen); an engineer identifies the closed flight and sees
the estimated elements beside the paper's Table 6, and the plot (real time, real MAVLink)."""

from __future__ import annotations

import pytest

from tests.console.conftest import screenshot, sign_in
from tests.console.test_console_flight import api
from tests.service.identification_support import wait_for

pytestmark = pytest.mark.timeout(900)  # niced estimation workers get a tenth of a core beside a CPU hog
MANOEUVRE = "ail-121-left"


def _fly_one_run(server) -> tuple[int, int]:
    """A fresh flight with one completed run of MANOEUVRE, flown through the API; (flight, run) ids."""
    for flight in api(server, "viewer", "GET", "/flights").json():
        if flight["state"] == "open":  # left by another test of this session
            api(server, "viewer", "POST", "/abort", json={"reason": "identification test: clean start"})
            wait_for(lambda: api(server, "director", "POST", f"/flights/{flight['id']}/close"),
                     lambda r: r.status_code == 200, timeout_s=30, what="the old flight closed")
    # the safety process and the SITL come up in the background: the vehicle link first
    wait_for(lambda: api(server, "viewer", "GET", "/health").json().get("vehicle_link"), bool, timeout_s=60,
             what="vehicle link")
    flight = api(server, "director", "POST", "/flights", json={"name": "FT-identify"}).json()
    run = api(server, "director", "POST", "/runs", json={"manoeuvre_id": MANOEUVRE}).json()
    uploaded = api(server, "director", "POST", f"/runs/{run['id']}/upload")
    assert uploaded.status_code == 200 and uploaded.json()["state"] == "verified", uploaded.text
    armed = api(server, "director", "POST", f"/runs/{run['id']}/arm")
    assert armed.status_code == 200 and armed.json()["state"] == "armed", armed.text
    wait_for(lambda: api(server, "director", "POST", f"/runs/{run['id']}/start"), lambda r: r.status_code == 200,
             timeout_s=60, what="pre-start checks pass")
    return flight["id"], run["id"]


def test_verdict_shown_and_flight_identified_from_the_console(page, console_server):
    sign_in(page, console_server.tokens["engineer"])
    flight_id, run_id = _fly_one_run(console_server)
    # the run panel follows the run live and shows its verdict once the quick look is done
    page.wait_for_function(f"document.querySelector('#run-id').textContent === '#{run_id}'", timeout=30_000)
    page.wait_for_function("document.querySelector('#run-verdict').className.match(/v-(adequate|repeat|error)/)",
                           timeout=300_000)
    stored = api(console_server, "viewer", "GET", f"/runs/{run_id}").json()["verdict"]
    assert stored["status"] == "done", stored
    text = page.inner_text("#run-verdict")
    assert text.startswith(f"quick look: {stored['verdict']}") and stored["reason"] in text
    screenshot(page, "run-verdict")
    assert api(console_server, "director", "POST", f"/flights/{flight_id}/close").status_code == 200

    page.goto("/#identification")
    page.click(f"#ident-flights tr[data-flight-id='{flight_id}']")
    page.wait_for_selector(f"#ident-verdicts tr[data-run-id='{run_id}'] td.v-{stored['verdict']}")
    row = page.inner_text(f"#ident-verdicts tr[data-run-id='{run_id}']")
    assert MANOEUVRE in row and "a_4_4" in row and "b_4_2" in row  # the 121's targets against the threshold
    page.wait_for_selector("#ident-form button:not([disabled])")  # an engineer may start it
    page.fill("#ident-free", "a_4_4, b_4_2")
    page.uncheck("#ident-amplitude")
    page.click("#ident-form button")
    page.wait_for_selector("#ident-status[data-state='completed'], #ident-status[data-state='failed']", timeout=600_000)
    assert page.get_attribute("#ident-status", "data-state") == "completed", page.inner_text("#ident-status")
    page.wait_for_selector("#ident-table tr[data-parameter='b_4_2']")
    job = api(console_server, "viewer", "GET", f"/flights/{flight_id}/identification").json()
    rows = {r["parameter"]: r for r in job["result"]["rows"]}
    for name in ("a_4_4", "b_4_2"):
        cells = page.inner_text(f"#ident-table tr[data-parameter='{name}']")
        assert f"{rows[name]['estimate']:.4f}"[:6] in cells  # the estimate as the API has it
        assert f"{rows[name]['paper_estimate']:.4f}" in cells  # beside the paper's Table 6 value
    headers = page.inner_text("#ident-table tr:first-child")
    assert "paper estimate" in headers and "SITL true" in headers  # the embedded SITL's truth beside
    page.wait_for_selector("#ident-plots img[data-plot='fig12_lateral.png']")
    width = page.evaluate("document.querySelector(\"#ident-plots img[data-plot='fig12_lateral.png']\").naturalWidth")
    assert width > 400  # a real PNG decoded by the browser, fetched with the token
    screenshot(page, "identification")
