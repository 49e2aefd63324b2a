"""The audit log: who did what, when, with which result."""

from __future__ import annotations

import json
import logging
import sqlite3
from typing import Any

from ..core.identity import normalise_name
from ..db import Database, is_storage_fault, utc_now
from ..models import AuditRow, Operator

__all__ = ["AuditLog"]

logger = logging.getLogger(__name__)


def _jsonable(value: Any) -> Any:
    try:
        json.dumps(value)
        return value
    except (TypeError, ValueError):
        return repr(value)


def _name_key(name: str) -> str | None:
    try:
        return normalise_name(name)[1]
    except ValueError:
        return None


class AuditLog:
    """Append-only audit table.

    Parameters
    ----------
    db : Database
        The service database.
    """

    def __init__(self, db: Database) -> None:
        self._db = db

    def record(
        self,
        actor: Operator | str,
        action: str,
        /,
        *,
        target: str | None = None,
        result: str = "ok",
        **detail: Any,
    ) -> int:
        """Append one entry and return its id. ``detail`` values must be JSON-able (else repr).

        On a storage fault (a full disk) the entry is kept and written, with its original
        time, as soon as the disk takes writes again; the id is then ``-1``.
        """
        if isinstance(actor, Operator):
            name, role, person_id = actor.name, actor.role.name, actor.person_id
        else:
            name, role, person_id = str(actor), None, None
        clean = {k: _jsonable(v) for k, v in detail.items()}
        row = (utc_now(), name, role, action, target, result, json.dumps(clean, sort_keys=True), person_id)
        sql = ("INSERT INTO audit (at, actor, role, action, target, result, detail_json, actor_id) "
               "VALUES (?,?,?,?,?,?,?,?)")
        try:
            cursor = self._db.execute(sql, row)
        except sqlite3.OperationalError as exc:
            if not is_storage_fault(exc):
                raise
            self._db.defer(f"audit {action}", lambda conn: conn.execute(sql, row))
            return -1
        return int(cursor.lastrowid)

    def vehicle_callback(self, actor: str = "system"):
        """A ``audit(event, **fields)`` callable for the vehicle client (E2's interface)."""

        def audit(event: str, **fields: Any) -> None:
            result = str(fields.pop("result", "ok"))
            who = str(fields.pop("actor", actor))
            try:
                self.record(who, f"vehicle.{event}", target="vehicle", result=result, **fields)
            except Exception:  # the audit must never stop a command, above all an abort
                logger.exception("audit write failed for vehicle event %s", event)

        return audit

    def list(
        self,
        *,
        limit: int = 100,
        before_id: int | None = None,
        actor: str | None = None,
        action: str | None = None,
    ) -> list[AuditRow]:
        """Newest entries first, filtered; ``action`` matches a prefix (``run.`` → all run actions)."""
        return [AuditRow.from_row(r) for r in self._rows(limit=limit, before_id=before_id, actor=actor, action=action)]

    def page_json(self, **filters: Any) -> bytes:
        """:meth:`list` as the API's JSON array, made straight from the rows (each ``detail`` as stored).

        A 1000-entry page costs a fraction of decoding every entry and encoding it again.
        """
        parts = []
        dumps = json.dumps
        for r in self._rows(**filters):
            head = dumps({"id": r["id"], "at": r["at"], "actor": r["actor"], "role": r["role"], "action": r["action"],
                          "target": r["target"], "result": r["result"], "actor_id": r["actor_id"]},
                         separators=(",", ":"))
            parts.append(head[:-1] + ',"detail":' + (r["detail_json"] or "{}") + "}")
        return ("[" + ",".join(parts) + "]").encode()

    def _rows(self, *, limit: int = 100, before_id: int | None = None, actor: str | None = None,
              action: str | None = None) -> list[Any]:
        sql = "SELECT * FROM audit WHERE 1=1"
        params: list[Any] = []
        if before_id is not None:
            sql += " AND id < ?"
            params.append(before_id)
        if actor is not None:  # a person's entries under any spelling of their name, or a service actor
            sql += " AND (actor = ? OR actor_id = (SELECT id FROM persons WHERE name_key = ?))"
            params += [actor, _name_key(actor)]
        if action is not None:
            sql += " AND action LIKE ? ESCAPE '\\'"
            params.append(action.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_") + "%")
        sql += " ORDER BY id DESC LIMIT ?"
        params.append(limit)
        return self._db.query(sql, params)
