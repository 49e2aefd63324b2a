"""The ``hapgs`` console script: one entry point, one subcommand module per room.

Each module in this package exposes ``register(subparsers)`` that adds its subcommands
and binds a handler with ``parser.set_defaults(handler=fn)``. A handler takes the parsed
``argparse.Namespace`` and returns an exit code.

User mistakes (any ``ValueError``/``LookupError`` subclass from our error trees, plus
``FileNotFoundError``) are printed as one line ``hapgs: error: ...`` with exit code 2,
never as a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

__all__ = ["main", "build_parser", "UserError"]

# Set the MAVLink dialect in exactly one place, before anything imports pymavlink.
os.environ.setdefault("MAVLINK20", "1")

_COMMAND_MODULES = (
    "groundstation.cli.catalogue",
    "groundstation.cli.sitl",
    "groundstation.cli.rehearse",
    "groundstation.cli.telemetry",
    "groundstation.cli.service",
    "groundstation.cli.vehicle",
    "groundstation.cli.signing",
    "groundstation.cli.demo",
    "groundstation.cli.identify",
    "groundstation.cli.ardupilot",
    "groundstation.cli.aircraft",
)


class UserError(Exception):
    """A mistake in what the user asked for; printed without a traceback."""


def build_parser() -> argparse.ArgumentParser:
    """Build the full ``hapgs`` argument parser from every command module."""
    parser = argparse.ArgumentParser(
        prog="hapgs",
        description="Flight-test ground station for flexible high-altitude platforms.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers.required = True
    for name in _COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:
                continue  # that room has not shipped its commands yet
            raise
        module.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``hapgs`` with ``argv`` (default ``sys.argv[1:]``) and return the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except KeyboardInterrupt:
        print("hapgs: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader closed the pipe early (``hapgs ... | head``): not an error of ours.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1
    except (UserError, ValueError, LookupError, FileNotFoundError, PermissionError) as exc:
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"hapgs: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
