"""docker/healthcheck.py run for real: against an HTTP server on loopback and real UDP traffic."""

from __future__ import annotations

import http.server
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "docker" / "healthcheck.py"


class _Handler(http.server.BaseHTTPRequestHandler):
    def do_GET(self):  # noqa: N802 (http.server's name)
        status = 200 if self.path == "/api/v1/health" else 503
        body = b'{"status": "ok"}'
        self.send_response(status)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args):
        pass


@pytest.fixture()
def http_port():
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield server.server_address[1]
    server.shutdown()
    server.server_close()


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=30)


@pytest.mark.timeout(30)
def test_api_check_is_healthy_on_200(http_port):
    done = run("api", f"http://127.0.0.1:{http_port}/api/v1/health")
    assert done.returncode == 0, done.stdout
    assert done.stdout.startswith("healthy: ")


@pytest.mark.timeout(30)
def test_api_check_is_unhealthy_on_an_error_status(http_port):
    done = run("api", f"http://127.0.0.1:{http_port}/elsewhere")
    assert done.returncode == 1
    assert "HTTP 503" in done.stdout


@pytest.mark.timeout(30)
def test_api_check_is_unhealthy_when_nothing_listens():
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    done = run("api", f"http://127.0.0.1:{port}/api/v1/health", "--timeout-s", "2")
    assert done.returncode == 1
    assert "unreachable" in done.stdout


def test_snmp_parser_reads_out_datagrams():
    sys.path.insert(0, str(SCRIPT.parent))
    try:
        import healthcheck
    finally:
        sys.path.remove(str(SCRIPT.parent))
    text = (
        "Ip: Forwarding DefaultTTL\nIp: 1 64\n"
        "Udp: InDatagrams NoPorts InErrors OutDatagrams RcvbufErrors\n"
        "Udp: 10 2 0 12345 0\n"
        "UdpLite: InDatagrams NoPorts InErrors OutDatagrams\nUdpLite: 0 0 0 0\n"
    )
    assert healthcheck.udp_out_datagrams(text) == 12345
    with pytest.raises(ValueError, match="Udp"):
        healthcheck.udp_out_datagrams("Ip: a\nIp: 1\n")
    # The real file of this machine parses too.
    assert healthcheck.udp_out_datagrams(Path("/proc/net/snmp").read_text()) >= 0


@pytest.mark.timeout(30)
def test_udp_out_check_sees_a_sender_and_flags_too_little_traffic():
    stop = threading.Event()

    def send() -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock, \
                socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink:
            sink.bind(("127.0.0.1", 0))
            while not stop.is_set():
                sock.sendto(b"\xfd" + bytes(20), sink.getsockname())
                time.sleep(0.002)

    sender = threading.Thread(target=send, daemon=True)
    sender.start()
    try:
        healthy = run("udp-out", "--window-s", "0.5", "--min-datagrams", "20")
        starved = run("udp-out", "--window-s", "0.2", "--min-datagrams", "1000000000")
    finally:
        stop.set()
        sender.join()
    assert healthy.returncode == 0, healthy.stdout
    assert starved.returncode == 1
    assert "need 1000000000" in starved.stdout
