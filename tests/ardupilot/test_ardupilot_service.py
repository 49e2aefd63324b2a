"""The whole service on the real ArduPlane SITL: ``hapgs serve --mavlink tcp:... --aircraft arduplane-sitl``.

Driven only as docs/api.md documents it (a real ``hapgs serve`` process, a token from ``hapgs
token create``, HTTP calls and the live WebSocket). The aircraft flies steady CRUISE at ~100 m
(the session's SITL, SIM_SPEEDUP 1); the test's own link on SERIAL1 plays the safety pilot, the
service holds SERIAL2. One card of four approved manoeuvres of the arduplane-sitl profile: three
fly to completion (FTP upload with the CRC read back, the Lua verify, arm, pre-start checks
against ArduPlane's modes and standard telemetry, start, the envelope watch armed), the fourth
is aborted from ``POST /abort`` while it runs. The flight's MCAP recording is downloaded, read
back and exported: the executed surfaces come from SERVO_OUTPUT_RAW through the profile's
mapping, and what ArduPilot does not publish (air-data angles, loads, commanded surfaces) is
not in the export at all. ``--forward`` relays the vehicle to a second ground station (a plain
pymavlink ``udpin`` socket playing QGroundControl) and its requests back.
"""

from __future__ import annotations

import json
import math
import threading
import time
import zlib
from pathlib import Path
from typing import Any

import manoeuvre_lib as lib
import numpy as np
import pytest

from groundstation.aircraft import load_profile
from protocol.mavlink import PILOT_GCS_SYSTEM_ID

from .arduplane import MODE_CRUISE
from .service import Api, Serve, configured_player, dumps, make_token

PROFILE = load_profile("arduplane-sitl")
MODE_LOITER = 12
#: The card: three to completion, the last one aborted from the API while it runs.
CARD = ["stab-doublet-up", "ail-sine-right", "rud-doublet-short-left", "stab-13211-short-up"]
ABORTED = "stab-13211-short-up"
SURFACE_OF = {"stab": "stabiliser", "ail": "aileron", "rud": "rudder"}


def _free_udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LiveFeed:
    """The live WebSocket (docs/api.md "Live WebSocket") read on a thread: every message kept."""

    def __init__(self, url: str, token: str) -> None:
        from websockets.sync.client import connect

        self.messages: list[dict[str, Any]] = []
        self.error: BaseException | None = None
        self.lock = threading.Lock()
        self._connection = connect(url.replace("http://", "ws://") + f"/api/v1/live?token={token}", open_timeout=30)
        self._ws = self._connection.__enter__()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                text = self._ws.recv(timeout=1.0)
            except TimeoutError:
                continue
            except Exception as exc:  # closed
                self.error = exc
                return
            with self.lock:
                self.messages.append(json.loads(text))

    def of(self, kind: str) -> list[dict[str, Any]]:
        with self.lock:
            return [m for m in self.messages if m.get("type") == kind]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(3.0)
        self._connection.__exit__(None, None, None)


@pytest.fixture(scope="module")
def pilot_gcs():
    """The pilot's second ground station (QGroundControl's part): a UDP socket hapgs forwards to."""
    from pymavlink import mavutil

    port = _free_udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=PILOT_GCS_SYSTEM_ID,
                                     source_component=190, dialect="ardupilotmega")
    yield gcs, port
    gcs.close()


@pytest.fixture(scope="module")
def service(airborne, ardupilot_sitl, pilot_gcs, tmp_path_factory):
    """``hapgs ardupilot configure`` with the profile, then ``hapgs serve`` on SERIAL2 with --forward.

    The player parameters the other tests of the session rely on are put back afterwards.
    """
    plane = airborne
    with configured_player(plane, ardupilot_sitl.serial2_connection, PROFILE):
        yield from _serve(ardupilot_sitl, pilot_gcs, tmp_path_factory)


def _serve(ardupilot_sitl, pilot_gcs, tmp_path_factory):
    data = tmp_path_factory.mktemp("serve-arduplane")
    token = make_token(data, "dana")
    _, gcs_port = pilot_gcs
    t0 = time.monotonic()
    serve = Serve(["--mavlink", ardupilot_sitl.serial2_connection, "--aircraft", PROFILE.name,
                   "--data", str(data), "--forward", f"udpout:127.0.0.1:{gcs_port}"])
    api = Api(serve.url, token)
    try:
        api.wait(lambda: (h := api.health()) is not None and h.get("vehicle_link"),
                 timeout_s=60, what="the service's vehicle link")
        print(f"\nservice up and its vehicle heard {time.monotonic() - t0:.1f} s after start")
        yield serve, api, data
    finally:
        api.close()
        code = serve.stop()
        print(f"hapgs serve exited with {code}")


