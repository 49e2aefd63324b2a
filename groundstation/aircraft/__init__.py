"""Aircraft profiles: one file per aircraft with its envelope, surfaces, mapping, modes, telemetry and catalogue.

``load_profile("hap-alpha")`` (the packaged default: the paper's HAP-alpha on the project's
SITL), ``load_profile("arduplane-sitl")`` (the ArduPlane 4.6.2 SITL's ``plane`` with the Lua
player) or ``load_profile("path/to/profile.toml")``. See docs/aircraft.md for the format.

Error tree::

    ValueError
     └── AircraftProfileError     a profile is malformed or unknown (names the field and the limit)
"""

from __future__ import annotations

import os
import tomllib
from importlib import resources
from pathlib import Path

from .catalogue import check_spec, peak_deflection_deg
from .errors import AircraftProfileError
from .profile import (
    ARDUPLANE_MODES,
    AUTOPILOTS,
    SURFACE_SOURCES,
    SURFACES,
    AircraftProfile,
    OnboardSettings,
    SurfaceOutput,
)

__all__ = [
    "AircraftProfile", "AircraftProfileError", "SurfaceOutput", "OnboardSettings", "SURFACES", "AUTOPILOTS",
    "SURFACE_SOURCES", "ARDUPLANE_MODES", "DEFAULT_PROFILE", "load_profile", "packaged_profiles", "parse_profile",
    "check_spec", "peak_deflection_deg",
]

#: The profile used when none is named: HAP-alpha, whose values are the paper's (Table 4, sec. 4.1).
DEFAULT_PROFILE = "hap-alpha"
_SUFFIX = ".toml"


def packaged_profiles() -> list[str]:
    """Names of the packaged profiles."""
    folder = resources.files("groundstation.aircraft.profiles")
    return sorted(p.name[: -len(_SUFFIX)] for p in folder.iterdir() if p.name.endswith(_SUFFIX))


def parse_profile(text: str | bytes, *, origin: str = "<text>", base_dir: Path | None = None) -> AircraftProfile:
    """Parse and validate profile TOML text.

    Raises
    ------
    AircraftProfileError
        Not TOML, or a field breaks a rule (the message starts with ``origin``).
    """
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise AircraftProfileError(f"aircraft profile {origin} is not UTF-8 text: {exc}") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise AircraftProfileError(f"aircraft profile {origin} is not valid TOML: {exc}") from exc
    try:
        return AircraftProfile.from_dict(data, base_dir=base_dir, origin=origin)
    except AircraftProfileError as exc:
        raise AircraftProfileError(f"aircraft profile {origin}: {exc}", field=exc.field) from exc


def load_profile(name_or_path: str | os.PathLike[str] | None = None) -> AircraftProfile:
    """A packaged profile by name, or a profile file by path (default :data:`DEFAULT_PROFILE`).

    A plain word (no path separator, no ``.toml``) is a packaged name; anything else a file.

    Raises
    ------
    AircraftProfileError
        Unknown name (lists the packaged ones), unreadable file, or an invalid profile.
    """
    target = DEFAULT_PROFILE if name_or_path is None else os.fspath(name_or_path)
    looks_like_path = os.sep in target or "/" in target or target.endswith(_SUFFIX)
    if not looks_like_path:
        names = packaged_profiles()
        if target not in names:
            raise AircraftProfileError(f"unknown aircraft {target!r}: packaged profiles are {', '.join(names)}; "
                                       "or give a profile file (…/NAME.toml)", field="aircraft")
        data = resources.files("groundstation.aircraft.profiles").joinpath(target + _SUFFIX).read_bytes()
        return parse_profile(data, origin=target)
    path = Path(target)
    try:
        data = path.read_bytes()
    except FileNotFoundError as exc:
        raise AircraftProfileError(f"aircraft profile file {target!r} does not exist", field="aircraft") from exc
    except OSError as exc:
        raise AircraftProfileError(f"aircraft profile file {target!r} cannot be read: {exc.strerror or exc}",
                                   field="aircraft") from exc
    return parse_profile(data, origin=target, base_dir=path.resolve().parent)
