"""``hapgs ardupilot install`` / ``configure``: the hapgs onboard player on an ArduPilot autopilot.

Usage::

    hapgs ardupilot install --mavlink CONNECTION [--aircraft NAME|FILE] [--loop-rate HZ] [--heap BYTES]
                            [--timeout S]
    hapgs ardupilot configure --mavlink CONNECTION --aircraft NAME|FILE

Uploads ``hapgs_player.lua`` and the Lua modules it requires over MAVLink FTP into
``/scripts`` (``APM/scripts`` on an SD card), checks each file's CRC32 as the autopilot computes
it, creates ``/hapgs`` for the tables, sets ``SCR_ENABLE=1``, ``SCHED_LOOP_RATE`` (a multiple of
the table rate ``HPG_LOOP_HZ``, 100 Hz: default 200, so every table sample reaches the servos
within half a sample period; 0 leaves it) and, when it is
smaller than the player needs, ``SCR_HEAP_SIZE``; reboots the autopilot, reconnects and waits
until the script announces the version that was sent; with ``--aircraft`` it then sets the
player's ``HPG_`` parameters to the profile's (``hapgs aircraft parameters NAME`` lists them).
``configure`` sets only those parameters, on a running player, and reads each one back. Exit 0
when it did, 1 when the vehicle did not do what was asked, 2 for a usage error. See
docs/ardupilot.md (also for an SD card).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from ._common import add_identity_arguments, link_identity, warn_identity

__all__ = ["register"]


def register(subparsers: Any) -> None:
    """Add ``ardupilot install`` to the ``hapgs`` command line."""
    parser = subparsers.add_parser("ardupilot", help="the hapgs onboard player on an ArduPilot autopilot",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="ardupilot_command", metavar="SUBCOMMAND")
    sub.required = True
    install = sub.add_parser("install", help="upload the Lua player, enable scripting, reboot, confirm",
                             description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    install.add_argument("--mavlink", required=True, metavar="CONNECTION",
                         help="pymavlink-style connection, e.g. tcp:127.0.0.1:5762 or /dev/ttyACM0,115200")
    install.add_argument("--loop-rate", type=int, default=200, metavar="HZ",
                         help="SCHED_LOOP_RATE to set (a multiple of the table rate HPG_LOOP_HZ, 100 Hz; 0 leaves it; default 200)")
    install.add_argument("--heap", type=int, default=None, metavar="BYTES",
                         help="SCR_HEAP_SIZE to set (default: raised to the player's minimum only when smaller)")
    install.add_argument("--timeout", type=float, default=60.0, metavar="S",
                         help="wait this long for the vehicle and, after the reboot, for the script (default 60)")
    install.add_argument("--target-system", type=int, default=1)
    install.add_argument("--target-component", type=int, default=1)
    install.add_argument("--aircraft", metavar="NAME|FILE", default=None,
                         help="then set the player's HPG_ parameters to this aircraft profile's (arduplane-sitl or a file)")
    add_identity_arguments(install)
    install.set_defaults(handler=_install)
    configure = sub.add_parser("configure", help="set the player's HPG_ parameters to an aircraft profile's",
                               description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    configure.add_argument("--mavlink", required=True, metavar="CONNECTION")
    configure.add_argument("--aircraft", required=True, metavar="NAME|FILE",
                           help="aircraft profile with autopilot 'ardupilot' (arduplane-sitl or a file)")
    configure.add_argument("--timeout", type=float, default=10.0, metavar="S", help="wait for the vehicle, s")
    configure.add_argument("--target-system", type=int, default=1)
    configure.add_argument("--target-component", type=int, default=1)
    add_identity_arguments(configure)
    configure.set_defaults(handler=_configure)


def _install(args: argparse.Namespace) -> int:
    from groundstation.vehicle import LinkLost, VehicleError
    from groundstation.vehicle.ardupilot_install import install_player
    from telemetry.link import open_link

    if args.loop_rate and not 50 <= args.loop_rate <= 400:
        raise ValueError(f"--loop-rate {args.loop_rate} outside ArduPlane's SCHED_LOOP_RATE range 50..400 Hz")
    if args.loop_rate and args.loop_rate % 100:
        raise ValueError(f"--loop-rate {args.loop_rate}: must be a multiple of the player's table rate "
                         "HPG_LOOP_HZ (100 Hz): 100, 200, 300 or 400")
    if args.heap is not None and args.heap < 20_000:
        raise ValueError(f"--heap {args.heap} below 20000 bytes: the player would not load")
    if args.timeout <= 0:
        raise ValueError(f"--timeout {args.timeout} must be > 0 s")
    parameters = _profile_parameters(args)
    warn_identity(args)
    connect = _connector(args, open_link)

    try:
        report = install_player(connect, loop_rate_hz=args.loop_rate or None, heap_bytes=args.heap,
                                target_system=args.target_system, target_component=args.target_component,
                                ready_timeout_s=args.timeout, log=lambda line: print(f"  {line}", flush=True))
    except (LinkLost, VehicleError, TimeoutError, OSError) as exc:
        print(f"hapgs: error: {exc}", file=sys.stderr)
        return 1
    print(f"hapgs player {report.version} installed and running "
          f"({sum(size for _, size, _ in report.files)} bytes in {report.upload_s:.1f} s; "
          f"ready {report.reboot_to_ready_s:.1f} s after the reboot)")
    if parameters is not None:
        return _set_parameters(args, connect, parameters)
    return 0


def _profile_parameters(args: argparse.Namespace) -> dict[str, float] | None:
    """The HPG_ parameters of ``--aircraft`` (None without one); a usage error for a non-ArduPilot profile."""
    if args.aircraft is None:
        return None
    from groundstation.aircraft import load_profile

    return load_profile(args.aircraft).player_parameters()


def _connector(args: argparse.Namespace, open_link: Any) -> Any:
    def connect() -> Any:
        link = open_link(args.mavlink, heartbeat=True, **link_identity(args))
        try:
            link.wait_for("HEARTBEAT", timeout_s=args.timeout,
                          condition=lambda m: m.get_srcSystem() == args.target_system and m.type != 6)
        except TimeoutError as exc:
            link.close()
            raise TimeoutError(f"no heartbeat from system {args.target_system} on {args.mavlink} "
                               f"within {args.timeout:g} s") from exc
        return link

    return connect


def _set_parameters(args: argparse.Namespace, connect: Any, parameters: dict[str, float]) -> int:
    from groundstation.vehicle import LinkLost, VehicleError
    from groundstation.vehicle.ardupilot_install import configure_player

    try:
        link = connect()
    except (TimeoutError, OSError) as exc:
        print(f"hapgs: error: {exc}", file=sys.stderr)
        return 1
    try:
        configure_player(link, parameters, target_system=args.target_system, target_component=args.target_component,
                         log=lambda line: print(f"  {line}", flush=True))
    except (LinkLost, VehicleError) as exc:
        print(f"hapgs: error: {exc} (is the hapgs player running? hapgs ardupilot install)", file=sys.stderr)
        return 1
    finally:
        link.close()
    print(f"player parameters set for aircraft {args.aircraft} ({len(parameters)} HPG_ parameters, each read back)")
    return 0


def _configure(args: argparse.Namespace) -> int:
    from telemetry.link import open_link

    if args.timeout <= 0:
        raise ValueError(f"--timeout {args.timeout} must be > 0 s")
    parameters = _profile_parameters(args)
    warn_identity(args)
    return _set_parameters(args, _connector(args, open_link), parameters or {})
