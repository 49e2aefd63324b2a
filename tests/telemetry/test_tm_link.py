"""telemetry.link over real loopback sockets with real pymavlink bytes."""

from __future__ import annotations

import os
import socket
import threading
import time

import pytest

from telemetry.link import ConnectionStringError, LinkTimeout, NoPeerError, open_link
from protocol.mavlink import GCS_SYSTEM_ID, mavlink, new_codec
from telemetry.link.transports import parse_connection

from tm_traffic import Vehicle, attitude, unknown_frame

pytestmark = pytest.mark.timeout(30)


def test_udpin_decodes_every_frame_with_raw_bytes_and_vehicle_time(udp_link, vehicle):
    got = []
    udp_link.subscribe(got.append)
    sent = [vehicle.send(attitude(1000 + i)) for i in range(300)]
    sent.append(vehicle.send(mavlink.MAVLink_highres_imu_message(5_000_000, *[0.5] * 13, 0xFFFF)))
    udp_link.flush()
    stats = udp_link.stats()
    assert stats.packets == 301 and stats.seq_lost == 0 and stats.bad_crc == 0
    assert stats.by_type == {"ATTITUDE": 300, "HIGHRES_IMU": 1}
    assert [g.raw for g in got] == sent
    assert got[0].vehicle_time_ns == 1_000_000_000
    assert got[-1].vehicle_time_ns == 5_000_000_000
    assert abs(got[0].recv_time_ns - time.time_ns()) < 5e9
    assert stats.sources[(1, 1)].packets == 301


def test_garbage_truncated_bad_crc_and_unknown_ids_are_counted_not_fatal(udp_link, vehicle):
    good = vehicle.frame(attitude(10))
    vehicle.send_raw(b"\x00\x11garbage!" + good)              # 10 garbage bytes, then a good frame
    bad = bytearray(vehicle.frame(attitude(20)))
    bad[-1] ^= 0xFF
    vehicle.send_raw(bytes(bad))                               # CRC broken
    vehicle.send_raw(vehicle.frame(attitude(30))[:15])         # truncated datagram
    vehicle.send_raw(unknown_frame(vehicle.codec.seq))         # id 42000 not in common.xml
    vehicle.codec.seq += 1
    vehicle.send(attitude(40))                                 # still decodes after all that
    udp_link.flush()
    s = udp_link.stats()
    assert s.garbage_bytes == 10
    assert s.bad_crc == 1
    assert s.truncated == 1
    assert s.unknown_ids == 1 and s.unknown_by_id == {42000: 1}
    assert s.by_type["ATTITUDE"] == 2
    assert udp_link.last("ATTITUDE").msg.time_boot_ms == 40


def test_sequence_gaps_duplicates_reordering_and_backward_time(udp_link, vehicle):
    frames = [vehicle.frame(attitude(100 * i)) for i in range(10)]
    order = [0, 1, 2, 4, 3, 5, 5, 8, 9]   # 3 late, 5 twice, 6 and 7 never
    delivered = []
    udp_link.subscribe(delivered.append)
    for i in order:
        vehicle.send_raw(frames[i])
    udp_link.flush()
    src = udp_link.stats().sources[(1, 1)]
    assert src.packets == 9
    assert src.lost == 2            # 6 and 7 (3 arrived late and was taken back)
    assert src.reordered == 1
    assert src.duplicates == 1
    assert src.time_backwards == 1  # frame 3 after frame 4
    assert [d.duplicate for d in delivered].count(True) == 1


def test_udpin_replies_to_the_last_sender(udp_link):
    with pytest.raises(NoPeerError):
        udp_link.send(attitude(0))
    a = Vehicle(udp_link.local_address)
    b = Vehicle(udp_link.local_address, sysid=2)
    try:
        a.send(attitude(1))
        b.send(attitude(1))
        udp_link.flush()
        udp_link.send(mavlink.MAVLink_ping_message(1, 2, 0, 0))
        data, _ = b.sock.recvfrom(1000)
        msg = new_codec(9, 9).parse_buffer(data)[0]
        assert msg.get_type() == "PING" and msg.get_srcSystem() == GCS_SYSTEM_ID and msg.get_srcComponent() == 190
        assert udp_link.stats().sent == 1
    finally:
        a.close()
        b.close()


def test_udpout_link_talks_to_a_listening_vehicle():
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    server.settimeout(2.0)
    link = open_link(f"udpout:127.0.0.1:{server.getsockname()[1]}")
    try:
        link.send(mavlink.MAVLink_ping_message(1, 2, 0, 0))
        data, peer = server.recvfrom(1000)
        assert new_codec(1, 1).parse_buffer(data)[0].get_type() == "PING"
        codec = new_codec(1, 1)
        before = time.time_ns()
        server.sendto(bytes(attitude(7).pack(codec)), peer)
        time.sleep(0.2)  # the reply is decoded before we ask for it: since_ns still finds it
        assert link.wait_for("ATTITUDE", timeout_s=2.0, since_ns=before).msg.time_boot_ms == 7
        with pytest.raises(LinkTimeout):
            link.wait_for("ATTITUDE", timeout_s=0.2)  # without since_ns only newer messages count
        with link.expect("ATTITUDE", condition=lambda m: m.time_boot_ms == 8) as pending:
            server.sendto(bytes(attitude(8).pack(codec)), peer)
        assert pending.result(timeout_s=2.0).msg.time_boot_ms == 8
    finally:
        link.close()
        server.close()


