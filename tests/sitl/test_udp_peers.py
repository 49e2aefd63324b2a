"""Issue 12: UDP peers of the SITL. Only a sender of valid MAVLink becomes a peer; their number
is bounded; a flood of garbage or of valid frames from many ports starves nobody.

Real sockets on loopback; the speed under a flood (simulation speed, the real ground station's
heartbeat rate) is measured in ``benchmarks/bench_sitl_flood.py``, not asserted here.
"""

from __future__ import annotations

import socket

import pytest

from protocol.mavlink import mavlink, new_codec
from sim_bridge.autopilot.transport import (
    MAX_DATAGRAM_BYTES, MAX_TCP_CLIENTS, MAX_UDP_PEERS, UDP_PEER_ESTABLISHED_S, UDP_PEER_EXPIRY_S,
    UDP_PEER_REPLACE_AFTER_S, Transport,
)
from tests.sitl.gcs_link import PymavlinkLink
from tests.vehicle.conftest import wait_until

pytestmark = pytest.mark.timeout(60)


class Neighbours:
    """``count`` UDP sockets on loopback, each its own port (a hostile neighbour's)."""

    def __init__(self, count: int) -> None:
        self.socks = []
        for _ in range(count):
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind(("127.0.0.1", 0))
            sock.setblocking(False)
            self.socks.append(sock)

    def send_each(self, target, data: bytes) -> None:
        for sock in self.socks:
            sock.sendto(data, target)

    def received_anything(self) -> bool:
        for sock in self.socks:
            try:
                sock.recv(4096)
                return True
            except BlockingIOError:
                continue
        return False

    def close(self) -> None:
        for sock in self.socks:
            sock.close()


@pytest.fixture
def udp_vehicle(vehicle_factory):
    vehicle = vehicle_factory("udpin:127.0.0.1:0", lockstep=True)
    gcs = PymavlinkLink(f"udpout:127.0.0.1:{vehicle.local_address[1]}")
    gcs.heartbeat()
    gcs.barrier()
    neighbours = Neighbours(300)
    yield vehicle, gcs, neighbours
    neighbours.close()
    gcs.close()


def _gcs_address(gcs):
    return ("127.0.0.1", gcs.conn.port.getsockname()[1])  # mavutil binds 0.0.0.0


def test_garbage_from_many_ports_makes_no_peer(udp_vehicle):
    vehicle, gcs, neighbours = udp_vehicle
    before = vehicle.core.counters["rx_garbage"]
    neighbours.send_each(vehicle.local_address, b"\x00")  # one byte of garbage from each port
    wait_until(lambda: vehicle.core.counters["rx_garbage"] >= before + 300, timeout_s=30.0,
               what="300 garbage datagrams counted")
    assert vehicle.transport.peers == [_gcs_address(gcs)]
    vehicle.run_for(0.2)  # telemetry goes out ...
    gcs.barrier()
    assert gcs.count("ATTITUDE") >= 10  # ... to the ground station
    assert not neighbours.received_anything()  # and to nobody else


def test_valid_frames_from_many_ports_fill_a_bounded_table_and_keep_the_ground_station(udp_vehicle):
    vehicle, gcs, neighbours = udp_vehicle
    frame = bytes(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(new_codec(42, 42)))
    neighbours.send_each(vehicle.local_address, frame)
    counters = vehicle.transport.counters
    wait_until(lambda: counters["udp_peers_refused"] + len(vehicle.transport.peers) >= 301, timeout_s=30.0,
               what="300 senders admitted or refused")
    peers = vehicle.transport.peers
    assert len(peers) == MAX_UDP_PEERS and _gcs_address(gcs) in peers
    assert counters["udp_peers_refused"] == 300 - (MAX_UDP_PEERS - 1)
    assert vehicle.core.counters["rx_peer_refused"] == counters["udp_peers_refused"]  # not acted on
    with_answers = gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert with_answers.result == mavlink.MAV_RESULT_ACCEPTED  # the ground station is served as before


