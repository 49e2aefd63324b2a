"""Errors of :mod:`manoeuvre_lib`.

Error tree::

    ValueError
    └── ManoeuvreDefinitionError      a spec, signal or table breaks a rule (names field, value, limit)
        └── TableFormatError          a table file is malformed or its table_sha256 does not match
    LookupError
    └── KeyError
        └── UnknownManoeuvreError     no catalogue entry with that id (lists the closest ids)
"""

from __future__ import annotations

__all__ = ["ManoeuvreDefinitionError", "TableFormatError", "UnknownManoeuvreError"]


class ManoeuvreDefinitionError(ValueError):
    """A manoeuvre definition, signal or table breaks a rule.

    The message names the field, its value and the limit it breaks, for example
    ``amplitude_deg = 20.0 exceeds the stabiliser position limit of 15.0 deg``.
    ``field`` holds the field name for programmatic use (``None`` when not applicable).
    """

    def __init__(self, message: str, *, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


class TableFormatError(ManoeuvreDefinitionError):
    """A table file does not follow the ``hapgs-table 1`` format of docs/protocol.md."""


class UnknownManoeuvreError(KeyError):
    """No catalogue entry has the requested id; the message lists the closest ids.

    A ``KeyError`` (and so a ``LookupError``) so that :class:`Catalogue` behaves as a
    ``Mapping`` (``in``, ``.get``); ``str()`` gives the plain message.
    """

    def __init__(self, message: str, *, manoeuvre_id: str = "") -> None:
        super().__init__(message)
        self.manoeuvre_id = manoeuvre_id

    def __str__(self) -> str:  # LookupError/KeyError would otherwise quote the message
        return str(self.args[0]) if self.args else ""
