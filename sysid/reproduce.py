"""Section 6.2 of the paper, reproduced end to end on the SITL (a shell; ``hapgs table6``).

Fly the first-flight card (both 13211s both ways, both 121s, both rudder doublets both ways) in
the lockstep SITL with light turbulence, record it to MCAP through the project's recorder,
read the manoeuvres back from the recording, start from the paper's "Initial mod. value"
column (the ±50 % falsified elements) and estimate the 20 Table 6 elements — by the
filter-error method (process noise for the turbulence, the default) or by output error as
the paper did — then run the amplitude check (:mod:`sysid.amplitude`) on them.
Beyond the paper, each as its own estimate beside it:

``sensor``     the same flight from the instruments (five-hole probe 4 m right, IMU 2 m ahead)
               with the kinematic corrections to the c.g.;
``qbar``       the paper's card and elements, the model given the yaw moment's second-order
               dynamic-pressure terms (ΔV/V₀)·(β, p, r, ξ, ζ) as measured pseudo-inputs
               (:mod:`sysid.qbar`): 5 more free elements, the 20 keep their meaning;
``sweeps``     the card plus the six frequency sweeps (flown after it in the same recording);
``asymmetry``  the first and the second direction of each manoeuvre pair estimated apart.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from .amplitude import AmplitudeCheck, amplitude_check, apply_amplitude_check
from .estimate import Estimate, EstimationOptions, estimate
from .flight import FIRST_FLIGHT_CARD, SWEEP_ENTRIES, FlightReport, fly_card
from .paper import initial_values
from .qbar import sitl_terms, with_terms
from .quicklook import Verdict, assess
from .sources import load_manoeuvres
from .structure import sitl_structure, table6_names

__all__ = ["Reproduction", "reproduce", "VARIANTS", "FIRST_DIRECTION", "SECOND_DIRECTION"]

VARIANTS = ("paper", "qbar", "sensor", "sweeps", "asymmetry")
FIRST_DIRECTION = tuple(m for m in FIRST_FLIGHT_CARD if m.endswith(("-up", "-left")))
SECOND_DIRECTION = tuple(m for m in FIRST_FLIGHT_CARD if m.endswith(("-down", "-right")))
#: the SITL publishes the surface position the last step flew with (sysid.simulate, "zoh-end")
SITL_HOLD = "zoh-end"


@dataclass(frozen=True, eq=False)
class Reproduction:
    """The recording, the estimates by variant, the quick-look verdicts, the timings (s).

    ``checks`` holds the amplitude check of each variant it ran on (the asymmetry halves are
    not checked); its flags are already applied to ``estimates``.
    """

    recording: Path
    flight: FlightReport
    estimates: dict[str, Estimate]
    verdicts: tuple[Verdict, ...]
    timings_s: dict[str, float] = field(default_factory=dict)
    method: str = "fem"
    checks: dict[str, AmplitudeCheck] = field(default_factory=dict)


def reproduce(out_dir: str | Path, *, variants: Sequence[str] = ("paper",), seed: int = 1, turbulence: bool = True,
              settle_s: float = 10.0, free_response_s: float = 8.0, recording: str | Path | None = None,
              method: str = "fem", check_amplitude: bool = True,
              progress: Callable[[str], None] | None = None) -> Reproduction:
    """Fly (or reuse) the section 6.2 flight and identify the Table 6 elements.

    Parameters
    ----------
    out_dir : path
        Where ``flight.mcap`` goes (created).
    variants : sequence of str
        Any of :data:`VARIANTS`; ``"paper"`` is the paper's run at the c.g.
    seed : int
        Turbulence and sensor-noise seed of the SITL.
    turbulence : bool
        Light Dryden turbulence (the paper's "slight wind turbulence").
    settle_s, free_response_s : float
        HOLD before each entry, open-loop free response after each input, s.
    recording : path, optional
        Identify this existing recording instead of flying a new one.
    method : {"fem", "oe"}
        Filter error (default) or output error (:data:`sysid.estimate.METHODS`).
    check_amplitude : bool
        Run the amplitude check on the paper, qbar, sensor and sweeps variants.
    progress : callable, optional
        One line per step.
    """
    say = progress or (lambda _line: None)
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        raise ValueError(f"unknown variant(s) {', '.join(unknown)}; choose from {', '.join(VARIANTS)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    ids = list(FIRST_FLIGHT_CARD) + (list(SWEEP_ENTRIES) if "sweeps" in variants else [])
    t0 = time.monotonic()
    if recording is None:
        path = out / "flight.mcap"
        say(f"flying {len(ids)} manoeuvres in the lockstep SITL ({'light turbulence' if turbulence else 'calm air'}, "
            f"seed {seed}) -> {path}")
        flight = fly_card(ids, path, turbulence=turbulence, seed=seed, settle_s=settle_s,
                          free_response_s=free_response_s, progress=say)
    else:
        path = Path(recording)
        flight = FlightReport(path, (), 0.0, 0.0, 0, 0)
    timings["flight"] = time.monotonic() - t0
    start = sitl_structure("sitl").with_values(initial_values())  # the SITL model, Table 6 falsified
    options = EstimationOptions(hold=SITL_HOLD, method=method)
    names = table6_names()
    estimates: dict[str, Estimate] = {}
    t0 = time.monotonic()
    cg_all = load_manoeuvres([path], level="cg")
    timings["read"] = time.monotonic() - t0
    card = [m for m in cg_all if m.name in FIRST_FLIGHT_CARD]
    verdicts = tuple(assess(m) for m in cg_all)
    runs: list[tuple[str, list]] = []
    if "paper" in variants:
        runs.append(("paper", card))
    if "qbar" in variants:
        runs.append(("qbar", card))
    if "sensor" in variants:
        sensor = [m for m in load_manoeuvres([path], level="sensor") if m.name in FIRST_FLIGHT_CARD]
        runs.append(("sensor", sensor))
    if "sweeps" in variants:
        runs.append(("sweeps", cg_all))
    if "asymmetry" in variants:
        runs.append(("first-direction", [m for m in card if m.name in FIRST_DIRECTION]))
        runs.append(("second-direction", [m for m in card if m.name in SECOND_DIRECTION]))
    checks: dict[str, AmplitudeCheck] = {}
    terms = sitl_terms()
    for label, data in runs:
        model, free = start, list(names)
        if label == "qbar":
            model, data, free = with_terms(start, data, free, terms)
        say(f"estimating the 20 Table 6 elements ({method}): {label} ({len(data)} manoeuvres"
            + (f", {len(free) - len(names)} dynamic-pressure terms" if label == "qbar" else "") + ")")
        t0 = time.monotonic()
        est = estimate(model, data, free, options=options)
        timings[f"estimate:{label}"] = time.monotonic() - t0
        say(f"  {est.message} ({timings[f'estimate:{label}']:.1f} s)")
        if check_amplitude and label in ("paper", "qbar", "sensor", "sweeps"):
            t0 = time.monotonic()
            checks[label] = amplitude_check(est.structure, data, free, options=options, full=est)
            est = apply_amplitude_check(est, checks[label])
            timings[f"amplitude:{label}"] = time.monotonic() - t0
            say(f"  amplitude check: {', '.join(checks[label].flagged) or 'nothing'} amplitude-dependent "
                f"({timings[f'amplitude:{label}']:.1f} s)")
        estimates[label] = est
    return Reproduction(path, flight, estimates, verdicts, timings, method, checks)