def test_a_refused_sender_is_not_acted_on(udp_vehicle):
    vehicle, gcs, neighbours = udp_vehicle
    heartbeat = bytes(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(new_codec(42, 42)))
    for sock in neighbours.socks[:MAX_UDP_PEERS - 1]:
        sock.sendto(heartbeat, vehicle.local_address)
    wait_until(lambda: len(vehicle.transport.peers) == MAX_UDP_PEERS, timeout_s=30.0, what="a full peer table")
    stranger = neighbours.socks[-1]
    set_param = mavlink.MAVLink_param_set_message(1, 1, b"HPG_GCS_TMO", 9.0, mavlink.MAV_PARAM_TYPE_REAL32)
    stranger.sendto(bytes(set_param.pack(new_codec(66, 1))), vehicle.local_address)
    wait_until(lambda: vehicle.core.counters["rx_peer_refused"] >= 1, timeout_s=30.0, what="the stranger refused")
    assert vehicle.core.params["HPG_GCS_TMO"] == 3.0


def test_oversize_datagrams_are_dropped_unread(udp_vehicle):
    vehicle, gcs, neighbours = udp_vehicle
    neighbours.socks[0].sendto(b"\xfd" + bytes(MAX_DATAGRAM_BYTES), vehicle.local_address)
    wait_until(lambda: vehicle.transport.counters["rx_oversize"] == 1, timeout_s=30.0, what="the oversize datagram")
    assert vehicle.core.counters["rx_garbage"] == 0  # never parsed


def test_peer_table_replacement_and_expiry_rules():
    now = [1000.0]
    transport = Transport("udpin:127.0.0.1:0", clock=lambda: now[0])
    try:
        gcs = ("127.0.0.1", 1)
        for second in range(4):  # a ground station talking for a few seconds: established
            now[0] = 1000.0 + second
            assert transport.admit(gcs)
        assert UDP_PEER_ESTABLISHED_S <= 3.0
        one_shots = [("127.0.0.1", 100 + i) for i in range(MAX_UDP_PEERS - 1)]
        for peer in one_shots:
            assert transport.admit(peer)
        newcomer = ("127.0.0.1", 999)
        assert not transport.admit(newcomer)  # full, everybody heard just now
        now[0] += UDP_PEER_REPLACE_AFTER_S + 0.1  # everybody silent for a while, the GCS too
        assert transport.admit(newcomer)  # takes a one-shot sender's place ...
        assert gcs in transport.peers and newcomer in transport.peers
        assert transport.counters["udp_peers_replaced"] == 1
        for i in range(MAX_UDP_PEERS - 2):
            assert transport.admit(("127.0.0.1", 2000 + i))
        assert not transport.admit(("127.0.0.1", 3000))  # ... but never the established GCS's
        assert gcs in transport.peers
        forgotten = transport.take_forgotten()
        assert len(forgotten) == MAX_UDP_PEERS - 1 and gcs not in forgotten
        now[0] += UDP_PEER_EXPIRY_S + 1  # 30 s of silence: everybody expires
        assert transport.take_forgotten() and transport.peers == []
    finally:
        transport.close()


def test_tcp_clients_are_bounded(vehicle_factory):
    vehicle = vehicle_factory("tcpin:127.0.0.1:0", lockstep=True)
    clients = [socket.create_connection(vehicle.local_address, timeout=5) for _ in range(MAX_TCP_CLIENTS + 1)]
    try:
        wait_until(lambda: len(vehicle.transport.peers) + vehicle.transport.counters["tcp_refused"]
                   == MAX_TCP_CLIENTS + 1, timeout_s=30.0, what="every connection accepted or refused")
        assert len(vehicle.transport.peers) == MAX_TCP_CLIENTS
        assert vehicle.transport.counters["tcp_refused"] == 1
        assert clients[-1].recv(1) == b""  # refused: closed at once
    finally:
        for client in clients:
            client.close()


def test_mavlink1_frames_make_no_peer_and_are_counted(udp_vehicle):
    vehicle, gcs, neighbours = udp_vehicle
    frame = bytes(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(new_codec(42, 42), force_mavlink1=True))
    neighbours.send_each(vehicle.local_address, frame)
    wait_until(lambda: vehicle.core.counters["rx_mavlink1"] >= 300, timeout_s=30.0, what="300 MAVLink 1 frames")
    assert vehicle.transport.peers == [_gcs_address(gcs)]
