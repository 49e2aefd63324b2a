"""``hapgs upload`` and ``hapgs stream``: bench tests with a real autopilot.

``hapgs upload ID --mavlink CONNECTION [--remote-path PATH]``
    Render one approved catalogue manoeuvre, write it over MAVLink FTP and compare the
    autopilot's CRC32 with ours. Without ``--remote-path`` it goes to the player's slot path
    and the player is asked to LOAD/VERIFY it too; with ``--remote-path`` only the FTP upload
    and CRC check run, so any standard MAVLink FTP server (ArduPilot, PX4) will do.
``hapgs stream ID --mavlink CONNECTION --rc-map FILE [--dry-run]``
    Fly one approved manoeuvre in streaming mode (RC_CHANNELS_OVERRIDE or
    SET_ACTUATOR_CONTROL_TARGET), with the envelope watch on; ``--dry-run`` prints the plan
    and sends nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

__all__ = ["register", "NotApprovedError", "load_approved_table"]


class NotApprovedError(ValueError):
    """The catalogue entry is not approved, or was changed after its approval."""


def register(subparsers: Any) -> None:
    """Add ``upload`` and ``stream`` to the ``hapgs`` parser."""
    up = subparsers.add_parser("upload", help="upload one approved manoeuvre table over MAVLink FTP and verify its CRC32",
                               description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    _common(up)
    up.add_argument("--remote-path", help="write here and only check the CRC32 (no player commands)")
    up.add_argument("--slot", type=int, default=0, help="player slot (default 0: /hapgs/manoeuvre.csv)")
    up.add_argument("--json", action="store_true", help="print the report as JSON")
    up.set_defaults(handler=_upload)

    st = subparsers.add_parser("stream", help="fly one approved manoeuvre in streaming mode (no onboard player)",
                               description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    _common(st)
    st.add_argument("--rc-map", required=True, help="JSON channel/PWM map (see groundstation.vehicle.streaming)")
    st.add_argument("--dry-run", action="store_true", help="validate and print the plan, send nothing")
    st.add_argument("--rules", help="JSON file of envelope rules overriding the defaults")
    st.add_argument("--no-checks", action="store_true", help="skip the pre-start checks (bench only)")
    st.add_argument("--telemetry-hz", type=float, default=20.0,
                    help="ask the autopilot for VFR_HUD and ATTITUDE at this rate for the envelope "
                         "watch (MAV_CMD_SET_MESSAGE_INTERVAL; 0: do not ask)")
    st.set_defaults(handler=_stream)


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("manoeuvre_id", metavar="ID", help="catalogue id, e.g. stab-13211-long-down")
    parser.add_argument("--mavlink", required=True, metavar="CONNECTION",
                        help="pymavlink-style connection, e.g. udpout:127.0.0.1:14550 or /dev/ttyUSB0,57600")
    parser.add_argument("--catalogue", help="catalogue TOML (default: the packaged, approved catalogue)")
    parser.add_argument("--rate", type=float, default=100.0, help="table rate, Hz (default 100)")
    parser.add_argument("--target-system", type=int, default=1)
    parser.add_argument("--target-component", type=int, default=1)
    parser.add_argument("--timeout", type=float, default=5.0, help="wait for the vehicle heartbeat, s")
    parser.add_argument("--signing-key-file", type=Path, default=None, metavar="FILE",
                        help="MAVLink 2 signing key of the vehicle (hapgs signing setup)")


def load_approved_table(manoeuvre_id: str, *, catalogue_path: str | None = None, rate_hz: float = 100.0) -> Any:
    """Render the table of an approved, unchanged catalogue entry.

    Raises
    ------
    manoeuvre_lib.UnknownManoeuvreError
        Unknown id.
    NotApprovedError
        No approval, or the definition's hash differs from the approved one.
    """
    from manoeuvre_lib import load_catalogue, render_table

    entry = load_catalogue(catalogue_path).get_entry(manoeuvre_id)
    if entry.approval is None:
        raise NotApprovedError(f"{manoeuvre_id} is not approved: refusing to send it to a vehicle")
    if not entry.is_approved:
        raise NotApprovedError(
            f"{manoeuvre_id} changed after its approval (approved {entry.approval.content_hash[:19]}..., "
            f"now {entry.spec.content_hash[:19]}...): refusing to send it to a vehicle")
    table = render_table(entry.spec, rate_hz=rate_hz)
    if table.content_hash != entry.approval.content_hash:
        raise NotApprovedError(f"{manoeuvre_id}: rendered table hash differs from the approval")
    return table


def _open(args: argparse.Namespace) -> Any:
    from telemetry.link import open_link

    key = None
    if getattr(args, "signing_key_file", None) is not None:
        from groundstation.cli.signing import key_outside_repositories
        from protocol.signing import load_key_file

        key = load_key_file(key_outside_repositories(args.signing_key_file))
    link = open_link(args.mavlink, heartbeat=True, signing_key=key)
    try:
        link.wait_for("HEARTBEAT", timeout_s=args.timeout,
                      condition=lambda m: m.get_srcSystem() == args.target_system)
    except TimeoutError as exc:
        link.close()
        raise _NoVehicle(f"no heartbeat from system {args.target_system} on {args.mavlink} "
                         f"within {args.timeout:g} s") from exc
    return link


class _NoVehicle(LookupError):
    """Nobody answers on the connection."""


def _upload(args: argparse.Namespace) -> int:
    from groundstation.vehicle import LinkLost, VehicleError

    try:
        return _upload_checked(args)
    except (LinkLost, VehicleError) as exc:
        print(f"hapgs: error: {exc}", file=sys.stderr)
        return 1


def _upload_checked(args: argparse.Namespace) -> int:
    from groundstation.vehicle import CommandRefused, LinkLost, VehicleClient

    table = load_approved_table(args.manoeuvre_id, catalogue_path=args.catalogue, rate_hz=args.rate)
    link = _open(args)
    try:
        with VehicleClient(link, target_system=args.target_system, target_component=args.target_component) as client:
            report = client.upload_table(table, slot=args.slot, remote_path=args.remote_path)
            player = None
            if report.verified and args.remote_path is None:
                try:
                    client.verify(report, slot=args.slot)
                    player = "VERIFIED"
                except CommandRefused as exc:
                    player = f"REFUSED: {exc.reason} (reason code {exc.reason_code})"
                except LinkLost:
                    player = ("NO ANSWER to LOAD/VERIFY (no hapgs player on this vehicle? "
                              "use --remote-path for a plain FTP upload)")
    finally:
        link.close()
    if args.json:
        data = {k: getattr(report, k) for k in report.__dataclass_fields__}
        data["player"] = player
        print(json.dumps(data, indent=2))
    else:
        match = "match" if report.verified else "MISMATCH"
        print(f"uploaded {args.manoeuvre_id}: {report.size_bytes} bytes to {report.remote_path} "
              f"in {report.duration_s:.2f} s")
        algorithm = {"zlib": "zlib CRC-32", "raw": "CRC-32 init 0, no final xor (PX4/ArduPilot/MAVSDK)"}.get(
            report.crc_algorithm or "", "no known variant")
        print(f"  CRC32 of the sent file 0x{report.crc32:08x} (zlib), vehicle CalcFileCRC32 "
              f"0x{report.remote_crc32:08x}: {match} ({algorithm})")
        print(f"  content_hash {report.content_hash} (approved definition)")
        print(f"  table_sha256 {report.table_sha256}")
        if player is not None:
            print(f"  player LOAD/VERIFY: {player}")
        elif args.remote_path is not None:
            print("  --remote-path given: FTP upload and CRC32 only, no player commands")
    ok = report.verified and (player is None or player == "VERIFIED")
    if not ok:
        print("hapgs: upload NOT verified", file=sys.stderr)
    return 0 if ok else 1


def _request_rates(client: Any, rate_hz: float) -> None:
    """Best effort: an autopilot's default VFR_HUD / ATTITUDE rates are often too low for the watch."""
    from groundstation.vehicle import CommandRefused, LinkLost
    from protocol.mavlink import mavlink

    for message_id, name in ((mavlink.MAVLINK_MSG_ID_VFR_HUD, "VFR_HUD"), (mavlink.MAVLINK_MSG_ID_ATTITUDE, "ATTITUDE")):
        try:
            client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (message_id, 1e6 / rate_hz),
                           timeout_s=0.5, retries=1)
            print(f"  {name} requested at {rate_hz:g} Hz")
        except (CommandRefused, LinkLost) as exc:
            print(f"  {name} rate not changed ({exc})")


