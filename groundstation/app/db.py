"""SQLite store of the service: one file, WAL journal, numbered migrations.

One connection shared by all threads behind a lock (sqlite3 serialises writes anyway); every
public method is one short transaction. Row values are plain Python; JSON columns hold
``*_json`` text.

Storage faults (a full disk, an I/O error, a read-only file system; :func:`is_storage_fault`)
are noted in :attr:`Database.fault`. A write that must not be lost (a run ending, an audit
entry) is handed to :meth:`Database.defer` instead of failing its request: a thread retries the
deferred writes in order every second until the disk takes them again, and
:meth:`Database.health` reports how many wait.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import sqlite3
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from .core.identity import RESERVED_NAMES, migration_key

__all__ = ["Database", "utc_now", "MIGRATIONS", "is_storage_fault"]

logger = logging.getLogger(__name__)

_FAULT_WORDS = ("full", "disk i/o", "readonly", "read-only", "unable to open", "no space")
_FAULT_ERRNOS = {errno.ENOSPC, errno.EFBIG, errno.EIO, errno.EROFS, getattr(errno, "EDQUOT", errno.ENOSPC)}
#: Deferred writes kept at most; beyond, the oldest are dropped (and counted).
MAX_DEFERRED = 10_000


def is_storage_fault(exc: BaseException) -> bool:
    """Whether ``exc`` says the disk cannot take a write (full, I/O error, read-only)."""
    if isinstance(exc, sqlite3.OperationalError):
        return any(word in str(exc).lower() for word in _FAULT_WORDS)
    if isinstance(exc, OSError):
        return exc.errno in _FAULT_ERRNOS
    return False

#: Each entry is SQL (statements separated by ``;``) or a callable taking the connection; all run
#: inside one ``BEGIN IMMEDIATE`` transaction with the version bump.
MIGRATIONS: Sequence[str | Callable[[sqlite3.Connection], None]] = (
    # 1: the initial schema
    """
    CREATE TABLE tokens (
        id INTEGER PRIMARY KEY,
        name TEXT NOT NULL,
        role TEXT NOT NULL,
        secret_sha256 TEXT NOT NULL,
        created_at TEXT NOT NULL,
        revoked_at TEXT
    );
    CREATE TABLE proposals (
        id INTEGER PRIMARY KEY,
        manoeuvre_id TEXT NOT NULL,
        kind TEXT NOT NULL,
        spec_json TEXT NOT NULL,
        content_hash TEXT NOT NULL,
        note TEXT NOT NULL DEFAULT '',
        author TEXT NOT NULL,
        created_at TEXT NOT NULL,
        status TEXT NOT NULL DEFAULT 'pending',
        approved_by TEXT,
        approved_at TEXT,
        basis TEXT
    );
    CREATE INDEX proposals_by_manoeuvre ON proposals (manoeuvre_id, status);
    CREATE TABLE cards (
        id TEXT PRIMARY KEY,
        name TEXT NOT NULL,
        entries_json TEXT NOT NULL,
        builtin INTEGER NOT NULL DEFAULT 0,
        created_by TEXT NOT NULL,
        created_at TEXT NOT NULL
    );
    CREATE TABLE flights (
        id INTEGER PRIMARY KEY,
        name TEXT NOT NULL,
        notes TEXT NOT NULL DEFAULT '',
        metadata_json TEXT NOT NULL DEFAULT '{}',
        state TEXT NOT NULL,
        opened_by TEXT NOT NULL,
        opened_at TEXT NOT NULL,
        closed_at TEXT,
        recording_files_json TEXT NOT NULL DEFAULT '[]'
    );
    CREATE TABLE runs (
        id INTEGER PRIMARY KEY,
        manoeuvre_id TEXT NOT NULL,
        content_hash TEXT NOT NULL,
        spec_json TEXT NOT NULL,
        flight_id INTEGER REFERENCES flights (id),
        card_id TEXT,
        card_index INTEGER,
        state TEXT NOT NULL,
        reason TEXT,
        interrupted INTEGER NOT NULL DEFAULT 0,
        created_by TEXT NOT NULL,
        created_at TEXT NOT NULL,
        updated_at TEXT NOT NULL,
        upload_json TEXT
    );
    CREATE INDEX runs_by_state ON runs (state);
    CREATE TABLE run_history (
        id INTEGER PRIMARY KEY,
        run_id INTEGER NOT NULL REFERENCES runs (id),
        state TEXT NOT NULL,
        at TEXT NOT NULL,
        by TEXT NOT NULL,
        reason TEXT
    );
    CREATE INDEX run_history_by_run ON run_history (run_id);
    CREATE TABLE audit (
        id INTEGER PRIMARY KEY,
        at TEXT NOT NULL,
        actor TEXT NOT NULL,
        role TEXT,
        action TEXT NOT NULL,
        target TEXT,
        result TEXT NOT NULL,
        detail_json TEXT NOT NULL DEFAULT '{}'
    );
    """,
    # 2: what the recorder wrote, filled when a flight closes
    """
    ALTER TABLE flights ADD COLUMN recording_stats_json TEXT NOT NULL DEFAULT '{}'
    """,
    # 3: identities are principals: a person per normalised name, ids beside every actor name
    lambda conn: _migrate_persons(conn),
    # 4: identification (issue 14): the quick-look verdict of each run, full estimations of a flight
    """
    ALTER TABLE runs ADD COLUMN verdict_json TEXT;
    CREATE TABLE identifications (
        id INTEGER PRIMARY KEY,
        flight_id INTEGER NOT NULL REFERENCES flights (id),
        state TEXT NOT NULL,
        options_json TEXT NOT NULL,
        requested_by TEXT NOT NULL,
        requested_by_id INTEGER REFERENCES persons (id),
        created_at TEXT NOT NULL,
        started_at TEXT,
        finished_at TEXT,
        interrupted INTEGER NOT NULL DEFAULT 0,
        error TEXT,
        result_json TEXT
    );
    CREATE INDEX identifications_by_flight ON identifications (flight_id, id);
    CREATE INDEX identifications_by_state ON identifications (state);
    CREATE UNIQUE INDEX identifications_one_active_per_flight ON identifications (flight_id)
        WHERE state IN ('queued', 'running')
    """,
)


_PERSON_COLUMNS = """
    CREATE TABLE persons (
        id INTEGER PRIMARY KEY,
        name TEXT NOT NULL,
        name_key TEXT NOT NULL UNIQUE,
        created_at TEXT NOT NULL
    );
    ALTER TABLE tokens ADD COLUMN person_id INTEGER REFERENCES persons (id);
    ALTER TABLE proposals ADD COLUMN author_id INTEGER REFERENCES persons (id);
    ALTER TABLE proposals ADD COLUMN approved_by_id INTEGER REFERENCES persons (id);
    ALTER TABLE runs ADD COLUMN created_by_id INTEGER REFERENCES persons (id);
    ALTER TABLE run_history ADD COLUMN by_id INTEGER REFERENCES persons (id);
    ALTER TABLE flights ADD COLUMN opened_by_id INTEGER REFERENCES persons (id);
    ALTER TABLE cards ADD COLUMN created_by_id INTEGER REFERENCES persons (id);
    ALTER TABLE audit ADD COLUMN actor_id INTEGER REFERENCES persons (id);
    CREATE INDEX audit_by_actor_id ON audit (actor_id)
