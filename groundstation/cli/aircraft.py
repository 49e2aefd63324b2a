"""``hapgs aircraft``: the aircraft profiles (docs/aircraft.md).

Subcommands::

    hapgs aircraft list [--json]
    hapgs aircraft show NAME|FILE [--json]
    hapgs aircraft parameters NAME|FILE [--json]
    hapgs aircraft check FILE

``show`` prints the profile with its content hash and the state of its catalogue (how many
definitions are approved, which are not), ``parameters`` the ArduPilot Lua player's ``HPG_``
parameters the profile sets (``hapgs ardupilot configure`` writes them), ``check`` validates a
profile file (exit 0, or 2 with the field and the limit).
"""

from __future__ import annotations

import argparse
import json
from typing import Any

__all__ = ["register"]


def register(subparsers: Any) -> None:
    """Add ``aircraft`` and its subcommands."""
    parser = subparsers.add_parser("aircraft", help="aircraft profiles: envelope, mapping, modes, telemetry, catalogue",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="aircraft_command", metavar="SUBCOMMAND")
    sub.required = True
    p = sub.add_parser("list", help="the packaged profiles")
    p.add_argument("--json", action="store_true")
    p.set_defaults(handler=_list)
    p = sub.add_parser("show", help="one profile, its content hash and its catalogue's approvals")
    p.add_argument("profile", metavar="NAME|FILE")
    p.add_argument("--json", action="store_true")
    p.set_defaults(handler=_show)
    p = sub.add_parser("parameters", help="the ArduPilot Lua player's HPG_ parameters of a profile")
    p.add_argument("profile", metavar="NAME|FILE")
    p.add_argument("--json", action="store_true")
    p.set_defaults(handler=_parameters)
    p = sub.add_parser("check", help="validate a profile file and its catalogue")
    p.add_argument("profile", metavar="NAME|FILE")
    p.set_defaults(handler=_check)


def _summary(profile: Any) -> dict[str, Any]:
    catalogue = profile.catalogue()
    approved = [e.spec.id for e in catalogue.approved()]
    return {
        "name": profile.name, "label": profile.label, "autopilot": profile.autopilot,
        "content_hash": profile.content_hash,
        "catalogue": {"version": catalogue.version, "content_hash": catalogue.content_hash,
                      "manoeuvres": len(catalogue), "approved": approved,
                      "not_approved": [i for i in catalogue if i not in approved]},
    }


def _list(args: argparse.Namespace) -> int:
    from groundstation.aircraft import DEFAULT_PROFILE, load_profile, packaged_profiles

    rows = [_summary(load_profile(name)) for name in packaged_profiles()]
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for row in rows:
        default = " (default)" if row["name"] == DEFAULT_PROFILE else ""
        cat = row["catalogue"]
        print(f"{row['name']:<16} {row['autopilot']:<11} {len(cat['approved']):>2}/{cat['manoeuvres']} approved  "
              f"{row['label']}{default}")
    return 0


def _show(args: argparse.Namespace) -> int:
    from groundstation.aircraft import load_profile

    profile = load_profile(args.profile)
    summary = _summary(profile)
    if args.json:
        print(json.dumps({**summary, "profile": profile.to_dict()}, indent=2))
        return 0
    r = profile.rules
    print(f"{profile.name}: {profile.label}")
    print(f"  autopilot {profile.autopilot}; content_hash {profile.content_hash}")
    print(f"  envelope: V_S {r.v_s_m_s:g}, V_O {r.v_o_min_m_s:g} .. {r.v_o_max_m_s:g}, V_NE {r.v_ne_m_s:g} m/s; "
          f"bank {r.bank_limit_deg:g} deg; n_z {r.nz_min:g} .. {r.nz_max:g}; load ratio {r.load_ratio_limit:g}")
    limits = ", ".join(f"{s} {v:g}" for s, v in profile.surface_limits_deg.items())
    print(f"  surfaces: {limits} deg; rate limit {profile.rate_limit_deg_s:g} deg/s")
    for out in profile.outputs:
        rc = (f"; RC{out.rc_channel} {out.rc_trim:g} {out.rc_per_deg:+g} us/deg ({out.rc_min:g} .. {out.rc_max:g})"
              if out.rc_channel is not None else "")
        print(f"  {out.surface:<10} SERVO{out.servo} (function {out.function}) {out.pwm_trim:g} "
              f"{out.pwm_per_deg:+g} us/deg ({out.pwm_min:g} .. {out.pwm_max:g}){rc}")
    print(f"  start modes {', '.join(f'{n} ({m})' for m, n in profile.start_mode_table().items())}; "
          f"stream modes {', '.join(f'{n} ({m})' for m, n in profile.stream_mode_table().items())}")
    s = profile.sources
    print(f"  telemetry: V_TAS {' then '.join(s.v_tas)}; n_z {' then '.join(s.nz) or 'none'}; "
          f"loads {' then '.join(s.load_ratio) or 'none'}; surfaces {profile.surface_source}")
    if profile.message_rates_hz:
        print("  asks for " + ", ".join(f"{m} {hz:g} Hz" for m, hz in profile.message_rates_hz.items()))
    cat = summary["catalogue"]
    print(f"  catalogue {cat['version']} {cat['content_hash']}: {len(cat['approved'])} of {cat['manoeuvres']} approved")
    if cat["not_approved"]:
        print(f"    not approved (not flyable): {', '.join(cat['not_approved'])}")
    return 0


def _parameters(args: argparse.Namespace) -> int:
    from groundstation.aircraft import load_profile

    params = load_profile(args.profile).player_parameters()
    if args.json:
        print(json.dumps(params, indent=2))
    else:
        for name, value in params.items():
            print(f"{name:<14} {value:g}")
    return 0


def _check(args: argparse.Namespace) -> int:
    from groundstation.aircraft import load_profile

    profile = load_profile(args.profile)
    summary = _summary(profile)
    print(f"{args.profile}: valid aircraft profile {profile.name!r} ({profile.content_hash}); "
          f"{len(summary['catalogue']['approved'])} of {summary['catalogue']['manoeuvres']} manoeuvres approved")
    return 0
