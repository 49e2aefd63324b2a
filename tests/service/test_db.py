"""The SQLite store: WAL journal, numbered migrations that upgrade an old file in place."""

from __future__ import annotations

import sqlite3

from groundstation.app.db import MIGRATIONS, Database
from groundstation.app.services.flights import FlightService


def test_fresh_database_is_wal_and_fully_migrated(tmp_path) -> None:
    db = Database(tmp_path / "x.sqlite3")
    assert db.schema_version == len(MIGRATIONS)
    assert db.query_value("PRAGMA journal_mode") == "wal"
    db.close()


def test_version_1_file_is_upgraded_without_losing_rows(tmp_path) -> None:
    path = tmp_path / "old.sqlite3"
    conn = sqlite3.connect(path)
    for statement in MIGRATIONS[0].split(";"):
        if statement.strip():
            conn.execute(statement)
    conn.execute("PRAGMA user_version = 1")
    conn.execute("INSERT INTO flights (name, state, opened_by, opened_at) VALUES ('FT-old', 'closed', 'dana', 'then')")
    conn.commit()
    conn.close()
    db = Database(path)
    assert db.schema_version == len(MIGRATIONS)
    flight = FlightService(db, tmp_path / "rec", None).get(1)
    assert flight.name == "FT-old" and flight.recording_stats == {}
    db.close()
    assert Database(path).schema_version == len(MIGRATIONS)  # idempotent


def test_concurrent_first_opens_migrate_exactly_once(tmp_path) -> None:
    from concurrent.futures import ThreadPoolExecutor

    for attempt in range(5):
        path = tmp_path / f"fresh{attempt}.sqlite3"

        def open_and_write(i: int) -> int:
            db = Database(path)
            try:
                db.execute("INSERT INTO tokens (name, role, secret_sha256, created_at) VALUES (?,?,?,?)",
                           (f"t{i}", "viewer", "0" * 64, "now"))
                return db.schema_version
            finally:
                db.close()

        with ThreadPoolExecutor(max_workers=6) as pool:
            versions = list(pool.map(open_and_write, range(6)))
        assert versions == [len(MIGRATIONS)] * 6
        check = Database(path)
        assert check.query_value("SELECT COUNT(*) FROM tokens") == 6
        check.close()
