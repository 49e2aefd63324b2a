"""``hapgs catalogue``: list, show, tabulate and plot the approved manoeuvres.

Subcommands::

    hapgs catalogue list [--json]
    hapgs catalogue show ID [--json]
    hapgs catalogue table ID [--rate HZ] [--ideal] [--file-format]
    hapgs catalogue plot ID -o FILE.png

``--catalogue PATH`` (before the subcommand) reads another catalogue file instead of the
packaged one; ``--aircraft NAME|FILE`` the catalogue of an aircraft profile (scaled or its own,
docs/aircraft.md). User mistakes (unknown id, bad rate, bad file) raise ``ValueError`` or
``LookupError`` subclasses, which the dispatcher prints as one line with exit code 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import functools
import logging
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from manoeuvre_lib import (
    DEFAULT_TABLE_RATE_HZ,
    Catalogue,
    CatalogueEntry,
    Manoeuvre,
    ManoeuvreDefinitionError,
    design,
    excitation_spectrum,
    load_catalogue,
    render_table,
    signal_properties,
)

__all__ = ["register", "write_catalogue_plots", "plot_manoeuvre"]

_log = logging.getLogger(__name__)
_PLOT_SUFFIXES = (".png", ".svg", ".pdf")


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``catalogue`` and its subcommands to the ``hapgs`` parser."""
    parser = subparsers.add_parser(
        "catalogue", help="the approved manoeuvre catalogue (Table 5)",
        description="List, show, tabulate and plot the approved system-identification manoeuvres.",
    )
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--catalogue", metavar="PATH", default=None,
                        help="catalogue TOML file (default: the packaged Table 5 catalogue)")
    source.add_argument("--aircraft", metavar="NAME|FILE", default=None,
                        help="the catalogue of this aircraft profile (hap-alpha, arduplane-sitl or a file)")
    commands = parser.add_subparsers(dest="catalogue_command", metavar="SUBCOMMAND")
    commands.required = True

    p = commands.add_parser("list", help="list every manoeuvre with its approval state")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(handler=_pipe_safe(_cmd_list))

    p = commands.add_parser("show", help="parameters, approval and signal properties of one manoeuvre")
    p.add_argument("id", metavar="ID")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("--rate", type=float, default=DEFAULT_TABLE_RATE_HZ, metavar="HZ",
                   help="sample rate for the properties (default %(default)g Hz)")
    p.set_defaults(handler=_pipe_safe(_cmd_show))

    p = commands.add_parser("table", help="the time-indexed table as CSV on stdout")
    p.add_argument("id", metavar="ID")
    p.add_argument("--rate", type=float, default=DEFAULT_TABLE_RATE_HZ, metavar="HZ",
                   help="row rate (default %(default)g Hz)")
    p.add_argument("--ideal", action="store_true", help="the ideal instead of the executed (rate-limited) signal")
    p.add_argument("--file-format", action="store_true",
                   help="print the complete upload file (# hapgs-table 1 header) instead of plain CSV")
    p.set_defaults(handler=_pipe_safe(_cmd_table))

    p = commands.add_parser("plot", help="plot ideal vs executed deflection, rate and spectrum")
    p.add_argument("id", metavar="ID")
    p.add_argument("-o", "--output", required=True, metavar="FILE.png", help="output image (.png, .svg or .pdf)")
    p.add_argument("--rate", type=float, default=DEFAULT_TABLE_RATE_HZ, metavar="HZ",
                   help="sample rate (default %(default)g Hz)")
    p.set_defaults(handler=_pipe_safe(_cmd_plot))


def _pipe_safe(handler: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """Exit quietly (code 1, no traceback) when the reader closes stdout early (``| head``)."""

    @functools.wraps(handler)
    def run(args: argparse.Namespace) -> int:
        try:
            code = handler(args)
            sys.stdout.flush()
            return code
        except BrokenPipeError:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())  # so the interpreter's final flush is silent
            return 1

    return run


