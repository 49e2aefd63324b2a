"""The aircraft profile as the safety process uses it (:class:`AircraftSide`).

The service names the profile in :class:`~.config.SafetyConfig` (``aircraft``, a packaged name
or an absolute file path, and its ``aircraft_hash``); the safety process loads it once and takes
from it only what faces the vehicle:

- which telemetry feeds each envelope quantity (``TelemetrySources``: the monitor, the
  snapshot and the pre-start checks read ArduPilot's VFR_HUD / SCALED_IMU / ATTITUDE through it),
- in which modes a start is allowed and what each mode is called (ArduPlane's CRUISE is
  ``custom_mode`` 7, not the project SITL's HOLD 0),
- the message rates to ask for at connect (ArduPilot streams ~1 Hz by default, per link),
- for an autopilot that publishes only standard messages (``telemetry.surfaces =
  "SERVO_OUTPUT_RAW"``): the channel map built from the profile's servo mapping, so the
  recording and the live surfaces come from SERVO_OUTPUT_RAW and nothing is downloaded from a
  vehicle that has no ``/hapgs/channel_map.json``,
- the ``aircraft`` metadata of the flight recording (the export's speed envelope).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Mapping
from typing import Any

from protocol.mavlink import mavlink

__all__ = ["AircraftSide", "load_aircraft"]

log = logging.getLogger(__name__)


def load_aircraft(ref: str | None, expected_hash: str | None = None) -> "AircraftSide | None":
    """The profile ``ref`` names (``None``: no profile, the project SITL's defaults everywhere).

    Raises
    ------
    AircraftProfileError
        Unknown name or invalid file.
    ValueError
        The file's content hash is not ``expected_hash`` (it changed after the service loaded it).
    """
    if ref is None:
        return None
    from groundstation.aircraft import load_profile

    profile = load_profile(ref)
    if expected_hash is not None and profile.content_hash != expected_hash:
        raise ValueError(f"aircraft profile {ref} changed since the service loaded it "
                         f"({profile.content_hash} is not {expected_hash}); restart the service")
    return AircraftSide(profile)


class AircraftSide:
    """What the safety core needs of one aircraft profile (see the module docstring)."""

    def __init__(self, profile: Any) -> None:
        self.profile = profile
        self.name: str = profile.name
        self.sources = profile.sources
        self.start_modes: dict[int, str] = profile.start_mode_table()
        self.mode_names: dict[int, str] = profile.mode_names()
        self.message_rates_hz: dict[str, float] = dict(profile.message_rates_hz)
        self.servo_outputs = tuple(profile.outputs) if profile.surface_source == "SERVO_OUTPUT_RAW" else ()
        self.channel_map: Any = None
        if self.servo_outputs:
            from telemetry.channels import ChannelMap, ServoOutput

            airspeed = "eas" if "VFR_HUD.airspeed_eas" in self.sources.v_tas else "tas"
            self.channel_map = ChannelMap.for_autopilot(
                [ServoOutput(o.surface, o.servo, o.pwm_trim, o.pwm_per_deg) for o in self.servo_outputs],
                airspeed=airspeed)

    @property
    def reads_channel_map(self) -> bool:
        """Whether the vehicle has a channel map to download (the project's SITL player has)."""
        return self.channel_map is None

    def mode_name(self, custom_mode: int | None) -> str | None:
        """The profile's name of ``custom_mode`` (``MODE_<n>`` for one it does not name)."""
        if custom_mode is None:
            return None
        return self.mode_names.get(int(custom_mode), f"MODE_{custom_mode}")

    def surfaces_deg(self, servo_output_raw: Any) -> dict[str, float] | None:
        """Deflections from SERVO_OUTPUT_RAW through the profile's mapping, deg (LN 9300 signs)."""
        if not self.servo_outputs or servo_output_raw is None:
            return None
        out: dict[str, float] = {}
        for o in self.servo_outputs:
            pwm = getattr(servo_output_raw, f"servo{o.servo}_raw", None)
            if pwm:
                out[o.surface] = o.deflection_deg(float(pwm))
        return out or None

    def recording_metadata(self) -> dict[str, str]:
        """The ``aircraft`` metadata record of a flight recording (strings; speeds in m/s)."""
        r = self.profile.rules
        return {"name": self.name, "label": self.profile.label, "autopilot": self.profile.autopilot,
                "content_hash": self.profile.content_hash, "v_s_m_s": str(r.v_s_m_s),
                "v_o_min_m_s": str(r.v_o_min_m_s), "v_o_max_m_s": str(r.v_o_max_m_s), "v_ne_m_s": str(r.v_ne_m_s)}

    def request_rates(self, client: Any, *, closed: threading.Event, attempts: int = 3) -> dict[str, bool]:
        """``MAV_CMD_SET_MESSAGE_INTERVAL`` for each of the profile's rates; which ones were accepted.

        Runs on a thread of its own (never the receive thread: it waits for acks).
        """
        done: dict[str, bool] = {}
        for name, rate_hz in self.message_rates_hz.items():
            message_id = getattr(mavlink, f"MAVLINK_MSG_ID_{name}", None)
            if message_id is None:
                log.warning("aircraft %s asks for unknown message %s; skipped", self.name, name)
                done[name] = False
                continue
            done[name] = False
            for _ in range(attempts):
                if closed.is_set():
                    return done
                try:
                    client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (message_id, 1e6 / rate_hz))
                    done[name] = True
                    break
                except Exception as exc:  # noqa: BLE001 - a refused rate is reported, the link goes on
                    log.warning("message interval %s %.0f Hz: %s", name, rate_hz, exc)
                    time.sleep(0.5)
        return done


def plain(values: Mapping[str, Any]) -> dict[str, Any]:
    """Only the plain values of ``values`` (for records and events)."""
    return {k: v for k, v in values.items() if isinstance(v, (str, int, float, bool)) or v is None}
