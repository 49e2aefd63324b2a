"""Options shared by the vehicle-facing commands: ``--aircraft`` and hapgs's own MAVLink ids."""

from __future__ import annotations

import argparse
import sys
from typing import Any

__all__ = ["add_aircraft_argument", "add_identity_arguments", "aircraft_profile", "link_identity",
           "warn_identity"]


def add_aircraft_argument(parser: argparse.ArgumentParser) -> None:
    """``--aircraft NAME|FILE``: a packaged profile (``hap-alpha``, ``arduplane-sitl``) or a profile file."""
    parser.add_argument("--aircraft", metavar="NAME|FILE", default=None,
                        help="aircraft profile: a packaged name (hap-alpha, arduplane-sitl) or a profile TOML "
                             "file (docs/aircraft.md); default hap-alpha")


def aircraft_profile(args: argparse.Namespace) -> Any:
    """The profile ``--aircraft`` names (default ``hap-alpha``); ``AircraftProfileError`` (exit 2) if bad."""
    from groundstation.aircraft import load_profile

    return load_profile(getattr(args, "aircraft", None))


def _mavlink_id(low: int) -> Any:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
        if not low <= value <= 255:
            raise argparse.ArgumentTypeError(f"must be in {low}..255, got {value}")
        return value

    return parse


def add_identity_arguments(parser: argparse.ArgumentParser) -> None:
    """``--system-id`` / ``--component-id``: the ids hapgs sends with (default 245/190, docs/ardupilot.md)."""
    from protocol.mavlink import GCS_COMPONENT_ID, GCS_SYSTEM_ID

    parser.add_argument("--system-id", type=_mavlink_id(1), default=GCS_SYSTEM_ID, metavar="ID",
                        help=f"hapgs's MAVLink system id (default {GCS_SYSTEM_ID}: not the 255 of QGroundControl / "
                             "Mission Planner, see docs/ardupilot.md 'Sharing the vehicle')")
    parser.add_argument("--component-id", type=_mavlink_id(1), default=GCS_COMPONENT_ID, metavar="ID",
                        help=f"hapgs's MAVLink component id (default {GCS_COMPONENT_ID})")


def link_identity(args: argparse.Namespace) -> dict[str, int]:
    """``open_link`` keyword arguments for the ids of ``args`` (defaults when the command has none)."""
    from protocol.mavlink import GCS_COMPONENT_ID, GCS_SYSTEM_ID

    return {"source_system": getattr(args, "system_id", GCS_SYSTEM_ID),
            "source_component": getattr(args, "component_id", GCS_COMPONENT_ID)}


def warn_identity(args: argparse.Namespace) -> None:
    """Say so on stderr when the ids are those of QGroundControl / Mission Planner (255/190)."""
    from protocol.mavlink import PILOT_GCS_COMPONENT_ID, PILOT_GCS_SYSTEM_ID

    ids = link_identity(args)
    if (ids["source_system"], ids["source_component"]) == (PILOT_GCS_SYSTEM_ID, PILOT_GCS_COMPONENT_ID):
        print(f"hapgs: warning: system/component id {PILOT_GCS_SYSTEM_ID}/{PILOT_GCS_COMPONENT_ID} are "
              "QGroundControl's and Mission Planner's defaults: with one of them on the same vehicle, "
              "acks and FTP replies reach both; use another --component-id", file=sys.stderr)
