"""Benchmark: the section 6.2 identification and the per-manoeuvre quick look (medians).

Run: ``python benchmarks/bench_sysid.py [--runs N] [--recording FLIGHT.mcap]``.

Data: the first-flight card (10 manoeuvres) flown on the non-linear SITL model in light
turbulence from trim, c.g.-level outputs, 8 s of free response after each input (as
``hapgs table6`` flies it, without the link and recorder in between); or a real recording.
Measured: the full 20-element estimation from the paper's ±50 % start by output error and by
the filter-error method (target < 30 s each on the 2-core machine), the amplitude check after
the filter-error estimate, and the quick-look verdict of each manoeuvre (target < 1 s).
The baseline in the same run is one simulation of the whole card by the linear model, so
the ratio says how many simulations' worth the estimation costs.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from sysid import (  # noqa: E402
    EstimationOptions,
    ManoeuvreData,
    amplitude_check,
    estimate,
    initial_values,
    simulate,
    sitl_structure,
    table6_names,
)
from sysid.flight import FIRST_FLIGHT_CARD  # noqa: E402
from sysid.quicklook import assess  # noqa: E402
from sysid.reproduce import SITL_HOLD  # noqa: E402

OUTPUTS = ("V_TAS", "alpha", "beta", "p", "q", "r", "Phi", "Theta", "a_x", "a_y", "a_z")


def fly_on_the_model(seed: int = 1, free_s: float = 8.0, *, turbulence: bool = True, sensor_noise: bool = True,
                     scale: float = 1.0, patches=()) -> list[ManoeuvreData]:
    """The card on FlexibleHapSim, c.g. outputs as the recording gives them.

    ``scale`` multiplies every input (deg); each of ``patches`` is called with the model's
    ``Dynamics`` before the flight (benchmarks/study_sysid_bias.py switches terms off).
    """
    from manoeuvre_lib import load_catalogue, render_table
    from sim_bridge.api import SurfaceCommand
    from sim_bridge.model import FlexibleHapSim

    catalogue = load_catalogue()
    data = []
    for k, mid in enumerate(FIRST_FLIGHT_CARD):
        table = render_table(catalogue[mid].spec, rate_hz=100.0)
        sim = FlexibleHapSim(dt_s=0.01, seed=seed * 100 + k, turbulence=turbulence, sensor_noise=sensor_noise)
        for patch in patches:
            patch(sim._dyn)  # noqa: SLF001 - a study switches model terms off
        g, a0 = sim.params.g_m_s2, math.radians(sim.params.alpha_trim_deg)
        rows = [(s * scale, a * scale, r * scale)
                for s, a, r in zip(table.stabiliser_deg, table.aileron_deg, table.rudder_deg)]
        rows += [(0.0, 0.0, 0.0)] * int(free_s * 100)
        t, u, z = [], [], []
        state = sim.reset()
        for i in range(len(rows) + 1):
            if i:
                state = sim.step(SurfaceCommand(*rows[i - 1]))
            s = sim.sensors()
            th, ph = state.theta_rad - a0, state.phi_rad
            z.append([s["air.v_tas"], math.radians(s["air.alpha"]), math.radians(s["air.beta"]), s["imu.xgyro"],
                      s["imu.ygyro"], s["imu.zgyro"], ph, state.theta_rad, s["air.ax"] - g * math.sin(th),
                      s["air.ay"] + g * math.cos(th) * math.sin(ph), s["air.az"] + g * math.cos(th) * math.cos(ph)])
            u.append(np.radians([state.surfaces.stabiliser_deg, state.surfaces.aileron_deg, state.surfaces.rudder_deg]))
            t.append(state.t_s)
        data.append(ManoeuvreData(mid, np.array(t), np.array(u), np.array(z), OUTPUTS))
    return data


def _median(fn, runs: int) -> tuple[float, object]:
    times, result = [], None
    for _ in range(runs):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3, help="runs of the full estimation (default 3)")
    parser.add_argument("--recording", default=None, help="identify this recording instead of the model flight")
    args = parser.parse_args(argv)
    if args.recording:
        from sysid.sources import load_manoeuvres

        data = [m for m in load_manoeuvres([args.recording]) if m.name in FIRST_FLIGHT_CARD]
        source = args.recording
    else:
        data = fly_on_the_model()
        source = "the non-linear SITL model, light turbulence, seed 1"
    samples = sum(m.n_samples for m in data)
    print(f"data: {len(data)} manoeuvres, {samples} samples at 100 Hz, 11 outputs ({source})")
    model = sitl_structure("sitl")
    start = model.with_values(initial_values())

    def simulate_card() -> None:
        for m in data:
            simulate(model.A, model.B, model.C, model.D, m.u, m.dt_s, hold=SITL_HOLD)

    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):  # as the estimators run
        t_sim, _ = _median(simulate_card, 5)
    print(f"baseline: one simulation of the card by the linear model {t_sim * 1e3:.0f} ms (median of 5)")
    ok = True
    fem = None
    for method in ("oe", "fem"):
        options = EstimationOptions(hold=SITL_HOLD, method=method)
        t_est, est = _median(lambda options=options: estimate(start, data, table6_names(), options=options), args.runs)
        passed = t_est < 30.0
        ok &= passed
        print(f"full 20-element estimation ({method}) from the paper's start: {t_est:.1f} s (median of {args.runs}), "
              f"{est.iterations} iterations, {est.message}; {t_est / t_sim:.0f}x the simulation; "
              f"{'PASS' if passed else 'FAIL'} (< 30 s)")
        if method == "fem":
            fem = (est, options)
    est, options = fem
    t_chk, check = _median(lambda: amplitude_check(est.structure, data, table6_names(), options=options, full=est), 1)
    print(f"amplitude check after the filter-error estimate: {t_chk:.1f} s ({len(check.estimates)} estimates of "
          f"single amplitudes; flagged: {', '.join(check.flagged) or 'none'})")
    per = []
    for m in data:
        t, verdict = _median(lambda m=m: assess(m), 5)
        per.append(t)
        print(f"  quick look {m.name:26s} {t * 1e3:6.0f} ms  {verdict.verdict:8s} {verdict.reason}")
    worst = max(per)
    print(f"quick look per manoeuvre: median {statistics.median(per) * 1e3:.0f} ms, worst {worst * 1e3:.0f} ms "
          f"(median of 5 each); {'PASS' if worst < 1.0 else 'FAIL'} (< 1 s)")
    return 0 if ok and worst < 1.0 else 1


if __name__ == "__main__":
    sys.exit(main())
