"""Onboard safety that works with the ground gone: GCS heartbeat loss and the outer envelope."""

from __future__ import annotations

import time

import pytest

from sim_bridge.autopilot import FlightMode, PlayerState
from telemetry.ftp import FtpClient
from protocol.mavlink import mavlink
from tests.sitl.player_helpers import arm_and_start, catalogue_table, upload_and_verify

pytestmark = pytest.mark.timeout(60)


def _running(vehicle, gcs, manoeuvre="stab-13211-long-down"):
    with FtpClient(gcs, timeout_s=1.0) as ftp:
        data, content_hash = catalogue_table(manoeuvre)
        assert upload_and_verify(gcs, ftp, data, content_hash).result == mavlink.MAV_RESULT_ACCEPTED
    arm, start = arm_and_start(gcs)
    assert start.result == mavlink.MAV_RESULT_ACCEPTED
    assert vehicle.core.player.state == PlayerState.RUNNING


def test_gcs_heartbeat_loss_aborts_after_timeout(vehicle_factory, gcs_factory):
    vehicle = vehicle_factory("tcpin:127.0.0.1:0", lockstep=True)
    gcs = gcs_factory(vehicle)  # sends one GCS heartbeat, then falls silent
    vehicle.run_for(0.2)
    _running(vehicle, gcs)
    last_heartbeat_s = vehicle.core.last_gcs_heartbeat_s
    timeout_s = vehicle.core.params["HPG_GCS_TMO"]
    abort_t = None
    while vehicle.core.t_s < 6.0:
        vehicle.step()
        if vehicle.core.player.state == PlayerState.ABORTED:
            abort_t = vehicle.core.t_s
            break
    assert abort_t is not None
    assert timeout_s < abort_t - last_heartbeat_s <= timeout_s + 0.025  # first tick past the timeout
    assert vehicle.core.player.abort_reason == 21
    assert vehicle.core.player.mode == FlightMode.RECOVER
    assert gcs.wait_for("NAMED_VALUE_INT", lambda m: m.name == "PLY_ABRT" and m.value == 21)
    assert "heartbeat lost" in gcs.wait_for("STATUSTEXT", lambda m: "heartbeat" in m.text).text


def test_regular_heartbeats_keep_the_manoeuvre_running(vehicle_factory, gcs_factory):
    vehicle = vehicle_factory("tcpin:127.0.0.1:0", lockstep=True)
    gcs = gcs_factory(vehicle)
    _running(vehicle, gcs)
    for _ in range(5):
        vehicle.run_for(1.0)
        heard = vehicle.core.counters["gcs_heartbeats"]
        gcs.heartbeat()
        deadline = time.monotonic() + 10.0
        while vehicle.core.counters["gcs_heartbeats"] == heard:
            assert time.monotonic() < deadline
            time.sleep(0.002)
    assert vehicle.core.player.state in (PlayerState.RUNNING, PlayerState.COMPLETED)
    assert vehicle.core.player.abort_reason == 0


def test_no_abort_when_no_gcs_heartbeat_was_ever_heard(vehicle_factory):
    from tests.sitl.gcs_link import PymavlinkLink

    vehicle = vehicle_factory("tcpin:127.0.0.1:0", lockstep=True)
    gcs = PymavlinkLink(f"tcp:127.0.0.1:{vehicle.local_address[1]}")  # never sends a heartbeat
    try:
        _running(vehicle, gcs, "stab-doublet-up")
        vehicle.run_for(4.0)
        assert vehicle.core.player.state == PlayerState.COMPLETED
    finally:
        gcs.close()


@pytest.mark.parametrize("param, reason", [("HPG_VNE", 23), ("HPG_VS", 22)])
def test_outer_envelope_aborts_a_running_manoeuvre(vehicle_factory, gcs_factory, param, reason):
    vehicle = vehicle_factory("tcpin:127.0.0.1:0", lockstep=True)
    gcs = gcs_factory(vehicle)
    _running(vehicle, gcs)
    vehicle.run_for(0.5)
    assert vehicle.core.player.state == PlayerState.RUNNING
    v = vehicle.core.aircraft.v_tas_m_s
    # bring the limit to within HPG_OUT_MARG of the current speed
    margin = vehicle.core.params["HPG_OUT_MARG"]
    value = v + margin - 0.1 if param == "HPG_VNE" else v - margin + 0.1
    gcs.send(mavlink.MAVLink_param_set_message(1, 1, param.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32))
    gcs.wait_for("PARAM_VALUE", lambda m: m.param_id == param and abs(m.param_value - value) < 1e-3)
    vehicle.step()
    assert vehicle.core.player.state == PlayerState.ABORTED
    assert vehicle.core.player.abort_reason == reason
    assert gcs.wait_for("NAMED_VALUE_INT", lambda m: m.name == "PLY_ABRT" and m.value == reason)


def test_envelope_abort_from_the_flown_response(vehicle_factory, gcs_factory):
    """A stabiliser 13211 changes V_TAS; a tight V_NE makes the onboard check fire on its own."""
    from tests.sitl.gcs_link import PymavlinkLink

    vehicle = vehicle_factory("tcpin:127.0.0.1:0", lockstep=True)
    gcs = PymavlinkLink(f"tcp:127.0.0.1:{vehicle.local_address[1]}")  # no heartbeat: only the envelope acts
    v0 = vehicle.core.aircraft.v_tas_m_s
    vehicle.core.params.set("HPG_VNE", v0 + 0.5 + 0.3)  # abort once V_TAS rises 0.3 m/s above trim
    _running(vehicle, gcs, "stab-13211-long-down")  # stabiliser first down: nose down, speed up
    peak = v0
    for _ in range(900):
        vehicle.step()
        peak = max(peak, vehicle.core.aircraft.v_tas_m_s)
        if vehicle.core.player.state != PlayerState.RUNNING:
            break
    gcs.close()
    assert vehicle.core.player.state == PlayerState.ABORTED and vehicle.core.player.abort_reason == 23
    assert peak >= v0 + 0.3