def test_the_service_names_the_aircraft_and_serves_its_catalogue(service):
    _, api, _ = service
    aircraft = api.ok("GET", "/aircraft")
    assert aircraft["name"] == "arduplane-sitl" and aircraft["autopilot"] == "ardupilot"
    band = aircraft["envelope"]
    assert (band["v_s_m_s"], band["v_o_min_m_s"], band["v_o_max_m_s"], band["v_ne_m_s"]) == (9.0, 18.0, 27.0, 33.0)
    assert aircraft["start_modes"] == ["FBWA", "FBWB", "CRUISE"]
    entries = {m["id"]: m for m in api.ok("GET", "/catalogue")}
    for manoeuvre_id in CARD:
        assert entries[manoeuvre_id]["approved"], entries[manoeuvre_id]
    # HAP-alpha's long manoeuvres are in the scaled catalogue but not approved for this aircraft
    assert not entries["stab-13211-long-up"]["approved"]
    status, refused = api.call("POST", "/runs", json={"manoeuvre_id": "stab-13211-long-up"})
    assert status == 409, refused


def test_forward_relays_the_vehicle_to_another_gcs_and_its_requests_back(service, pilot_gcs):
    gcs, _ = pilot_gcs
    heartbeat = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=20,
                               condition="HEARTBEAT.get_srcSystem() == 1 and HEARTBEAT.type != 6")
    assert heartbeat is not None, "no vehicle HEARTBEAT relayed to the second ground station"
    assert gcs.recv_match(type="ATTITUDE", blocking=True, timeout=10) is not None
    # the pilot's GCS asks the autopilot for a parameter through hapgs's link
    for _ in range(5):
        gcs.mav.param_request_read_send(1, 1, b"AIRSPEED_CRUISE", -1)
        reply = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=3,
                               condition='PARAM_VALUE.param_id == "AIRSPEED_CRUISE"')
        if reply is not None:
            break
    assert reply is not None, "the second ground station's PARAM_REQUEST_READ got no answer through the relay"
    assert reply.get_srcSystem() == 1 and reply.param_value == pytest.approx(22.0)


def _start_when_ready(api: Api, run_id: int, *, timeout_s: float = 120.0) -> tuple[dict[str, Any], list[str]]:
    """POST start until the pre-start checks pass (the aircraft settles after the last manoeuvre)."""
    waited: list[str] = []
    deadline = time.monotonic() + timeout_s
    while True:
        status, body = api.call("POST", f"/runs/{run_id}/start")
        if status < 400:
            return body, waited
        assert status == 409 and body.get("error") == "prestart_failed", dumps(body)
        waited.extend(c["check"] for c in body["failed_checks"])
        assert time.monotonic() < deadline, f"pre-start checks never passed: {dumps(body)}"
        time.sleep(0.5)


