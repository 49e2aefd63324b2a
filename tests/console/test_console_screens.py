"""The console in a real headless chromium against the real service: sign-in, abort, roles,
catalogue plot, test-card builder. (Flights: test_console_flight.py.)"""

from __future__ import annotations

import re
import warnings

import httpx
import pytest

from tests.console.conftest import screenshot, sign_in, sign_out

pytestmark = pytest.mark.timeout(120)

SCREENS = ("run", "catalogue", "cards", "identification", "alerts", "audit")


def api(server, role: str, method: str, path: str, **kwargs) -> httpx.Response:
    headers = {"Authorization": f"Bearer {server.tokens[role]}"}
    return httpx.request(method, server.base_url + "/api/v1" + path, headers=headers, timeout=30, **kwargs)


def test_the_service_itself_serves_the_console_at_root(tmp_path):
    """No browser needed: create_app mounts groundstation/web at "/" with all its assets."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # starlette's TestClient import-time notice
        from fastapi.testclient import TestClient

    from groundstation.app.core.config import Settings
    from groundstation.app.main import create_app
    from groundstation.web import WEB_ROOT

    with TestClient(create_app(Settings(data_dir=tmp_path / "data", vehicle_mode="off"))) as client:
        index = client.get("/")
        assert index.status_code == 200
        assert index.text == (WEB_ROOT / "index.html").read_text()
        assets = re.findall(r'<(?:script src|link rel="stylesheet" href)="([\w.]+)"', index.text)
        assert {"app.js", "plot.js", "style.css"} <= set(assets)
        for asset in assets:
            response = client.get(f"/{asset}")
            assert response.status_code == 200, asset
            assert response.text == (WEB_ROOT / asset).read_text(), asset
        assert client.get("/api/v1/health").json()["status"] == "ok"


def test_sign_in_refuses_a_bad_token_and_remembers_a_good_one(page, console_server):
    assert page.is_visible("#screen-signin")
    assert not page.is_visible("#tabs")
    page.fill("#token-input", "hapgs_1_not-a-real-secret")
    page.click("#signin-form button[type=submit]")
    page.wait_for_selector("#signin-error:not([hidden])")
    assert "unauthenticated" in page.inner_text("#signin-error")
    assert not page.is_visible("#tabs")

    sign_in(page, console_server.tokens["viewer"])
    assert page.inner_text("#whoami") == "vera (viewer)"
    page.wait_for_selector("#live-indicator.ok")          # the live WebSocket accepted the token
    page.reload()                                         # the tab keeps its session
    page.wait_for_function("document.body.dataset.screen === 'run'")
    assert page.inner_text("#whoami") == "vera (viewer)"
    sign_out(page)
    assert page.evaluate("sessionStorage.getItem('hapgs-token')") is None
    assert not page.is_visible("#tabs")


def test_abort_works_from_every_screen_by_button_and_space_bar(page, console_server):
    # the session's server has its history (other tests abort as this viewer too): count ours only
    before = max((e["id"] for e in api(console_server, "viewer", "GET", "/audit", params={"limit": 1}).json()),
                 default=0)
    sign_in(page, console_server.tokens["viewer"])
    for screen in SCREENS:
        page.goto(f"/#{screen}")
        page.wait_for_function(f"document.body.dataset.screen === '{screen}'")
        assert page.is_visible("#abort"), screen
        # Space with a button focused must abort, not click that button.
        page.focus("#tabs a[data-screen='run']")
        with page.expect_response(lambda r: r.url.endswith("/api/v1/abort") and r.request.method == "POST") as info:
            page.keyboard.press("Space")
        assert info.value.status == 200, screen
        page.wait_for_function("document.querySelector('#abort-result').textContent.startsWith('ABORTED')")
        assert page.evaluate("document.body.dataset.screen") == screen, "Space clicked the focused tab"
        with page.expect_response(lambda r: r.url.endswith("/api/v1/abort")) as info:
            page.click("#abort")
        assert info.value.status == 200, screen
        page.wait_for_function("document.querySelector('#abort-result').textContent.startsWith('ABORTED')")
    screenshot(page, "abort-result")

    # Space typed into a text field is a space, not an abort.
    page.goto("/#cards")
    page.wait_for_function("document.body.dataset.screen === 'cards'")
    aborts: list[str] = []
    page.on("request", lambda r: aborts.append(r.url) if r.url.endswith("/api/v1/abort") else None)
    page.fill("#card-name", "")
    page.type("#card-name", "second flight")
    assert page.input_value("#card-name") == "second flight"
    page.wait_for_timeout(300)
    assert aborts == []

    # Every one of those aborts reached the service and is in its audit log, by vera.
    audit = api(console_server, "viewer", "GET", "/audit", params={"limit": 500}).json()
    posted = [e for e in audit if e["id"] > before and e["actor"] == "vera" and e["target"] == "/api/v1/abort"]
    assert len(posted) == 2 * len(SCREENS)


def test_viewer_cannot_start_anything(page, console_server):
    # A director plans a run through the API, so the run panel has a step a director could take.
    flights = api(console_server, "director", "GET", "/flights").json()
    if not any(f["state"] == "open" for f in flights):
        assert api(console_server, "director", "POST", "/flights", json={"name": "roles"}).status_code == 201
    created = api(console_server, "director", "POST", "/runs", json={"manoeuvre_id": "ail-121-left"})
    assert created.status_code == 201, created.text
    run_id = created.json()["id"]

    sign_in(page, console_server.tokens["viewer"])
    page.wait_for_function(f"document.querySelector('#run-id').textContent === '#{run_id}'")
    assert page.inner_text("#run-state") == "planned"
    for button in ("#btn-upload", "#btn-arm", "#btn-start", "#plan-form button"):
        assert page.is_disabled(button), button
    assert "needs the director role" in page.get_attribute("#btn-upload", "title")
    page.goto("/#cards")
    page.wait_for_selector("button.plan-entry")
    assert all(b.is_disabled() for b in page.query_selector_all("button.plan-entry"))
    assert page.is_disabled("#card-form button[type=submit]")
    screenshot(page, "viewer-cards")

    # Forcing it from the page is refused by the service, which is the real protection.
    statuses = page.evaluate("""async (runId) => {
        const h = {Authorization: 'Bearer ' + sessionStorage.getItem('hapgs-token'), 'Content-Type': 'application/json'};
        const out = {};
        for (const [name, path, body] of [
            ['plan', '/api/v1/runs', {manoeuvre_id: 'ail-121-left'}],
            ['upload', `/api/v1/runs/${runId}/upload`, undefined],
            ['arm', `/api/v1/runs/${runId}/arm`, undefined],
            ['start', `/api/v1/runs/${runId}/start`, undefined],
            ['flight', '/api/v1/flights', {name: 'nope'}],
            ['card', '/api/v1/cards', {id: 'nope', name: 'nope', entries: ['ail-121-left']}]]) {
            const r = await fetch(path, {method: 'POST', headers: h, body: body && JSON.stringify(body)});
            out[name] = [r.status, (await r.json()).error];
        }
        return out;
    }""", run_id)
    assert statuses == {name: [403, "forbidden"] for name in ("plan", "upload", "arm", "start", "flight", "card")}
    assert api(console_server, "viewer", "GET", f"/runs/{run_id}").json()["state"] == "planned"

    # ... but a viewer may abort, and that ends the planned run.
    page.goto("/#run")
    page.wait_for_function("document.body.dataset.screen === 'run'")
    page.click("#abort")
    page.wait_for_function("document.querySelector('#abort-result').textContent.startsWith('ABORTED')")
    assert f"run {run_id} aborted" in page.inner_text("#abort-result")
    assert api(console_server, "viewer", "GET", f"/runs/{run_id}").json()["state"] == "aborted"


def _path_points(d: str) -> list[tuple[float, float]]:
    return [(float(x), float(y)) for x, y in re.findall(r"[ML](-?[\d.]+),(-?[\d.]+)", d)]


@pytest.mark.parametrize("manoeuvre, first_sign", [("stab-13211-long-down", +1), ("stab-13211-long-up", -1)])
def test_catalogue_draws_each_manoeuvre_from_its_preview(page, console_server, manoeuvre, first_sign):
    preview = api(console_server, "viewer", "GET", f"/catalogue/{manoeuvre}/preview", params={"rate_hz": 100}).json()
    sign_in(page, console_server.tokens["viewer"])
    page.goto("/#catalogue")
    page.click(f"#catalogue-table tr[data-id='{manoeuvre}']")
    page.wait_for_selector(f"#detail-plot[data-manoeuvre='{manoeuvre}'] path.series.executed")
    assert "approved" in page.inner_text("#detail-approval")
    assert preview["content_hash"] in page.inner_text("#detail-approval")

    points = _path_points(page.get_attribute("#detail-plot path.series.executed", "d"))
    samples = preview["stabiliser_deg"]
    assert len(points) == len(samples)                       # every uploaded sample is drawn
    # The drawing keeps the signal's shape: pixel y is an affine, decreasing map of degrees.
    top, bottom = min(y for _, y in points), max(y for _, y in points)
    peak, trough = max(samples), min(samples)
    scale = (bottom - top) / (peak - trough)
    for (_, y), value in zip(points[::50], samples[::50]):
        assert y == pytest.approx(top + (peak - value) * scale, abs=0.6)
    # LN 9300: "down" starts with a positive deflection, drawn upwards (smaller pixel y).
    first = next(v for v in samples if abs(v) > 1e-9)
    assert (first > 0) == (first_sign > 0)
    assert page.is_visible("#detail-plot path.series.ideal")
    if manoeuvre.endswith("down"):
        screenshot(page, "catalogue")


def test_engineer_builds_a_test_card(page, console_server):
    sign_in(page, console_server.tokens["engineer"])
    page.goto("/#cards")
    page.wait_for_selector("#card-add-select option[value='rud-doublet-short-left']", state="attached")
    page.fill("#card-id", "console-card")
    page.fill("#card-name", "Console card")
    for manoeuvre in ("ail-121-left", "rud-doublet-short-left", "stab-13211-long-up"):
        page.select_option("#card-add-select", manoeuvre)
        page.click("#card-add")
    page.click("#card-entries li:nth-child(2) button[title='move up']")    # rudder first
    page.click("#card-entries li:nth-child(3) button[title='remove']")     # drop the stabiliser
    assert page.inner_text("#card-entries").split() [0] == "rud-doublet-short-left"
    page.click("#card-form button[type=submit]")
    page.wait_for_selector(".card[data-card='console-card']")
    card = api(console_server, "viewer", "GET", "/cards/console-card").json()
    assert [e["manoeuvre_id"] for e in card["entries"]] == ["rud-doublet-short-left", "ail-121-left"]
    assert card["created_by"] == "erin"
    screenshot(page, "cards")


def test_director_plans_a_card_entry_from_the_cards_screen(page, console_server):
    if api(console_server, "director", "GET", "/cards/console-card").status_code == 404:
        created = api(console_server, "engineer", "POST", "/cards",
                      json={"id": "console-card", "name": "Console card", "entries": ["rud-doublet-short-left", "ail-121-left"]})
        assert created.status_code == 201, created.text
    flights = api(console_server, "director", "GET", "/flights").json()
    if not any(f["state"] == "open" for f in flights):
        assert api(console_server, "director", "POST", "/flights", json={"name": "cards"}).status_code == 201
    sign_in(page, console_server.tokens["director"])
    page.goto("/#cards")
    page.click(".card[data-card='console-card'] button.plan-entry[data-index='1']")
    page.wait_for_function("document.body.dataset.screen === 'run'")
    page.wait_for_function("document.querySelector('#run-manoeuvre').textContent.includes('card console-card entry 2')")
    assert page.inner_text("#run-state") == "planned"
    run = api(console_server, "viewer", "GET", "/runs", params={"limit": 1}).json()[0]
    assert (run["card_id"], run["card_index"], run["manoeuvre_id"]) == ("console-card", 1, "ail-121-left")
    page.keyboard.press("Space")                         # and abort it again, from the keyboard
    page.wait_for_function("document.querySelector('#run-state').textContent === 'aborted'")


def test_engineer_rehearses_a_card_and_sees_which_entry_would_abort(page, console_server):
    # An over-strong stabiliser input, proposed but not approved: rehearsal is for exactly this.
    spec = api(console_server, "viewer", "GET", "/catalogue/stab-13211-long-down").json()["spec"]
    spec.update(id="stab-13211-long-down-rehearse", amplitude_deg=8.0, base_duration_s=1.5, label="too strong")
    assert api(console_server, "engineer", "POST", "/catalogue/proposals",
               json={"spec": spec, "note": "does it abort?"}).status_code == 201
    card = api(console_server, "engineer", "POST", "/cards", json={
        "id": "rehearse-card", "name": "Rehearsal card",
        "entries": ["rud-doublet-short-left", "stab-13211-long-down-rehearse"]})
    assert card.status_code == 201, card.text

    sign_in(page, console_server.tokens["engineer"])
    page.goto("/#cards")
    page.click(".card[data-card='rehearse-card'] button.rehearse")
    page.wait_for_selector(".card[data-card='rehearse-card'] .rehearsal-table tr[data-manoeuvre]", timeout=60_000)
    rows = {r.get_attribute("data-manoeuvre"): r for r in
            page.query_selector_all(".card[data-card='rehearse-card'] .rehearsal-table tr[data-manoeuvre]")}
    assert set(rows) == {"rud-doublet-short-left", "stab-13211-long-down-rehearse"}
    assert "no abort" in rows["rud-doublet-short-left"].inner_text()
    assert "WOULD ABORT" in rows["stab-13211-long-down-rehearse"].inner_text()
    assert "not approved" in rows["stab-13211-long-down-rehearse"].inner_text()
    assert len(page.query_selector_all(".card[data-card='rehearse-card'] .rehearsal svg.plot path.series")) == 2
    # The abort time is marked on the over-strong entry's plot, and only there.
    marks = page.query_selector_all(".card[data-card='rehearse-card'] .rehearsal svg.plot line.limit.hard")
    assert len(marks) == 1
    assert page.query_selector(
        ".rehearsal svg.plot[data-manoeuvre='stab-13211-long-down-rehearse'] line.limit.hard") is not None
    screenshot(page, "rehearsal")
