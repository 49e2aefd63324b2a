"""``hapgs rehearse``: fly catalogue manoeuvres on the SITL model in lockstep, print peaks.

Usage::

    hapgs rehearse ID [ID ...] [--json] [--turbulence] [--seed S] [--settle-s T]
                      [--catalogue PATH | --aircraft NAME|FILE]

Each manoeuvre starts from trim (100 m, 10 m/s), is played sample-exact at 100 Hz (open
loop, trim + table) and trim is held ``--settle-s`` seconds afterwards. With ``--json`` the
output is a JSON list of objects ``{"id": ..., <peak keys>}`` (keys of
:data:`sim_bridge.rehearsal.PEAK_KEYS`); otherwise a readable table. Calm air unless
``--turbulence``. An unknown id raises ``UnknownManoeuvreError`` (a ``LookupError``):
one line on stderr, exit code 2. ``--aircraft`` takes the manoeuvres from that profile's
catalogue; the model is the project's SITL (HAP-alpha), so only a profile flown by it
(autopilot ``hapgs-sitl``) can be rehearsed: another aircraft is refused (exit 2).
"""

from __future__ import annotations

import argparse
import json
import sys

__all__ = ["register", "rehearse_ids"]

_COLUMNS = (
    ("v_tas_min_m_s", "Vmin m/s", "{:.2f}"),
    ("v_tas_max_m_s", "Vmax m/s", "{:.2f}"),
    ("alpha_max_deg", "dα° max", "{:.2f}"),
    ("beta_max_deg", "β° max", "{:.2f}"),
    ("p_max_deg_s", "p°/s", "{:.2f}"),
    ("q_max_deg_s", "q°/s", "{:.2f}"),
    ("r_max_deg_s", "r°/s", "{:.2f}"),
    ("phi_max_deg", "Φ° max", "{:.2f}"),
    ("theta_max_deg", "dΘ° max", "{:.2f}"),
    ("nz_min", "nz min", "{:.3f}"),
    ("nz_max", "nz max", "{:.3f}"),
    ("load_ratio_max", "load/tgt", "{:.3f}"),
)


def rehearse_ids(
    ids: list[str],
    *,
    turbulence: bool = False,
    seed: int = 0,
    settle_s: float = 10.0,
    catalogue_path: str | None = None,
    aircraft: str | None = None,
) -> list[dict[str, float | str]]:
    """Rehearse catalogue manoeuvres; return one ``{"id", <peaks>}`` dict per id, in order.

    All ids are looked up before the first flight, so a typo fails fast. ``aircraft`` names a
    profile (packaged name or file) whose catalogue to fly; it must be flown by the project's
    SITL (``AircraftProfileError`` otherwise).
    """
    from manoeuvre_lib import load_catalogue, render_table
    from sim_bridge.rehearsal import rehearse

    if aircraft is not None:
        from groundstation.aircraft import AircraftProfileError, load_profile

        profile = load_profile(aircraft)
        if profile.autopilot != "hapgs-sitl":
            raise AircraftProfileError(
                f"aircraft {profile.name!r} is flown by {profile.autopilot!r}: the rehearsal model is the project's "
                "SITL of HAP-alpha, which says nothing about that aircraft (fly it on its own SITL instead)",
                field="aircraft.autopilot")
        catalogue = profile.catalogue() if catalogue_path is None else load_catalogue(catalogue_path)
    else:
        catalogue = load_catalogue(catalogue_path)
    entries = [catalogue.get_entry(i) for i in ids]
    out: list[dict[str, float | str]] = []
    for manoeuvre_id, entry in zip(ids, entries):
        table = render_table(entry.spec, rate_hz=100.0)
        result = rehearse(table, turbulence=turbulence, seed=seed, settle_s=settle_s)
        row: dict[str, float | str] = {"id": manoeuvre_id}
        row.update({k: round(v, 6) for k, v in result.peaks.items()})
        out.append(row)
    return out


def _format_table(rows: list[dict[str, float | str]]) -> str:
    width = max([len("id")] + [len(str(r["id"])) for r in rows])
    head = "id".ljust(width) + "".join(f"{title:>10}" for _, title, _ in _COLUMNS)
    lines = [head, "-" * len(head)]
    for r in rows:
        cells = "".join(f"{fmt.format(r[key]):>10}" for key, _, fmt in _COLUMNS)
        lines.append(str(r["id"]).ljust(width) + cells)
    return "\n".join(lines)


def _handle(args: argparse.Namespace) -> int:
    if args.settle_s < 0:
        raise ValueError(f"--settle-s must be >= 0 s, got {args.settle_s}")
    rows = rehearse_ids(
        list(args.ids),
        turbulence=args.turbulence,
        seed=args.seed,
        settle_s=args.settle_s,
        catalogue_path=args.catalogue,
        aircraft=args.aircraft,
    )
    if args.json:
        json.dump(rows, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(_format_table(rows))
        print("(V absolute; dα, dΘ deviation from trim; others largest magnitude; "
              f"{'light turbulence, seed ' + str(args.seed) if args.turbulence else 'calm air'})")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``hapgs rehearse`` to the ``hapgs`` parser."""
    parser = subparsers.add_parser(
        "rehearse",
        help="fly catalogue manoeuvres on the SITL model and print the peaks",
        description=__doc__.split("\n\n")[0],
    )
    parser.add_argument("ids", nargs="+", metavar="ID", help="catalogue manoeuvre id(s)")
    parser.add_argument("--json", action="store_true", help="print a JSON list")
    parser.add_argument("--turbulence", action="store_true", help="light Dryden turbulence")
    parser.add_argument("--seed", type=int, default=0, help="turbulence seed (default 0)")
    parser.add_argument("--settle-s", type=float, default=10.0, dest="settle_s",
                        help="trim held after the table (s, default 10)")
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--catalogue", default=None, metavar="PATH",
                        help="catalogue TOML file (default: the packaged one)")
    source.add_argument("--aircraft", default=None, metavar="NAME|FILE",
                        help="fly this aircraft profile's catalogue (a profile of the project's SITL: hap-alpha)")
    parser.set_defaults(handler=_handle)
