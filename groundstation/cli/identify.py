"""``hapgs identify``, ``hapgs table6``, ``hapgs identifiability``: the sysid room on the command line.

Usage::

    hapgs identify SOURCE... [--free a_4_4,b_4_2,...|--free table6]
                   [--start linear|initial|estimated|FILE.json] [--manoeuvres ID,...]
                   [--method fem|oe] [--no-amplitude-check] [--qbar-terms r|p,r]
                   [--level cg|sensor] [--hold zoh-end|zoh|foh] [--verdicts] [--json] [--out DIR]
    hapgs table6 [--out DIR] [--seed S] [--variants paper,qbar,sensor,sweeps,asymmetry] [--method fem|oe]
                 [--no-amplitude-check] [--recording FILE.mcap] [--json]
    hapgs identifiability ID [ID ...] | --card first-flight [--sweeps] [--json]

``identify`` estimates state-space elements from recordings (``.mcap``; manoeuvres found from
their events) or folders of ``hapgs export`` CSV slices by maximum likelihood — the
filter-error method (process noise for the turbulence; default) or output error
(``--method oe``) — starting from the SITL's model with the free elements at the ``--start``
column, then checks every element for amplitude dependence where an input was flown at two
amplitudes (``--no-amplitude-check`` skips it). ``--qbar-terms r`` gives the yaw-moment row
(``p,r``: also the roll row) the second-order dynamic-pressure terms (ΔV/V₀)·(β, p, r, ξ, ζ) as
measured pseudo-inputs with free elements (``sysid.qbar``; V₀ the SITL's trim). ``--json``
prints ``{"parameters": [{"name", "start", "estimate", "std", "relative_error", ...}],
"fit": {...}, "iterations": N, "converged": bool}``; ``--out`` writes ``table.csv``,
``table.md`` and the plots; ``--verdicts`` adds the quick-look verdict of every manoeuvre.
``table6`` flies the paper's section 6.2 card in the lockstep SITL (or reads ``--recording``),
identifies the 20 Table 6 elements (``--method`` as for identify) and prints the table beside
the paper's. ``identifiability``
rehearses manoeuvres and prints the Cramér-Rao bounds they would give, before flying them.
Mistakes (unknown element, missing file or channel, NaNs, a slice too short) print one line
``hapgs: error: ...`` and exit with code 2; a fit that does not converge or an element the
data cannot identify is reported in the table, not as an error.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

__all__ = ["register", "start_values"]

_START_CHOICES = ("linear", "initial", "estimated")


def _free_names(text: str) -> list[str]:
    from sysid.structure import TABLE6_SET, table6_names

    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise ValueError("--free: name at least one element (e.g. a_4_4,b_4_2) or 'table6'")
    out: list[str] = []
    for n in names:
        out += list(table6_names()) if n.lower() == TABLE6_SET else [n.lower()]
    return list(dict.fromkeys(out))


def start_values(spec: str, free: list[str]) -> dict[str, float]:
    """Start values of the free elements for ``--start``.

    Parameters
    ----------
    spec : str
        ``linear`` / ``estimated`` (the paper's Table 6 columns), ``initial`` (its falsified
        start), or a JSON file: ``{"a_4_4": -14.3, ...}`` or the ``--json`` output of an
        earlier ``hapgs identify`` (its estimates).
    free : list of str
        The free elements; those a column or file does not name keep the SITL model's value.
    """
    from sim_bridge.model.params import TABLE6

    from sysid.paper import initial_values

    if spec in ("linear", "estimated"):
        column = 0 if spec == "linear" else 1
        return {n: TABLE6[n][column] for n in free if n in TABLE6}
    if spec == "initial":
        init = initial_values()
        return {n: init[n] for n in free if n in init}
    path = Path(spec)
    if not path.is_file():
        raise FileNotFoundError(f"--start {spec}: neither {', '.join(_START_CHOICES)} nor an existing JSON file")
    try:
        doc = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"--start {path}: not JSON ({exc})") from exc
    if isinstance(doc, dict) and isinstance(doc.get("parameters"), list):
        doc = {p.get("name"): p.get("estimate") for p in doc["parameters"] if isinstance(p, dict)}
    if not isinstance(doc, dict):
        raise ValueError(f"--start {path}: expected an object of element values or an identify --json output")
    values = {}
    for name, value in doc.items():
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
            raise ValueError(f"--start {path}: {name} = {value!r} is not a finite number")
        values[str(name).lower()] = float(value)
    return values


def _qbar_terms(text: str | None):
    """``--qbar-terms r`` / ``p,r`` → the SITL's DynamicPressureTerms, or None."""
    if not text:
        return None
    from sysid.qbar import sitl_terms

    rows = [r.strip() for r in text.split(",") if r.strip()]
    allowed = ("p", "r")  # the lateral moment rows: the factors are the lateral quantities
    bad = [r for r in rows if r not in allowed]
    if not rows or bad:
        raise ValueError(f"--qbar-terms: rows are comma-separated moment states out of {', '.join(allowed)} "
                         f"(e.g. 'r' or 'p,r'), got {text!r}")
    return sitl_terms(rows=tuple(dict.fromkeys(rows)))


