"""Forwarder: the vehicle's stream to a second ground station (pymavlink's mavutil) and its commands back."""

from __future__ import annotations

import os
import threading
import time

os.environ["MAVLINK20"] = "1"

import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from protocol.mavlink import GCS_COMPONENT_ID, GCS_SYSTEM_ID, mavlink  # noqa: E402
from telemetry.link import ConnectionStringError, Forwarder, open_link  # noqa: E402


class SecondGcs:
    """QGroundControl's stand-in: mavutil on udpin (port 0), sysid 255/190, a reader thread keeping everything."""

    def __init__(self) -> None:
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190,
                                               dialect="common")
        self.port = self.conn.port.getsockname()[1]
        self.messages: list = []
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        while not self.stop.is_set():
            msg = self.conn.recv_match(blocking=True, timeout=0.1)
            if msg is not None and msg.get_type() != "BAD_DATA":
                with self.lock:
                    self.messages.append(msg)

    def wait(self, condition, *, timeout_s: float = 10.0, what: str = "message"):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                found = next((m for m in self.messages if condition(m)), None)
            if found is not None:
                return found
            time.sleep(0.01)
        raise AssertionError(f"second GCS: no {what} within {timeout_s} s")

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=2)
        self.conn.close()


@pytest.fixture
def vehicle():
    from sim_bridge.autopilot.runner import SitlVehicle
    from sim_bridge.model import FlexibleHapSim

    sitl = SitlVehicle(FlexibleHapSim(dt_s=0.01, seed=0, turbulence=False), "udpin:127.0.0.1:0")
    sitl.start()
    yield sitl
    sitl.close()


@pytest.mark.timeout(60)
def test_a_second_ground_station_flies_through_the_relay(vehicle):
    host, port = vehicle.local_address
    link = open_link(f"udpout:{host}:{port}", heartbeat=True)
    gcs = SecondGcs()
    forwarder = Forwarder(link, [f"udpout:127.0.0.1:{gcs.port}"], own_ids=(GCS_SYSTEM_ID, GCS_COMPONENT_ID))
    try:
        link.wait_for("HEARTBEAT", timeout_s=10, condition=lambda m: m.get_srcSystem() == 1)
        # the vehicle's stream reaches the second GCS unchanged: its own ids
        hb = gcs.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1, what="vehicle HEARTBEAT")
        assert hb.get_srcComponent() == 1 and hb.type != mavlink.MAV_TYPE_GCS
        gcs.conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        # its commands reach the vehicle and the answers addressed to it come back
        gcs.conn.mav.param_request_read_send(1, 1, b"", 0)
        gcs.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.get_srcSystem() == 1, what="PARAM_VALUE")
        gcs.conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE,
                                       0, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
        ack = gcs.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_REQUEST_MESSAGE,
                       what="COMMAND_ACK")
        assert (ack.target_system, ack.target_component) == (255, 190)
        # hapgs's own command: its ack is hapgs's, not relayed to the other GCS
        with link.expect("COMMAND_ACK", condition=lambda m: m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL) as p:
            link.send(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                           mavlink.MAVLINK_MSG_ID_ATTITUDE, 20000, 0, 0, 0, 0, 0))
        ours = p.result(timeout_s=5).msg
        assert ours.target_system == GCS_SYSTEM_ID
        link.sync_clock(timeout_s=2.0)  # a round trip later: anything relayed would have arrived
        gcs.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and m not in (hb,),
                 what="a later HEARTBEAT")
        with gcs.lock:
            acks = [m for m in gcs.messages if m.get_type() == "COMMAND_ACK"]
        assert all(m.target_system == 255 for m in acks), [(m.command, m.target_system) for m in acks]
        stats = forwarder.stats()[0]
        assert stats.to_vehicle >= 3 and stats.to_gcs > 10 and stats.skipped_to_gcs >= 1
        assert stats.peer_systems == (255,) and stats.looped == 0
        # hapgs's heartbeat is its own: the second GCS hears no 245 through the relay
        with gcs.lock:
            assert not [m for m in gcs.messages if m.get_srcSystem() == GCS_SYSTEM_ID]
    finally:
        forwarder.close()
        gcs.close()
        link.close()


def test_bad_forward_targets_are_refused_before_anything_opens():
    link = open_link("udpin:127.0.0.1:0")
    try:
        with pytest.raises(ConnectionStringError):
            Forwarder(link, ["udpout:127.0.0.1:14550", "udpout:nowhere"], own_ids=(245, 190))
    finally:
        link.close()
