"""Flights through the console against the SITL: an approved manoeuvre flown to completion, and
an over-strong one aborted by the envelope watch with its alert (real time, real MAVLink)."""

from __future__ import annotations

import json
import time

import httpx
import pytest

from tests.console.conftest import screenshot, sign_in, sign_out

pytestmark = pytest.mark.timeout(150)

TERMINAL = ("completed", "aborted", "failed")


def api(server, role: str, method: str, path: str, **kwargs) -> httpx.Response:
    headers = {"Authorization": f"Bearer {server.tokens[role]}"}
    return httpx.request(method, server.base_url + "/api/v1" + path, headers=headers, timeout=30, **kwargs)


def wait_run_state(page, states: tuple[str, ...], timeout_s: float) -> str:
    page.wait_for_function(
        f"{json.dumps(list(states))}.includes(document.querySelector('#run-state').textContent)",
        timeout=timeout_s * 1000)
    return page.inner_text("#run-state")


def open_flight_in_console(page, name: str) -> None:
    page.wait_for_selector("#flight-open-form:not([hidden]), #flight-close:not([hidden])")
    if page.is_visible("#flight-open-form"):
        page.fill("#flight-name", name)
        page.click("#flight-open-form button")
    page.wait_for_selector("#flight-close:not([hidden])")
    assert " open" in page.inner_text("#flight-info")


def plan_upload_arm(page, manoeuvre_id: str) -> None:
    page.wait_for_selector(f"#plan-manoeuvre option[value='{manoeuvre_id}']", state="attached")
    page.select_option("#plan-manoeuvre", manoeuvre_id)
    page.click("#plan-form button")
    page.wait_for_function(f"document.querySelector('#run-manoeuvre').textContent.startsWith('{manoeuvre_id}')")
    assert wait_run_state(page, ("planned",), 10) == "planned"
    page.click("#btn-upload")
    assert wait_run_state(page, ("verified", "failed"), 30) == "verified"
    assert "verified on the autopilot" in page.inner_text("#run-upload")
    assert "CRC32 0x" in page.inner_text("#run-upload")
    page.click("#btn-arm")
    assert wait_run_state(page, ("armed",), 15) == "armed"


def start_when_checks_pass(page, *, timeout_s: float = 30.0) -> None:
    """Press Start; the service re-checks and may refuse (aircraft still settling): then retry."""
    deadline = time.monotonic() + timeout_s
    while True:
        page.wait_for_selector("#btn-start:not([disabled])")
        page.click("#btn-start")
        state = wait_run_state(page, ("running", "armed", *TERMINAL), 15)
        page.wait_for_function("!document.querySelector('#btn-start').textContent.includes('starting')")
        state = page.inner_text("#run-state")
        if state != "armed":
            return
        refusal = page.inner_text("#prestart-refusal")
        assert "Start refused" in refusal
        assert time.monotonic() < deadline, f"start still refused after {timeout_s} s: {refusal}"
        page.wait_for_timeout(1000)


