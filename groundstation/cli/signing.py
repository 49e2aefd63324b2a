"""``hapgs signing``: MAVLink 2 signing keys, and setting one up on the vehicle.

Usage::

    hapgs signing keygen --key-file FILE
    hapgs signing setup  --mavlink CONNECTION --key-file FILE [--current-key-file OLD] [--timeout-s T]
    hapgs signing remove --mavlink CONNECTION --key-file FILE [--timeout-s T]

``keygen`` writes 32 random bytes as hex into a new file with mode 0600; it refuses to write
inside a git work tree (keep the key out of every repository) or over an existing file.
``setup`` sends SETUP_SIGNING with the key to the vehicle and waits until its heartbeat comes
signed with it; SETUP_SIGNING carries the key in plain text, so run it over a trusted link
(cable, USB, loopback), never over a radio. ``remove`` turns signing off on the vehicle (it
needs the current key). The key is never printed or logged: its fingerprint names it. Then run
``hapgs serve`` / ``hapgs record`` with ``--signing-key-file FILE``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["register", "key_outside_repositories"]


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``signing`` to the ``hapgs`` command line."""
    parser = subparsers.add_parser("signing", help="MAVLink 2 signing: keys and vehicle setup",
                                   description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="signing_command", metavar="ACTION")
    sub.required = True
    keygen = sub.add_parser("keygen", help="write a new random key file (mode 0600)")
    keygen.add_argument("--key-file", type=Path, required=True, metavar="FILE")
    keygen.set_defaults(handler=_keygen)
    for name, helptext in (("setup", "give the vehicle the key (SETUP_SIGNING) and confirm it signs with it"),
                           ("remove", "turn signing off on the vehicle (needs its current key)")):
        action = sub.add_parser(name, help=helptext)
        action.add_argument("--mavlink", required=True, metavar="CONNECTION",
                            help="a trusted link to the vehicle, e.g. udpout:127.0.0.1:14550 or /dev/ttyACM0")
        action.add_argument("--key-file", type=Path, required=True, metavar="FILE")
        if name == "setup":
            action.add_argument("--current-key-file", type=Path, default=None, metavar="FILE",
                                help="the key the vehicle holds now, if it already signs")
        action.add_argument("--timeout-s", type=float, default=10.0, metavar="T",
                            help="wait this long for the vehicle (default 10)")
        action.set_defaults(handler=_setup if name == "setup" else _remove)


def key_outside_repositories(path: Path) -> Path:
    """``path`` resolved, or ``ValueError`` if it lies inside a git work tree."""
    resolved = path.expanduser().resolve()
    for parent in resolved.parents:
        if (parent / ".git").exists():
            raise ValueError(f"key file {path}: inside the git work tree {parent}; keep signing keys out of "
                             f"every repository (e.g. ~/.config/hapgs/signing.key)")
    return resolved


def _load(path: Path) -> bytes:
    from protocol.signing import load_key_file

    return load_key_file(key_outside_repositories(path))


def _keygen(args: argparse.Namespace) -> int:
    from protocol.signing import generate_key, key_fingerprint, write_key_file

    target = key_outside_repositories(args.key_file)
    key = generate_key()
    write_key_file(target, key)
    print(f"hapgs signing: new key {key_fingerprint(key)} written to {target} (mode 0600)")
    return 0


def _open(args: argparse.Namespace):  # noqa: ANN202 - a MavlinkLink
    from groundstation.cli import UserError
    from telemetry.link import open_link
    from telemetry.link.transports import LinkError

    if not 0 < args.timeout_s <= 600:
        raise ValueError(f"--timeout-s {args.timeout_s:g}: must be > 0 and <= 600")
    try:
        return open_link(args.mavlink, heartbeat=True)
    except LinkError as exc:
        raise UserError(str(exc)) from exc


def _setup(args: argparse.Namespace) -> int:
    from groundstation.vehicle.signing import SigningSetupError, setup_signing

    key = _load(args.key_file)
    current = _load(args.current_key_file) if args.current_key_file is not None else None
    link = _open(args)
    try:
        fingerprint = setup_signing(link, key, current_key=current, timeout_s=args.timeout_s)
    except SigningSetupError as exc:
        print(f"hapgs: error: {exc}", file=sys.stderr)
        return 1
    finally:
        link.close()
    print(f"hapgs signing: vehicle 1/1 signs with key {fingerprint} and refuses unsigned commands; "
          f"use --signing-key-file {args.key_file} with hapgs serve / record")
    return 0


def _remove(args: argparse.Namespace) -> int:
    from groundstation.vehicle.signing import SigningSetupError, remove_signing

    key = _load(args.key_file)
    link = _open(args)
    try:
        remove_signing(link, key, timeout_s=args.timeout_s)
    except SigningSetupError as exc:
        print(f"hapgs: error: {exc}", file=sys.stderr)
        return 1
    finally:
        link.close()
    print("hapgs signing: vehicle 1/1 no longer signs; it accepts unsigned commands again")
    return 0