def test_the_service_flies_a_card_on_arduplane_and_the_recording_reads_back(service, airborne, tmp_path):
    serve, api, data = service
    plane = airborne
    live = LiveFeed(serve.url, api.token)
    card_t0 = time.monotonic()
    try:
        api.ok("POST", "/cards", json={"id": "arduplane-check", "name": "ArduPlane SITL check", "entries": CARD})
        flight = api.ok("POST", "/flights", json={"name": "ArduPlane SITL", "notes": "",
                                                  "metadata": {"site": "SITL"}})
        results: list[dict[str, Any]] = []
        index, retried = 0, []
        while index < len(CARD):
            manoeuvre_id = CARD[index]
            if results:
                # as a test director would: the next input only once the autopilot has the aircraft
                # steady again. The hand-back after a manoeuvre can swing n_z far (seen: -1.7 .. 2.8 g
                # after ail-sine-right) while the pre-start rates check already passes in a lull, and
                # the envelope watch then aborts the next run on n_z (seen: "envelope: n_z 0.20 beyond 0.20")
                plane.wait_steady(timeout_s=120)
            t_plan = time.monotonic()
            run = api.ok("POST", "/runs", json={"card_id": "arduplane-check", "card_index": index})
            assert run["manoeuvre_id"] == manoeuvre_id and run["state"] == "planned"
            run = api.ok("POST", f"/runs/{run['id']}/upload")
            upload = run["upload"]
            assert run["state"] == "verified", dumps(run)
            # MAVLink FTP to ArduPilot's own server, its CalcFileCRC32 read back and compared: the
            # bytes are the approved table's (rendered here independently), ArduPilot's crc_crc32 of
            # them is the "raw" variant (start 0, no final inversion), LOAD/VERIFY carries zlib's
            data = lib.render_table(PROFILE.catalogue().get_entry(manoeuvre_id).spec, rate_hz=100).to_file_bytes()
            assert upload["bytes"] == len(data) and upload["crc_verified"] is True, upload
            assert upload["crc32"] == f"0x{zlib.crc32(data):08x}", upload
            assert upload["remote_crc32"] == f"0x{zlib.crc32(data, 0xFFFFFFFF) ^ 0xFFFFFFFF:08x}", upload
            assert upload["crc_algorithm"] == "raw", upload
            assert upload["content_hash"] == run["content_hash"] and upload["manoeuvre_id"] == manoeuvre_id
            t_uploaded = time.monotonic()
            run = api.ok("POST", f"/runs/{run['id']}/arm")
            assert run["state"] == "armed"
            if index == 0 and not retried:
                # the safety pilot is in LOITER (not a start mode of this aircraft): refused, nothing sent
                plane.set_mode(MODE_LOITER)
                status, refused = api.call("POST", f"/runs/{run['id']}/start")
                assert status == 409 and refused["error"] == "prestart_failed", dumps(refused)
                mode = next(c for c in refused["failed_checks"] if c["check"] == "mode")
                assert "LOITER" in mode["detail"] and "CRUISE (7)" in mode["detail"], mode
                assert api.ok("GET", f"/runs/{run['id']}")["state"] == "armed"
                plane.set_mode(MODE_CRUISE)
                plane.wait_steady(timeout_s=120)
            started, waited = _start_when_ready(api, run["id"])
            t_started = time.monotonic()
            assert started["state"] == "running", dumps(started)
            if manoeuvre_id == ABORTED:
                answer = api.ok("POST", "/abort", json={"reason": "test director: abort drill"})
                assert answer["run_id"] == run["id"] and answer["run_state"] == "aborted", answer
                assert answer["acked"] is True, answer
            final = api.wait(lambda: (r := api.ok("GET", f"/runs/{run['id']}"))["state"]
                             in ("completed", "aborted", "failed") and r, timeout_s=60,
                             what=f"the end of {manoeuvre_id}")
            results.append({"id": manoeuvre_id, "run": final["id"], "state": final["state"],
                            "reason": final["reason"], "verdict": final.get("verdict", "absent"),
                            "upload_s": t_uploaded - t_plan,
                            "prestart_waits": sorted(set(waited)), "run_s": time.monotonic() - t_started,
                            "total_s": time.monotonic() - t_plan})
            if (final["state"] == "aborted" and manoeuvre_id != ABORTED and len(retried) < 2
                    and (final["reason"] or "").startswith("envelope: telemetry lost")):
                # a loaded machine can starve the SITL past the profile's 1 s telemetry timeout (seen
                # once at load ~10: "no v_tas_m_s for 1.03 s"); the watch aborts, as it must, and the
                # test director flies the entry again: the card still points at it
                retried.append(manoeuvre_id)
                assert api.ok("GET", "/cards/arduplane-check")["next_index"] == index
                continue
            index += 1
        flight = api.ok("POST", f"/flights/{flight['id']}/close")
        card_s = time.monotonic() - card_t0
    finally:
        live.close()
    print(f"\ncard of {len(CARD)} on ArduPlane through the service: {card_s:.1f} s"
          f"{f', flown again after a telemetry-loss abort: {retried}' if retried else ''}")
    for r in results:
        print(f"  {r['id']:<24} run {r['run']} {r['state']:<9} upload {r['upload_s']:.1f} s, start->end "
              f"{r['run_s']:.1f} s, total {r['total_s']:.1f} s, waited for {r['prestart_waits'] or '-'}"
              f"{' (' + r['reason'] + ')' if r['reason'] else ''}")
    states = {r["id"]: r["state"] for r in results}
    assert states == {**{m: "completed" for m in CARD if m != ABORTED}, ABORTED: "aborted"}, results
    assert all(r["verdict"] is None for r in results), results  # no HAP-alpha quick look on another aircraft

    # the live stream: ArduPilot's standard messages, this aircraft's mode names, the watch armed
    telemetry = [m for m in live.of("telemetry") if m.get("v_tas_m_s") is not None]
    kinds = {}
    for m in live.messages:
        kinds[m.get("type")] = kinds.get(m.get("type"), 0) + 1
    assert telemetry, (kinds, live.error, live.of("telemetry")[-2:], live.of("vehicle")[-1:])
    v = np.array([m["v_tas_m_s"] for m in telemetry])
    assert 18.0 < np.median(v) < 27.0  # VFR_HUD's EAS as true airspeed: inside this aircraft's band
    assert any(m.get("surfaces_deg") and m["surfaces_deg"].get("stabiliser") is not None for m in telemetry)
    envelope = live.of("envelope")
    assert any(m.get("armed") for m in envelope), "the envelope watch was never armed"
    margins = [m["margins"] for m in envelope if m.get("margins", {}).get("v_o_min") is not None]
    assert margins and all(math.isfinite(x["v_o_min"]) for x in margins)
    modes = {m.get("mode") for m in live.of("vehicle")}
    assert "CRUISE" in modes and "HOLD" not in modes, modes

    # the recording: downloaded as docs/api.md says, read back, exported without faked channels
    blob = api.ok("GET", f"/flights/{flight['id']}/recording")
    path = tmp_path / "flight.mcap"
    path.write_bytes(blob)
    from telemetry.export import export_recording
    from telemetry.recording.reading import Recording

    with Recording(path) as recording:
        assert recording.channel_map.servo_outputs is not None and recording.channel_map.airspeed == "eas"
        events = [e.name for e in recording.events()]
        series = recording.read_channels()
        manoeuvres = recording.manoeuvres()
        meta = recording.metadata()
    assert meta["aircraft"]["name"] == "arduplane-sitl"
    assert events.count("manoeuvre.start") == len(CARD) + len(retried)
    assert events.count("manoeuvre.end") == len(CARD) - 1
    # an entry flown again after a telemetry-loss abort was uploaded again (seen under the CPU hog)
    assert "manoeuvre.abort" in events and events.count("upload.done") == len(CARD) + len(retried)
    for channel in ("servo.stabiliser", "servo.aileron", "servo.rudder", "hud.v_tas", "imu1.az"):
        assert channel in series, sorted(series)
    assert not [name for name in series if name.startswith(("fhp.", "air.", "surf.", "loads."))]
    result = export_recording(path, tmp_path / "export", pre_s=0.5, post_s=1.0)
    flown = {s.manoeuvre.manoeuvre_id: s for s in result.slices}
    assert set(flown) == set(CARD), sorted(flown)
    catalogue = PROFILE.catalogue()
    for manoeuvre_id in CARD:
        table = flown[manoeuvre_id]
        for absent in ("z_alpha_rad", "z_beta_rad", "cmd_stabiliser_deg", "cmd_aileron_deg", "cmd_rudder_deg"):
            assert absent not in table.columns, absent
        if manoeuvre_id == ABORTED:
            continue
        spec = catalogue.get_entry(manoeuvre_id).spec
        surface = SURFACE_OF[manoeuvre_id.split("-")[0]]
        rendered = lib.render_table(spec, rate_hz=100)
        # the executed surface, from SERVO_OUTPUT_RAW through the profile's 25 us/deg, as recorded
        # (not resampled): the player plays the table about the trim it captured at START, so the
        # table's lowest and highest deflection both show, each at least twice, their difference the
        # table's peak-to-peak within a PWM step (0.04 deg). Searched in the flown interval widened
        # by 0.3 s: the start and end events are the ground's (the START ack, the PLY_STATE report)
        # and came up to ~0.2 s after the player's own start and end on a loaded machine
        flown_at = next(m for m in manoeuvres if m.manoeuvre_id == manoeuvre_id and m.status == "completed")
        raw = series[f"servo.{surface}"]
        t_ns = np.asarray(raw.time_ns)
        window = (t_ns >= flown_at.start_ns - 300_000_000) & (t_ns <= flown_at.end_ns)
        values = np.asarray(raw.values)[window]
        expected = float(np.ptp(rendered.column(surface)))
        levels = [v for v in np.unique(np.round(values, 3)) if np.sum(np.abs(values - v) < 0.005) >= 2]
        pairs = [(lo, hi) for lo in levels for hi in levels if abs(hi - lo - expected) <= 0.045
                 and np.sum(np.abs(values - hi) < 0.005) >= 2]
        assert pairs, (manoeuvre_id, expected, np.round(values, 2))
        lo, hi = pairs[0]
        print(f"  {manoeuvre_id}: executed {surface} {lo:+.2f} .. {hi:+.2f} deg ({hi - lo:.2f} apart), "
              f"table peak-to-peak {expected:.2f} deg")
        assert table.sources[f"u_{surface}_deg"] == f"servo.{surface}"
        assert table.sources["z_v_tas_m_s"] == "hud.v_tas"
    print(f"recording {len(blob)} bytes, {len(events)} events; export {len(result.slices)} slices")
