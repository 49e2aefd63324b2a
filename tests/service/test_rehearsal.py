"""Rehearsal in the lockstep SITL: peaks against limits, would-abort, plots."""

from __future__ import annotations

import base64

import pytest
from tests.service.conftest import Api

pytestmark = pytest.mark.timeout(600)  # 30+ rehearsals in niced heavy workers: a tenth of a core beside a CPU hog


def test_every_table5_manoeuvre_rehearses_in_calm_air_without_a_false_abort(api: Api) -> None:
    ids = [row["id"] for row in api.get("/catalogue").json()]
    assert len(ids) == 20
    r = api.post("/rehearsals", "engineer", json={"manoeuvre_ids": ids, "plots": False})
    assert r.status_code == 200, r.text
    results = r.json()["results"]
    assert [x["manoeuvre_id"] for x in results] == ids
    false_aborts = {x["manoeuvre_id"]: x["abort_reason"] for x in results if x["would_abort"]}
    assert not false_aborts, false_aborts
    for x in results:
        limits, peaks = x["limits"], x["peaks"]
        assert limits["v_s_m_s"] == 6.5 and limits["v_ne_m_s"] == 14.5  # Table 4
        assert limits["v_s_m_s"] < peaks["v_tas_min_m_s"] <= peaks["v_tas_max_m_s"] < limits["v_ne_m_s"]
        assert x["history"]["t_s"][0] == 0.0 and len(x["history"]["t_s"]) == len(x["history"]["v_tas_m_s"])
        assert x["plot_png_base64"] is None


def test_over_strong_input_would_abort_in_rehearsal(api: Api) -> None:
    spec = api.get("/catalogue/stab-13211-long-up").json()["spec"]
    spec.update(id="test-only-stab-13211-strong-up", amplitude_deg=6.0, base_duration_s=1.5)
    assert api.post("/catalogue/proposals", "engineer", json={"spec": spec}).status_code == 201
    r = api.post("/rehearsals", "engineer", json={"manoeuvre_ids": ["test-only-stab-13211-strong-up"], "plots": True})
    assert r.status_code == 200, r.text
    result = r.json()["results"][0]
    assert result["approved"] is False  # rehearsing an unapproved proposal is allowed, and flagged
    assert result["would_abort"] and "V_TAS" in result["abort_reason"]
    assert 0.0 < result["abort_t_s"] < 12.0
    png = base64.b64decode(result["plot_png_base64"])
    assert png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 10_000


def test_rehearsal_of_a_card_and_bad_requests(api: Api) -> None:
    r = api.post("/rehearsals", "engineer", json={"card_id": "nope"})
    assert r.status_code == 404 and r.json()["field"] == "body.card_id"
    r = api.post("/rehearsals", "engineer", json={"manoeuvre_ids": ["ail-121-left", "nope"]})
    assert r.status_code == 404 and r.json()["field"] == "body.manoeuvre_ids.1"
    r = api.post("/rehearsals", "engineer", json={})
    assert r.status_code == 422 and r.json()["field"] == "body.card_id"
    api.post("/cards", "engineer", json={"id": "short", "name": "short one", "entries": ["stab-doublet-down"]})
    r = api.post("/rehearsals", "engineer", json={"card_id": "short", "plots": False})
    assert r.status_code == 200 and r.json()["card_id"] == "short"
    assert [x["manoeuvre_id"] for x in r.json()["results"]] == ["stab-doublet-down"]


def test_envelope_rules_file_sets_the_limits_and_is_logged(tmp_path, tokens) -> None:
    from tests.service.conftest import TestClient

    from groundstation.app.core.config import Settings
    from groundstation.app.main import create_app

    rules = tmp_path / "rules.toml"
    rules.write_text("[envelope]\nv_o_min_m_s = 9.6\nband_tolerance_m_s = 0.3\n")
    settings = Settings(data_dir=tmp_path / "data", vehicle_mode="off", envelope_rules_path=rules)
    with TestClient(create_app(settings)) as client:
        api = Api(client, tokens)
        start = api.get("/audit", params={"action": "service.start"}).json()[0]
        assert start["detail"]["envelope_rules"]["v_o_min_m_s"] == 9.6
        r = api.post("/rehearsals", "engineer", json={"manoeuvre_ids": ["stab-13211-long-down"], "plots": False})
        result = r.json()["results"][0]
        assert result["limits"]["v_o_min_m_s"] == 9.6 and result["limits"]["band_tolerance_m_s"] == 0.3
        # with the band raised to 9.6 m/s and a 0.3 m/s tolerance the long 13211 (down to ~9 m/s) would abort
        assert result["would_abort"] and "V_O,min" in result["abort_reason"]
