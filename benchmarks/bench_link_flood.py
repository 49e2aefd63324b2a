"""``hapgs record`` under a garbage flood: the pump's memory, the loss count, the telemetry kept.

Run: ``python benchmarks/bench_link_flood.py [--runs 3] [--datagrams 2000] [--size 65000]
[--record-s 12] [--flood-at-s 4] [--code-root DIR] [--json FILE]``

The scenario of issue 12: ``hapgs sitl --mavlink udpout:127.0.0.1:P`` sends its telemetry to
``hapgs record --mavlink udpin:127.0.0.1:P`` (each in its own process); ``--flood-at-s`` seconds
into the recording, a flooder sends ``--datagrams`` garbage datagrams of ``--size`` bytes to the
recorder's port as fast as it can. The recording stops after ``--record-s`` seconds. Measured:

- ``pump_hwm_mb``: the high-water mark (``VmHWM``) of the recorder's UDP pump process, MB;
- ``flood_s``: how long sending the flood took;
- ``final_line``: ``hapgs record``'s last line (what it says was lost or dropped);
- ``attitude_kept``: ATTITUDE messages in the MCAP file over those the SITL sent during the
  recording (50 Hz × the time both ran; about 1.0 when nothing real was lost);
- ``tail_s``: vehicle time between the last ATTITUDE in the file and the SITL's clock when the
  recording stopped (how much of the end never reached the file).

Medians of ``--runs`` runs (``final_line`` of the last run). ``--code-root`` runs ``hapgs record``
and ``hapgs sitl`` from another checkout (e.g. ``git archive main | tar -x -C /tmp/old``).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _children(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                found.append(int(entry.name))
    return found


def _pump_pid(record_pid: int) -> int | None:
    for child in _children(record_pid):
        try:
            argv = (Path("/proc") / str(child) / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"-c" in argv and any(b"recvmmsg" in a for a in argv):
            return child
    return None


def _vm_hwm_kb(pid: int) -> int:
    try:
        for line in (Path("/proc") / str(pid) / "status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def run_once(args: argparse.Namespace, workdir: Path) -> dict:
    env = dict(os.environ, MAVLINK20="1", PYTHONPATH=str(args.code_root))
    out = workdir / "flood.mcap"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    record = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "record", "--mavlink", f"udpin:127.0.0.1:{port}",
                               "--out", str(out), "--duration", str(args.record_s), "--no-download"],
                              cwd=args.code_root, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    record.stdout.readline()  # "recording ... (bound to ...)": it listens
    sitl = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "sitl", "--mavlink", f"udpout:127.0.0.1:{port}"],
                            cwd=args.code_root, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sitl.stdout.readline()
    started = time.monotonic()
    hwm = [0]
    stop = threading.Event()

    def watch() -> None:
        pump = None
        while not stop.is_set():
            pump = pump or _pump_pid(record.pid)
            if pump is not None:
                hwm[0] = max(hwm[0], _vm_hwm_kb(pump))
            stop.wait(0.1)

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    garbage = os.urandom(args.size)
    time.sleep(max(0.0, args.flood_at_s - (time.monotonic() - started)))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as flooder:
        t0 = time.monotonic()
        for _ in range(args.datagrams):
            flooder.sendto(garbage, ("127.0.0.1", port))
        flood_s = time.monotonic() - t0
    stdout, stderr = record.communicate(timeout=args.record_s + 120)
    record_end = time.monotonic()
    stop.set()
    watcher.join()
    sitl.terminate()
    _, sitl_err = sitl.communicate(timeout=20)
    sitl_end = time.monotonic()
    sitl_t = float(re.search(r"stopped at t=([0-9.]+)", sitl_err).group(1))
    sitl_t_at_record_end = sitl_t - (sitl_end - record_end)
    final = stdout.strip().splitlines()[-1] if stdout.strip() else stderr.strip()[-300:]
    sys.path.insert(0, str(ROOT))
    from telemetry.recording.reading import Recording  # noqa: PLC0415 - after the path is set

    last_ms, count = 0, 0
    with Recording(out) as recording:
        for _log_ns, raw in recording.iter_raw():
            if len(raw) > 12 and raw[0] == 0xFD and raw[7] | (raw[8] << 8) | (raw[9] << 16) == 30:  # ATTITUDE
                count += 1
                last_ms = max(last_ms, int.from_bytes(raw[10:14].ljust(4, b"\0"), "little"))
    # the SITL's clock started when it did, just after the recorder: it ran sitl_t_at_record_end s
    expected = 50.0 * sitl_t_at_record_end
    return {"pump_hwm_mb": hwm[0] / 1024, "flood_s": flood_s, "final_line": final,
            "attitude_kept": count / expected if expected > 0 else 0.0,
            "tail_s": sitl_t_at_record_end - last_ms / 1000.0}


def main(argv: list[str] | None = None) -> int:
    import tempfile

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--datagrams", type=int, default=2000)
    parser.add_argument("--size", type=int, default=65000)
    parser.add_argument("--record-s", type=float, default=12.0)
    parser.add_argument("--flood-at-s", type=float, default=4.0)
    parser.add_argument("--code-root", type=Path, default=ROOT)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    args.code_root = args.code_root.resolve()
    runs = []
    for _ in range(args.runs):
        with tempfile.TemporaryDirectory() as tmp:
            runs.append(run_once(args, Path(tmp)))
        r = runs[-1]
        print(f"  run: pump high-water {r['pump_hwm_mb']:.0f} MB, flood sent in {r['flood_s']:.2f} s, "
              f"ATTITUDE kept {r['attitude_kept'] * 100:.0f} %, tail missing {r['tail_s']:.1f} s", flush=True)
    summary = {k: statistics.median(r[k] for r in runs) for k in ("pump_hwm_mb", "flood_s", "attitude_kept", "tail_s")}
    summary["final_line"] = runs[-1]["final_line"]
    print(f"{args.datagrams} x {args.size} B garbage ({args.code_root}): pump high-water {summary['pump_hwm_mb']:.0f} MB, "
          f"ATTITUDE kept {summary['attitude_kept'] * 100:.0f} %, tail missing {summary['tail_s']:.1f} s "
          f"(medians of {args.runs})\n  hapgs record: {summary['final_line']}", flush=True)
    if args.json:
        args.json.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, "runs": runs,
                                         "summary": summary}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
