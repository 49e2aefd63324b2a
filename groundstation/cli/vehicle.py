"""``hapgs upload`` and ``hapgs stream``: bench tests with a real autopilot.

``hapgs upload ID --mavlink CONNECTION [--aircraft NAME|FILE] [--remote-path PATH]``
    Render one approved manoeuvre of the aircraft's catalogue, write it over MAVLink FTP and
    compare the autopilot's CRC32 with ours. Without ``--remote-path`` it goes to the player's
    slot path and the player is asked to LOAD/VERIFY it too (on an ArduPilot aircraft after
    checking that the player's ``HPG_`` parameters are the profile's); with ``--remote-path``
    only the FTP upload and CRC check run, so any standard MAVLink FTP server (ArduPilot, PX4)
    will do.
``hapgs stream ID --mavlink CONNECTION [--aircraft NAME|FILE] [--rc-map FILE] [--dry-run]``
    Fly one approved manoeuvre in streaming mode (RC_CHANNELS_OVERRIDE or
    SET_ACTUATOR_CONTROL_TARGET), with the envelope watch on; ``--dry-run`` prints the plan
    and sends nothing. The RC map, envelope, allowed modes, telemetry and message rates come
    from the aircraft profile (``--rc-map`` and ``--rules`` override them). With the profile's
    servo mapping the command-to-servo latency is measured from SERVO_OUTPUT_RAW.

``--aircraft`` defaults to ``hap-alpha``; ``--system-id`` / ``--component-id`` are hapgs's own
MAVLink ids (default 245/190, docs/ardupilot.md "Sharing the vehicle").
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
    st.add_argument("--rc-map", help="JSON channel/PWM map (see groundstation.vehicle.streaming); default: the "
                                     "RC side of the aircraft profile's [outputs]")
    st.add_argument("--dry-run", action="store_true", help="validate and print the plan, send nothing")
    st.add_argument("--rules", help="JSON file of envelope rules overriding the aircraft profile's")
    st.add_argument("--no-checks", action="store_true", help="skip the pre-start checks (bench only)")
    st.add_argument("--json", action="store_true", help="print the result as JSON (lateness and servo echo per row)")
    st.add_argument("--telemetry-hz", type=float, default=20.0,
                    help="ask the autopilot for VFR_HUD and ATTITUDE at this rate for the envelope "
                         "watch (MAV_CMD_SET_MESSAGE_INTERVAL) when the aircraft profile names no rates "
                         "of its own ([telemetry.rates_hz]); 0: ask for nothing")
    st.set_defaults(handler=_stream)


def _common(parser: argparse.ArgumentParser) -> None:
    from ._common import add_aircraft_argument, add_identity_arguments

    parser.add_argument("manoeuvre_id", metavar="ID", help="catalogue id, e.g. stab-13211-long-down")
    parser.add_argument("--mavlink", required=True, metavar="CONNECTION",
                        help="pymavlink-style connection, e.g. udpout:127.0.0.1:14550 or /dev/ttyUSB0,57600")
    add_aircraft_argument(parser)
    add_identity_arguments(parser)
    parser.add_argument("--catalogue", help="catalogue TOML (default: the aircraft's catalogue; its approved "
                                            "definitions must still be within the aircraft's limits)")
    parser.add_argument("--rate", type=float, default=100.0, help="table rate, Hz (default 100)")
    parser.add_argument("--target-system", type=int, default=1)
    parser.add_argument("--target-component", type=int, default=1)
    parser.add_argument("--timeout", type=float, default=5.0, help="wait for the vehicle heartbeat, s")
    parser.add_argument("--signing-key-file", type=Path, default=None, metavar="FILE",
                        help="MAVLink 2 signing key of the vehicle (hapgs signing setup)")


def load_approved_table(manoeuvre_id: str, *, catalogue_path: str | None = None, rate_hz: float = 100.0,
                        aircraft: Any = None) -> Any:
    """Render the table of an approved, unchanged catalogue entry.

    Parameters
    ----------
    manoeuvre_id : str
    catalogue_path : str, optional
        A catalogue file instead of the aircraft's catalogue.
    rate_hz : float
        Table rate, Hz.
    aircraft : AircraftProfile, optional
        Whose catalogue (default: the packaged Table 5 catalogue, HAP-alpha's) and whose surface
        and rate limits the definition must respect.

    Raises
    ------
    manoeuvre_lib.UnknownManoeuvreError
        Unknown id.
    NotApprovedError
        No approval, or the definition's hash differs from the approved one.
    AircraftProfileError
        The definition exceeds the aircraft's position or rate limit.
    """
    from manoeuvre_lib import load_catalogue, render_table

    if catalogue_path is None and aircraft is not None:
        catalogue = aircraft.catalogue()
    else:
        catalogue = load_catalogue(catalogue_path)
    entry = catalogue.get_entry(manoeuvre_id)
    if entry.approval is None:
        raise NotApprovedError(f"{manoeuvre_id} is not approved: refusing to send it to a vehicle")
    if not entry.is_approved:
        raise NotApprovedError(
            f"{manoeuvre_id} changed after its approval (approved {entry.approval.content_hash[:19]}..., "
            f"now {entry.spec.content_hash[:19]}...): refusing to send it to a vehicle")
    if aircraft is not None:
        from groundstation.aircraft import check_spec

        check_spec(aircraft, entry.spec)
    table = render_table(entry.spec, rate_hz=rate_hz)
    if table.content_hash != entry.approval.content_hash:
        raise NotApprovedError(f"{manoeuvre_id}: rendered table hash differs from the approval")
    return table


def _open(args: argparse.Namespace) -> Any:
    from telemetry.link import open_link

    from ._common import link_identity, warn_identity

    key = None
    if getattr(args, "signing_key_file", None) is not None:
        from groundstation.cli.signing import key_outside_repositories
        from protocol.signing import load_key_file

        key = load_key_file(key_outside_repositories(args.signing_key_file))
    warn_identity(args)
    link = open_link(args.mavlink, heartbeat=True, signing_key=key, **link_identity(args))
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

    from ._common import aircraft_profile

    aircraft = aircraft_profile(args)
    table = load_approved_table(args.manoeuvre_id, catalogue_path=args.catalogue, rate_hz=args.rate, aircraft=aircraft)
    link = _open(args)
    parameters_ok = True
    try:
        with VehicleClient(link, target_system=args.target_system, target_component=args.target_component,
                           sources=aircraft.sources) as client:
            report = client.upload_table(table, slot=args.slot, remote_path=args.remote_path)
            player = None
            if report.verified and args.remote_path is None:
                mismatch = _player_parameter_mismatch(link, aircraft, args)
                if mismatch:
                    parameters_ok = False
                    player = f"NOT ASKED: {mismatch}"
                else:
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
        data["aircraft"] = aircraft.name
        print(json.dumps(data, indent=2))
    else:
        match = "match" if report.verified else "MISMATCH"
        print(f"uploaded {args.manoeuvre_id}: {report.size_bytes} bytes to {report.remote_path} "
              f"in {report.duration_s:.2f} s")
        print(f"  aircraft {aircraft.name} ({aircraft.content_hash[:19]}...)")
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
    ok = report.verified and parameters_ok and (player is None or player == "VERIFIED")
    if not ok:
        print("hapgs: upload NOT verified", file=sys.stderr)
    return 0 if ok else 1


def _player_parameter_mismatch(link: Any, aircraft: Any, args: argparse.Namespace) -> str | None:
    """On an ArduPilot aircraft: which HPG_ parameters differ from the profile (None: all equal)."""
    if aircraft.autopilot != "ardupilot":
        return None
    from groundstation.vehicle.ardupilot_install import parameter_differences

    differences = parameter_differences(link, aircraft.player_parameters(), target_system=args.target_system,
                                        target_component=args.target_component)
    if not differences:
        return None
    shown = ", ".join(f"{name} is {'missing' if actual is None else f'{actual:g}'}, profile {wanted:g}"
                      for name, (wanted, actual) in list(differences.items())[:4])
    more = f" and {len(differences) - 4} more" if len(differences) > 4 else ""
    return (f"the player's parameters are not aircraft {aircraft.name!r}'s ({shown}{more}); set them with "
            f"hapgs ardupilot configure --mavlink {args.mavlink} --aircraft {args.aircraft or aircraft.name}")


def _request_rates(client: Any, rates_hz: dict[str, float]) -> None:
    """Best effort: an autopilot's default telemetry rates are often too low for the watch."""
    from groundstation.vehicle import CommandRefused, LinkLost
    from protocol.mavlink import mavlink

    for name, rate_hz in rates_hz.items():
        message_id = getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
        try:
            ack = client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (message_id, 1e6 / rate_hz),
                                 timeout_s=0.5, retries=1)
            accepted = getattr(ack, "result", mavlink.MAV_RESULT_ACCEPTED) == mavlink.MAV_RESULT_ACCEPTED
            print(f"  {name} requested at {rate_hz:g} Hz" + ("" if accepted else f" (result {ack.result})"))
        except (CommandRefused, LinkLost) as exc:
            print(f"  {name} rate not changed ({exc})")