def _catalogue(args: argparse.Namespace) -> Catalogue:
    if getattr(args, "aircraft", None):
        from groundstation.aircraft import load_profile

        return load_profile(args.aircraft).catalogue()
    return load_catalogue(args.catalogue)


def _approval_state(entry: CatalogueEntry) -> str:
    if entry.approval is None:
        return "none"
    return "approved" if entry.is_approved else "void (definition changed since approval)"


def _base_text(entry: CatalogueEntry) -> str:
    s = entry.spec
    if s.kind == "multistep":
        factors = f" factors {list(s.step_factors)}" if s.step_factors else ""
        return f"{s.pattern} x {s.base_duration_s:g} s{factors}"
    if s.kind == "sine":
        return f"{s.frequency_hz:g} Hz x {s.cycles}"
    return f"{s.f_start_hz:g}-{s.f_end_hz:g} Hz {s.sweep_duration_s:g} s"


def _cmd_list(args: argparse.Namespace) -> int:
    catalogue = _catalogue(args)
    if args.json:
        out = {
            "version": catalogue.version,
            "content_hash": catalogue.content_hash,
            "manoeuvres": [
                {**entry.to_dict(), "nominal_duration_s": entry.spec.nominal_duration_s}
                for entry in catalogue.values()
            ],
        }
        print(json.dumps(out, indent=2))
        return 0
    header = f"{'ID':<26} {'SURFACE':<11} {'KIND':<10} {'MAGNITUDE':>9}  {'BASE / FREQUENCY':<22} {'DIR':<6} {'DURATION':>8}  APPROVED"
    print(f"catalogue {catalogue.version}  {catalogue.content_hash}")
    print(header)
    for entry in catalogue.values():
        s = entry.spec
        print(
            f"{s.id:<26} {s.surface.value:<11} {s.kind:<10} {s.amplitude_deg:>7g} deg  {_base_text(entry):<22} "
            f"{s.direction:<6} {s.nominal_duration_s:>6g} s  {'yes' if entry.is_approved else 'NO'}"
        )
    return 0


def _show_data(entry: CatalogueEntry, manoeuvre: Manoeuvre) -> dict[str, Any]:
    return {
        **entry.to_dict(),
        "approval_state": _approval_state(entry),
        "rate_hz": manoeuvre.rate_hz,
        "nominal_duration_s": entry.spec.nominal_duration_s,
        "properties": {
            "ideal": dataclasses.asdict(signal_properties(manoeuvre.ideal)),
            "executed": dataclasses.asdict(signal_properties(manoeuvre.executed)),
        },
        "limiter_change": dataclasses.asdict(manoeuvre.limiter_change),
    }


def _cmd_show(args: argparse.Namespace) -> int:
    entry = _catalogue(args).get_entry(args.id)
    manoeuvre = design(entry.spec, rate_hz=args.rate)
    data = _show_data(entry, manoeuvre)
    if args.json:
        print(json.dumps(data, indent=2))
        return 0
    s = entry.spec
    lines = [f"{s.id}: {s.label}"]
    params = {k: v for k, v in s.to_dict().items() if v is not None and k not in ("id", "label")}
    lines.append("  definition: " + ", ".join(f"{k}={v}" for k, v in params.items()))
    lines.append(f"  first deflection: {'positive' if s.first_sign > 0 else 'negative'} (first {s.direction})")
    lines.append(f"  content_hash: {s.content_hash}")
    if entry.approval is None:
        lines.append("  approval: none")
    else:
        a = entry.approval
        lines.append(f"  approval: {_approval_state(entry)}")
        lines.append(f"    by {a.approved_by} at {a.approved_at}")
        lines.append(f"    basis: {a.basis}")
        lines.append(f"    approved hash: {a.content_hash}")
    ideal, executed = data["properties"]["ideal"], data["properties"]["executed"]
    lines.append(f"  properties at {manoeuvre.rate_hz:g} Hz (ideal / executed):")
    for key, unit in (("duration_s", "s"), ("net_area_deg_s", "deg s"), ("peak_deg", "deg"), ("peak_rate_deg_s", "deg/s")):
        lines.append(f"    {key:<16} {round(ideal[key], 4) + 0.0:>10.4f} / {round(executed[key], 4) + 0.0:>10.4f} {unit}")
    lines.append("  excitation (share of energy, executed):")
    lines.append("    " + "  ".join(f"{lo:g}-{hi:g} Hz {100 * share:.1f}%" for lo, hi, share in executed["band_energy"]))
    lc = manoeuvre.limiter_change
    lines.append(
        f"  rate limiter: {'changed' if lc.changed else 'unchanged'}; rms {lc.rms_difference_deg:.4f} deg, "
        f"max {lc.max_difference_deg:.4f} deg, {100 * lc.limited_fraction:.1f}% of samples"
    )
    print("\n".join(lines))
    return 0