def test_approved_manoeuvre_is_flown_to_completion_from_the_console(page, console_server):
    new_id = "rud-doublet-short-left-ft2"
    # 1. An engineer proposes a smaller short rudder doublet.
    sign_in(page, console_server.tokens["engineer"])
    page.goto("/#catalogue")
    page.click("#catalogue-table tr[data-id='rud-doublet-short-left']")
    page.wait_for_function("document.querySelector('#propose-spec').value.includes('\"rud-doublet-short-left\"')")
    spec = json.loads(page.input_value("#propose-spec"))
    spec.update(id=new_id, amplitude_deg=6.0, label="Rudder doublet short, first left, 6 deg")
    page.click("#propose-box summary")
    page.fill("#propose-spec", json.dumps(spec, indent=2))
    page.fill("#propose-note", "6 deg for the second flight")
    page.click("#propose-form button[type=submit]")
    page.wait_for_selector(f"#catalogue-table tr[data-id='{new_id}']")
    assert "NOT APPROVED" in page.inner_text(f"#catalogue-table tr[data-id='{new_id}']")
    assert page.is_disabled(".proposal button.approve")        # an engineer cannot approve
    sign_out(page)

    # 2. A different person, an approver, reviews the drawn signal and approves it.
    sign_in(page, console_server.tokens["approver"])
    page.goto("/#catalogue")
    page.click(f"#catalogue-table tr[data-id='{new_id}']")
    page.wait_for_selector(f"#detail-plot[data-manoeuvre='{new_id}'] path.series.executed")
    page.wait_for_selector(".proposal button.approve:not([disabled])")
    assert "amplitude_deg" in page.inner_text(".proposal")
    page.fill(".proposal input.basis", "loads clearance memo 12")
    screenshot(page, "approval")
    page.click(".proposal button.approve")
    page.wait_for_function(
        f"(() => {{ const row = document.querySelector(\"#catalogue-table tr[data-id='{new_id}']\");"
        f" return row && row.textContent.includes('approved') && !row.textContent.includes('NOT'); }})()")
    detail = api(console_server, "viewer", "GET", f"/catalogue/{new_id}").json()
    assert detail["approved"] is True and detail["approval"]["approved_by"] == "arno"
    assert detail["approval"]["basis"] == "loads clearance memo 12"
    sign_out(page)

    # 3. The director flies it against the SITL: flight, plan, upload + verify, arm, start.
    sign_in(page, console_server.tokens["director"])
    page.wait_for_selector("#link-indicator.ok")
    open_flight_in_console(page, "FT-console")
    plan_upload_arm(page, new_id)
    page.wait_for_selector("#margins tr[data-margin='v_o_min'] td.num")
    start_when_checks_pass(page)
    assert wait_run_state(page, ("running", *TERMINAL), 10) in ("running", "completed")
    page.wait_for_function("document.querySelector('#vtas-strip').dataset.points > 20")
    if page.inner_text("#run-state") == "running":
        # While the manoeuvre runs the envelope watch is armed, and the console says so.
        page.wait_for_function("document.querySelector('#env-status').textContent.includes('armed')"
                               " || document.querySelector('#run-state').textContent !== 'running'")
    screenshot(page, "console")
    assert wait_run_state(page, TERMINAL, 40) == "completed"
    page.wait_for_function("!document.querySelector('#env-status').textContent.includes('armed')")
    assert page.inner_text("#env-status") in ("ok", "warn")
    history = page.text_content("#run-history")
    for state in ("planned", "uploading", "verified", "armed", "running", "completed"):
        assert state in history
    screenshot(page, "run-completed")

    run = api(console_server, "viewer", "GET", "/runs", params={"limit": 1}).json()[0]
    assert (run["manoeuvre_id"], run["state"], run["created_by"]) == (new_id, "completed", "dana")

    # 4. The flight's audit trail shows who did what.
    page.goto("/#audit")
    page.wait_for_selector("#audit-table tr[data-action='run.running']")
    trail = page.inner_text("#audit-table")
    assert "FT-console" in page.inner_text("#audit-scope")
    for action in ("flight.open", "http.POST", "vehicle.upload", "vehicle.command_sent", "vehicle.command_ack",
                   "run.verified", "run.armed", "run.running", "run.completed"):
        assert action in trail, action
    assert "dana" in trail
    screenshot(page, "audit")


def test_excursion_is_aborted_by_the_envelope_watch_and_alerted(page, console_server):
    over_id = "stab-13211-long-down-overstrong"
    # Test-only approval of a stronger, longer stabiliser input than Table 5 allows.
    spec = api(console_server, "viewer", "GET", "/catalogue/stab-13211-long-down").json()["spec"]
    spec.update(id=over_id, amplitude_deg=8.0, base_duration_s=1.5, label="over-strong (test only)")
    proposal = api(console_server, "engineer", "POST", "/catalogue/proposals",
                   json={"spec": spec, "note": "console excursion test"}).json()
    approved = api(console_server, "approver", "POST", f"/catalogue/proposals/{proposal['proposal_id']}/approve",
                   json={"basis": "test only", "content_hash": proposal["content_hash"]})
    assert approved.status_code == 200, approved.text

    sign_in(page, console_server.tokens["director"])
    page.wait_for_selector("#link-indicator.ok")
    open_flight_in_console(page, "FT-excursion")
    plan_upload_arm(page, over_id)
    start_when_checks_pass(page)
    assert wait_run_state(page, TERMINAL, 40) == "aborted"
    assert "envelope" in page.inner_text("#run-reason")
    page.wait_for_selector("#alert-banner:not([hidden])")
    banner = page.inner_text("#alert-banner")
    assert any(rule in banner for rule in ("v_o_min", "v_o_max", "v_s", "nz_min", "nz_max", "bank"))
    screenshot(page, "excursion-aborted")

    page.goto("/#alerts")
    page.wait_for_selector("#alerts-table tr[data-rule]")
    assert page.query_selector_all("#alerts-table tr.severity-abort, #alerts-table tr.severity-warning")
    screenshot(page, "alerts")

    run = api(console_server, "viewer", "GET", "/runs", params={"limit": 1}).json()[0]
    assert (run["manoeuvre_id"], run["state"]) == (over_id, "aborted")
    assert run["reason"].startswith("envelope")
