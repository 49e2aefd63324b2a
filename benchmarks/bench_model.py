"""Benchmark: SITL flight-model steps per second (median of 5 runs).

Run: ``python benchmarks/bench_model.py`` (from the repository root or anywhere with the
package installed). Reports calm air, light turbulence, and stepping plus ``sensors()`` every
step (what the autopilot emulator does at 100 Hz), and the lockstep speed-up over real time
at dt = 10 ms. The baseline in the same run is a bare Python loop doing the same number of
``SurfaceCommand`` constructions, so the ratio says how much of the cost is the model itself.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_bridge.api import SurfaceCommand  # noqa: E402
from sim_bridge.model import FlexibleHapSim  # noqa: E402

N_STEPS = 20_000
RUNS = 5


def _commands(n: int) -> list[SurfaceCommand]:
    # a 0.5 Hz aileron/stabiliser square wave keeps the actuators moving part of the time
    return [SurfaceCommand(2.0 if (i // 100) % 2 else -2.0, 5.0 if (i // 100) % 2 else -5.0, 0.0)
            for i in range(n)]


def _time(fn) -> tuple[float, float]:
    """Median wall time and median CPU time of ``RUNS`` calls (s)."""
    wall, cpu = [], []
    for _ in range(RUNS):
        t0, c0 = time.perf_counter_ns(), time.process_time_ns()
        fn()
        wall.append((time.perf_counter_ns() - t0) * 1e-9)
        cpu.append((time.process_time_ns() - c0) * 1e-9)
    return statistics.median(wall), statistics.median(cpu)


def main() -> int:
    cmds = _commands(N_STEPS)

    def baseline() -> None:
        for c in cmds:
            SurfaceCommand(c.stabiliser_deg, c.aileron_deg, c.rudder_deg)

    def run(turbulence: bool, with_sensors: bool) -> None:
        sim = FlexibleHapSim(turbulence=turbulence, seed=1)
        step = sim.step
        if with_sensors:
            read = sim.sensors
            for c in cmds:
                step(c)
                read()
        else:
            for c in cmds:
                step(c)

    t_base, _ = _time(baseline)
    print(f"model steps per second (median of {RUNS} runs of {N_STEPS} steps, dt = 10 ms);")
    print("per CPU-second too, which a shared machine disturbs less than wall time")
    for label, turb, sens in (("calm air", False, False), ("turbulence", True, False),
                              ("calm air + sensors()", False, True)):
        t, cpu = _time(lambda: run(turb, sens))
        rate = N_STEPS / t
        print(f"  {label:22s} {rate:8.0f} steps/s wall, {N_STEPS / cpu:8.0f} per CPU-s;"
              f" lockstep {rate * 0.01:5.0f}x real time; {t / t_base:5.1f}x the bare command loop")
    return 0


if __name__ == "__main__":
    sys.exit(main())
