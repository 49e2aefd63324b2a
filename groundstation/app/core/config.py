"""Service settings, built by one factory so tests can swap them.

Environment variables (read by :func:`get_settings` only): ``HAPGS_DATA`` (data directory),
``HAPGS_MAVLINK`` (connection string; unset = embedded SITL, ``none`` = no vehicle),
``HAPGS_CORS_ORIGINS`` (comma-separated; unset = CORS closed).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal

__all__ = ["Settings", "get_settings", "VehicleMode"]

VehicleMode = Literal["embedded", "connect", "off"]


@dataclass(frozen=True)
class Settings:
    """Everything the service needs to start.

    Attributes
    ----------
    data_dir : Path
        Holds ``hapgs.sqlite3`` and ``recordings/`` (MCAP files).
    vehicle_mode : {"embedded", "connect", "off"}
        ``embedded`` starts the SITL on loopback and connects to it; ``connect`` uses
        ``mavlink``; ``off`` runs without a vehicle (catalogue, cards, audit only).
    mavlink : str or None
        Connection string for ``connect`` (for example ``udpout:127.0.0.1:14550``).
    cors_origins : tuple of str
        Allowed browser origins; empty keeps CORS closed.
    live_rate_hz : float
        Rate of telemetry and envelope messages on the live WebSocket, Hz.
    abort_timeout_s : float
        How long the abort resends before giving up, s.
    sitl_speed : float
        Real-time factor of the embedded SITL (1 = real time).
    identification_workers : int
        Full estimations (``POST /flights/{id}/identification``) running at once, each in a
        worker process at a lower CPU priority.
    identification_queue : int
        Estimations queued or running at once, all flights together; one more is ``503 busy``.
    envelope_rules_path : Path or None
        JSON or TOML file of envelope rules (``EnvelopeRules`` field names); unset = defaults.
    vehicle_system_id, vehicle_component_id : int or None
        The vehicle's MAVLink ids. ``None``: pinned from its first autopilot heartbeat (and
        shown in ``GET /health``). Messages from any other sender are counted, never acted on.
    link_options : mapping
        Keyword arguments forwarded unchanged to ``telemetry.link.open_link`` by the safety
        process (link-level options such as MAVLink 2 signing).
    safety_stall_s : float
        A safety process without a status record for this long is killed and restarted, s
        (a dead one is seen at once).
    heavy_workers : int
        Worker processes for previews and rehearsals (CPU-heavy reads), at the lowest priority.
    heavy_queue : int
        Heavy requests running or waiting at once; more are answered ``503 busy``.
    disk_reserve_bytes : int
        Free space the pre-start check keeps on top of what the run's recording needs, B.
    recording_rate_bytes_s : float
        Recording rate assumed by the pre-start disk check until the recorder has measured one, B/s.
    signing_key_file : Path or None
        MAVLink 2 signing key file (``hapgs signing keygen``); set, the vehicle link signs what
        it sends and refuses unsigned vehicle traffic. The key is read when the link opens and
        never stored anywhere else.
    aircraft : str or None
        The aircraft profile (``hapgs serve --aircraft``): a packaged name (``hap-alpha``,
        ``arduplane-sitl``) or a profile file (docs/aircraft.md); ``None`` is ``hap-alpha``. It
        gives the envelope rules (under ``envelope_rules_path``'s values), the catalogue, the
        start modes and mode names, and the telemetry the watch reads.
    forward : tuple of str
        Other ground stations the vehicle's stream is relayed to, and their traffic back
        (``hapgs serve --forward udpout:HOST:PORT``, repeatable).
    """

    data_dir: Path = Path("hapgs-data")
    vehicle_mode: VehicleMode = "off"
    mavlink: str | None = None
    cors_origins: tuple[str, ...] = ()
    live_rate_hz: float = 10.0
    abort_timeout_s: float = 3.0
    sitl_speed: float = 1.0
    identification_workers: int = 1
    identification_queue: int = 4
    envelope_rules_path: Path | None = None
    vehicle_system_id: int | None = None
    vehicle_component_id: int | None = None
    link_options: Mapping[str, Any] = field(default_factory=dict)
    safety_stall_s: float = 3.0
    heavy_workers: int = 1
    heavy_queue: int = 8
    disk_reserve_bytes: int = 64 * 1024 * 1024
    recording_rate_bytes_s: float = 250_000.0
    signing_key_file: Path | None = None
    aircraft: str | None = None
    forward: tuple[str, ...] = ()

    def aircraft_profile(self):  # -> groundstation.aircraft.AircraftProfile
        """The aircraft profile in force (loaded once per name; ``AircraftProfileError`` names a bad one)."""
        key = self.aircraft_reference()
        profile = _PROFILES.get(key)
        if profile is None:
            from groundstation.aircraft import load_profile

            profile = _PROFILES[key] = load_profile(self.aircraft)
        return profile

    def aircraft_reference(self) -> str | None:
        """``aircraft`` as the safety process loads it: a packaged name, or a file as an absolute path."""
        if self.aircraft is None:
            return None
        text = str(self.aircraft)
        if "/" in text or text.endswith(".toml"):
            return str(Path(text).resolve())
        return text

    def signing_key(self) -> bytes | None:
        """The signing key from ``signing_key_file`` (``SigningKeyError`` names a bad file), or None."""
        if self.signing_key_file is None:
            return None
        from protocol.signing import load_key_file

        return load_key_file(self.signing_key_file)

    def envelope_rules(self):  # -> groundstation.envelope.EnvelopeRules
        """The envelope rules: the file's values over the aircraft's (``EnvelopeRuleError`` names a bad one).

        The aircraft's are its profile's ``[envelope]`` (HAP-alpha's: the defaults, Table 4).
        """
        from groundstation.envelope import EnvelopeRules

        base = self.aircraft_profile().rules
        if self.envelope_rules_path is None:
            return base
        path = Path(self.envelope_rules_path)
        text = path.read_text(encoding="utf-8")
        if path.suffix.lower() == ".toml":
            import tomllib

            data = tomllib.loads(text)
        else:
            import json

            data = json.loads(text)
        return EnvelopeRules.from_dict({**base.to_dict(), **data.get("envelope", data)})

    @property
    def db_path(self) -> Path:
        """The SQLite database file."""
        return self.data_dir / "hapgs.sqlite3"

    @property
    def recordings_dir(self) -> Path:
        """Where flight recordings (MCAP) are written."""
        return self.data_dir / "recordings"

    @property
    def identification_dir(self) -> Path:
        """Where estimations write their tables and plots (one folder per estimation)."""
        return self.data_dir / "identification"


_PROFILES: dict[str | None, Any] = {}


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """Build settings from the environment (cached; override in tests)."""
    mavlink = os.environ.get("HAPGS_MAVLINK")
    if mavlink is None:
        mode: VehicleMode = "embedded"
    elif mavlink.lower() == "none":
        mode, mavlink = "off", None
    else:
        mode = "connect"
    origins = tuple(o.strip() for o in os.environ.get("HAPGS_CORS_ORIGINS", "").split(",") if o.strip())
    return Settings(
        data_dir=Path(os.environ.get("HAPGS_DATA", "hapgs-data")),
        vehicle_mode=mode,
        mavlink=mavlink,
        cors_origins=origins,
        signing_key_file=Path(os.environ["HAPGS_SIGNING_KEY_FILE"]) if os.environ.get("HAPGS_SIGNING_KEY_FILE") else None,
    )
