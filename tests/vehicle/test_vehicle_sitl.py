"""VehicleClient end to end over UDP loopback against the SITL autopilot (sim_bridge.autopilot)."""

from __future__ import annotations

import dataclasses
import threading
import time
import zlib

import pytest

from groundstation.envelope import EnvelopeMonitor, EnvelopeRules
from groundstation.vehicle import (
    CMD_ABORT, CMD_START, CommandRefused, LinkLost, VehicleClient, VehicleError, failed_checks, ftp_crc32_variants,
    prestart_checks,
)
from groundstation.cli.vehicle import load_approved_table
from protocol.mavlink import mavlink

from .conftest import connect, wait_until, wait_vehicle_time
from .relay import LossyUdpRelay, drop_first

pytestmark = pytest.mark.timeout(60)


class AuditLog:
    """Collects the client's audit events (thread-safe)."""

    def __init__(self) -> None:
        self.events: list[tuple[str, dict]] = []
        self._lock = threading.Lock()

    def __call__(self, event: str, **fields) -> None:
        with self._lock:
            self.events.append((event, fields))

    def names(self, *, command: str | None = None) -> list[str]:
        with self._lock:
            return [e for e, f in self.events if command is None or f.get("command") == command]


def test_upload_verify_arm_start_complete(gcs_link):
    audit = AuditLog()
    table = load_approved_table("rud-doublet-short-left")
    with VehicleClient(gcs_link, audit=audit) as client:
        client.read_channel_map()
        wait_vehicle_time(gcs_link, 2.1)  # two seconds of V_TAS for the steadiness check
        checks = prestart_checks(client.snapshot(), EnvelopeRules())
        assert not failed_checks(checks), checks
        report = client.upload_table(table)
        data = table.to_file_bytes()
        assert report.verified and report.crc_algorithm == "raw"  # CalcFileCRC32 as PX4/ArduPilot
        assert report.remote_crc32 == ftp_crc32_variants(data)["raw"] and report.size_bytes == len(data)
        assert report.crc32 == zlib.crc32(data)  # what LOAD/VERIFY carries
        assert report.content_hash == table.content_hash and report.manoeuvre_id == "rud-doublet-short-left"
        client.verify(report)
        assert client.wait_player_state("VERIFIED", timeout_s=2.0) == "VERIFIED"
        client.arm()
        client.wait_player_state("ARMED", timeout_s=2.0)
        client.start()
        client.wait_player_state("RUNNING", timeout_s=2.0)
        snap = client.snapshot()
        assert snap.player_crc32 == report.crc32
        assert client.wait_player_state(["COMPLETED", "ABORTED", "FAILED"], timeout_s=10.0) == "COMPLETED"
    names = audit.names()
    assert names.count("upload") == 1
    for command in ("VERIFY", "ARM", "START"):
        assert audit.names(command=command)[:2] == ["command_sent", "command_ack"], command
    acks = [f for e, f in audit.events if e == "command_ack"]
    assert [a["result_name"] for a in acks] == ["MAV_RESULT_ACCEPTED"] * 3


def test_command_sent_is_logged_before_its_ack_even_when_the_ack_beats_the_sender(gcs_link):
    audit = AuditLog()
    with VehicleClient(gcs_link, audit=audit) as client:
        acks = threading.Semaphore(0)
        # subscribed after the client, so the client's own ack handler (which logs command_ack)
        # has run by the time this one releases the sender
        gcs_link.subscribe(lambda r: acks.release() if r.msg.command == CMD_START else None,
                           types=("COMMAND_ACK",))
        real_send = gcs_link.send

        def sender_that_loses_the_cpu(msg):
            # what the CPU hog did: the ack was decoded and logged on the link's thread before the
            # sending thread ran again (timing alone cannot produce it on demand)
            real_send(msg)
            assert acks.acquire(timeout=30.0), "the SITL did not answer START"

        gcs_link.send = sender_that_loses_the_cpu
        try:
            with pytest.raises(CommandRefused):
                client.start()  # IDLE: refused, but acked all the same
        finally:
            gcs_link.send = real_send
    assert audit.names(command="START") == ["command_sent", "command_ack"]


