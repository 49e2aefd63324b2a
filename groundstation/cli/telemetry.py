"""``hapgs record``, ``hapgs replay``, ``hapgs export`` and ``hapgs mcap recover``."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

__all__ = ["register"]

_log = logging.getLogger(__name__)


def register(subparsers: Any) -> None:
    """Add the telemetry subcommands to the ``hapgs`` parser."""
    rec = subparsers.add_parser("record", help="record a MAVLink link into one MCAP file (no service needed)")
    rec.add_argument("--mavlink", required=True, metavar="CONNECTION", help="e.g. udpin:127.0.0.1:14550, tcp:127.0.0.1:5760")
    rec.add_argument("--out", required=True, type=Path, metavar="FLIGHT.mcap")
    rec.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds (default: Ctrl-C)")
    rec.add_argument("--channel-map", type=Path, default=None, metavar="FILE.json", help="use this map instead of downloading it")
    rec.add_argument("--no-download", action="store_true", help="do not fetch the channel map over MAVLink FTP")
    rec.add_argument("--heartbeat", action="store_true", help="send the 1 Hz GCS heartbeat")
    rec.add_argument("--signing-key-file", type=Path, default=None, metavar="FILE",
                     help="MAVLink 2 signing key: sign what is sent, record only frames signed with it "
                          "(the rest is refused and counted)")
    rec.add_argument("--receive-buffer-mib", type=_positive_mib, default=None, metavar="MIB",
                     help="what may wait for the decoder (UDP pump or TCP/serial queue), MiB (default 16 / 32); "
                          "what does not fit is dropped and counted")
    rec.add_argument("--flight-id", default="", help="metadata: flight id")
    rec.add_argument("--aircraft", default="HAP-alpha", help="metadata: aircraft")
    rec.add_argument("--operator", default="", help="metadata: operator")
    _add_rerun_option(rec)
    rec.set_defaults(handler=_record)

    rep = subparsers.add_parser("replay", help="replay a recording into Rerun or onto a MAVLink link")
    rep.add_argument("recording", type=Path, metavar="FLIGHT.mcap")
    rep.add_argument("--speed", type=float, default=1.0, help="replay speed factor; 0 = as fast as possible")
    rep.add_argument("--mavlink", default=None, metavar="CONNECTION", help="send the raw frames to this link")
    _add_rerun_option(rep)
    rep.set_defaults(handler=_replay)

    exp = subparsers.add_parser("export", help="cut a recording into per-manoeuvre slices for system identification")
    exp.add_argument("recording", type=Path, metavar="FLIGHT.mcap")
    exp.add_argument("--out", required=True, type=Path, metavar="DIR")
    exp.add_argument("--manoeuvre", default=None, metavar="ID", help="only this manoeuvre id")
    exp.add_argument("--format", choices=("mcap", "csv", "parquet"), default="csv")
    exp.add_argument("--rate", type=float, default=100.0, metavar="HZ", help="common resampling rate")
    exp.set_defaults(handler=_export)

    mcap = subparsers.add_parser("mcap", help="MCAP file tools")
    mcap_sub = mcap.add_subparsers(dest="mcap_command", metavar="ACTION")
    mcap_sub.required = True
    recover = mcap_sub.add_parser("recover", help="rewrite a truncated recording into a valid indexed file")
    recover.add_argument("file", type=Path, metavar="FILE")
    recover.add_argument("--out", type=Path, default=None, help="default: FILE with .recovered.mcap")
    recover.set_defaults(handler=_recover)


def _add_rerun_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--rerun", nargs="+", default=None, metavar="MODE",
        help="spawn | serve | save FILE.rrd | connect URL (servers bind 127.0.0.1)",
    )


def _positive_mib(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--receive-buffer-mib must be a number, got {text!r}") from None
    if not 0.0625 <= value <= 4096:
        raise argparse.ArgumentTypeError(f"--receive-buffer-mib {value:g}: must be in 0.0625 .. 4096 MiB")
    return value


def _open(open_link: Any, connection: str, **options: Any) -> Any:
    """Open a link; a transport failure (port in use, no such device) is a user error."""
    from groundstation.cli import UserError
    from telemetry.link.transports import LinkError

    try:
        return open_link(connection, **options)
    except LinkError as exc:
        raise UserError(str(exc)) from exc


def _rerun_sink(args: argparse.Namespace) -> Any:
    if not args.rerun:
        return None
    from telemetry.rerun_view import RerunView, parse_rerun_mode

    return RerunView(parse_rerun_mode(args.rerun))


# ---------------------------------------------------------------------- record
def _record(args: argparse.Namespace) -> int:
    from telemetry.channels import ChannelMap
    from telemetry.ftp import load_channel_map
    from telemetry.link import open_link
    from telemetry.recording.process import RecorderProcess
    from telemetry.stream import EngineeringStream

    channel_map = ChannelMap.from_json(args.channel_map.read_bytes()) if args.channel_map else ChannelMap.protocol_default()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    buffer_bytes = None if args.receive_buffer_mib is None else int(args.receive_buffer_mib * 1024 * 1024)
    signing_key = None
    if args.signing_key_file is not None:
        from groundstation.cli.signing import key_outside_repositories
        from protocol.signing import load_key_file

        signing_key = load_key_file(key_outside_repositories(args.signing_key_file))
    link = _open(open_link, args.mavlink, heartbeat=args.heartbeat, receive_buffer_bytes=buffer_bytes,
                 signing_key=signing_key)
    metadata = {"flight": {"flight_id": args.flight_id, "aircraft": args.aircraft, "operator": args.operator,
                           "connection": args.mavlink, "started_utc_ns": str(time.time_ns())}}
    recorder = RecorderProcess(args.out, channel_map=channel_map, metadata=metadata)
    recorder.attach(link)
    view = _rerun_sink(args)
    stream = EngineeringStream(link, channel_map)
    if view is not None:
        view.attach(stream, link)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    local = link.local_address
    print(f"recording {args.mavlink} (bound to {local}) into {args.out}", flush=True)
    if view is not None:
        print(f"live Rerun view: {view.where}", flush=True)

    if not args.channel_map and not args.no_download:
        def fetch_map() -> None:
            try:
                link.wait_for("HEARTBEAT", timeout_s=30.0)
                cmap = load_channel_map(link)
            except Exception as exc:  # noqa: BLE001 - the default map keeps working
                _log.warning("channel map not downloaded (%s); using the protocol default", exc)
                return
            stream.channel_map = cmap
            recorder.set_channel_map(cmap)
            print("channel map downloaded from the vehicle", flush=True)

        threading.Thread(target=fetch_map, daemon=True).start()

    started = time.monotonic()
    last_report, last_packets = started, 0
    try:
        while not stop.wait(0.2):
            now = time.monotonic()
            if args.duration is not None and now - started >= args.duration:
                break
            if now - last_report >= 5.0:
                s = link.stats()
                rate = (s.packets - last_packets) / (now - last_report)
                print(f"  {now - started:6.0f} s  {s.packets} msgs  {rate:.0f} msg/s  lost {s.seq_lost}  "
                      f"dropped {s.dropped}  bad crc {s.bad_crc}"
                      f"  recorder: {recorder.stats().raw_frames} frames{'  ERROR ' + recorder.stats().error if recorder.error else ''}",
                      flush=True)
                last_report, last_packets = now, s.packets
    finally:
        link.close()
        stream.close()
        recorder.close()
        if view is not None:
            view.close()
    s = link.stats()
    refused = f", {s.signature_rejected} refused for their signature" if signing_key is not None else ""
    print(f"recorded {s.packets} messages ({s.loss_summary()}, {s.bad_crc} bad CRC, {s.garbage_bytes} garbage bytes"
          f"{refused}) to {args.out}", flush=True)
    if recorder.error is not None:
        print(f"hapgs: error: {recorder.error}; run `hapgs mcap recover {args.out}`", file=sys.stderr)
        return 1
    return 0


# ---------------------------------------------------------------------- recover
def _recover(args: argparse.Namespace) -> int:
    from telemetry.recording.recover import recover_mcap

    out = args.out or args.file.with_name(args.file.stem + ".recovered.mcap")

    def progress(done: int, total: int) -> None:
        print(f"\r  {done / max(total, 1):6.1%} of {total} bytes", end="", file=sys.stderr, flush=True)

    report = recover_mcap(args.file, out, progress=progress)
    print(file=sys.stderr)
    state = "was complete" if report.was_complete else f"was truncated ({report.stopped_because}); {report.bytes_lost} bytes unusable"
    print(f"{args.file} {state}\nwrote {report.messages} messages on {report.channels} channels, {report.metadata} metadata, "
          f"{report.attachments} attachments to {out}")
    return 0


# ---------------------------------------------------------------------- export / replay
def _export(args: argparse.Namespace) -> int:
    from telemetry.export import export_recording

    def progress(done: int, total: int, what: str) -> None:
        print(f"  [{done}/{total}] {what}", file=sys.stderr, flush=True)

    result = export_recording(args.recording, args.out, manoeuvre_id=args.manoeuvre, fmt=args.format,
                              rate_hz=args.rate, progress=progress)
    for path in result.files:
        print(path)
    print(f"exported {len(result.slices)} manoeuvre slice(s) to {args.out} (summary: {result.summary_path})")
    return 0


def _replay(args: argparse.Namespace) -> int:
    from telemetry.replay import replay_recording

    view = _rerun_sink(args)
    link = None
    if args.mavlink:
        from telemetry.link import open_link

        link = _open(open_link, args.mavlink)
    if view is None and link is None:
        raise ValueError("replay needs --rerun MODE and/or --mavlink CONNECTION")
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        report = replay_recording(args.recording, view=view, link=link, speed=args.speed, stop=stop,
                                  progress=lambda done, total: print(f"\r  {done}/{total} frames", end="", file=sys.stderr, flush=True))
    finally:
        print(file=sys.stderr)
        if link is not None:
            link.close()
        if view is not None:
            view.close()
    print(f"replayed {report.frames} frames ({report.duration_s:.1f} s of flight) from {args.recording}"
          + (f"; {report.not_sent} not sent (nobody listening on {args.mavlink} yet)" if report.not_sent else "")
          + (f"; Rerun: {view.where}" if view is not None else ""))
    return 0
