"""Issue 12: every receive buffer is bounded and what is dropped is counted, never "0 lost".

Real sockets on loopback, a real pump process, a real ``hapgs record`` process. A decoder that
falls behind is made with a subscriber that blocks until the flood is over (a slow consumer is
exactly what lets a buffer grow).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from protocol.mavlink import new_codec
from telemetry.link import open_link
from telemetry.link.stats import LinkStats
from tm_traffic import Vehicle, attitude

pytestmark = pytest.mark.timeout(120)
ROOT = Path(__file__).resolve().parents[2]
GARBAGE = bytes((i * 37 + 11) % 256 for i in range(65000))  # 65 KB that hold no valid frame


def _vm_kb(pid: int, field: str) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise AssertionError(f"no {field} for {pid}")


def _rx_queue_bytes(sock: socket.socket) -> int:
    """Bytes waiting in ``sock``'s kernel receive queue (/proc/net/udp)."""
    inode = str(os.fstat(sock.fileno()).st_ino)
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        fields = line.split()
        if fields[9] == inode:
            return int(fields[4].split(":")[1], 16)
    raise AssertionError("socket not in /proc/net/udp")


def _stall_decoder(link, release: threading.Event | None = None) -> tuple[threading.Event, threading.Event]:
    """Block the decode thread on the first message until ``release`` is set; (release, stalled)."""
    release = release or threading.Event()
    stalled = threading.Event()

    def block(_received) -> None:
        if not release.is_set():
            stalled.set()
            release.wait(60)

    link.subscribe(block)
    return release, stalled


@pytest.mark.parametrize("path", ["recvmmsg", "recvfrom_into"])
def test_the_pump_holds_at_most_its_bound_and_counts_the_rest(path, monkeypatch):
    if path == "recvfrom_into":
        monkeypatch.setenv("HAPGS_PUMP_NO_MMSG", "1")  # the pump's fallback receive path
    else:
        monkeypatch.delenv("HAPGS_PUMP_NO_MMSG", raising=False)
    bound = 2 * 1024 * 1024
    link = open_link("udpin:127.0.0.1:0", receive_buffer_bytes=bound)
    vehicle = Vehicle(link.local_address)
    try:
        release, stalled = _stall_decoder(link)
        vehicle.send(attitude(0))
        assert stalled.wait(10)
        pump_pid = link._transport._pump.pid  # noqa: SLF001 - the process whose memory is bounded
        before_kb = _vm_kb(pump_pid, "VmRSS")
        for _ in range(1000):  # 65 MB of garbage while nobody decodes
            vehicle.send_raw(GARBAGE)
        vehicle.send(attitude(1))
        # the pump has taken everything the kernel held (kept, dropped by it, or dropped by the
        # kernel before): only then may the decoder go on, or a slow pump would never be full
        sock = link._transport._sock  # noqa: SLF001
        deadline = time.monotonic() + 30
        while _rx_queue_bytes(sock) > 0:
            assert time.monotonic() < deadline, "the pump never drained the socket"
            time.sleep(0.01)
        release.set()
        link.flush(timeout_s=60)
        s = link.stats()
        grown_kb = _vm_kb(pump_pid, "VmHWM") - before_kb
        # the pump held its bound plus its 64 KiB blocks in flight, not 26 MB
        assert grown_kb * 1024 < bound + 16 * 1024 * 1024, grown_kb
        assert s.dropped_datagrams > 0 and s.dropped_bytes >= (s.dropped_datagrams - 1) * 65000  # one may be ATTITUDE
        # every datagram is accounted for: decoded, dropped by the pump or by the kernel
        delivered = s.chunks
        assert delivered + s.dropped_datagrams + s.kernel_drops == 1002, (delivered, s.dropped_datagrams, s.kernel_drops)
        assert "dropped unread" in s.loss_summary() and s.dropped >= s.dropped_datagrams
    finally:
        vehicle.close()
        link.close()


def test_what_the_pump_still_holds_at_close_is_decoded_or_counted():
    link = open_link("udpin:127.0.0.1:0")
    vehicle = Vehicle(link.local_address)
    # the decoder stays stalled until close() has given up waiting for it (its drain timeout)
    release, stalled = _stall_decoder(link, link._receiver._closing)  # noqa: SLF001
    try:
        vehicle.send(attitude(0))
        assert stalled.wait(10)
        for i in range(1, 300):
            vehicle.send(attitude(i))
        link._receiver.close(drain_s=0.5)  # noqa: SLF001 - as MavlinkLink.close, with a short drain
        link._transport.close()  # noqa: SLF001
        s = link.stats()
        assert s.undelivered_at_close > 0
        assert s.packets + s.undelivered_at_close == 300, (s.packets, s.undelivered_at_close)
        assert "still queued at close" in s.loss_summary()
    finally:
        vehicle.close()
        link.close()


def test_tcp_reader_queue_is_bounded_and_counts_drops():
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    link = open_link(f"tcp:127.0.0.1:{server.getsockname()[1]}", receive_buffer_bytes=256 * 1024)
    conn, _ = server.accept()
    try:
        release, stalled = _stall_decoder(link)
        codec = new_codec(1, 1)
        conn.sendall(bytes(attitude(0).pack(codec)))
        assert stalled.wait(10)
        frames = b"".join(bytes(attitude(i).pack(codec)) for i in range(1, 20001))  # ~0.9 MB
        conn.sendall(frames)
        deadline = time.monotonic() + 30
        while link.stats().dropped_chunks == 0:
            assert time.monotonic() < deadline, "the reader never found its queue full"
            time.sleep(0.01)
        release.set()
        link.flush(timeout_s=30)
        s = link.stats()
        assert s.dropped_chunks > 0 and s.dropped_bytes > 0
        assert s.bytes + s.dropped_bytes == len(frames) + len(bytes(attitude(0).pack(new_codec(1, 1))))
        assert "dropped unread" in s.loss_summary()
    finally:
        conn.close()
        server.close()
        link.close()


def test_loss_summary_never_says_zero_lost_alone_when_something_was_dropped():
    assert LinkStats().loss_summary() == "0 lost in transit"
    for fields in ({"dropped_chunks": 1}, {"dropped_datagrams": 1}, {"kernel_drops": 1}, {"undelivered_at_close": 1}):
        text = LinkStats(**fields).loss_summary()
        assert text.startswith("0 lost in transit, 1 dropped unread"), text


def test_record_cli_reports_a_garbage_flood_as_dropped(tmp_path):
    """The issue's finding: 2,000 garbage datagrams of 65 KB while recording; the final line said
    "0 lost in transit". Now it names what was dropped."""
    out = tmp_path / "flight.mcap"
    env = dict(os.environ, MAVLINK20="1")
    proc = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "record", "--mavlink", "udpin:127.0.0.1:0",
                             "--out", str(out), "--duration", "4", "--no-download", "--receive-buffer-mib", "1"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    line = proc.stdout.readline()
    port = int(line.split("bound to ('127.0.0.1', ")[1].split(")")[0])
    vehicle = Vehicle(("127.0.0.1", port))
    try:
        vehicle.send(attitude(0))
        for i in range(2000):
            vehicle.send_raw(GARBAGE)
            if i % 100 == 0:
                vehicle.send(attitude(i))
        stdout, stderr = proc.communicate(timeout=90)
    finally:
        vehicle.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr
    final = stdout.strip().splitlines()[-1]
    assert final.startswith("recorded ") and "dropped unread" in final, final