def _number(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _handle_identify(args: argparse.Namespace) -> int:
    from sysid.amplitude import amplitude_check, apply_amplitude_check
    from sysid.errors import DataError
    from sysid.estimate import EstimationOptions, estimate
    from sysid.quicklook import assess
    from sysid.report import format_table, plot_fits, table6_rows, write_table
    from sysid.sources import load_manoeuvres
    from sysid.structure import sitl_structure

    free = _free_names(args.free)
    base = sitl_structure("sitl")
    for name in free:
        base.locate(name)  # ParameterNameError (a ValueError) names the bad one before any reading
    terms = _qbar_terms(args.qbar_terms)
    start = base.with_values(start_values(args.start, free))
    ids = [m.strip() for m in args.manoeuvres.split(",") if m.strip()] if args.manoeuvres else None
    data = load_manoeuvres(args.sources, manoeuvre_ids=ids, level=args.level)
    if not data:
        raise DataError("no manoeuvres in the sources")
    if terms is not None:
        from sysid.qbar import with_terms

        start, data, free = with_terms(start, data, free, terms)
    options = EstimationOptions(hold=args.hold, method=args.method)
    est = estimate(start, data, free, options=options)
    if args.amplitude_check:
        est = apply_amplitude_check(est, amplitude_check(est.structure, data, free, options=options, full=est))
    verdicts = [assess(m) for m in data] if args.verdicts else []
    rows = table6_rows(est)
    if args.out:
        out = Path(args.out)
        write_table(rows, out, stem="table")
        plot_fits(est, out, title="hapgs identify")
        (out / "estimate.json").write_text(json.dumps(_json(est, verdicts), indent=2, allow_nan=False))
    if args.json:
        json.dump(_json(est, verdicts), sys.stdout, indent=2, allow_nan=False)
        sys.stdout.write("\n")
        return 0
    print(format_table(rows, paper=False))
    method = "filter error" if est.method == "fem" else "output error"
    checked = "amplitude-checked" if est.amplitude_checked else "no amplitude check"
    print(f"{est.message}; {method}, {len(data)} manoeuvres ({args.level} level), {checked}; "
          "σ corrected for coloured residuals")
    for q in est.process_noise:
        print(f"  process noise on {q.state}: {q.estimate:.3g} ± {q.std:.2g} per √s")
    for f in est.fits:
        innov = f"  innovation rms {f.innovation_std:.3g}" if f.innovation_std is not None else ""
        print(f"  {f.output:6s} Theil {f.theil:.3f}  R² {f.r2:.3f}  residual rms {f.rms:.3g}{innov}")
    for v in verdicts:
        print(f"  {v.manoeuvre_id:26s} {v.verdict:9s} {v.reason}")
    if args.out:
        print(f"wrote {Path(args.out) / 'table.csv'}, table.md, estimate.json and the plots")
    return 0


def _json(est, verdicts) -> dict:
    doc = est.to_dict()
    if verdicts:
        doc["verdicts"] = [v.to_dict() for v in verdicts]
    return doc


def _handle_table6(args: argparse.Namespace) -> int:
    from sysid.report import format_table, plot_fits, sitl_truth, table6_rows, write_table
    from sysid.reproduce import reproduce

    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    out = Path(args.out)
    if args.recording is None and (out / "flight.mcap").exists():
        raise ValueError(f"{out / 'flight.mcap'} exists already; choose an empty --out or pass --recording")
    result = reproduce(out, variants=variants, seed=args.seed, settle_s=args.settle_s,
                       recording=args.recording, method=args.method, check_amplitude=args.amplitude_check,
                       progress=(lambda line: print(line, file=sys.stderr)))
    truth = sitl_truth()
    doc = {"recording": str(result.recording), "method": result.method, "timings_s": result.timings_s,
           "variants": {}}
    for label, est in result.estimates.items():
        rows = table6_rows(est, truth=truth)
        write_table(rows, out, stem=f"table6_{label}")
        plot_fits(est, out / f"plots_{label}", title=f"section 6.2, {label}")
        doc["variants"][label] = {"converged": est.converged, "iterations": est.iterations,
                                  "amplitude_checked": est.amplitude_checked, "rows": rows,
                                  "estimate": est.to_dict()}
        if not args.json:
            print(f"\n== Table 6, {label} ({len(est.manoeuvres)} manoeuvres, {est.method}, {est.message}) ==")
            print(format_table(rows, paper=(label in ("paper", "qbar"))))
    doc["verdicts"] = [v.to_dict() for v in result.verdicts]
    if args.json:
        json.dump(doc, sys.stdout, indent=2, allow_nan=False)
        sys.stdout.write("\n")
    else:
        print("\nquick-look verdicts:")
        for v in result.verdicts:
            print(f"  {v.manoeuvre_id:26s} {v.verdict:9s} {v.reason}")
        print(f"tables and plots in {out}; timings {', '.join(f'{k} {v:.1f} s' for k, v in result.timings_s.items())}")
    return 0


def _handle_identifiability(args: argparse.Namespace) -> int:
    from sysid.design import predict_bounds, rehearsed_inputs
    from sysid.estimate import EstimationOptions
    from sysid.flight import FIRST_FLIGHT_CARD, SWEEP_ENTRIES
    from sysid.reproduce import SITL_HOLD
    from sysid.structure import sitl_structure

    ids = list(args.ids)
    if args.card:
        if args.card != "first-flight":
            raise LookupError(f"--card {args.card!r}: only the built-in 'first-flight' card is known here; "
                              "give catalogue ids instead")
        ids = list(FIRST_FLIGHT_CARD) + ids
    if args.sweeps:
        ids += list(SWEEP_ENTRIES)
    if not ids:
        raise ValueError("name manoeuvres (catalogue ids) or --card first-flight")
    free = _free_names(args.free)
    bounds = predict_bounds(sitl_structure("sitl"), rehearsed_inputs(ids, free_response_s=args.free_response_s),
                            free, options=EstimationOptions(hold=SITL_HOLD))
    if args.json:
        json.dump({"manoeuvres": ids, "bounds": [b.to_dict() for b in bounds]}, sys.stdout, indent=2,
                  allow_nan=False)
        sys.stdout.write("\n")
        return 0
    print(f"Cramér-Rao bounds of {len(ids)} rehearsed manoeuvres (residuals of light turbulence):")
    for b in bounds:
        rel = b.relative_std
        bound = f"σ {b.std:9.3g}  σ/|θ| {100 * rel:7.2f} %" if math.isfinite(rel) else f"σ {'inf':>9s}  {'':16s}"
        print(f"  {b.name:8s} {b.value:11.5g}  {bound}  " + ("ok" if b.identifiable else f"NOT IDENTIFIABLE: {b.note}"))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``hapgs identify``, ``hapgs table6`` and ``hapgs identifiability`` to the parser."""
    from sysid.estimate import METHODS as METHODS_CLI
    from sysid.simulate import HOLDS
    from sysid.sources import LEVELS

    p = subparsers.add_parser("identify", help="estimate model elements from recordings or export slices",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("sources", nargs="+", metavar="SOURCE", help=".mcap recording or folder of export CSV slices")
    p.add_argument("--free", default="table6", help="elements to estimate, comma-separated, or 'table6' (default)")
    p.add_argument("--start", default="linear",
                   help="start of the free elements: linear (default), initial, estimated, or FILE.json")
    p.add_argument("--manoeuvres", default=None, metavar="ID,...", help="only these flown manoeuvres")
    p.add_argument("--method", choices=METHODS_CLI, default="fem",
                   help="fem: filter error, process noise for turbulence (default); oe: output error")
    p.add_argument("--no-amplitude-check", dest="amplitude_check", action="store_false",
                   help="skip the check for amplitude-dependent (non-linear) elements")
    p.add_argument("--qbar-terms", default=None, metavar="ROWS", dest="qbar_terms",
                   help="add the dynamic-pressure terms (ΔV/V₀)·(β, p, r, ξ, ζ) to these moment rows: r, p,r ...")
    p.add_argument("--level", choices=LEVELS, default="cg", help="c.g. quantities (default) or sensor data")
    p.add_argument("--hold", choices=HOLDS, default="zoh-end",
                   help="input between samples (default zoh-end, the hapgs SITL's convention)")
    p.add_argument("--verdicts", action="store_true", help="also the quick-look verdict of every manoeuvre")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("--out", default=None, metavar="DIR", help="write table.csv, table.md, estimate.json and plots")
    p.set_defaults(handler=_handle_identify)

    t = subparsers.add_parser("table6", help="reproduce the paper's section 6.2 / Table 6 on the lockstep SITL")
    t.add_argument("--out", default="table6-out", metavar="DIR", help="folder for the recording, tables, plots")
    t.add_argument("--seed", type=int, default=1, help="turbulence and sensor seed (default 1)")
    t.add_argument("--variants", default="paper,qbar,sensor,sweeps,asymmetry",
                   help="comma-separated: paper, qbar, sensor, sweeps, asymmetry (default all)")
    t.add_argument("--settle-s", type=float, default=10.0, dest="settle_s", help="HOLD before each entry, s")
    t.add_argument("--recording", default=None, metavar="FILE.mcap", help="identify this recording, do not fly")
    t.add_argument("--method", choices=METHODS_CLI, default="fem",
                   help="fem: filter error (default); oe: output error, as the paper")
    t.add_argument("--no-amplitude-check", dest="amplitude_check", action="store_false",
                   help="skip the check for amplitude-dependent (non-linear) elements")
    t.add_argument("--json", action="store_true", help="print JSON")
    t.set_defaults(handler=_handle_table6)

    i = subparsers.add_parser("identifiability", help="Cramér-Rao bounds a card would give, from its rehearsal")
    i.add_argument("ids", nargs="*", metavar="ID", help="catalogue manoeuvre ids")
    i.add_argument("--card", default=None, help="fly the built-in card 'first-flight' first")
    i.add_argument("--sweeps", action="store_true", help="add the six frequency sweeps")
    i.add_argument("--free", default="table6", help="elements, comma-separated, or 'table6' (default)")
    i.add_argument("--free-response-s", type=float, default=8.0, dest="free_response_s",
                   help="free response after each input, s (default 8)")
    i.add_argument("--json", action="store_true", help="print JSON")
    i.set_defaults(handler=_handle_identifiability)