@pytest.mark.parametrize("listen", [False, True])
def test_tcp_client_and_server_stream_frames_split_anywhere(listen):
    codec = new_codec(1, 1)
    frames = b"".join(bytes(attitude(i).pack(codec)) for i in range(200))
    if listen:
        link = open_link("tcpin:127.0.0.1:0")
        peer = socket.create_connection(link.local_address)
    else:
        server = socket.create_server(("127.0.0.1", 0))
        link = open_link(f"tcp:127.0.0.1:{server.getsockname()[1]}")
        peer, _ = server.accept()
        server.close()
    try:
        for start in range(0, len(frames), 37):  # cut frames mid-way
            peer.sendall(frames[start:start + 37])
            time.sleep(0.0005)
        deadline = time.monotonic() + 5
        while link.stats().packets < 200 and time.monotonic() < deadline:
            link.flush()
        assert link.stats().packets == 200 and link.stats().bad_crc == 0
        link.send(mavlink.MAVLink_ping_message(1, 2, 0, 0))
        peer.settimeout(2.0)
        assert new_codec(1, 1).parse_buffer(peer.recv(100))[0].get_type() == "PING"
    finally:
        link.close()
        peer.close()


def test_serial_link_over_a_pty():
    master, slave = os.openpty()
    link = open_link(f"serial:{os.ttyname(slave)}:115200")
    try:
        codec = new_codec(1, 1)
        with link.expect("ATTITUDE") as pending:
            os.write(master, bytes(attitude(5).pack(codec)))
        assert pending.result(timeout_s=2.0).msg.time_boot_ms == 5
        link.send(mavlink.MAVLink_ping_message(1, 2, 0, 0))
        time.sleep(0.1)
        assert new_codec(1, 1).parse_buffer(os.read(master, 100))[0].get_type() == "PING"
    finally:
        link.close()
        os.close(master)
        os.close(slave)


def test_wait_for_raises_link_timeout_and_honours_condition(udp_link, vehicle):
    with pytest.raises(LinkTimeout, match="HEARTBEAT"):
        udp_link.wait_for("HEARTBEAT", timeout_s=0.1)

    def later():
        time.sleep(0.1)
        for i in range(5):
            vehicle.send(attitude(i))

    sender = threading.Thread(target=later)
    sender.start()
    got = udp_link.wait_for("ATTITUDE", timeout_s=2.0, condition=lambda m: m.time_boot_ms == 3)
    sender.join(10.0)  # its last send must not meet the vehicle socket closed by the teardown
    assert got.msg.time_boot_ms == 3
    assert isinstance(LinkTimeout("x"), TimeoutError)


def test_gcs_heartbeat_one_hertz_and_switchable():
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    server.settimeout(3.0)
    link = open_link(f"udpout:127.0.0.1:{server.getsockname()[1]}", heartbeat=True)
    try:
        msg = new_codec(1, 1).parse_buffer(server.recvfrom(100)[0])[0]
        assert msg.get_type() == "HEARTBEAT" and msg.type == mavlink.MAV_TYPE_GCS
        t0 = time.monotonic()
        server.recvfrom(100)
        assert 0.7 < time.monotonic() - t0 < 1.5
        link.stop_heartbeat()
        assert not link.heartbeat_running
        server.settimeout(1.5)
        with pytest.raises(TimeoutError):
            server.recvfrom(100)
    finally:
        link.close()
        server.close()


def test_clock_offset_from_boot_time_and_timesync(udp_link, vehicle):
    boot_utc_ns = time.time_ns() - 3_600_000_000_000  # the vehicle booted an hour ago
    for _ in range(60):
        now = time.time_ns()
        vehicle.send(attitude((now - boot_utc_ns) // 1_000_000))
        time.sleep(0.005)
    udp_link.flush()
    est = udp_link.clock_offset()
    assert est.method == "timestamps" and est.samples >= 60 // 4  # every fourth timed message feeds the estimate
    assert 0 <= est.offset_ns - boot_utc_ns < 30_000_000  # never early; ms resolution + smallest loopback latency

    stop = threading.Event()

    def answer():  # the vehicle side of TIMESYNC: tc1 = vehicle time in ns
        codec = new_codec(1, 1)
        vehicle.sock.settimeout(0.1)
        while not stop.is_set():
            try:
                data, peer = vehicle.sock.recvfrom(1000)
            except TimeoutError:
                continue
            for m in codec.parse_buffer(data) or []:
                if m.get_type() == "TIMESYNC" and m.tc1 == 0:
                    vehicle.send(mavlink.MAVLink_timesync_message(time.time_ns() - boot_utc_ns, m.ts1))

    t = threading.Thread(target=answer)
    t.start()
    try:
        sync = udp_link.sync_clock(timeout_s=1.0)
    finally:
        stop.set()
        t.join()
    assert sync.method == "timesync"
    assert abs(sync.offset_ns - boot_utc_ns) < max(2 * sync.uncertainty_ns, 2_000_000)


def test_connection_strings():
    assert parse_connection("udp:0.0.0.0:14550").kind == "udpin"
    assert parse_connection("tcp:127.0.0.1:5760").port == 5760
    assert parse_connection("serial:/dev/ttyACM0:921600").baud == 921600
    for bad in ["", "http://x", "udpin:127.0.0.1", "udpin:127.0.0.1:99999", "serial:/dev/x:fast"]:
        with pytest.raises(ConnectionStringError):
            parse_connection(bad)
