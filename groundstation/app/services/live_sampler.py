"""What the live WebSocket sends periodically: telemetry and envelope (fast), run and vehicle (1 Hz)."""

from __future__ import annotations

from typing import Any

__all__ = ["live_sample"]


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