def test_refusals_name_the_reason(gcs_link):
    table = load_approved_table("stab-doublet-up")
    with VehicleClient(gcs_link, command_timeout_s=0.5) as client:
        with pytest.raises(CommandRefused) as refused:
            client.start()  # nothing verified, nothing armed
        assert refused.value.reason_code in (8, 10) and refused.value.command == "START"
        report = client.upload_table(table)
        wrong_hash = dataclasses.replace(report, content_hash="sha256:" + "ab" * 32)
        with pytest.raises(CommandRefused) as refused:
            client.verify(wrong_hash)
        assert refused.value.reason_code == 3
        wrong_crc = dataclasses.replace(report, crc32=report.crc32 ^ 1)
        with pytest.raises(CommandRefused) as refused:
            client.verify(wrong_crc)
        assert refused.value.reason_code == 2
        # An upload whose CRC did not match is never offered to the player.
        with pytest.raises(VehicleError, match="not verified"):
            client.verify(dataclasses.replace(report, verified=False))
        client.verify(report)
        client.wait_player_state("VERIFIED", timeout_s=2.0)


def _is_abort(msg) -> bool:
    return msg.get_type() == "COMMAND_LONG" and msg.command == CMD_ABORT


def test_abort_is_resent_when_the_first_is_lost(sitl):
    relay = LossyUdpRelay(sitl.local_address, drop=drop_first(1, _is_abort))
    link = connect(relay.address)
    audit = AuditLog()
    try:
        with VehicleClient(link, audit=audit) as client:
            report = client.upload_table(load_approved_table("stab-13211-long-down"))
            client.verify(report)
            client.arm()
            client.start()
            client.wait_player_state("RUNNING", timeout_s=2.0)
            handle = client.send_abort(reason_code=20)
            assert handle.wait(5.0), "abort never acknowledged"
            assert handle.ack.result == mavlink.MAV_RESULT_ACCEPTED
            assert handle.sends >= 2
            assert len(relay.dropped) == 1 and _is_abort(relay.dropped[0])
            assert handle.ack_latency_s >= client.abort_resend_s * 0.9  # the ack answered a resend
            assert client.wait_player_state("ABORTED", timeout_s=2.0) == "ABORTED"
            wait_until(lambda: client.snapshot().last_abort_code == 20, timeout_s=5.0, what="PLY_ABRT = 20")
        sent = [f for e, f in audit.events if e == "command_sent" and f["command"] == "ABORT"]
        assert [f["confirmation"] for f in sent][:2] == [0, 1]
        assert "abort_acked" in audit.names()
    finally:
        link.close()
        relay.close()


def test_abort_blocking_call_and_from_the_receive_thread(gcs_link):
    with VehicleClient(gcs_link) as client:
        client.abort(reason_code=20)  # idle vehicle: always accepted
        fired = threading.Event()

        def on_heartbeat(received):
            if not fired.is_set():
                fired.set()
                client.abort()  # on the receive thread: must send and return, not deadlock

        unsubscribe = gcs_link.subscribe(on_heartbeat, types=["HEARTBEAT"])
        assert fired.wait(3.0)
        unsubscribe()
        assert client._abort is not None and client._abort.wait(5.0)


def test_over_strong_stabiliser_input_is_aborted_inside_the_tolerance(gcs_link):
    """Twice the amplitude of the approved long 13211 (4 deg, Table 5 says 2 deg), first up."""
    from manoeuvre_lib import ManoeuvreSpec, render_table

    spec = ManoeuvreSpec.from_dict(dict(
        id="test-only-stab-13211-strong-up", label="over-strong 13211 (test-only approval)",
        surface="stabiliser", kind="multistep", direction="up", amplitude_deg=4.0,
        rate_limit_deg_s=30.0, pattern="13211", base_duration_s=1.0))
    table = render_table(spec)
    rules = EnvelopeRules()
    v_tas: list[tuple[float, float, int]] = []  # (receive monotonic s, V_TAS m/s, vehicle µs)
    with VehicleClient(gcs_link) as client:
        channels = client.read_channel_map()
        fhp = channels.v_tas
        gcs_link.subscribe(lambda r: v_tas.append((time.monotonic(), float(r.msg.data[fhp[1]]), r.msg.time_usec))
                           if r.msg.array_id == fhp[0] else None, types=["DEBUG_FLOAT_ARRAY"])
        aborts = []

        def on_abort(status):
            aborts.append((time.monotonic(), client.send_abort(reason_code=20)))

        with EnvelopeMonitor(gcs_link, rules, on_abort=on_abort, channels=channels) as monitor:
            report = client.upload_table(table)
            client.verify(report)
            client.arm()
            monitor.arm()
            client.start()
            t_start = time.monotonic()
            assert client.wait_player_state(["ABORTED", "COMPLETED"], timeout_s=15.0) == "ABORTED"
            wait_until(lambda: bool(aborts), timeout_s=5.0, what="the monitor's abort")
            abort_vehicle_us = [u for t, _, u in v_tas if t <= aborts[0][0]][-1]
            # watch five seconds of the recovery, in vehicle time
            wait_until(lambda: v_tas[-1][2] >= abort_vehicle_us + 5_000_000, timeout_s=30.0, what="5 s of recovery")
            status = monitor.abort_status
    assert len(aborts) == 1 and aborts[0][1].wait(2.0)
    t_abort = aborts[0][0]
    assert t_abort - t_start < table.n_samples / table.rate_hz  # mid-manoeuvre
    low = rules.v_o_min_m_s - rules.band_tolerance_m_s
    high = rules.v_o_max_m_s + rules.band_tolerance_m_s
    assert low < status.values["v_tas_m_s"] < high
    before = [v for t, v, _ in v_tas if t_start <= t <= t_abort]
    assert before and low < min(before) and max(before) < high, (min(before), max(before))
    assert "V_TAS" in status.abort_reason
    after = [v for t, v, _ in v_tas if t > t_abort]
    assert rules.v_s_m_s < min(after) and max(after) < rules.v_ne_m_s, (min(after), max(after))


