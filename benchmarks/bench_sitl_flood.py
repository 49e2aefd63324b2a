"""The SITL under a UDP flood: simulation speed and what the real ground station still gets.

Run: ``python benchmarks/bench_sitl_flood.py [--runs 3] [--window-s 8] [--ports 1000] [--rate 20000]
[--only NAME] [--code-root DIR] [--json FILE]``

Each scenario starts a fresh ``hapgs sitl --mavlink udpin:127.0.0.1:0`` (its own process, real
time), connects the real ground station (``telemetry.link.open_link`` with its 1 Hz heartbeat,
this process), lets it settle, then starts a flooder process that owns ``--ports`` UDP sockets
on loopback and measures over ``--window-s`` seconds while the flood goes on:

- ``sim_speed``: vehicle time over wall time, from the ATTITUDE ``time_boot_ms`` the ground
  station receives (1.0 = real time);
- ``heartbeat_hz``: vehicle HEARTBEATs the ground station received per second (the vehicle
  sends 1 Hz);
- ``attitude_hz``: ATTITUDE messages received per second (the vehicle sends 50 Hz);
- ``sitl_cpu``: CPU time of the SITL process over wall time (1.0 = one core);
- ``flood_hz``: datagrams per second the flooder achieved.

Scenarios (the flooder's sockets stay open throughout, as a real neighbour's would):

==========================  =========================================================
``idle``                    no flood: the baseline of the same run
``garbage_once``            one byte of garbage from each port, once (issue 12)
``garbage_sustained``       one byte of garbage, round robin over the ports, ``--rate``/s
``valid_once``              one valid HEARTBEAT from each port, once
``valid_sustained``         valid HEARTBEATs round robin over the ports, ``--rate``/s
``garbage_65k_sustained``   65,000-byte garbage datagrams, ``--rate`` / 10 per second
==========================  =========================================================

Medians of ``--runs`` runs. ``--code-root`` runs the SITL from another checkout (e.g. an export
of an older commit, ``git archive main | tar -x -C /tmp/old``) for a before/after comparison;
the ground station and the flooder always come from this checkout.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

os.environ["MAVLINK20"] = "1"
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from telemetry.link import open_link  # noqa: E402

SCENARIOS = ("idle", "garbage_once", "garbage_sustained", "valid_once", "valid_sustained", "garbage_65k_sustained")

# Runs as ``python -c``: owns the sockets and floods; stops when stdin closes.
_FLOODER = r"""
import os, socket, sys, threading, time
os.environ["MAVLINK20"] = "1"
sys.path.insert(0, sys.argv[1])
target = ("127.0.0.1", int(sys.argv[2])); ports = int(sys.argv[3]); mode = sys.argv[4]; rate = float(sys.argv[5])
socks = []
for _ in range(ports):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # do not hoard the vehicle's telemetry
    s.bind(("127.0.0.1", 0)); s.setblocking(False); socks.append(s)
if mode.startswith("valid"):
    from protocol.mavlink import mavlink, new_codec
    codec = new_codec(42, 42)
    payload = bytes(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(codec))
elif mode.startswith("garbage_65k"):
    payload = os.urandom(65000)
else:
    payload = b"\x00"
stop = threading.Event()
threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
sent = 0
print("ready", flush=True)
start = time.monotonic()
if mode.endswith("once"):
    for s in socks:
        try:
            s.sendto(payload, target); sent += 1
        except OSError:
            pass
    stop.wait()
else:
    i = 0
    while not stop.is_set():
        due = int((time.monotonic() - start) * rate)
        while sent < due and not stop.is_set():
            try:
                socks[i].sendto(payload, target); sent += 1
            except OSError:
                pass
            i = (i + 1) % ports
        time.sleep(0.001)