def _stream(args: argparse.Namespace) -> int:
    import contextlib

    from groundstation.vehicle import LinkLost, VehicleError

    args.json_out = sys.stdout  # --json: the JSON alone on stdout, the progress lines on stderr
    try:
        with contextlib.redirect_stdout(sys.stderr) if args.json else contextlib.nullcontext():
            return _stream_checked(args)
    except (LinkLost, VehicleError) as exc:
        print(f"hapgs: error: {exc}", file=sys.stderr)
        return 1


def _stream_checked(args: argparse.Namespace) -> int:
    import functools
    import time as _time

    from groundstation.envelope import EnvelopeMonitor, EnvelopeRules
    from groundstation.vehicle import VehicleClient, failed_checks, prestart_checks
    from groundstation.vehicle.streaming import (EchoServo, ServoEcho, StreamingSession, StreamMap, load_stream_map,
                                                 plan_stream)

    from ._common import aircraft_profile, link_identity

    aircraft = aircraft_profile(args)
    table = load_approved_table(args.manoeuvre_id, catalogue_path=args.catalogue, rate_hz=args.rate, aircraft=aircraft)
    if args.rc_map:
        stream_map = load_stream_map(args.rc_map)
    elif aircraft.stream_map() is not None:
        stream_map = StreamMap.from_dict(aircraft.stream_map())
    else:
        raise ValueError(f"aircraft {aircraft.name!r} has no RC side in [outputs] (rc_channel, rc_per_deg, ...): "
                         "give --rc-map FILE")
    plan = plan_stream(table, stream_map)
    rules = aircraft.rules
    if args.rules:
        with open(args.rules, "rb") as handle:
            rules = EnvelopeRules.from_dict({**rules.to_dict(), **json.loads(handle.read())})
    print(f"{args.manoeuvre_id}: {plan.n_samples} rows at {plan.rate_hz:g} Hz "
          f"({plan.duration_s:.2f} s), mode {plan.stream_map.mode}")
    print(f"  aircraft {aircraft.name} ({aircraft.content_hash[:19]}...)")
    for k, out in enumerate(plan.stream_map.outputs):
        column = plan.outputs[:, k]
        where = f"channel {out.slot}" if plan.stream_map.mode == "rc_override" else f"control {out.slot}"
        print(f"  {out.surface:<10} {where}: trim {out.trim:g}, range {column.min():g} .. {column.max():g} "
              f"(limits {out.minimum:g} .. {out.maximum:g})")
    if args.dry_run:
        print("dry run: nothing sent")
        return 0
    rates = dict(aircraft.message_rates_hz) or {"VFR_HUD": args.telemetry_hz, "ATTITUDE": args.telemetry_hz}
    if args.telemetry_hz <= 0:
        rates = {}
    link = _open(args)
    session = echo = None
    try:
        with VehicleClient(link, target_system=args.target_system, target_component=args.target_component,
                           sources=aircraft.sources) as client:
            if rates:
                _request_rates(client, rates)
            refusal = _override_refusal(link, aircraft, plan, args, link_identity(args)["source_system"])
            if refusal:
                print(f"hapgs: {refusal}; nothing streamed", file=sys.stderr)
                return 1
            _time.sleep(2.2)  # two seconds of V_TAS for the steadiness check
            checks = prestart_checks(client.snapshot(), rules, start_modes=aircraft.stream_mode_table(),
                                     mode_names=aircraft.mode_names())
        failed = failed_checks(checks)
        for check in checks:
            print(f"  check {check.name}: {'ok' if check.ok else 'FAILED'} ({check.detail})")
        if failed and not args.no_checks:
            print("hapgs: pre-start checks failed, nothing streamed", file=sys.stderr)
            return 1
        servos = [EchoServo(o.surface, aircraft.output(o.surface).servo, aircraft.output(o.surface).pwm_trim,
                            aircraft.output(o.surface).pwm_per_deg)
                  for o in plan.stream_map.outputs if aircraft.output(o.surface) is not None]
        if servos and plan.stream_map.mode == "rc_override" and aircraft.surface_source == "SERVO_OUTPUT_RAW":
            echo = ServoEcho(link, servos, target_system=args.target_system)
        monitor = functools.partial(EnvelopeMonitor, sources=aircraft.sources)
        session = StreamingSession(link, plan, rules, target_system=args.target_system,
                                   target_component=args.target_component, monitor_factory=monitor)
        result = session.run()
        echo_result = echo.result(plan, result) if echo is not None else None
    except KeyboardInterrupt:
        if session is not None:
            session.abort("operator interrupt")
        raise
    finally:
        if echo is not None:
            echo.close()
        link.close()
    if args.json:
        print(json.dumps({
            "manoeuvre_id": args.manoeuvre_id, "aircraft": aircraft.name, "completed": result.completed,
            "aborted": result.aborted, "abort_reason": result.abort_reason, "rows_sent": result.rows_sent,
            "n_samples": result.n_samples, "rows_skipped": result.rows_skipped, "lateness_s": result.lateness_s,
            "echo": None if echo_result is None else {
                "steps": echo_result.steps, "matched": echo_result.matched, "latency_s": echo_result.latency_s,
                "servo_messages": echo_result.servo_messages, "hold_s": echo_result.hold_s}}), file=args.json_out)
        return 0 if result.completed else 1
    outcome = "completed" if result.completed else f"ABORTED: {result.abort_reason}"
    print(f"stream {outcome}; {result.rows_sent}/{result.n_samples} rows, lateness p50 "
          f"{1e3 * result.lateness_p50_s:.2f} ms, p99 {1e3 * result.lateness_p99_s:.2f} ms")
    if echo_result is not None:
        if echo_result.matched:
            print(f"servo echo: {echo_result.matched}/{echo_result.steps} held steps seen in SERVO_OUTPUT_RAW, "
                  f"RC_CHANNELS_OVERRIDE sent -> servo output received p50 {echo_result.percentile_ms(50):.1f} ms, "
                  f"p99 {echo_result.percentile_ms(99):.1f} ms, max {1e3 * max(echo_result.latency_s):.1f} ms")
        else:
            print(f"servo echo: none of {echo_result.steps} steps seen in SERVO_OUTPUT_RAW "
                  f"({echo_result.servo_messages} messages): the autopilot did not put the override on the servos")
    return 0 if result.completed else 1


