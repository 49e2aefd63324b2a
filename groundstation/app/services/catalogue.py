"""The catalogue as the service sees it: packaged Table 5 entries plus API proposals.

The *effective* definition of an id is its newest approved proposal, else the packaged entry.
A definition is flyable only when it carries an approval whose content hash equals the hash
of the definition now (unchanged since approval).
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.errors import Conflict, Forbidden, InvalidInput, NotFound
from ..db import Database, utc_now
from ..models import Operator, ProposalRow

__all__ = ["Definition", "CatalogueService", "jsonable"]


def jsonable(value: Any) -> Any:
    """Convert dataclasses, enums, numpy values and tuples into plain JSON values."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return jsonable(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _same_person(proposal: ProposalRow, operator: Operator) -> bool:
    """Four-eyes: is ``operator`` the author? By person id; by normalised name where an id is missing."""
    if proposal.author_id is not None and operator.person_id is not None:
        return proposal.author_id == operator.person_id
    from ..core.identity import migration_key

    return migration_key(proposal.author)[1] == migration_key(operator.name)[1]


@dataclass(frozen=True, slots=True)
class Definition:
    """One effective catalogue definition."""

    id: str
    spec: Any  # manoeuvre_lib.ManoeuvreSpec
    approval: dict[str, str] | None
    source: str  # "packaged" | "proposal"
    content_hash: str = ""  # of ``spec``, computed once (a frozen spec cannot change)

    @classmethod
    def of(cls, manoeuvre_id: str, spec: Any, approval: dict[str, str] | None, source: str) -> "Definition":
        return cls(manoeuvre_id, spec, approval, source, spec.content_hash)

    @property
    def approved(self) -> bool:
        return self.approval is not None and self.approval.get("content_hash") == self.content_hash


def _approval_dict(approval: Any) -> dict[str, str] | None:
    if approval is None:
        return None
    data = jsonable(approval)
    keys = ("approved_by", "approved_at", "basis", "content_hash")
    return {k: "" if data.get(k) is None else str(data.get(k)) for k in keys}