print(sent / (time.monotonic() - start), flush=True)
"""


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run_scenario(name: str, *, window_s: float, ports: int, rate: float, code_root: Path) -> dict:
    env = dict(os.environ, MAVLINK20="1", PYTHONPATH=str(code_root))
    sitl = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "sitl", "--mavlink", "udpin:127.0.0.1:0"],
                            cwd=code_root, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    flooder = None
    link = None
    try:
        line = sitl.stdout.readline()
        port = int(line.split("127.0.0.1:")[1].split(",")[0].split()[0])
        link = open_link(f"udpout:127.0.0.1:{port}", heartbeat=True)
        lock = threading.Lock()
        seen: dict[str, list] = {"hb": [], "att": []}

        def on_message(received) -> None:
            msg = received.msg
            if msg.get_srcSystem() != 1:
                return
            now = time.monotonic()
            with lock:
                if msg.get_type() == "HEARTBEAT":
                    seen["hb"].append(now)
                else:
                    seen["att"].append((now, msg.time_boot_ms))

        link.subscribe(on_message, types=["HEARTBEAT", "ATTITUDE"])
        link.wait_for("HEARTBEAT", timeout_s=10.0, condition=lambda m: m.get_srcSystem() == 1)
        time.sleep(4.0)  # an established ground station (a benchmark: it measures wall-clock windows)
        if name != "idle":
            mode = name
            flood_rate = rate / 10 if name == "garbage_65k_sustained" else rate
            flooder = subprocess.Popen([sys.executable, "-c", _FLOODER, str(ROOT), str(port), str(ports), mode,
                                        str(flood_rate)], env=env, stdin=subprocess.PIPE,
                                       stdout=subprocess.PIPE, text=True)
            assert flooder.stdout.readline().strip() == "ready"
            time.sleep(1.0)  # the flood is under way
        t0, cpu0 = time.monotonic(), _cpu_s(sitl.pid)
        time.sleep(window_s)
        t1, cpu1 = time.monotonic(), _cpu_s(sitl.pid)
        flood_hz = 0.0
        if flooder is not None:
            flooder.stdin.close()
            flood_hz = float(flooder.stdout.readline() or 0.0)
            flooder.wait(timeout=30)
            flooder = None
        with lock:
            beats = [t for t in seen["hb"] if t0 <= t <= t1]
            att = [(t, ms) for t, ms in seen["att"] if t0 <= t <= t1]
        if len(att) >= 2:
            sim_speed = (att[-1][1] - att[0][1]) / 1000.0 / (att[-1][0] - att[0][0])
        else:
            sim_speed = 0.0
        result = {"sim_speed": sim_speed, "heartbeat_hz": len(beats) / (t1 - t0),
                  "attitude_hz": len(att) / (t1 - t0), "sitl_cpu": (cpu1 - cpu0) / (t1 - t0), "flood_hz": flood_hz}
    finally:
        if flooder is not None:
            flooder.kill()
            flooder.wait()
        if link is not None:
            link.close()
        sitl.terminate()
        try:
            _, err = sitl.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            sitl.kill()
            _, err = sitl.communicate()
    result["sitl_summary"] = err.strip().splitlines()[-1] if err.strip() else ""
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--window-s", type=float, default=8.0)
    parser.add_argument("--ports", type=int, default=1000)
    parser.add_argument("--rate", type=float, default=20000.0, help="datagrams/s of the sustained floods")
    parser.add_argument("--only", action="append", choices=SCENARIOS)
    parser.add_argument("--code-root", type=Path, default=ROOT, help="run the SITL from this checkout")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    results: dict[str, dict] = {}
    for name in SCENARIOS:
        if args.only and name not in args.only:
            continue
        runs = [run_scenario(name, window_s=args.window_s, ports=args.ports, rate=args.rate,
                             code_root=args.code_root.resolve()) for _ in range(args.runs)]
        summary = {key: statistics.median(r[key] for r in runs) for key in runs[0] if key != "sitl_summary"}
        summary["sitl_summary"] = runs[-1]["sitl_summary"]
        results[name] = summary
        print(f"{name:24s} sim speed {summary['sim_speed']:5.2f}x  heartbeat {summary['heartbeat_hz']:4.2f} Hz  "
              f"attitude {summary['attitude_hz']:5.1f} Hz  SITL CPU {summary['sitl_cpu'] * 100:4.0f} %  "
              f"flood {summary['flood_hz']:7.0f}/s", flush=True)
        print(f"{'':24s} {summary['sitl_summary']}", flush=True)
    if args.json:
        args.json.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, "results": results},
                                        indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
