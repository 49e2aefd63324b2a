"""What the live WebSocket sends periodically: telemetry and envelope (fast), run and vehicle (1 Hz)."""

from __future__ import annotations

import math
import time
from typing import Any

__all__ = ["live_sample", "vehicle_messages", "clean_json"]


def live_sample(services: Any, slow: bool) -> list[dict[str, Any]]:
    """Messages for one sampler tick; ``slow`` is true once a second."""
    out: list[dict[str, Any]] = []
    vehicle = services.vehicle
    if vehicle is not None:
        out.extend(vehicle.live_messages(slow))
    elif slow:
        out.append({"type": "vehicle", "link_alive": False, "mode": None, "player_state": None,
                    "heartbeat_age_s": None})
    if slow:
        latest = services.runs.latest()
        out.append({"type": "run", "run": services.runs.public(latest) if latest else None})
    return out


def vehicle_messages(vehicle: Any, slow: bool) -> list[dict[str, Any]]:
    """Telemetry and envelope messages (each tick) and vehicle status (``slow`` ticks) of a FlightControl."""
    now_ns = time.time_ns()
    att = vehicle.link.last("ATTITUDE")
    hud = vehicle.link.last("VFR_HUD")
    status = vehicle.monitor.latest()
    values = dict(status.values) if status is not None else {}
    surf = vehicle.latest_array(2)  # SURF: commanded and actual deflections
    telemetry = {
        "type": "telemetry", "t_ns": now_ns,
        "v_tas_m_s": values.get("v_tas_m_s", hud.msg.airspeed if hud is not None else None),
        "phi_deg": math.degrees(att.msg.roll) if att is not None else None,
        "theta_deg": math.degrees(att.msg.pitch) if att is not None else None,
        "psi_deg": math.degrees(att.msg.yaw) if att is not None else None,
        "nz": values.get("nz"), "alt_m": float(hud.msg.alt) if hud is not None else None,
        "surfaces_deg": None if surf is None else {"stabiliser": surf[3], "aileron": surf[4], "rudder": surf[5]},
        "load_ratio_max": values.get("load_ratio"),
    }
    out = [clean_json(telemetry)]
    if status is not None:
        ttl = {k: v for k, v in status.time_to_limit_s.items() if v is not None}
        nearest = min(ttl.items(), key=lambda kv: kv[1]) if ttl else (None, None)
        level = "abort" if status.abort else ("warn" if status.alerts else "ok")
        out.append(clean_json({"type": "envelope", "t_ns": now_ns, "status": level, "margins": dict(status.margins),
                           "time_to_limit_s": nearest[1], "limit": nearest[0],
                           "time_to_limit_by_rule_s": dict(status.time_to_limit_s),
                           "alerts": [a.to_dict() for a in status.alerts], "armed": vehicle.monitor.armed}))
    if slow:
        snap = vehicle.client.snapshot()
        out.append(clean_json({"type": "vehicle", "link_alive": vehicle.link_alive(), "mode": snap.mode_name,
                           "player_state": snap.player_state, "heartbeat_age_s": snap.heartbeat_age_s,
                           "player_index": snap.player_index}))
    return out


def clean_json(data: dict[str, Any]) -> dict[str, Any]:
    """Replace non-finite floats (JSON cannot carry them) with None, recursively."""
    out: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, float) and not math.isfinite(value):
            value = None
        elif isinstance(value, dict):
            value = clean_json(value)
        elif isinstance(value, list):
            value = [clean_json(v) if isinstance(v, dict) else v for v in value]
        out[key] = value
    return out