def _override_refusal(link: Any, aircraft: Any, plan: Any, args: argparse.Namespace, system_id: int) -> str | None:
    """Why an ArduPilot autopilot would ignore our RC override (None when it would take it).

    ArduPilot takes RC_CHANNELS_OVERRIDE only from the system SYSID_MYGCS names (255 by default).
    """
    if aircraft.autopilot != "ardupilot" or plan.stream_map.mode != "rc_override":
        return None
    from groundstation.vehicle.ardupilot_install import read_parameter

    gcs = read_parameter(link, "SYSID_MYGCS", target_system=args.target_system,
                         target_component=args.target_component, timeout_s=1.0, retries=2)
    if gcs is None:
        print("  SYSID_MYGCS not readable: cannot tell whether the autopilot takes our RC override")
        return None
    if int(gcs) != system_id:
        return (f"the autopilot takes RC override only from SYSID_MYGCS = {int(gcs)}, and hapgs sends as system "
                f"{system_id}: run with --system-id {int(gcs)} (and a --component-id no other ground station on "
                f"the link uses) or set SYSID_MYGCS = {system_id} (docs/ardupilot.md, 'Sharing the vehicle')")
    print(f"  SYSID_MYGCS = {int(gcs)}: the autopilot takes our RC override")
    return None
