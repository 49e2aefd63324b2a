"""The error of :mod:`groundstation.aircraft`."""

from __future__ import annotations

__all__ = ["AircraftProfileError"]


class AircraftProfileError(ValueError):
    """A profile is malformed or unknown: the message names the field, its value and the limit (``field``)."""

    def __init__(self, message: str, *, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field
