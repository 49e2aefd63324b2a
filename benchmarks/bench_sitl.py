"""SITL speed: model steps per second and the lockstep speed-up over real time.

Run: ``python benchmarks/bench_sitl.py [--runs 5] [--seconds 5] [--json FILE]``

Measured, each as the median of ``--runs`` runs of ``--seconds`` of simulated time (dt 0.01 s):

1. ``model``: ``FlexibleHapSim.step`` alone (calm air, trim command), steps/s.
2. ``core``: ``VehicleCore.step`` in lockstep: safety checks, player/recovery autopilot, model
   step, sensors and the full telemetry of docs/protocol.md packed to MAVLink 2 bytes
   (about 1 000 frames per simulated second). Speed-up = simulated s / wall s.
3. ``loopback``: ``SitlVehicle`` in lockstep on ``tcpin`` with a ground-station thread draining
   and parsing every frame with pymavlink, i.e. the rehearsal path end to end.
4. Baseline, same run: bare pymavlink packing of the same frames (``msg.pack`` of the message
   objects one simulated second produces, re-packed), and bare pymavlink parsing of them.
   The ratios say what the emulator adds on top of the MAVLink codec itself.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import sys
import threading
import time
from pathlib import Path

os.environ["MAVLINK20"] = "1"
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_bridge.api import SurfaceCommand  # noqa: E402
from sim_bridge.autopilot.runner import SitlVehicle  # noqa: E402
from sim_bridge.autopilot.vehicle import VehicleCore  # noqa: E402
from sim_bridge.model import FlexibleHapSim  # noqa: E402
from protocol.mavlink import new_codec  # noqa: E402


def bench_model(seconds: float) -> float:
    sim = FlexibleHapSim(dt_s=0.01, seed=0, turbulence=False)
    sim.reset()
    steps = int(seconds / sim.dt_s)
    trim = SurfaceCommand()
    start = time.perf_counter()
    for _ in range(steps):
        sim.step(trim)
    return steps / (time.perf_counter() - start)


def bench_core(seconds: float) -> tuple[float, int]:
    core = VehicleCore(FlexibleHapSim(dt_s=0.01, seed=0, turbulence=False))
    steps = int(seconds / core.dt_s)
    frames = 0
    start = time.perf_counter()
    for _ in range(steps):
        core.step()
        frames += len(core.take_output())
    wall = time.perf_counter() - start
    return seconds / wall, frames


def bench_loopback(seconds: float) -> tuple[float, int]:
    vehicle = SitlVehicle(FlexibleHapSim(dt_s=0.01, seed=0, turbulence=False), "tcpin:127.0.0.1:0", lockstep=True)
    vehicle.start()
    client = socket.create_connection(vehicle.local_address)
    parsed = [0]
    done = threading.Event()

    def drain() -> None:
        codec = new_codec(255, 190)
        client.settimeout(0.5)
        while not done.is_set():
            try:
                data = client.recv(1 << 16)
            except TimeoutError:
                continue
            except OSError:
                return
            if not data:
                return
            parsed[0] += len(codec.parse_buffer(data) or [])

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    while not vehicle.transport.peers:
        time.sleep(0.01)
    start = time.perf_counter()
    vehicle.run_for(seconds)
    sent = vehicle.core.counters["tx_frames"]
    while parsed[0] < sent and time.perf_counter() - start < 60:
        time.sleep(0.001)
    wall = time.perf_counter() - start
    done.set()
    client.close()
    vehicle.close()
    return seconds / wall, parsed[0]


def bench_baseline(seconds: float) -> tuple[float, float, int]:
    """Bare pymavlink: pack and parse the frames of ``seconds`` of telemetry (objects made once)."""
    core = VehicleCore(FlexibleHapSim(dt_s=0.01, seed=0, turbulence=False))
    captured: list = []
    original = core.send
    core.send = lambda msg, **kw: (captured.append(msg), original(msg, **kw))  # type: ignore[method-assign]
    for _ in range(int(1.0 / core.dt_s)):
        core.step()
    blobs = [frame for _, frame in core.take_output()]
    repeat = max(1, int(round(seconds)))
    codec = new_codec(1, 1)
    start = time.perf_counter()
    for _ in range(repeat):
        for msg in captured:
            msg.pack(codec)
    pack_wall = time.perf_counter() - start
    parser = new_codec(255, 190)
    stream = b"".join(blobs)
    start = time.perf_counter()
    for _ in range(repeat):
        parser.parse_buffer(stream)
    parse_wall = time.perf_counter() - start
    return repeat / pack_wall, repeat / parse_wall, len(captured)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per run")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = parser.parse_args(argv)
    model, core, loop, pack, parse = [], [], [], [], []
    frames_per_s = 0.0
    for _ in range(args.runs):
        model.append(bench_model(args.seconds))
        speedup, frames = bench_core(args.seconds)
        core.append(speedup)
        frames_per_s = frames / args.seconds
        loop.append(bench_loopback(args.seconds)[0])
        pack_rate, parse_rate, _n = bench_baseline(args.seconds)
        pack.append(pack_rate)
        parse.append(parse_rate)
    result = {
        "runs": args.runs, "simulated_s_per_run": args.seconds, "dt_s": 0.01,
        "frames_per_simulated_s": frames_per_s,
        "model_steps_per_s": statistics.median(model),
        "model_speedup_vs_real_time": statistics.median(model) * 0.01,
        "core_lockstep_speedup": statistics.median(core),
        "loopback_lockstep_speedup": statistics.median(loop),
        "baseline_pymavlink_pack_speedup": statistics.median(pack),
        "baseline_pymavlink_parse_speedup": statistics.median(parse),
    }
    result["core_time_vs_bare_pack"] = result["baseline_pymavlink_pack_speedup"] / result["core_lockstep_speedup"]
    print(f"model:    {result['model_steps_per_s']:,.0f} steps/s  "
          f"({result['model_speedup_vs_real_time']:.0f}x real time)")
    print(f"core:     {result['core_lockstep_speedup']:.1f}x real time with {frames_per_s:.0f} frames/s packed")
    print(f"loopback: {result['loopback_lockstep_speedup']:.1f}x real time over TCP, every frame parsed by a GCS")
    print(f"baseline: bare pymavlink pack {result['baseline_pymavlink_pack_speedup']:.1f}x, "
          f"parse {result['baseline_pymavlink_parse_speedup']:.1f}x real time for the same frames; "
          f"core tick costs {result['core_time_vs_bare_pack']:.1f}x bare packing")
    print(f"(medians of {args.runs} runs of {args.seconds:g} simulated s)")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
