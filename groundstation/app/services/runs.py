"""Runs: one manoeuvre flown once, as a state machine persisted in SQLite.

::

    planned → uploading → verified → armed → running → completed
    any non-terminal ──abort──→ aborted ;  any non-terminal ──error──→ failed

Every transition is a compare-and-set in one transaction (so an abort racing an upload
wins cleanly) and is written to ``run_history`` and the audit log.

Nothing flies outside an open, recording flight: a step into one of :data:`FLYING`
(uploading, verified, armed, running) checks, in the same transaction, that the run's flight
is open (``409 flight_closed``) and that its recording is running (``409 not_recording``,
asked of the flight service). Closing a flight (``FlightService.close``) refuses while a run
is past ``planned`` and cancels its planned runs in one transaction, so a close racing a plan
or an upload leaves either a cancelled run or a refused close, never a run in a closed flight.

A run that *ends* (completed, aborted, failed) while the disk takes no writes still ends: the
new state is kept in memory, answered by every read (``persisted: false``) and written as
soon as the disk takes it again (:meth:`Database.defer`). Other transitions fail with the
storage error (the API answers ``503 storage_unavailable``) before anything is sent.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import sqlite3
import threading
from collections.abc import Callable
from typing import Any

from ..core.errors import Conflict, InvalidInput, NotFound
from ..db import Database, is_storage_fault, utc_now
from ..models import Operator, RunRow
from .audit import AuditLog
from .cards import CardService
from .catalogue import CatalogueService

__all__ = ["RunService", "TRANSITIONS", "TERMINAL", "ACTIVE", "FLYING", "RESTART_REASON", "CANCEL_REASON"]

logger = logging.getLogger(__name__)

TRANSITIONS: dict[str, frozenset[str]] = {
    "planned": frozenset({"uploading", "aborted", "failed"}),
    "uploading": frozenset({"verified", "aborted", "failed"}),
    "verified": frozenset({"armed", "aborted", "failed"}),
    "armed": frozenset({"running", "aborted", "failed"}),
    "running": frozenset({"completed", "aborted", "failed"}),
    "completed": frozenset(),
    "aborted": frozenset(),
    "failed": frozenset(),
}
TERMINAL = frozenset(s for s, nxt in TRANSITIONS.items() if not nxt)
#: States in which the vehicle holds (or is receiving) this run's table.
ACTIVE = frozenset({"uploading", "verified", "armed", "running"})
#: States that may only be entered inside an open flight whose recording runs.
FLYING = ACTIVE
RESTART_REASON = "interrupted by service restart"
CANCEL_REASON = "cancelled: flight {flight_id} closed before the run was uploaded"


def allowed_from(target: str) -> list[str]:
    """States from which ``target`` may be reached."""
    return [s for s, nxt in TRANSITIONS.items() if target in nxt]


class RunService:
    """Create runs and move them through their states."""

    def __init__(self, db: Database, catalogue: CatalogueService, cards: CardService, audit: AuditLog) -> None:
        self._db = db
        self._catalogue = catalogue
        self._cards = cards
        self._audit = audit
        self.listeners: list[Callable[[RunRow], None]] = []
        #: ``flight_id -> reason`` why its recording is not running (``None`` while it runs);
        #: set by the container to the flight service's check. Unset: nothing is required.
        self.recording_problem: Callable[[int], str | None] | None = None
        #: ``recording_error(flight_id) -> str | None``: why a flight's recording stopped (set by the app).
        self.recording_error: Callable[[int | None], str | None] = lambda flight_id: None
        self._unsaved: dict[int, RunRow] = {}  # runs that ended while the disk took no writes
        self._unsaved_history: dict[int, list[dict[str, Any]]] = {}
        self._unsaved_lock = threading.Lock()
        current = self.current()
        #: The non-terminal run's id, kept in memory (the abort reads it before any database access).
        self.active_run_id: int | None = None if current is None else current.id

    # -- reading ---------------------------------------------------------------------------
    def ended_unsaved(self) -> set[int]:
        """Ids of runs that have ended in memory but are not on disk yet (a full disk)."""
        return set(self._unsaved)

    def _overlay(self, run: RunRow) -> RunRow:
        return self._unsaved.get(run.id, run)

    def get(self, run_id: int, *, field: str = "path.run_id") -> RunRow:
        row = self._db.query_one("SELECT * FROM runs WHERE id=?", (run_id,))
        if row is None:
            raise NotFound(f"no run with id {run_id}", field=field)
        return self._overlay(RunRow.from_row(row))

    def list(self, *, flight_id: int | None = None, state: str | None = None, limit: int = 100) -> list[RunRow]:
        sql, params = "SELECT * FROM runs WHERE 1=1", []
        if flight_id is not None:
            sql += " AND flight_id=?"
            params.append(flight_id)
        if state is not None:
            sql += " AND state=?"
            params.append(state)
        sql += " ORDER BY id DESC LIMIT ?"
        params.append(limit)
        runs = [self._overlay(RunRow.from_row(r)) for r in self._db.query(sql, params)]
        return [r for r in runs if state is None or r.state == state]

    def current(self) -> RunRow | None:
        """The non-terminal run, if any (at most one exists)."""
        row = self._db.query_one(
            "SELECT * FROM runs WHERE state NOT IN ('completed','aborted','failed') ORDER BY id DESC LIMIT 1")
        if row is None:
            return None
        run = self._overlay(RunRow.from_row(row))
        return None if run.state in TERMINAL else run

    def latest(self) -> RunRow | None:
        """The current run, else the most recent one."""
        current = self.current()
        if current is not None:
            return current
        row = self._db.query_one("SELECT * FROM runs ORDER BY id DESC LIMIT 1")
        return None if row is None else self._overlay(RunRow.from_row(row))

    def history(self, run_id: int) -> list[dict[str, Any]]:
        saved = [dict(r) for r in self._db.query(
            "SELECT state, at, by, reason FROM run_history WHERE run_id=? ORDER BY id", (run_id,))]
        return saved + list(self._unsaved_history.get(run_id, ()))

    def public(self, run: RunRow) -> dict[str, Any]:
        return {
            "id": run.id, "manoeuvre_id": run.manoeuvre_id, "content_hash": run.content_hash,
            "flight_id": run.flight_id, "card_id": run.card_id, "card_index": run.card_index,
            "state": run.state, "reason": run.reason, "interrupted": run.interrupted,
            "created_by": run.created_by, "created_at": run.created_at, "updated_at": run.updated_at,
            "upload": run.upload, "history": self.history(run.id), "verdict": run.verdict,
            "persisted": run.id not in self._unsaved, "recording_error": self.recording_error(run.flight_id),
        }

    # -- writing ---------------------------------------------------------------------------
    def create(self, operator: Operator, *, manoeuvre_id: str | None, card_id: str | None,
               card_index: int | None, flight_id: int | None) -> RunRow:
        """Plan a run of an approved manoeuvre (directly or as a card entry) in an open flight."""
        if (manoeuvre_id is None) == (card_id is None):
            raise InvalidInput("give either manoeuvre_id or card_id with card_index", field="body.manoeuvre_id")
        field = "body.manoeuvre_id"
        if card_id is not None:
            if card_index is None:
                    raise InvalidInput("card_index is required with card_id", field="body.card_index")
            manoeuvre_id = self._cards.entry(card_id, card_index)
            field = "body.card_index"
        assert manoeuvre_id is not None
        definition = self._catalogue.require_approved(manoeuvre_id, field=field)
        now = utc_now()
        with self._db.transaction() as conn:
            if flight_id is None:
                row = conn.execute("SELECT id FROM flights WHERE state='open' ORDER BY id DESC LIMIT 1").fetchone()
                if row is None:
                    raise Conflict("no flight is open; open a flight first (POST /api/v1/flights)",
                                   code="no_open_flight", field="body.flight_id")
                flight_id = int(row[0])
            else:
                row = conn.execute("SELECT state FROM flights WHERE id=?", (flight_id,)).fetchone()
                if row is None:
                    raise NotFound(f"no flight with id {flight_id}", field="body.flight_id")
                if row[0] != "open":
                    raise Conflict(f"flight {flight_id} is closed", code="no_open_flight", field="body.flight_id")
            busy = next((row for row in conn.execute(
                "SELECT id, state FROM runs WHERE state NOT IN ('completed','aborted','failed')").fetchall()
                if int(row[0]) not in self._unsaved), None)  # a run that ended in memory is not busy
            if busy is not None:
                raise Conflict(f"run {busy[0]} is still {busy[1]!r}; one entry at a time (finish or abort it)",
                               code="run_active", run_id=int(busy[0]))
            cursor = conn.execute(
                "INSERT INTO runs (manoeuvre_id, content_hash, spec_json, flight_id, card_id, card_index, state, "
                "created_by, created_at, updated_at, created_by_id) VALUES (?,?,?,?,?,?,?,?,?,?,?)",
                (manoeuvre_id, definition.content_hash, json.dumps(definition.spec.to_dict(), sort_keys=True),
                 flight_id, card_id, card_index, "planned", operator.name, now, now, operator.person_id),
            )
            run_id = int(cursor.lastrowid)
            conn.execute("INSERT INTO run_history (run_id, state, at, by, reason, by_id) VALUES (?,?,?,?,?,?)",
                         (run_id, "planned", now, operator.name, None, operator.person_id))
        run = self.get(run_id)
        self._notify(run)
        return run

    def transition(self, run_id: int, target: str, by: Operator | str, *, reason: str | None = None,
                   expect: str | None = None, upload: dict[str, Any] | None = None,
                   interrupted: bool = False) -> RunRow:
        """Move run ``run_id`` to ``target``; :class:`Conflict` ``wrong_state`` if not allowed now.

        ``expect`` additionally requires the current state (for example ``armed`` for start).
        """
        who = by.name if isinstance(by, Operator) else by
        who_id = by.person_id if isinstance(by, Operator) else None
        now = utc_now()
        try:
            state = self._write_transition(run_id, target, who, who_id, now, reason=reason, expect=expect,
                                           upload=upload, interrupted=interrupted)
        except sqlite3.OperationalError as exc:
            if target not in TERMINAL or not is_storage_fault(exc):
                raise
            state = self._transition_later(run_id, target, who, who_id, now, reason=reason, expect=expect,
                                           interrupted=interrupted, error=exc)
        self._audit.record(by, f"run.{target}", target=f"run:{run_id}", result="ok", previous=state, reason=reason)
        run = self.get(run_id)
        self._notify(run)
        return run

    def _write_transition(self, run_id: int, target: str, who: str, who_id: int | None, now: str, *,
                          reason: str | None, expect: str | None, upload: dict[str, Any] | None,
                          interrupted: bool) -> str:
        with self._db.transaction() as conn:
            row = conn.execute(
                "SELECT r.state, r.flight_id, f.state FROM runs r LEFT JOIN flights f ON f.id = r.flight_id "
                "WHERE r.id=?", (run_id,)).fetchone()
            if row is None:
                raise NotFound(f"no run with id {run_id}", field="path.run_id")
            state, flight_id, flight_state = row[0], row[1], row[2]
            if (expect is not None and state != expect) or target not in TRANSITIONS[state]:
                allowed = [expect] if expect is not None else allowed_from(target)
                raise Conflict(f"run {run_id} is {state!r}; {target!r} needs {' or '.join(map(repr, allowed))}",
                               allowed=allowed, state=state)
            if target in FLYING:
                self._require_recording_flight(run_id, flight_id, flight_state)
            sets, params = ["state=?", "updated_at=?", "reason=?"], [target, now, reason]
            if upload is not None:
                sets.append("upload_json=?")
                params.append(json.dumps(upload, sort_keys=True))
            if interrupted:
                sets.append("interrupted=1")
            conn.execute(f"UPDATE runs SET {', '.join(sets)} WHERE id=?", (*params, run_id))
            conn.execute("INSERT INTO run_history (run_id, state, at, by, reason, by_id) VALUES (?,?,?,?,?,?)",
                         (run_id, target, now, who, reason, who_id))
        return state

    def _transition_later(self, run_id: int, target: str, who: str, who_id: int | None, now: str, *,
                          reason: str | None, expect: str | None, interrupted: bool, error: Exception) -> str:
        """End run ``run_id`` in memory now and write it once the disk takes writes again."""
        with self._unsaved_lock:
            run = self.get(run_id)
            state = run.state
            if (expect is not None and state != expect) or target not in TRANSITIONS[state]:
                allowed = [expect] if expect is not None else allowed_from(target)
                raise Conflict(f"run {run_id} is {state!r}; {target!r} needs {' or '.join(map(repr, allowed))}",
                               allowed=allowed, state=state)
            self._unsaved[run_id] = dataclasses.replace(run, state=target, reason=reason, updated_at=now,
                                                        interrupted=run.interrupted or interrupted)
            self._unsaved_history.setdefault(run_id, []).append({"state": target, "at": now, "by": who,
                                                                 "reason": reason})
        logger.error("run %d %s kept in memory, not yet on disk (%s); retried every second", run_id, target, error)

        def write(conn: Any) -> None:
            sets = "state=?, updated_at=?, reason=?" + (", interrupted=1" if interrupted else "")
            conn.execute(f"UPDATE runs SET {sets} WHERE id=? AND state NOT IN ('completed','aborted','failed')",
                         (target, now, reason, run_id))
            conn.execute("INSERT INTO run_history (run_id, state, at, by, reason, by_id) VALUES (?,?,?,?,?,?)",
                         (run_id, target, now, who, reason, who_id))

        def saved() -> None:
            with self._unsaved_lock:
                self._unsaved.pop(run_id, None)
                self._unsaved_history.pop(run_id, None)
            self._notify(self.get(run_id))

        self._db.defer(f"run {run_id} {state} -> {target}", write, on_saved=saved)
        return state

    def _require_recording_flight(self, run_id: int, flight_id: int | None, flight_state: str | None) -> None:
        if flight_id is None or flight_state != "open":
            where = "no flight" if flight_id is None else f"flight {flight_id}, which is {flight_state or 'missing'}"
            raise Conflict(f"run {run_id} belongs to {where}; a run flies only inside an open, recording flight "
                           "(plan it again in the open flight)", code="flight_closed", flight_id=flight_id)
        problem = self.recording_problem(flight_id) if self.recording_problem is not None else None
        if problem is not None:
            raise Conflict(f"run {run_id} cannot fly: the recording of flight {flight_id} is not running ({problem})",
                           code="not_recording", flight_id=flight_id)

    def check_flyable(self, run: RunRow, *, recording: bool = True) -> None:
        """:class:`Conflict` ``flight_closed`` / ``not_recording`` unless ``run``'s flight is open and recording.

        Asked before anything is sent to the vehicle; the transition into a flying state asks
        again inside its transaction (a close in between is refused or has cancelled the run).
        ``recording=False`` checks only that the flight is open.
        """
        flight_state = None
        if run.flight_id is not None:
            flight_state = self._db.query_value("SELECT state FROM flights WHERE id=?", (run.flight_id,))
        if recording:
            self._require_recording_flight(run.id, run.flight_id, flight_state)
        elif run.flight_id is None or flight_state != "open":
            self._require_recording_flight(run.id, run.flight_id, flight_state)

    def cancel_planned(self, conn: Any, flight_id: int, by: Operator | str, now: str) -> list[int]:
        """Inside the caller's transaction: move the flight's planned runs to ``aborted``; their ids."""
        who = by.name if isinstance(by, Operator) else by
        who_id = by.person_id if isinstance(by, Operator) else None
        reason = CANCEL_REASON.format(flight_id=flight_id)
        ids = [int(r[0]) for r in conn.execute(
            "SELECT id FROM runs WHERE flight_id=? AND state='planned' ORDER BY id", (flight_id,)).fetchall()]
        for run_id in ids:
            conn.execute("UPDATE runs SET state='aborted', updated_at=?, reason=? WHERE id=?", (now, reason, run_id))
            conn.execute("INSERT INTO run_history (run_id, state, at, by, reason, by_id) VALUES (?,?,?,?,?,?)",
                         (run_id, "aborted", now, who, reason, who_id))
        return ids

    def after_cancel(self, run_ids: list[int], by: Operator | str, flight_id: int) -> None:
        """Audit and announce runs that :meth:`cancel_planned` ended (after the commit)."""
        for run_id in run_ids:
            self._audit.record(by, "run.aborted", target=f"run:{run_id}", result="ok", previous="planned",
                               reason=CANCEL_REASON.format(flight_id=flight_id))
            self._notify(self.get(run_id))

    def try_transition(self, run_id: int, target: str, by: Operator | str, **kwargs: Any) -> RunRow | None:
        """Like :meth:`transition` but returns ``None`` instead of raising on a wrong state."""
        try:
            return self.transition(run_id, target, by, **kwargs)
        except Conflict:
            return None

    def recover_after_restart(self) -> list[RunRow]:
        """Mark runs that were in flight when the service stopped as failed/interrupted."""
        out = []
        for row in self._db.query("SELECT id, state FROM runs WHERE state IN ('uploading','verified','armed','running')"):
            run = self.try_transition(int(row["id"]), "failed", "system", reason=RESTART_REASON, interrupted=True)
            if run is not None:
                out.append(run)
        return out

    def _notify(self, run: RunRow) -> None:
        if run.state in TERMINAL:
            if self.active_run_id == run.id:
                self.active_run_id = None
        else:
            self.active_run_id = run.id
        for listener in list(self.listeners):
            try:
                listener(run)
            except Exception:
                logger.exception("run listener failed")
