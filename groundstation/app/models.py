"""Rows of the database as frozen dataclasses (not API schemas; see :mod:`.schemas`)."""

from __future__ import annotations

import json
import sqlite3
from dataclasses import dataclass
from typing import Any

from .core.security import Role

__all__ = ["Operator", "PersonRow", "TokenRow", "RunRow", "FlightRow", "ProposalRow", "CardRow", "AuditRow", "SYSTEM"]


@dataclass(frozen=True, slots=True)
class Operator:
    """Who is acting: a token holder, or the service itself (``system``, ``envelope``)."""

    name: str
    role: Role
    token_id: int | None = None
    person_id: int | None = None  # the person holding the token; ``None`` for the service's own actors


SYSTEM = Operator("system", Role.director)


@dataclass(frozen=True, slots=True)
class PersonRow:
    """A person: the principal behind tokens; ``name_key`` is unique (see ``core.identity``)."""

    id: int
    name: str
    name_key: str
    created_at: str

    @classmethod
    def from_row(cls, row: sqlite3.Row) -> "PersonRow":
        return cls(**dict(row))


@dataclass(frozen=True, slots=True)
class TokenRow:
    id: int
    name: str
    role: str
    secret_sha256: str
    created_at: str
    revoked_at: str | None
    person_id: int | None = None

    @classmethod
    def from_row(cls, row: sqlite3.Row) -> "TokenRow":
        return cls(**dict(row))


@dataclass(frozen=True, slots=True)
class ProposalRow:
    id: int
    manoeuvre_id: str
    kind: str
    spec: dict[str, Any]
    content_hash: str
    note: str
    author: str
    created_at: str
    status: str
    approved_by: str | None
    approved_at: str | None
    basis: str | None
    author_id: int | None = None
    approved_by_id: int | None = None

    @classmethod
    def from_row(cls, row: sqlite3.Row) -> "ProposalRow":
        data = dict(row)
        data["spec"] = json.loads(data.pop("spec_json"))
        return cls(**data)


@dataclass(frozen=True, slots=True)
class CardRow:
    id: str
    name: str
    entries: list[str]
    builtin: bool
    created_by: str
    created_at: str
    created_by_id: int | None = None

    @classmethod
    def from_row(cls, row: sqlite3.Row) -> "CardRow":
        data = dict(row)
        data["entries"] = json.loads(data.pop("entries_json"))
        data["builtin"] = bool(data["builtin"])
        return cls(**data)


@dataclass(frozen=True, slots=True)
class FlightRow:
    id: int
    name: str
    notes: str
    metadata: dict[str, Any]
    state: str
    opened_by: str
    opened_at: str
    closed_at: str | None
    recording_files: list[str]
    recording_stats: dict[str, Any]
    opened_by_id: int | None = None

    @classmethod
    def from_row(cls, row: sqlite3.Row) -> "FlightRow":
        data = dict(row)
        data["metadata"] = json.loads(data.pop("metadata_json"))
        data["recording_files"] = json.loads(data.pop("recording_files_json"))
        data["recording_stats"] = json.loads(data.pop("recording_stats_json"))
        return cls(**data)


@dataclass(frozen=True, slots=True)
class RunRow:
    id: int
    manoeuvre_id: str
    content_hash: str
    spec: dict[str, Any]
    flight_id: int | None
    card_id: str | None
    card_index: int | None
    state: str
    reason: str | None
    interrupted: bool
    created_by: str
    created_at: str
    updated_at: str
    upload: dict[str, Any] | None
    created_by_id: int | None = None
    verdict: dict[str, Any] | None = None  # the quick-look verdict (issue 14), once asked for

    @classmethod
    def from_row(cls, row: sqlite3.Row) -> "RunRow":
        data = dict(row)
        data["spec"] = json.loads(data.pop("spec_json"))
        upload = data.pop("upload_json")
        data["upload"] = None if upload is None else json.loads(upload)
        verdict = data.pop("verdict_json", None)
        data["verdict"] = None if verdict is None else json.loads(verdict)
        data["interrupted"] = bool(data["interrupted"])
        return cls(**data)


@dataclass(frozen=True, slots=True)
class AuditRow:
    id: int
    at: str
    actor: str
    role: str | None
    action: str
    target: str | None
    result: str
    detail: dict[str, Any]
    actor_id: int | None = None

    @classmethod
    def from_row(cls, row: sqlite3.Row) -> "AuditRow":
        data = dict(row)
        data["detail"] = json.loads(data.pop("detail_json"))
        return cls(**data)