def _cmd_table(args: argparse.Namespace) -> int:
    entry = _catalogue(args).get_entry(args.id)
    if not entry.is_approved:
        _log.warning("%s is not approved (%s); this table must not be flown", entry.spec.id, _approval_state(entry))
    table = render_table(entry.spec, rate_hz=args.rate, ideal=args.ideal)
    if args.file_format:
        sys.stdout.write(table.to_file_bytes().decode("utf-8"))
    else:
        sys.stdout.write(table.to_csv())
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    entry = _catalogue(args).get_entry(args.id)
    path = _check_output(args.output)  # before the slow part
    plot_manoeuvre(design(entry.spec, rate_hz=args.rate), path, approval_state=_approval_state(entry))
    print(path)
    return 0


def _tidy(value: float) -> float:
    """Round to the shown three decimals without printing '-0.000'."""
    return round(value, 3) + 0.0


def _check_output(path: str | Path) -> Path:
    path = Path(path)
    if path.suffix.lower() not in _PLOT_SUFFIXES:
        raise ManoeuvreDefinitionError(
            f"output = {str(path)!r}: the file name must end in {', '.join(_PLOT_SUFFIXES)}", field="output"
        )
    if not path.parent.is_dir():
        raise FileNotFoundError(f"output folder {str(path.parent)!r} does not exist")
    return path


