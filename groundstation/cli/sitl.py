"""``hapgs sitl``: run the SITL aircraft (flight model + autopilot emulator) on a MAVLink link.

Usage::

    hapgs sitl --mavlink CONNECTION [--speedup N] [--seed S] [--turbulence] [--duration-s T]
               [--allow-mavlink1] [--signing-key-file FILE]

``CONNECTION`` is a pymavlink-style string on loopback: ``udpin:127.0.0.1:14550`` (the vehicle
listens and answers whoever sent), ``udpout:127.0.0.1:14550`` (the vehicle sends to a ground
station listening there), ``tcpin:127.0.0.1:5760`` (TCP server) or ``tcp:127.0.0.1:5760``.
Port 0 picks a free port. The vehicle runs in real time (× ``--speedup``) until Ctrl-C or
SIGTERM (or ``--duration-s`` of wall time) and prints where it listens, one line, first.
A bad connection string or speed-up is a user error (exit 2). MAVLink 1 frames are refused and
counted unless ``--allow-mavlink1`` is given (the contract is MAVLink 2 only).
``--signing-key-file`` starts the vehicle with a MAVLink 2 signing key already set up (as an
autopilot that keeps its key in storage); without it, a ground station sets one with
SETUP_SIGNING (``hapgs signing setup``).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from pathlib import Path

__all__ = ["register", "run_sitl"]


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``sitl`` to the ``hapgs`` command line."""
    parser = subparsers.add_parser("sitl", help="run the SITL aircraft on a MAVLink link",
                                   description=__doc__.split("\n\n")[0])
    parser.add_argument("--mavlink", required=True, metavar="CONNECTION",
                        help="udpin:HOST:PORT, udpout:HOST:PORT, tcpin:HOST:PORT or tcp:HOST:PORT (loopback)")
    parser.add_argument("--speedup", type=float, default=1.0, metavar="N", help="run N times real time (default 1)")
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="seed of sensor noise and turbulence")
    parser.add_argument("--turbulence", action="store_true", help="light Dryden turbulence (default calm air)")
    parser.add_argument("--duration-s", type=float, default=None, metavar="T",
                        help="stop after T seconds of wall time (default: run until interrupted)")
    parser.add_argument("--allow-mavlink1", action="store_true",
                        help="also act on MAVLink 1 frames (default: refused and counted; answers stay MAVLink 2)")
    parser.add_argument("--signing-key-file", type=Path, default=None, metavar="FILE",
                        help="start with this MAVLink 2 signing key (64 hex characters, mode 0600): "
                             "everything sent is signed, unsigned commands are refused")
    parser.set_defaults(handler=run_sitl)


def run_sitl(args: argparse.Namespace) -> int:
    """Handler of ``hapgs sitl``: returns 0 after a clean stop."""
    from sim_bridge.autopilot.runner import SitlVehicle
    from sim_bridge.autopilot.transport import parse_connection
    from sim_bridge.model import FlexibleHapSim

    if not args.speedup > 0 or args.speedup > 1000:
        raise ValueError(f"--speedup {args.speedup}: must be > 0 and ≤ 1000")
    if args.duration_s is not None and not args.duration_s > 0:
        raise ValueError(f"--duration-s {args.duration_s}: must be > 0")
    scheme, _host, _port = parse_connection(args.mavlink)
    key = None
    if getattr(args, "signing_key_file", None) is not None:
        from protocol.signing import load_key_file

        key = load_key_file(args.signing_key_file)  # SigningKeyError (a ValueError): one line, exit 2
    sim = FlexibleHapSim(dt_s=0.01, seed=args.seed, turbulence=args.turbulence)
    try:
        vehicle = SitlVehicle(sim, args.mavlink, speedup=args.speedup,
                              allow_mavlink1=getattr(args, "allow_mavlink1", False), signing_key=key)
    except OSError as exc:
        raise ValueError(f"--mavlink {args.mavlink}: {exc.strerror or exc}") from exc
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    host, port = vehicle.local_address
    role = {"udpin": "listening (UDP)", "tcpin": "listening (TCP)", "udpout": "sending (UDP) from",
            "tcp": "connected (TCP) from"}[scheme]
    target = f" to {args.mavlink.split(':', 1)[1]}" if scheme in ("udpout", "tcp") else ""
    print(f"hapgs sitl: vehicle sysid 1 {role} {host}:{port}{target}, speedup {args.speedup:g}, "
          f"seed {args.seed}, {'turbulence' if args.turbulence else 'calm air'}", flush=True)
    started = time.monotonic()
    try:
        vehicle.start()
        while not stop.wait(0.2):
            if args.duration_s is not None and time.monotonic() - started >= args.duration_s:
                break
    except KeyboardInterrupt:
        pass
    finally:
        vehicle.close()
        signal.signal(signal.SIGTERM, previous)
        counters = vehicle.core.counters
        peers = vehicle.transport.counters
        print(f"hapgs sitl: stopped at t={vehicle.core.t_s:.2f} s, sent {counters['tx_frames']} frames, "
              f"received {counters['rx_frames']} (bad {counters['rx_garbage'] + counters['rx_bad_crc']}"
              f", unknown id {counters['rx_unknown_id']}, MAVLink 1 refused {counters['rx_mavlink1']})"
              f", peers refused {peers['udp_peers_refused']}"
              f" ({counters['rx_peer_refused']} frames), oversize datagrams {peers['rx_oversize']}"
              f", unsigned refused {counters['rx_unsigned_refused']}, bad signature {counters['rx_bad_signature']}"
              f", overruns {vehicle.overruns}", file=sys.stderr, flush=True)
    return 0
