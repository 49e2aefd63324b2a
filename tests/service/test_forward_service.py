"""``hapgs serve --forward`` (repeatable): one vehicle link, two more ground stations (issue 13 item 4).

A real ``hapgs sitl`` is the vehicle, a real ``hapgs serve`` holds its link, and two plain
pymavlink ``udpin`` sockets play QGroundControl and Mission Planner on their own ports. Both get
the vehicle's stream through the service's safety process; a request from one of them reaches the
vehicle and its answer comes back (it is addressed to neither hapgs nor the vehicle, so both see
it). The same on the real ArduPlane SITL: tests/ardupilot/test_ardupilot_service.py.
"""

from __future__ import annotations

import os
import re
import socket
import time
from pathlib import Path
import subprocess
import sys
import threading

import pytest

from tests.ardupilot.service import Api, Serve, child_env, make_token


def _udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def sitl():
    proc = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "sitl", "--mavlink", "udpin:127.0.0.1:0"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=child_env())
    found = threading.Event()
    port: list[int] = []
    lines: list[str] = []

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            match = re.search(r"127\.0\.0\.1:(\d+)", line)
            if match and not port:
                port.append(int(match.group(1)))
                found.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert found.wait(30), "".join(lines)
        yield port[0]
    finally:
        proc.terminate()
        proc.wait(10)
        reader.join(5)
        assert proc.stdout is not None
        if not reader.is_alive():  # closing under a blocked read would hang (a child holds the pipe)
            proc.stdout.close()


def test_serve_forwards_the_vehicle_to_two_ground_stations_and_their_requests_back(sitl, tmp_path):
    from pymavlink import mavutil

    ports = [_udp_port(), _udp_port()]
    stations = [mavutil.mavlink_connection(f"udpin:127.0.0.1:{p}", source_system=255, source_component=c)
                for p, c in zip(ports, (190, 191))]
    token = make_token(tmp_path, "dana")
    serve = Serve(["--mavlink", f"udpout:127.0.0.1:{sitl}", "--data", str(tmp_path),
                   *(arg for p in ports for arg in ("--forward", f"udpout:127.0.0.1:{p}"))])
    api = Api(serve.url, token)
    try:
        assert "forwarding to udpout:127.0.0.1:" in serve.output()
        api.wait(lambda: (h := api.health()) is not None and h.get("vehicle_link"), timeout_s=60,
                 what="the service's vehicle link")
        for gcs in stations:
            heartbeat = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=20,
                                       condition="HEARTBEAT.get_srcSystem() == 1 and HEARTBEAT.type != 6")
            assert heartbeat is not None, "no vehicle HEARTBEAT relayed"
        # hapgs's own heartbeat (a GCS, 245) is not copied to them
        own = stations[0].recv_match(type="HEARTBEAT", blocking=True, timeout=3,
                                     condition="HEARTBEAT.get_srcSystem() == 245")
        assert own is None
        second = stations[1]
        for _ in range(5):
            second.mav.param_request_read_send(1, 1, b"HPG_FREE_S", -1)
            reply = second.recv_match(type="PARAM_VALUE", blocking=True, timeout=3,
                                      condition='PARAM_VALUE.param_id == "HPG_FREE_S"')
            if reply is not None:
                break
        assert reply is not None and reply.get_srcSystem() == 1, "the request got no answer through the relay"
        _forward_links_are_not_real_time(api)
    finally:
        api.close()
        serve.stop()
        for gcs in stations:
            gcs.close()


def _forward_links_are_not_real_time(api: Api) -> None:
    """Where real time is permitted, the safety process's SCHED_FIFO threads are the vehicle link's
    decoder, the abort thread and the watch timer only (docs/envelope.md): the two forward links'
    decoders serve other ground stations and stay time-shared, as do their UDP pumps."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except PermissionError:
        return  # not permitted here: nice levels only, nothing to tell apart
    pid = api.health()["vehicle"]["safety_process"]["pid"]

    def policies(of: int) -> list[int]:
        out = []
        for tid in os.listdir(f"/proc/{of}/task"):
            try:
                out.append(os.sched_getscheduler(int(tid)))
            except OSError:
                pass
        return out

    deadline = time.monotonic() + 30
    while policies(pid).count(os.SCHED_FIFO) < 3:
        assert time.monotonic() < deadline, "the safety process never raised its receive path"
        time.sleep(0.1)
    assert policies(pid).count(os.SCHED_FIFO) == 3, policies(pid)
    children = [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    assert len(children) >= 3  # the vehicle link's UDP pump and one per forward target
    assert [os.sched_getscheduler(c) for c in children].count(os.SCHED_FIFO) == 1