def _stream(args: argparse.Namespace) -> int:
    from groundstation.vehicle import LinkLost, VehicleError

    try:
        return _stream_checked(args)
    except (LinkLost, VehicleError) as exc:
        print(f"hapgs: error: {exc}", file=sys.stderr)
        return 1


def _stream_checked(args: argparse.Namespace) -> int:
    from groundstation.envelope import EnvelopeRules
    from groundstation.vehicle.streaming import StreamingSession, load_stream_map, plan_stream
    from groundstation.vehicle import VehicleClient, failed_checks, prestart_checks

    table = load_approved_table(args.manoeuvre_id, catalogue_path=args.catalogue, rate_hz=args.rate)
    plan = plan_stream(table, load_stream_map(args.rc_map))
    rules = EnvelopeRules()
    if args.rules:
        with open(args.rules, "rb") as handle:
            rules = EnvelopeRules.from_dict(json.loads(handle.read()))
    print(f"{args.manoeuvre_id}: {plan.n_samples} rows at {plan.rate_hz:g} Hz ({plan.duration_s:.2f} s), "
          f"mode {plan.stream_map.mode}")
    for k, out in enumerate(plan.stream_map.outputs):
        column = plan.outputs[:, k]
        where = f"channel {out.slot}" if plan.stream_map.mode == "rc_override" else f"control {out.slot}"
        print(f"  {out.surface:<10} {where}: trim {out.trim:g}, range {column.min():g} .. {column.max():g} "
              f"(limits {out.minimum:g} .. {out.maximum:g})")
    if args.dry_run:
        print("dry run: nothing sent")
        return 0
    link = _open(args)
    session = None
    try:
        with VehicleClient(link, target_system=args.target_system) as client:
            import time as _time
            if args.telemetry_hz > 0:
                _request_rates(client, args.telemetry_hz)
            _time.sleep(2.2)  # two seconds of V_TAS for the steadiness check
            checks = prestart_checks(client.snapshot(), rules)
        failed = failed_checks(checks)
        for check in checks:
            print(f"  check {check.name}: {'ok' if check.ok else 'FAILED'} ({check.detail})")
        if failed and not args.no_checks:
            print("hapgs: pre-start checks failed, nothing streamed", file=sys.stderr)
            return 1
        session = StreamingSession(link, plan, rules, target_system=args.target_system,
                                   target_component=args.target_component)
        result = session.run()
    except KeyboardInterrupt:
        if session is not None:
            session.abort("operator interrupt")
        raise
    finally:
        link.close()
    outcome = "completed" if result.completed else f"ABORTED: {result.abort_reason}"
    print(f"stream {outcome}; {result.rows_sent}/{result.n_samples} rows, lateness p50 "
          f"{1e3 * result.lateness_p50_s:.2f} ms, p99 {1e3 * result.lateness_p99_s:.2f} ms")
    return 0 if result.completed else 1
