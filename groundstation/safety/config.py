"""What the safety process needs to know to connect: :class:`SafetyConfig` (plain values only)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

__all__ = ["SafetyConfig"]


@dataclass(frozen=True)
class SafetyConfig:
    """How the safety process connects to the vehicle and watches it.

    Attributes
    ----------
    connection : str
        The vehicle link, a ``telemetry.link.open_link`` connection string.
    link_options : mapping
        Extra keyword arguments forwarded unchanged to ``open_link(connection, heartbeat=True,
        **link_options)`` — the place for link-level options such as MAVLink 2 signing.
    signing_key_file : str or None
        MAVLink 2 signing key file: the link signs what it sends and refuses unsigned or wrongly
        signed vehicle traffic. The path travels, never the key; the safety process reads it.
    system_id, component_id : int or None
        The vehicle's MAVLink ids; ``None`` pins them from the first autopilot heartbeat.
    rules : mapping
        ``EnvelopeRules.to_dict()`` of the rules in force.
    abort_timeout_s : float
        How long an ABORT is resent before giving up, s.
    abort_resend_s : float
        ABORT resend period, s.
    status_rate_hz : float
        Status records per second to the service (they are its liveness signal too), Hz.
    read_channel_map : bool
        Download ``/hapgs/channel_map.json`` from the vehicle once it is heard.
    command_timeout_s : float
        Wait for each COMMAND_ACK of VERIFY/ARM/START before resending, s.
    ordinary_nice : int or None
        The CPU priority (niceness) of the service's ordinary work: the safety process runs
        raised (where permitted) and starts its recorder process at this one.
    aircraft : str or None
        The aircraft profile (``groundstation.aircraft.load_profile``: a packaged name or an
        absolute file path); ``None`` is the default profile (HAP-alpha on the project's SITL).
        It says which telemetry feeds the envelope watch, in which modes a start is allowed,
        the mode names, the message rates asked for at connect and, for an autopilot that
        publishes only standard messages, the channel map (no download from the vehicle).
    aircraft_hash : str or None
        The profile's ``content_hash`` as the service loaded it: the safety process refuses to
        start on a profile file that changed since.
    forward : sequence of str
        Other ground stations to relay the vehicle to and their traffic back
        (``telemetry.link.Forwarder``; ``hapgs serve --forward``), connection strings.
    """

    connection: str
    link_options: Mapping[str, Any] = field(default_factory=dict)
    signing_key_file: str | None = None
    system_id: int | None = None
    component_id: int | None = None
    rules: Mapping[str, float] = field(default_factory=dict)
    abort_timeout_s: float = 3.0
    abort_resend_s: float = 0.05
    status_rate_hz: float = 10.0
    read_channel_map: bool = True
    command_timeout_s: float = 1.0
    ordinary_nice: int | None = None
    aircraft: str | None = None
    aircraft_hash: str | None = None
    forward: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """Plain values for the command pipe."""
        data = dataclasses.asdict(self)
        data["link_options"] = dict(self.link_options)
        data["rules"] = dict(self.rules)
        data["forward"] = list(self.forward)
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "SafetyConfig":
        """The inverse of :meth:`to_dict` (unknown keys are refused)."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown safety config field(s): {', '.join(unknown)}")
        values = dict(data)
        if "forward" in values:
            values["forward"] = tuple(values["forward"])
        return cls(**values)

    def with_identity(self, system_id: int, component_id: int) -> "SafetyConfig":
        """The same config with the vehicle identity fixed (a restart keeps a pinned identity)."""
        return dataclasses.replace(self, system_id=system_id, component_id=component_id)
