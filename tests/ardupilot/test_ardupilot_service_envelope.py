"""The service's envelope watch aborts a manoeuvre on ArduPilot's standard messages (real ArduPlane SITL).

``hapgs serve --aircraft arduplane-sitl --envelope-rules FILE`` with the profile's rules but a
lowered n_z maximum (1.2 instead of 2.2; docs/envelope.md names): steady CRUISE sits at n_z
0.97 .. 1.06 (SCALED_IMU), so every pre-start check passes, and the approved stab-doublet-up
(1 deg, first up) pulls n_z up to ~1.33 in its first half, crossing 1.2 about 0.25 s after the
start. (The test used to raise the minimum to 0.8 instead, but n_z falls through 0.8 only
~0.80 s after the start, 45 ms before the 0.85 s table ends: under a CPU hog the table once
completed before the crossing reached the watch.) The watch, fed by SCALED_IMU through the
profile's telemetry sources, sends ABORT from the safety process; the run ends ``aborted``
with the envelope's reason, the player hands the surfaces back (PLY_STATE ABORTED), and the
recording holds the ``envelope.abort`` event.
"""

from __future__ import annotations

import json
import time

import pytest

from groundstation.aircraft import load_profile

from .service import Api, Serve, configured_player, dumps, make_token

PROFILE = load_profile("arduplane-sitl")


@pytest.fixture(scope="module")
def strict_service(airborne, ardupilot_sitl, tmp_path_factory):
    with configured_player(airborne, ardupilot_sitl.serial2_connection, PROFILE):
        data = tmp_path_factory.mktemp("serve-arduplane-strict")
        rules = data / "rules.json"
        rules.write_text(json.dumps({"nz_max": 1.2}))
        token = make_token(data, "dana")
        serve = Serve(["--mavlink", ardupilot_sitl.serial2_connection, "--aircraft", PROFILE.name,
                       "--data", str(data), "--envelope-rules", str(rules)])
        api = Api(serve.url, token)
        try:
            api.wait(lambda: (h := api.health()) is not None and h.get("vehicle_link"), timeout_s=60,
                     what="the service's vehicle link")
            yield serve, api
        finally:
            api.close()
            serve.stop()


def test_the_envelope_watch_aborts_on_scaled_imu_through_the_service(strict_service, airborne, tmp_path):
    _, api = strict_service
    aircraft = api.ok("GET", "/aircraft")
    assert aircraft["envelope"]["nz_max"] == 1.2 and aircraft["envelope"]["v_o_min_m_s"] == 18.0
    flight = api.ok("POST", "/flights", json={"name": "envelope", "notes": "", "metadata": {}})
    airborne.wait_steady(timeout_s=120)
    run = api.ok("POST", "/runs", json={"manoeuvre_id": "stab-doublet-up"})
    api.ok("POST", f"/runs/{run['id']}/upload")
    api.ok("POST", f"/runs/{run['id']}/arm")
    deadline = time.monotonic() + 120
    while True:
        status, body = api.call("POST", f"/runs/{run['id']}/start")
        if status < 400:
            break
        assert body.get("error") == "prestart_failed" and time.monotonic() < deadline, dumps(body)
        time.sleep(0.5)
    final = api.wait(lambda: (r := api.ok("GET", f"/runs/{run['id']}"))["state"] in ("completed", "aborted", "failed")
                     and r, timeout_s=60, what="the end of the run")
    print(f"\nrun {final['id']}: {final['state']} ({final['reason']})")
    assert final["state"] == "aborted", dumps(final)
    assert final["reason"].startswith("envelope: n_z") or "ground command" in final["reason"], final["reason"]
    audit = api.ok("GET", "/audit", params={"action": "envelope.abort"})
    assert audit and audit[0]["result"] == "sent", dumps(audit)
    assert "nz" in json.dumps(audit[0]["detail"]), dumps(audit[0])
    api.ok("POST", f"/flights/{flight['id']}/close")
    blob = api.ok("GET", f"/flights/{flight['id']}/recording")
    path = tmp_path / "flight.mcap"
    path.write_bytes(blob)
    from telemetry.recording.reading import Recording

    with Recording(path) as recording:
        names = [e.name for e in recording.events()]
        manoeuvres = recording.manoeuvres()
    assert "envelope.abort" in names and "manoeuvre.abort" in names, names
    assert [m.status for m in manoeuvres] == ["aborted"], manoeuvres
    # aborted inside the table's 0.85 s (n_z rises through 1.2 in the doublet's first half)
    assert manoeuvres[0].duration_s < 0.85, manoeuvres[0].duration_s