def test_no_ack_means_link_lost_after_the_retries(sitl):
    relay = LossyUdpRelay(sitl.local_address, drop=lambda m: m.get_type() == "COMMAND_LONG")
    link = connect(relay.address)
    audit = AuditLog()
    try:
        with VehicleClient(link, audit=audit, command_timeout_s=0.2, command_retries=2,
                           abort_resend_s=0.05) as client:
            with pytest.raises(LinkLost, match="no COMMAND_ACK for ARM after 3 tries"):
                client.arm()
            with pytest.raises(LinkLost, match="no COMMAND_ACK for ABORT after"):
                client.abort(timeout_s=0.5)
            handle = client._abort
        # closing the client has stopped the resend thread: ``sends`` is final now
        assert handle is not None and handle.finished.is_set() and not handle.acked.is_set()
        assert handle.sends >= 5
        arm = [f["confirmation"] for e, f in audit.events if e == "command_sent" and f["command"] == "ARM"]
        assert arm == [0, 1, 2]
        assert "abort_unacked" in audit.names()
        # every command that left the client reached the relay and was lost there: wait until the
        # relay thread has seen the last resend (it may lag on a loaded machine), then count exactly
        dropped = relay.wait_dropped(lambda m: m.get_type() == "COMMAND_LONG", 3 + handle.sends, timeout_s=10.0)
        assert [m.command for m in dropped].count(CMD_ABORT) == handle.sends
        assert len(dropped) == 3 + handle.sends
    finally:
        link.close()
        relay.close()


def test_telemetry_blackout_mid_manoeuvre_aborts(sitl):
    relay = LossyUdpRelay(sitl.local_address, drop=lambda m: False)
    link = connect(relay.address)
    rules = EnvelopeRules()
    aborted = threading.Event()
    try:
        with VehicleClient(link) as client:
            aborts = []

            def on_abort(status):
                aborts.append((status, client.send_abort(), time.monotonic()))
                aborted.set()

            with EnvelopeMonitor(link, rules, on_abort=on_abort) as monitor:
                report = client.upload_table(load_approved_table("rud-doublet-long-left"))  # 10 s
                client.verify(report)
                client.arm()
                monitor.arm()
                client.start()
                client.wait_player_state("RUNNING", timeout_s=2.0)
                wait_vehicle_time(link, 0.5)  # half a second of the manoeuvre with telemetry
                assert not aborts
                relay.block_vehicle = True  # the downlink dies; our uplink still works
                t_block = time.monotonic()
                assert aborted.wait(10.0), "telemetry loss did not abort"
                status, _, t_abort = aborts[0]
                assert status.abort_reason.startswith("telemetry lost")
                assert t_abort - t_block >= rules.telemetry_timeout_s - 0.05  # not before the timeout
                # the vehicle got it (unacked on our side: the downlink is dead)
                wait_until(lambda: sitl.core.player.state.name == "ABORTED", timeout_s=10.0,
                           what="the vehicle's player ABORTED")
    finally:
        link.close()
        relay.close()
