"""Flights: a period of flying, with its MCAP recording and metadata."""

from __future__ import annotations

import json
import os
import sqlite3
from pathlib import Path
from typing import Any, Protocol

from ..core.errors import Conflict, InvalidInput, NotFound
from ..db import Database, is_storage_fault, utc_now
from ..models import FlightRow, Operator

__all__ = ["EMBEDDED_SITL", "FlightService", "Recorder"]

#: ``hapgs.flown_against`` of a flight flown against the service's embedded SITL (else the
#: ``--mavlink`` connection string): the SITL's true values are shown only beside such a flight.
EMBEDDED_SITL = "embedded-sitl"


class Recorder(Protocol):
    """What the flight service needs from the vehicle side to record a flight."""

    def start_recording(self, path: Path, metadata: dict[str, str]) -> None:
        """Start writing all telemetry to the MCAP file ``path`` with ``metadata``."""

    def stop_recording(self) -> dict[str, Any]:
        """Finish the file; return stats (``messages``)."""


class FlightService:
    """Open, close and list flights; recordings live in ``recordings_dir``."""

    def __init__(self, db: Database, recordings_dir: Path, recorder: Recorder | None, runs: Any = None,
                 flown_against: str = "") -> None:
        self._db = db
        self._flown_against = flown_against  # the vehicle, written into every segment's metadata
        self._dir = Path(recordings_dir)
        self._dir.mkdir(parents=True, exist_ok=True)
        self._recorder = recorder
        self._runs = runs  # RunService: closing cancels the flight's planned runs
        self._recording_flight: int | None = None  # the flight whose segment this process is writing
        self._errors: dict[int, str] = {}  # flight id -> why its recording stopped (also in the database)
        #: Ids of runs that have ended but are not on disk yet (``RunService.ended_unsaved``; set by the app).
        self.runs_ended_in_memory: Any = lambda: set()

    @property
    def recordings_dir(self) -> Path:
        """Where the flights' MCAP segments are."""
        return self._dir

    def recording_problem(self, flight_id: int) -> str | None:
        """Why flight ``flight_id`` is not being recorded now, or ``None`` while it is."""
        if self._recorder is None:  # no vehicle: nothing to record, and every vehicle step is refused anyway
            return None
        if self._recording_flight != flight_id:
            return f"no recording of flight {flight_id} was started by this service"
        failure = getattr(self._recorder, "recording_failure", None)
        return failure() if callable(failure) else None

    def get(self, flight_id: int, *, field: str = "path.flight_id") -> FlightRow:
        row = self._db.query_one("SELECT * FROM flights WHERE id=?", (flight_id,))
        if row is None:
            raise NotFound(f"no flight with id {flight_id}", field=field)
        return FlightRow.from_row(row)

    def list(self) -> list[FlightRow]:
        return [FlightRow.from_row(r) for r in self._db.query("SELECT * FROM flights ORDER BY id DESC")]

    def open_flight(self) -> FlightRow | None:
        row = self._db.query_one("SELECT * FROM flights WHERE state='open' ORDER BY id DESC LIMIT 1")
        return None if row is None else FlightRow.from_row(row)

    def _metadata(self, flight: FlightRow) -> dict[str, str]:
        meta = {str(k): v if isinstance(v, str) else json.dumps(v) for k, v in flight.metadata.items()}
        meta.update({"hapgs.flight_id": str(flight.id), "hapgs.flight_name": flight.name,
                     "hapgs.opened_by": flight.opened_by, "hapgs.opened_at": flight.opened_at,
                     "hapgs.notes": flight.notes, "hapgs.flown_against": self._flown_against})
        return meta

    def _start_segment(self, flight: FlightRow) -> None:
        if self._recorder is None:
            return
        n = len(flight.recording_files)
        name = f"flight-{flight.id}.mcap" if n == 0 else f"flight-{flight.id}-{n}.mcap"
        self._recorder.start_recording(self._dir / name, self._metadata(flight))
        self._recording_flight = flight.id
        files = [*flight.recording_files, name]
        self._db.execute("UPDATE flights SET recording_files_json=? WHERE id=?", (json.dumps(files), flight.id))

    def open(self, operator: Operator, *, name: str, notes: str, metadata: dict[str, Any]) -> FlightRow:
        with self._db.transaction() as conn:
            busy = conn.execute("SELECT id FROM flights WHERE state='open'").fetchone()
            if busy is not None:
                raise Conflict(f"flight {busy[0]} is open; close it first", code="flight_open", flight_id=int(busy[0]))
            cursor = conn.execute(
                "INSERT INTO flights (name, notes, metadata_json, state, opened_by, opened_at, opened_by_id) "
                "VALUES (?,?,?,?,?,?,?)",
                (name, notes, json.dumps(metadata, sort_keys=True), "open", operator.name, utc_now(),
                 operator.person_id),
            )
        flight = self.get(int(cursor.lastrowid))
        self._start_segment(flight)
        return self.get(flight.id)

    def resume_after_restart(self) -> tuple[FlightRow | None, list[dict[str, Any]]]:
        """Repair the segments a killed process left unfinished, then start a new segment.

        Returns the open flight (or ``None``) and one report per repaired segment.
        """
        flight = self.open_flight()
        repaired: list[dict[str, Any]] = []
        if flight is None:
            return None, repaired
        for name in flight.recording_files:
            report = self._repair(self._dir / name)
            if report is not None:
                repaired.append(report)
        self._start_segment(flight)
        return self.get(flight.id), repaired

    @staticmethod
    def _repair(path: Path) -> dict[str, Any] | None:
        """Rewrite a truncated MCAP (no summary) into a complete one in place; ``None`` if intact.

        A writer process that outlived the killed service finishes its file itself; this
        waits for it first (its file lock) and then finds the file intact.
        """
        if not path.exists():
            return None
        from telemetry.recording.process import wait_until_unlocked
        from telemetry.recording.recover import recover_mcap

        if not wait_until_unlocked(path, timeout_s=30.0):  # the old writer is still finishing it
            return {"file": path.name, "repaired": False, "error": "still being written by another recorder process"}

        tmp = path.with_suffix(".recovering.mcap")
        try:
            report = recover_mcap(path, tmp)
        except Exception as exc:  # keep the original bytes whatever happens
            tmp.unlink(missing_ok=True)
            return {"file": path.name, "repaired": False, "error": str(exc)}
        if report.was_complete:
            tmp.unlink(missing_ok=True)
            return None
        os.replace(tmp, path)
        return {"file": path.name, "repaired": True, "messages": report.messages, "bytes_lost": report.bytes_lost,
                "stopped_because": report.stopped_because}

    def close(self, operator: Operator, flight_id: int) -> tuple[FlightRow, list[int]]:
        """Close the flight: refused while a run is past ``planned``; its planned runs are cancelled.

        Returns the closed flight and the ids of the runs it cancelled.

        The check, the cancellation and the state change are one transaction, so a plan or an
        upload racing the close either happened before it (and is cancelled or blocks it) or
        sees a closed flight. The recording is finished after the commit.
        """
        now = utc_now()
        with self._db.transaction() as conn:
            row = conn.execute("SELECT state FROM flights WHERE id=?", (flight_id,)).fetchone()
            if row is None:
                raise NotFound(f"no flight with id {flight_id}", field="path.flight_id")
            if row[0] != "open":
                raise Conflict(f"flight {flight_id} is closed already", allowed=["open"], state=row[0])
            ended = self.runs_ended_in_memory()  # ended on a full disk, written shortly: not busy
            busy = next((r for r in conn.execute(
                "SELECT id, state FROM runs WHERE flight_id=? AND state IN ('uploading','verified','armed','running')",
                (flight_id,)).fetchall() if int(r[0]) not in ended), None)
            if busy is not None:
                raise Conflict(f"run {busy[0]} of flight {flight_id} is {busy[1]!r}; finish or abort it first",
                               code="run_active", run_id=int(busy[0]))
            cancelled = self._runs.cancel_planned(conn, flight_id, operator, now) if self._runs is not None else []
            conn.execute("UPDATE flights SET state='closed', closed_at=? WHERE id=?", (now, flight_id))
        if self._runs is not None:
            self._runs.after_cancel(cancelled, operator, flight_id)
        stats: dict[str, Any] = {}
        if self._recorder is not None and self._recording_flight == flight_id:
            self._recording_flight = None
            stats = self._recorder.stop_recording() or {}
        error = stats.get("error") or self._errors.get(flight_id)
        if error:
            stats["error"] = str(error)
        sql, params = "UPDATE flights SET recording_stats_json=? WHERE id=?", (json.dumps(stats, default=str), flight_id)
        try:
            self._db.execute(sql, params)
        except sqlite3.OperationalError as exc:
            if not is_storage_fault(exc):
                raise
            # the flight is closed and the recording finished; its stats follow when the disk can
            self._db.defer(f"flight {flight_id} recording stats", lambda conn: conn.execute(sql, params))
            return _replace_flight(self.get(flight_id), recording_stats=stats), cancelled
        return self.get(flight_id), cancelled

    def note_recording_error(self, error: str) -> None:
        """The open flight's recorder stopped (``error``): the flight and its runs show it from now on."""
        flight = self.open_flight()
        if flight is None:
            return
        self._errors[flight.id] = error
        stats = {**flight.recording_stats, "error": error}
        sql, params = "UPDATE flights SET recording_stats_json=? WHERE id=?", (json.dumps(stats, default=str), flight.id)
        try:
            self._db.execute(sql, params)
        except sqlite3.OperationalError as exc:
            if not is_storage_fault(exc):
                raise
            self._db.defer(f"flight {flight.id} recording error", lambda conn: conn.execute(sql, params))

    def recording_error(self, flight_id: int | None) -> str | None:
        """Why flight ``flight_id``'s recording stopped, or ``None`` while it is fine."""
        if flight_id is None:
            return None
        if flight_id in self._errors:
            return self._errors[flight_id]
        row = self._db.query_one("SELECT recording_stats_json FROM flights WHERE id=?", (flight_id,))
        return None if row is None else json.loads(row[0] or "{}").get("error")

    def recording_path(self, flight_id: int, segment: int = 0) -> Path:
        """Recording segment ``segment`` (0 = first; a restart starts a new one) of a closed flight."""
        flight = self.get(flight_id)
        if flight.state == "open":
            raise Conflict(f"flight {flight_id} is still open; close it to download its recording", allowed=["closed"])
        if not flight.recording_files:
            raise NotFound(f"flight {flight_id} has no recording (the service ran without a vehicle)",
                           field="path.flight_id")
        if not 0 <= segment < len(flight.recording_files):
            raise InvalidInput(f"segment = {segment} is outside 0..{len(flight.recording_files) - 1} "
                               f"of flight {flight_id}", field="query.segment")
        path = self._dir / flight.recording_files[segment]
        if not path.exists():
            raise NotFound(f"recording file {path.name} of flight {flight_id} is missing", field="query.segment")
        return path

    def public(self, flight: FlightRow) -> dict[str, Any]:
        sizes = [(self._dir / f).stat().st_size for f in flight.recording_files if (self._dir / f).exists()]
        error = self._errors.get(flight.id) or flight.recording_stats.get("error")
        recording: dict[str, Any] = {"file": flight.recording_files[0] if flight.recording_files else None,
                                     "files": flight.recording_files, "size_bytes": int(sum(sizes)),
                                     "messages": flight.recording_stats.get("messages"), "error": error,
                                     "truncated": bool(error), "recover": None}
        if error and flight.recording_files:
            path = (self._dir / flight.recording_files[-1]).resolve()
            recording["recover"] = (f"the recording {path.name} is truncated ({error}); everything written before "
                                    f"the fault is readable: free some disk space and run "
                                    f"`hapgs mcap recover {path}` (writes {path.stem}.recovered.mcap)")
        return {
            "id": flight.id, "name": flight.name, "notes": flight.notes, "metadata": flight.metadata,
            "state": flight.state, "opened_by": flight.opened_by, "opened_at": flight.opened_at,
            "closed_at": flight.closed_at, "recording": recording,
        }


def _replace_flight(flight: FlightRow, **changes: Any) -> FlightRow:
    import dataclasses

    return dataclasses.replace(flight, **changes)