def plot_manoeuvre(manoeuvre: Manoeuvre, path: str | Path, *, approval_state: str = "") -> Path:
    """Plot ideal vs executed deflection, rate and excitation spectrum into ``path``.

    Parameters
    ----------
    manoeuvre : Manoeuvre
    path : str or Path
        Output image; the suffix (.png, .svg, .pdf) picks the format. The folder must exist.
    approval_state : str
        Shown in the title.

    Returns
    -------
    Path
        ``path``.
    """
    path = _check_output(path)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    spec, ideal, executed = manoeuvre.spec, manoeuvre.ideal, manoeuvre.executed
    limit = spec.rate_limit_deg_s
    fig = Figure(figsize=(10, 9))
    FigureCanvasAgg(fig)
    ax_u, ax_rate, ax_spec = fig.subplots(3, 1)
    # a fixed layout: constrained layout would measure every tick label once more (2x slower)
    fig.subplots_adjust(left=0.09, right=0.98, top=0.91, bottom=0.06, hspace=0.42)
    title = f"{spec.id}: {spec.label}\n{spec.content_hash[:23]}…"
    if approval_state:
        title += f"  [{approval_state}]"
    fig.suptitle(title, fontsize=10)

    ax_u.plot(ideal.t_s, ideal.deflection_deg, label="ideal", color="tab:blue", drawstyle="steps-post", lw=1.0)
    ax_u.plot(executed.t_s, executed.deflection_deg, label="executed (rate-limited)", color="tab:orange", lw=1.2)
    ax_u.axhline(0.0, color="0.6", lw=0.6)
    ax_u.set_ylabel(f"{spec.surface.value} deflection about trim / deg")
    ax_u.set_xlabel("t / s")
    ax_u.legend(loc="upper right", fontsize=8)
    lc = manoeuvre.limiter_change
    ax_u.set_title(
        f"net area ideal {_tidy(lc.net_area_ideal_deg_s):+.3f} deg·s, "
        f"executed {_tidy(lc.net_area_executed_deg_s):+.3f} deg·s; "
        f"rms change {lc.rms_difference_deg:.3f} deg", fontsize=9,
    )

    t_mid = (ideal.t_s[1:] + ideal.t_s[:-1]) / 2.0
    rate_ideal = np.diff(ideal.deflection_deg) * ideal.rate_hz
    rate_exec = np.diff(executed.deflection_deg) * executed.rate_hz
    ax_rate.plot(t_mid, rate_ideal, label="ideal", color="tab:blue", lw=0.8)
    ax_rate.plot(t_mid, rate_exec, label="executed", color="tab:orange", lw=1.2)
    for sign in (1, -1):
        ax_rate.axhline(sign * limit, color="tab:red", ls="--", lw=0.8, label="rate limit" if sign > 0 else None)
    span = 1.6 * max(limit, float(np.max(np.abs(rate_exec))) if rate_exec.size else limit)
    ax_rate.set_ylim(-span, span)
    ax_rate.set_ylabel("rate / (deg/s)")
    ax_rate.set_xlabel("t / s" + (" (ideal jumps clipped)" if spec.kind == "multistep" else ""))
    ax_rate.legend(loc="upper right", fontsize=8)

    nyquist = ideal.rate_hz / 2.0
    f_top = min(nyquist, 30.0)
    peak_density = 0.0
    for signal, name, colour in ((ideal, "ideal", "tab:blue"), (executed, "executed", "tab:orange")):
        f, density = excitation_spectrum(signal)
        keep = np.flatnonzero((f > 0) & (f <= f_top))
        if keep.size > 4000:  # a screen's worth of points is enough
            keep = keep[np.unique(np.geomspace(1, keep.size, 4000).astype(int) - 1)]
        peak_density = max(peak_density, float(np.max(density[keep])))
        ax_spec.loglog(f[keep], density[keep], label=name, color=colour, lw=1.0)
    if peak_density > 0:
        ax_spec.set_ylim(peak_density * 1e-6, peak_density * 3.0)
    for lo, hi, share in signal_properties(executed).band_energy:
        if lo > 0:
            ax_spec.axvline(lo, color="0.8", lw=0.6)
        if lo < f_top and share >= 0.005:
            centre = np.sqrt(max(lo, 0.01) * min(hi, f_top))
            ax_spec.text(centre, 1.0, f"{100 * share:.0f}%", transform=ax_spec.get_xaxis_transform(),
                         ha="center", va="top", fontsize=7, color="0.3")
    ax_spec.set_xlim(0.01, f_top)
    ax_spec.set_xlabel("frequency / Hz (executed energy share per band)")
    ax_spec.set_ylabel("energy density / (deg² s/Hz)")
    ax_spec.legend(loc="lower left", fontsize=8)
    fig.savefig(path, dpi=110)
    return path


def write_catalogue_plots(out_dir: str | Path, *, catalogue: Catalogue | None = None) -> list[Path]:
    """Plot every catalogue manoeuvre into ``out_dir/<id>.png`` (folder created if missing).

    Parameters
    ----------
    out_dir : str or Path
        Output folder.
    catalogue : Catalogue, optional
        Default: the packaged catalogue.

    Returns
    -------
    list of Path
        The written images, in catalogue order.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    catalogue = catalogue if catalogue is not None else load_catalogue()
    written = []
    for entry in catalogue.values():
        manoeuvre = design(entry.spec)
        written.append(plot_manoeuvre(manoeuvre, out / f"{entry.spec.id}.png", approval_state=_approval_state(entry)))
    return written