class CatalogueService:
    """Reads the packaged catalogue once and the proposals from the database."""

    def __init__(self, db: Database, catalogue: Any = None) -> None:
        """``catalogue``: the aircraft's (``AircraftProfile.catalogue()``); default the packaged Table 5."""
        import manoeuvre_lib as lib

        self._db = db
        self._lib = lib
        entries = lib.load_catalogue() if catalogue is None else catalogue
        entries = entries.values() if isinstance(entries, Mapping) else entries
        self._packaged: dict[str, Definition] = {}
        for entry in entries:
            spec = entry.spec
            self._packaged[spec.id] = Definition.of(spec.id, spec, _approval_dict(entry.approval), "packaged")
        self._properties: dict[str, dict[str, Any]] = {}
        self._parsed: dict[str, Any] = {}  # proposal spec JSON -> ManoeuvreSpec (parsing validates: cache it)

    # -- reading -------------------------------------------------------------------------
    def ids(self) -> list[str]:
        """Every id: packaged ones in catalogue order, then new ones from proposals."""
        extra = [r[0] for r in self._db.query("SELECT DISTINCT manoeuvre_id FROM proposals ORDER BY manoeuvre_id")]
        return list(self._packaged) + [i for i in extra if i not in self._packaged]

    def exists(self, manoeuvre_id: str) -> bool:
        return manoeuvre_id in self._packaged or self._db.query_one(
            "SELECT 1 FROM proposals WHERE manoeuvre_id=? LIMIT 1", (manoeuvre_id,)) is not None

    def _latest_approved(self, manoeuvre_id: str) -> ProposalRow | None:
        row = self._db.query_one(
            "SELECT * FROM proposals WHERE manoeuvre_id=? AND status='approved' ORDER BY approved_at DESC, id DESC LIMIT 1",
            (manoeuvre_id,),
        )
        return None if row is None else ProposalRow.from_row(row)

    def get(self, manoeuvre_id: str, *, field: str = "path.manoeuvre_id") -> Definition:
        """The effective definition of ``manoeuvre_id``; :class:`NotFound` naming ``field``."""
        proposal = self._latest_approved(manoeuvre_id)
        if proposal is not None:
            return self._from_proposal(proposal)
        if manoeuvre_id in self._packaged:
            return self._packaged[manoeuvre_id]
        row = self._db.query_one(  # a new manoeuvre that is only proposed: visible, not flyable
            "SELECT * FROM proposals WHERE manoeuvre_id=? ORDER BY id DESC LIMIT 1", (manoeuvre_id,))
        if row is not None:
            pending = ProposalRow.from_row(row)
            return Definition.of(manoeuvre_id, self._spec(pending.spec), None, "proposal")
        raise NotFound(f"no manoeuvre with id {manoeuvre_id!r} in the catalogue", field=field)

    def _spec(self, spec_dict: dict[str, Any]) -> Any:
        key = json.dumps(spec_dict, sort_keys=True)
        spec = self._parsed.get(key)
        if spec is None:
            spec = self._parsed[key] = self._lib.ManoeuvreSpec.from_dict(spec_dict)
        return spec

    def _from_proposal(self, proposal: ProposalRow) -> Definition:
        approval = {"approved_by": proposal.approved_by or "", "approved_at": proposal.approved_at or "",
                    "basis": proposal.basis or "", "content_hash": proposal.content_hash}
        return Definition.of(proposal.manoeuvre_id, self._spec(proposal.spec), approval, "proposal")

    def require_approved(self, manoeuvre_id: str, *, field: str = "body.manoeuvre_id") -> Definition:
        """The definition if approved and unchanged; :class:`Conflict` ``not_approved`` otherwise."""
        definition = self.get(manoeuvre_id, field=field)
        if not definition.approved:
            why = "has no approval" if definition.approval is None else (
                f"changed since approval (approved {definition.approval['content_hash']}, now {definition.content_hash})")
            raise Conflict(f"manoeuvre {manoeuvre_id!r} {why}; only approved, unchanged definitions fly",
                           code="not_approved", field=field)
        return definition

    def pending_counts(self) -> dict[str, int]:
        return {r[0]: int(r[1]) for r in self._db.query(
            "SELECT manoeuvre_id, COUNT(*) FROM proposals WHERE status='pending' GROUP BY manoeuvre_id")}

    def summary(self, definition: Definition, pending: int = 0) -> dict[str, Any]:
        spec = definition.spec
        return {
            "id": definition.id,
            "surface": jsonable(spec.surface),
            "kind": spec.kind,
            "direction": spec.direction,
            "content_hash": definition.content_hash,
            "approved": definition.approved,
            "source": definition.source,
            "pending_proposals": pending,
        }

    def list(self) -> list[dict[str, Any]]:
        """Summaries of every effective definition (three queries, whatever the catalogue size)."""
        pending = self.pending_counts()
        approved: dict[str, ProposalRow] = {}
        for row in self._db.query("SELECT * FROM proposals WHERE status='approved' ORDER BY approved_at, id"):
            approved[row["manoeuvre_id"]] = ProposalRow.from_row(row)  # newest wins
        out = []
        for manoeuvre_id in self.ids():
            if manoeuvre_id in approved:
                definition = self._from_proposal(approved[manoeuvre_id])
            elif manoeuvre_id in self._packaged:
                definition = self._packaged[manoeuvre_id]
            else:
                definition = self.get(manoeuvre_id)
            out.append(self.summary(definition, pending.get(manoeuvre_id, 0)))
        return out

    def properties(self, spec: Any) -> dict[str, Any]:
        """Signal properties of the executed (rate-limited) signal, JSON-able (cached by content hash)."""
        key = spec.content_hash
        cached = self._properties.get(key)
        if cached is None:
            designed = self._lib.design(spec)
            signal = getattr(designed, "executed", designed)
            cached = self._properties[key] = jsonable(self._lib.signal_properties(signal))
        return cached

    def detail(self, manoeuvre_id: str) -> dict[str, Any]:
        definition = self.get(manoeuvre_id)
        out = self.summary(definition, self.pending_counts().get(manoeuvre_id, 0))
        out.update(spec=definition.spec.to_dict(), approval=definition.approval,
                   properties=self.properties(definition.spec))
        return out

    def render(self, spec: Any, *, rate_hz: float = 100.0, ideal: bool = False) -> Any:
        """The time-indexed table (``manoeuvre_lib.Table``)."""
        if ideal:
            return self._lib.render_table(spec, rate_hz=rate_hz, ideal=True)
        return self._lib.render_table(spec, rate_hz=rate_hz)

    @staticmethod
    def check_preview_rate(rate_hz: float) -> None:
        """:class:`InvalidInput` unless ``rate_hz`` is a preview rate (1 .. 1000 Hz)."""
        if not math.isfinite(rate_hz) or not (1.0 <= rate_hz <= 1000.0):
            raise InvalidInput(f"rate_hz = {rate_hz} is outside [1, 1000] Hz", field="query.rate_hz")

    def preview(self, manoeuvre_id: str, *, rate_hz: float, ideal: bool) -> dict[str, Any]:
        self.check_preview_rate(rate_hz)
        definition = self.get(manoeuvre_id)
        try:
            table = self.render(definition.spec, rate_hz=rate_hz, ideal=ideal)
        except (ValueError, ArithmeticError) as exc:
            raise InvalidInput(str(exc), field=f"query.{getattr(exc, 'field', None) or 'rate_hz'}") from exc
        columns = ["t_s", "stabiliser_deg", "aileron_deg", "rudder_deg"]
        out: dict[str, Any] = {"id": manoeuvre_id, "rate_hz": rate_hz, "ideal": ideal,
                               "content_hash": definition.content_hash, "columns": columns}
        for name in columns:
            out[name] = jsonable(np.asarray(getattr(table, name), dtype=float))
        out["properties"] = self.properties(definition.spec)
        return out

    # -- proposals -------------------------------------------------------------------------
    def parse_spec(self, spec: Mapping[str, Any]) -> Any:
        """Validate a spec dict; :class:`InvalidInput` naming ``body.spec.<field>``."""
        try:
            parsed = self._lib.ManoeuvreSpec.from_dict(spec)
            # what is stored is shown (detail, preview, properties) and may fly: it must design,
            # render and measure now, or every later read of it would fail
            self.render(parsed)
            self.properties(parsed)
        except (ValueError, TypeError, ArithmeticError) as exc:
            field = getattr(exc, "field", None)
            detail = str(exc) if isinstance(exc, (ValueError, TypeError)) else \
                f"spec does not design into a table: {type(exc).__name__}: {exc}"
            raise InvalidInput(detail, field="body.spec" + (f".{field}" if field else "")) from exc
        return parsed

    def propose(self, operator: Operator, spec_dict: Mapping[str, Any], note: str) -> ProposalRow:
        spec = self.parse_spec(spec_dict)
        kind = "change" if self.exists(spec.id) else "new"
        cursor = self._db.execute(
            "INSERT INTO proposals (manoeuvre_id, kind, spec_json, content_hash, note, author, created_at, author_id) "
            "VALUES (?,?,?,?,?,?,?,?)",
            (spec.id, kind, json.dumps(spec.to_dict(), sort_keys=True), spec.content_hash, note,
             operator.name, utc_now(), operator.person_id),
        )
        return self.proposal(int(cursor.lastrowid))

    def proposal(self, proposal_id: int) -> ProposalRow:
        row = self._db.query_one("SELECT * FROM proposals WHERE id=?", (proposal_id,))
        if row is None:
            raise NotFound(f"no proposal with id {proposal_id}", field="path.proposal_id")
        return ProposalRow.from_row(row)

    def proposals(self, status: str | None = None) -> list[ProposalRow]:
        if status is None:
            rows = self._db.query("SELECT * FROM proposals ORDER BY id DESC")
        else:
            rows = self._db.query("SELECT * FROM proposals WHERE status=? ORDER BY id DESC", (status,))
        return [ProposalRow.from_row(r) for r in rows]

    def approve(self, operator: Operator, proposal_id: int, *, basis: str, content_hash: str) -> ProposalRow:
        """Approve a pending proposal by a person other than its author."""
        with self._db.transaction() as conn:
            row = conn.execute("SELECT * FROM proposals WHERE id=?", (proposal_id,)).fetchone()
            if row is None:
                raise NotFound(f"no proposal with id {proposal_id}", field="path.proposal_id")
            proposal = ProposalRow.from_row(row)
            if proposal.status != "pending":
                raise Conflict(f"proposal {proposal_id} is {proposal.status!r}; only a pending proposal can be approved",
                               allowed=["pending"])
            if _same_person(proposal, operator):
                raise Forbidden(f"{operator.name!r} wrote proposal {proposal_id} (as {proposal.author!r}, person "
                                f"{proposal.author_id}) and cannot approve it; approval needs a different person",
                                code="self_approval")
            if content_hash != proposal.content_hash:
                raise Conflict(f"content_hash {content_hash!r} is not the proposal's {proposal.content_hash!r}; "
                               "review the current definition", code="hash_mismatch", field="body.content_hash")
            # the stored dict must still hash to what was proposed (no tampering in the database)
            spec = self._lib.ManoeuvreSpec.from_dict(proposal.spec)
            if spec.content_hash != proposal.content_hash:
                raise Conflict(f"proposal {proposal_id} no longer matches its content hash", code="hash_mismatch")
            conn.execute("UPDATE proposals SET status='superseded' WHERE manoeuvre_id=? AND status='approved'",
                         (proposal.manoeuvre_id,))
            conn.execute("UPDATE proposals SET status='approved', approved_by=?, approved_at=?, basis=?, "
                         "approved_by_id=? WHERE id=?",
                         (operator.name, utc_now(), basis, operator.person_id, proposal_id))
        return self.proposal(proposal_id)

    @staticmethod
    def proposal_public(p: ProposalRow) -> dict[str, Any]:
        approval = None
        if p.approved_by is not None:
            approval = {"approved_by": p.approved_by, "approved_at": p.approved_at or "", "basis": p.basis or "",
                        "content_hash": p.content_hash, "approved_by_id": p.approved_by_id}
        return {"proposal_id": p.id, "manoeuvre_id": p.manoeuvre_id, "kind": p.kind, "spec": p.spec,
                "content_hash": p.content_hash, "note": p.note, "author": p.author, "author_id": p.author_id,
                "created_at": p.created_at,
                "status": p.status, "approval": approval}
