"""``hapgs demo``: the one-command rehearsal flight (the README's main job)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

__all__ = ["register"]


def register(subparsers: argparse._SubParsersAction) -> None:
    demo = subparsers.add_parser(
        "demo",
        help="fly the first-flight card against the SITL through the service; write MCAP, .rrd, slices, plots",
        description="Starts the SITL and the service on loopback, flies the first-flight card of the paper's "
                    "section 6.2 through the real path (MAVLink FTP upload, autopilot verify, arm, start, "
                    "envelope watch, MCAP recording), then writes the export slices, one plot per manoeuvre "
                    "and a Rerun .rrd, and prints a summary table of peaks against limits with the service's "
                    "quick-look verdict of each run (adequate for identification, or repeat).",
    )
    demo.add_argument("--out", type=Path, default=None, metavar="DIR",
                      help="output folder (default: out/demo-YYYYmmdd-HHMMSS)")
    demo.add_argument("--card", default="first-flight", help="test card id to fly (default: first-flight)")
    demo.add_argument("--manoeuvre", action="append", default=[], metavar="ID",
                      help="fly this catalogue id instead of a card (repeatable)")
    demo.add_argument("--aircraft", metavar="NAME|FILE", default=None,
                      help="aircraft profile (default hap-alpha on the embedded SITL); an aircraft of another "
                           "autopilot (arduplane-sitl) needs --mavlink and flies its approved manoeuvres")
    demo.add_argument("--mavlink", metavar="CONNECTION", default=None,
                      help="fly the vehicle at CONNECTION instead of the embedded SITL (e.g. tcp:127.0.0.1:5763)")
    demo.add_argument("--rerun", nargs="+", metavar="MODE",
                      help="live Rerun view while flying: spawn | serve [PORT] | save FILE.rrd | connect URL")
    demo.set_defaults(handler=_demo)


def _demo(args: argparse.Namespace) -> int:
    from groundstation.demo import DemoError, format_summary, run_demo

    out = args.out or Path("out") / time.strftime("demo-%Y%m%d-%H%M%S")
    started = time.monotonic()
    try:
        result = run_demo(out, card_id=args.card, manoeuvre_ids=args.manoeuvre or None, rerun=args.rerun,
                          progress=lambda line: print(line, flush=True), aircraft=args.aircraft,
                          mavlink=args.mavlink)
    except DemoError as exc:
        print(f"hapgs: demo failed: {exc}", file=sys.stderr)
        return 1
    print()
    from groundstation.aircraft import load_profile

    profile = load_profile(args.aircraft)
    print(format_summary(result.outcomes, None if args.aircraft is None else profile.rules))
    print()
    print(f"recording   {result.recording}")
    print(f"rerun       {result.rrd}")
    print(f"slices      {result.export_dir}  (summary {result.summary_csv})")
    plots = [o.plot for o in result.outcomes if o.plot is not None]
    if plots:
        print(f"plots       {plots[0].parent} ({len(plots)} figures)")
    print(f"done in {time.monotonic() - started:.0f} s")
    failed = [o for o in result.outcomes if o.state != "completed"]
    return 1 if failed else 0
