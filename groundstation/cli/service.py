"""``hapgs serve`` and ``hapgs token``: run the ground-station service, manage its tokens."""

from __future__ import annotations

import argparse
import ipaddress
import logging
import re
import socket
import sys
from pathlib import Path

__all__ = ["register"]


def _loopback_or_any(host: str) -> str:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        if host != "localhost":
            raise argparse.ArgumentTypeError(f"--host must be an IP address or localhost, got {host!r}") from None
    return host


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--port must be an integer, got {text!r}") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"--port must be in 0..65535, got {port}")
    return port


def _vehicle_id(text: str) -> tuple[int, int]:
    parts = text.replace(":", "/").split("/")
    try:
        system_id, component_id = (int(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--vehicle-id must be SYSID/COMPID, e.g. 1/1, got {text!r}") from None
    for name, value in (("system id", system_id), ("component id", component_id)):
        if not 1 <= value <= 255:
            raise argparse.ArgumentTypeError(f"--vehicle-id {text}: the {name} {value} is outside 1..255")
    return system_id, component_id


def register(subparsers: argparse._SubParsersAction) -> None:
    serve = subparsers.add_parser("serve", help="run the ground-station service (API, live stream, console)")
    serve.add_argument("--mavlink", metavar="CONNECTION",
                       help="vehicle connection (e.g. udpin:0.0.0.0:14550, tcp:127.0.0.1:5760, /dev/ttyACM0); "
                            "default: start the SITL on loopback and connect to it; 'none' = no vehicle")
    serve.add_argument("--data", type=Path, default=Path("hapgs-data"), metavar="DIR",
                       help="state (SQLite) and recordings (MCAP) directory (default: ./hapgs-data)")
    serve.add_argument("--host", type=_loopback_or_any, default="127.0.0.1")
    serve.add_argument("--port", type=_port, default=8000)
    serve.add_argument("--envelope-rules", type=Path, metavar="FILE",
                       help="JSON or TOML file of envelope rules (docs/envelope.md names), over the aircraft profile's "
                            "(hap-alpha: Table 4 / sec. 4.1)")
    serve.add_argument("--cors-origin", action="append", default=[], metavar="ORIGIN",
                       help="allow this browser origin for CORS and the live WebSocket (repeatable); "
                            "by default only the service's own origin")
    serve.add_argument("--vehicle-id", type=_vehicle_id, default=None, metavar="SYSID/COMPID",
                       help="the vehicle's MAVLink system/component id (e.g. 1/1); default: pinned from its first "
                            "heartbeat. Everybody else is counted and ignored")
    serve.add_argument("--signing-key-file", type=Path, default=None, metavar="FILE",
                       help="MAVLink 2 signing key (hapgs signing keygen / setup): sign everything sent to the "
                            "vehicle, refuse unsigned vehicle traffic; the embedded SITL starts with the same key")
    from ._common import add_aircraft_argument, add_identity_arguments

    add_aircraft_argument(serve)
    serve.add_argument("--forward", action="append", default=[], metavar="CONNECTION",
                       help="relay the vehicle's stream to another ground station and its traffic back "
                            "(e.g. udpout:127.0.0.1:14550 for QGroundControl / Mission Planner; repeatable)")
    add_identity_arguments(serve)
    serve.set_defaults(handler=_serve)

    token = subparsers.add_parser("token", help="manage API bearer tokens")
    token_sub = token.add_subparsers(dest="token_command", metavar="ACTION")
    token_sub.required = True
    create = token_sub.add_parser("create", help="create a token and print it once")
    create.add_argument("--role", required=True, choices=["viewer", "engineer", "approver", "director"])
    create.add_argument("--name", required=True,
                        help="the person who holds it; names are compared case-insensitively (NFKC, case-folded), "
                             "so one person keeps one identity across tokens")
    create.add_argument("--data", type=Path, default=Path("hapgs-data"), metavar="DIR")
    create.set_defaults(handler=_token_create)
    listing = token_sub.add_parser("list", help="list tokens (never their secrets)")
    listing.add_argument("--data", type=Path, default=Path("hapgs-data"), metavar="DIR")
    listing.set_defaults(handler=_token_list)
    revoke = token_sub.add_parser("revoke", help="revoke a token by its id")
    revoke.add_argument("token_id", type=int)
    revoke.add_argument("--data", type=Path, default=Path("hapgs-data"), metavar="DIR")
    revoke.set_defaults(handler=_token_revoke)


def _store(data: Path):
    from groundstation.app.db import Database
    from groundstation.app.services.tokens import TokenStore

    db = Database(data / "hapgs.sqlite3")
    return db, TokenStore(db)


def _token_create(args: argparse.Namespace) -> int:
    db, store = _store(args.data)
    try:
        issued = store.issue(args.name, args.role)
    finally:
        db.close()
    print(issued.token)
    person = issued.person
    who = f"new person {person.id}" if issued.new_person else \
        f"person {person.id}, known already{'' if person.name == args.name else f' (as {person.name!r})'}"
    print(f"# {args.role} token for {person.name!r} ({who}); stored hashed in {args.data / 'hapgs.sqlite3'}, "
          "shown only now", file=sys.stderr)
    return 0


def _token_list(args: argparse.Namespace) -> int:
    db, store = _store(args.data)
    try:
        for row in store.list():
            state = f"revoked {row.revoked_at}" if row.revoked_at else "active"
            print(f"{row.id}\t{row.role}\t{row.name}\t{row.created_at}\t{state}\tperson {row.person_id}")
    finally:
        db.close()
    return 0


def _token_revoke(args: argparse.Namespace) -> int:
    db, store = _store(args.data)
    try:
        store.revoke(args.token_id)
    finally:
        db.close()
    print(f"token {args.token_id} revoked")
    return 0


class RedactTokens(logging.Filter):
    """Blank ``token=...`` query values in log records (the live WebSocket carries the token there)."""

    _pattern = re.compile(r"(token=)[^&\s\"']+")

    def filter(self, record: logging.LogRecord) -> bool:
        if record.args:
            record.args = tuple(self._pattern.sub(r"\1***", a) if isinstance(a, str) else a for a in record.args)
        if isinstance(record.msg, str):
            record.msg = self._pattern.sub(r"\1***", record.msg)
        return True


def _serve(args: argparse.Namespace) -> int:
    import uvicorn

    from groundstation.app.core.config import Settings
    from groundstation.app.main import create_app

    mavlink = args.mavlink
    if mavlink is None:
        mode, mavlink = "embedded", None
    elif mavlink.lower() == "none":
        mode, mavlink = "off", None
    else:
        mode = "connect"
        from telemetry.link.transports import parse_connection

        parse_connection(mavlink)  # refuse a bad connection string with one line, before anything starts
    vehicle_id = args.vehicle_id or (None, None)
    signing_key_file = None
    if args.signing_key_file is not None:
        from groundstation.cli.signing import key_outside_repositories

        signing_key_file = key_outside_repositories(args.signing_key_file)
    from telemetry.link.transports import parse_connection

    from ._common import link_identity, warn_identity

    for target in args.forward:
        parse_connection(target)  # a bad --forward is one line too
    if args.forward and mode == "off":
        raise ValueError("--forward relays the vehicle link: it needs a vehicle (not --mavlink none)")
    warn_identity(args)
    settings = Settings(data_dir=args.data, vehicle_mode=mode, mavlink=mavlink, cors_origins=tuple(args.cors_origin),
                        envelope_rules_path=args.envelope_rules, vehicle_system_id=vehicle_id[0],
                        vehicle_component_id=vehicle_id[1], signing_key_file=signing_key_file,
                        aircraft=args.aircraft, forward=tuple(args.forward), link_options=link_identity(args))
    profile = settings.aircraft_profile()  # a bad profile is one line (the field and the limit)
    if mode == "embedded" and profile.autopilot != "hapgs-sitl":
        raise ValueError(f"--aircraft {profile.name}: the embedded SITL flies HAP-alpha (autopilot hapgs-sitl), "
                         f"not this {profile.autopilot} aircraft; connect to it with --mavlink CONNECTION")
    settings.envelope_rules()  # refuse a bad rules file with one line, before anything starts
    settings.signing_key()  # and a bad signing key file
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    for name in ("uvicorn.access", "uvicorn.error"):
        logging.getLogger(name).addFilter(RedactTokens())
    db, store = _store(args.data)
    try:
        if not [t for t in store.list() if t.revoked_at is None]:
            print(f"hapgs: no API tokens yet; create one with: hapgs token create --role director --name YOU "
                  f"--data {args.data}", file=sys.stderr)
    finally:
        db.close()
    app = create_app(settings)
    # bind first, so a port in use is one line and --port 0 prints the port the OS chose
    family = socket.AF_INET6 if ":" in args.host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((args.host, args.port))
    except OSError as exc:
        sock.close()
        raise ValueError(f"--port {args.port} on {args.host} cannot be bound: {exc.strerror or exc}") from exc
    port = sock.getsockname()[1]
    forwarding = f", forwarding to {', '.join(args.forward)}" if args.forward else ""
    print(f"hapgs: serving on http://{args.host}:{port}/ (API /api/v1, data {args.data}, vehicle {mode}"
          f"{' ' + mavlink if mavlink else ''}, aircraft {profile.name}{forwarding})", file=sys.stderr, flush=True)
    from groundstation.app.fastlane import FastLaneH11Protocol

    config = uvicorn.Config(app, log_level="info", ws="websockets-sansio" if _has_sansio() else "auto",
                            http=FastLaneH11Protocol)
    try:
        uvicorn.Server(config).run(sockets=[sock])
    finally:
        sock.close()
    return 0


def _has_sansio() -> bool:
    try:
        import uvicorn.protocols.websockets.websockets_sansio_impl  # noqa: F401
    except ImportError:
        return False
    return True