"""


def _migrate_persons(conn: sqlite3.Connection) -> None:
    """Migration 3: persons from the token names, ids for every stored actor name.

    Names are keyed as :func:`~.core.identity.migration_key` says (``Erin``, ``erin`` and
    ``erin`` + U+200B become one person). An approval whose approver turns out to be the
    proposal's author — possible before, when names were compared as strings — is withdrawn
    (the proposal is pending again, an audit entry ``migration.approval_withdrawn`` keeps what
    it said) and the approval it had superseded, if valid, is in force again.
    """
    for statement in _PERSON_COLUMNS.split(";"):
        if statement.strip():
            conn.execute(statement)
    now = utc_now()
    persons: dict[str, int] = {}

    def person(name: str, *, create: bool) -> int | None:
        display, key = migration_key(name)
        if key in persons:
            return persons[key]
        if not create:
            return None
        cursor = conn.execute("INSERT INTO persons (name, name_key, created_at) VALUES (?,?,?)", (display, key, now))
        persons[key] = int(cursor.lastrowid)
        return persons[key]

    for row in conn.execute("SELECT id, name FROM tokens ORDER BY id").fetchall():
        conn.execute("UPDATE tokens SET person_id=? WHERE id=?", (person(row[1], create=True), row[0]))
    # a proposal's author and approver are persons even without a token left (four-eyes needs both)
    for row in conn.execute("SELECT id, author, approved_by FROM proposals ORDER BY id").fetchall():
        author = person(row[1], create=True)
        approver = person(row[2], create=True) if row[2] is not None else None
        conn.execute("UPDATE proposals SET author_id=?, approved_by_id=? WHERE id=?", (author, approver, row[0]))
    for table, name_column, id_column, where in (
            ("runs", "created_by", "created_by_id", ""),
            ("run_history", "by", "by_id", ""),
            ("flights", "opened_by", "opened_by_id", ""),
            ("cards", "created_by", "created_by_id", " WHERE builtin = 0"),
            ("audit", "actor", "actor_id", " WHERE role IS NOT NULL")):  # role is set only for token holders
        for (name,) in conn.execute(f"SELECT DISTINCT {name_column} FROM {table}{where}").fetchall():
            if migration_key(name)[1] in RESERVED_NAMES:
                continue
            person_id = person(name, create=False)
            if person_id is not None:
                conn.execute(f"UPDATE {table} SET {id_column}=? WHERE {name_column}=?"
                             + (where.replace(" WHERE ", " AND ") if where else ""), (person_id, name))
    _withdraw_self_approvals(conn, now)


def _withdraw_self_approvals(conn: sqlite3.Connection, now: str) -> None:
    rows = conn.execute(
        "SELECT id, manoeuvre_id, status, approved_by, approved_at, basis, author FROM proposals "
        "WHERE approved_by_id IS NOT NULL AND approved_by_id = author_id ORDER BY id").fetchall()
    for row in rows:
        proposal_id, manoeuvre_id, status = row[0], row[1], row[2]
        conn.execute("UPDATE proposals SET status='pending', approved_by=NULL, approved_at=NULL, basis=NULL, "
                     "approved_by_id=NULL WHERE id=?", (proposal_id,))
        restored = None
        if status == "approved":
            still = conn.execute("SELECT 1 FROM proposals WHERE manoeuvre_id=? AND status='approved'",
                                 (manoeuvre_id,)).fetchone()
            previous = None if still else conn.execute(
                "SELECT id FROM proposals WHERE manoeuvre_id=? AND status='superseded' "
                "AND approved_by_id IS NOT NULL AND approved_by_id != author_id "
                "ORDER BY approved_at DESC, id DESC LIMIT 1", (manoeuvre_id,)).fetchone()
            if previous is not None:
                restored = int(previous[0])
                conn.execute("UPDATE proposals SET status='approved' WHERE id=?", (restored,))
        detail = {"proposal_id": proposal_id, "manoeuvre_id": manoeuvre_id, "was": status, "author": row[6],
                  "approved_by": row[3], "approved_at": row[4], "basis": row[5], "restored_proposal_id": restored,
                  "why": "author and approver are the same person once names are normalised"}
        conn.execute("INSERT INTO audit (at, actor, role, action, target, result, detail_json) VALUES (?,?,?,?,?,?,?)",
                     (now, "system", None, "migration.approval_withdrawn", f"proposal:{proposal_id}", "ok",
                      dumps(detail)))


def utc_now() -> str:
    """Current UTC time as ISO 8601 with a ``Z`` suffix, microseconds."""
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


class Database:
    """The service's SQLite file.

    Parameters
    ----------
    path : Path
        Database file; its directory is created. ``":memory:"`` is not supported (WAL).
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        self._conn = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None, timeout=10.0)
        self._conn.row_factory = sqlite3.Row
        self._retry_busy(lambda: self._conn.execute("PRAGMA journal_mode=WAL"))
        self._conn.execute("PRAGMA synchronous=NORMAL")
        self._conn.execute("PRAGMA foreign_keys=ON")
        self._migrate()
        self.fault: str | None = None
        self.fault_since: str | None = None
        self.deferred_dropped = 0
        self._deferred: deque[tuple[str, Callable[[sqlite3.Connection], None], Callable[[], None] | None]] = deque()
        self._retry_wake = threading.Event()
        self._closed = False
        self._retry_thread: threading.Thread | None = None
        self._readers = threading.local()
        self._reader_conns: list[sqlite3.Connection] = []
        self._reader_list_lock = threading.Lock()

    @staticmethod
    def _retry_busy(action, *, timeout_s: float = 10.0):
        """Run ``action``, retrying while another process holds the file (first open of a new --data)."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                return action()
            except sqlite3.OperationalError as exc:
                if "locked" not in str(exc) and "busy" not in str(exc) or time.monotonic() > deadline:
                    raise
                time.sleep(0.05)

    def _migrate(self) -> None:
        # the version is read inside the write lock, so two processes opening a fresh file at
        # once apply each migration exactly once (the second sees the first one's version)
        with self._lock:
            while True:
                self._retry_busy(lambda: self._conn.execute("BEGIN IMMEDIATE"))
                try:
                    version = self._conn.execute("PRAGMA user_version").fetchone()[0]
                    if version >= len(MIGRATIONS):
                        self._conn.execute("COMMIT")
                        return
                    migration = MIGRATIONS[version]
                    if callable(migration):
                        migration(self._conn)
                    else:
                        for statement in migration.split(";"):
                            if statement.strip():
                                self._conn.execute(statement)
                    self._conn.execute(f"PRAGMA user_version = {version + 1}")
                    self._conn.execute("COMMIT")
                except BaseException:
                    self._conn.execute("ROLLBACK")
                    raise

    @property
    def schema_version(self) -> int:
        """Number of applied migrations."""
        return int(self.query_value("PRAGMA user_version"))

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """Run several statements atomically (``BEGIN IMMEDIATE`` … ``COMMIT``).

        A COMMIT that fails (a full disk) rolls back, so the connection never stays inside a
        half-done transaction; the error is raised and noted in :attr:`fault`.
        """
        with self._lock:
            try:
                self._conn.execute("BEGIN IMMEDIATE")
            except sqlite3.OperationalError as exc:
                self._note(exc)
                raise
            try:
                yield self._conn
                self._conn.execute("COMMIT")
            except BaseException as exc:
                if self._conn.in_transaction:
                    try:
                        self._conn.execute("ROLLBACK")
                    except sqlite3.Error:
                        pass
                self._note(exc)
                raise
            self._cleared()

    def execute(self, sql: str, params: Sequence[Any] | dict[str, Any] = ()) -> sqlite3.Cursor:
        """Run one statement in its own transaction (autocommit)."""
        with self._lock:
            try:
                cursor = self._conn.execute(sql, params)
            except sqlite3.OperationalError as exc:
                self._note(exc)
                raise
            self._cleared()
            return cursor

    # -- storage faults ----------------------------------------------------------------------
    def _note(self, exc: BaseException) -> None:
        if is_storage_fault(exc):
            if self.fault is None:
                self.fault_since = utc_now()
                logger.error("database write failed: %s", exc)
            self.fault = str(exc)

    def _cleared(self) -> None:
        if self.fault is not None and not self._deferred:
            logger.warning("database writes work again (fault since %s: %s)", self.fault_since, self.fault)
            self.fault = None
            self.fault_since = None

    def defer(self, description: str, write: Callable[[sqlite3.Connection], None],
              on_saved: Callable[[], None] | None = None) -> None:
        """Keep ``write(conn)`` (one transaction's statements) and retry it until the disk takes it.

        Deferred writes run in the order they were deferred, each in a transaction of its own;
        ``on_saved()`` is called after its transaction has committed.
        """
        with self._lock:
            if len(self._deferred) >= MAX_DEFERRED:
                self._deferred.popleft()
                self.deferred_dropped += 1
            self._deferred.append((description, write, on_saved))
            if self._retry_thread is None:
                self._retry_thread = threading.Thread(target=self._retry_loop, name="db-retry", daemon=True)
                self._retry_thread.start()
        self._retry_wake.set()

    @property
    def deferred(self) -> list[str]:
        """Descriptions of the writes waiting for the disk, oldest first."""
        with self._lock:
            return [d for d, _, _ in self._deferred]

    def retry_deferred(self) -> int:
        """Try the deferred writes now, in order; return how many are still waiting."""
        with self._lock:
            while self._deferred:
                description, write, on_saved = self._deferred[0]
                saved = False
                try:
                    with self.transaction() as conn:
                        write(conn)
                    saved = True
                except sqlite3.OperationalError as exc:
                    if is_storage_fault(exc):
                        break
                    logger.exception("deferred write %r failed for good; dropped", description)
                except Exception:  # noqa: BLE001 - one broken write must not block the others
                    logger.exception("deferred write %r failed for good; dropped", description)
                self._deferred.popleft()
                if saved and on_saved is not None:
                    try:
                        on_saved()
                    except Exception:  # noqa: BLE001
                        logger.exception("after deferred write %r", description)
            waiting = len(self._deferred)
            if not waiting:
                self._cleared()
            return waiting

    def _retry_loop(self) -> None:
        while not self._closed:
            self._retry_wake.wait(1.0)
            self._retry_wake.clear()
            time.sleep(0.2)  # let the fault settle before the first retry
            if self._closed:
                return
            try:
                self.retry_deferred()
            except Exception:  # noqa: BLE001
                logger.exception("retrying deferred writes failed")

    def health(self) -> dict[str, Any]:
        """``{"ok", "fault", "fault_since", "unsaved_writes", "dropped_writes", "free_bytes"}``."""
        try:
            st = os.statvfs(self.path.parent)
            free = st.f_bavail * st.f_frsize
        except OSError:
            free = None
        waiting = len(self._deferred)
        return {"ok": self.fault is None and not waiting, "fault": self.fault, "fault_since": self.fault_since,
                "unsaved_writes": waiting, "dropped_writes": self.deferred_dropped, "free_bytes": free}

    def _reader(self) -> sqlite3.Connection:
        """This thread's read connection (WAL: readers never wait for the writer, nor for each other)."""
        conn = getattr(self._readers, "conn", None)
        if conn is None:
            conn = sqlite3.connect(self.path, isolation_level=None, timeout=10.0, check_same_thread=False)
            conn.row_factory = sqlite3.Row
            conn.execute("PRAGMA query_only=ON")
            self._readers.conn = conn
            with self._reader_list_lock:
                self._reader_conns.append(conn)
        return conn

    def query(self, sql: str, params: Sequence[Any] | dict[str, Any] = ()) -> list[sqlite3.Row]:
        """All rows of a query (on this thread's read connection: a long read never holds up a write)."""
        if self._lock._is_owned():  # inside a transaction of this thread: read what it wrote
            return self._conn.execute(sql, params).fetchall()
        return self._reader().execute(sql, params).fetchall()

    def query_one(self, sql: str, params: Sequence[Any] | dict[str, Any] = ()) -> sqlite3.Row | None:
        """The first row of a query, or ``None``."""
        if self._lock._is_owned():
            return self._conn.execute(sql, params).fetchone()
        return self._reader().execute(sql, params).fetchone()

    def query_value(self, sql: str, params: Sequence[Any] | dict[str, Any] = ()) -> Any:
        """The first column of the first row, or ``None``."""
        row = self.query_one(sql, params)
        return None if row is None else row[0]

    def close(self) -> None:
        """Try the deferred writes a last time, then close the connection (checkpoints the WAL)."""
        self._closed = True
        self._retry_wake.set()
        with self._lock:
            if self._deferred:
                try:
                    left = self.retry_deferred()
                except Exception:  # noqa: BLE001
                    left = len(self._deferred)
                if left:
                    logger.error("%d database writes could not be saved (disk fault: %s): %s", left, self.fault,
                                 "; ".join(self.deferred[:10]))
            with self._reader_list_lock:
                readers, self._reader_conns = self._reader_conns, []
            for conn in readers:
                try:
                    conn.close()
                except sqlite3.ProgrammingError:  # made in another thread: closed with it
                    pass
            self._conn.close()


def dumps(value: Any) -> str:
    """Compact, key-sorted JSON for a JSON column."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"))
