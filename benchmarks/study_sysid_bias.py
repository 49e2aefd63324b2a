"""Study: where the first-flight card's deterministic estimation bias comes from (docs/sysid.md).

Run: ``python benchmarks/study_sysid_bias.py [VARIANT ...]`` (all variants by default; each
takes 2-6 min on the 2-core machine).

The card is flown on the non-linear SITL model **without turbulence and without sensor noise**,
so whatever separates an estimate from the SITL's trim linearisation is a property of the model
and the card, not chance. Output error, the 20 Table 6 elements from the paper's ±50 % start.
Each variant switches one non-linearity of ``sim_bridge.model.dynamics`` off (in this process
only) or scales the card's inputs:

- ``as-flown``: the SITL as it is;
- ``small``: every input at 0.1 of its amplitude (a linear model's estimate cannot depend on it);
- ``no-gyro``: the gyroscopic terms (I_y − I_z)/I_x q r ... set to zero;
- ``no-htp-saturation``: δ_eff = δ instead of 6° tanh(δ/6°);
- ``no-htp-saturation-fixed-qbar``: also the moments not scaled with q̄/q̄₀ and V₀/V.

Prints, per variant and element, the estimate, the true value and their difference in percent.
"""

from __future__ import annotations

import argparse
import inspect
import sys
import textwrap
import time
import types
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))


def _fixed_dynamic_pressure(dynamics) -> None:
    """Replace the instance's ``deriv`` by one whose moment scales kq, kqv are 1 (forces unchanged)."""
    from sim_bridge.model import dynamics as module

    source = textwrap.dedent(inspect.getsource(module.Dynamics.deriv))
    patched = source.replace("kq = qbar / self.qbar0", "kq = 1.0").replace("kqv = kq * self.v0 / vv", "kqv = 1.0")
    if patched.count("= 1.0\n") < 2:  # the model changed: say so instead of measuring nothing
        raise RuntimeError("sim_bridge.model.dynamics.Dynamics.deriv no longer has the q̄ scaling lines")
    namespace = dict(vars(module))
    exec(compile(patched, module.__file__, "exec"), namespace)  # noqa: S102 - a study, in-process only
    dynamics.deriv = types.MethodType(namespace["deriv"], dynamics)


def _no_gyro(dynamics) -> None:
    dynamics.gyro_p = dynamics.gyro_q = dynamics.gyro_r = 0.0


def _no_saturation(dynamics) -> None:
    dynamics.de_sat = 0.0


VARIANTS = {
    "as-flown": ((), 1.0),
    "small": ((), 0.1),
    "no-gyro": ((_no_gyro,), 1.0),
    "no-htp-saturation": ((_no_saturation,), 1.0),
    "no-htp-saturation-fixed-qbar": ((_no_saturation, _fixed_dynamic_pressure), 1.0),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("variants", nargs="*", metavar="VARIANT",
                        help=f"variants to run, of {', '.join(VARIANTS)} (default: all)")
    args = parser.parse_args(argv)
    unknown = [v for v in args.variants if v not in VARIANTS]
    if unknown:
        parser.error(f"unknown variant {unknown[0]!r}; choose from {', '.join(VARIANTS)}")
    args.variants = args.variants or list(VARIANTS)
    from threadpoolctl import threadpool_limits

    from bench_sysid import fly_on_the_model
    from sim_bridge.model.linearise import linearise_sitl
    from sysid import EstimationOptions, estimate, initial_values, sitl_structure, table6_names
    from sysid.reproduce import SITL_HOLD

    matrices = dict(zip("abcd", linearise_sitl()))

    def true_value(name: str) -> float:
        kind, i, j = name.split("_")
        return float(matrices[kind][int(i) - 1, int(j) - 1])

    start = sitl_structure("sitl").with_values(initial_values())
    for name in args.variants:
        patches, scale = VARIANTS[name]
        t0 = time.perf_counter()
        data = fly_on_the_model(turbulence=False, sensor_noise=False, scale=scale, patches=patches)
        with threadpool_limits(limits=1, user_api="blas"):
            est = estimate(start, data, table6_names(), options=EstimationOptions(hold=SITL_HOLD, method="oe"))
        print(f"== {name} (inputs x{scale:g}; {time.perf_counter() - t0:.0f} s; {est.message})")
        for p in est.parameters:
            truth = true_value(p.name)
            print(f"  {p.name:7s} estimate {p.estimate:11.5g}  true {truth:11.5g}  "
                  f"{100.0 * (p.estimate - truth) / abs(truth):+8.2f} %")
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
