"""Helpers of the identification tests: a real lockstep recording, a closed flight that holds it, waits."""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path
from typing import Any, Callable

SHORT_CARD = ("stab-13211-short-up", "ail-121-left")
#: elements the short card identifies well, few enough for a test estimation of seconds
TEST_FREE = ["a_5_2", "b_5_1", "a_4_4", "b_4_2"]
TERMINAL = ("completed", "failed")


def fly_short_recording(path: Path) -> Path:
    """The short card flown in the lockstep SITL with light turbulence, recorded to ``path``."""
    from sysid.flight import fly_card

    report = fly_card(SHORT_CARD, path, turbulence=True, seed=2, settle_s=3.0, free_response_s=5.0)
    assert [e.state for e in report.entries] == ["completed"] * len(SHORT_CARD)
    return path


def add_closed_flight(data_dir: Path, recording: Path, *, name: str = "FT-sysid") -> int:
    """A closed flight in the service's SQLite file whose one segment is a copy of ``recording``.

    The flight row is what ``POST /flights`` + ``/close`` leave (state, files, stats); the
    recording is a real MCAP written by the project's recorder through the real link.
    """
    from groundstation.app.db import Database, utc_now

    db = Database(data_dir / "hapgs.sqlite3")
    try:
        now = utc_now()
        cursor = db.execute(
            "INSERT INTO flights (name, state, opened_by, opened_at, closed_at, recording_files_json) "
            "VALUES (?,?,?,?,?,?)", (name, "closed", "dana", now, now, "[]"))
        flight_id = int(cursor.lastrowid)
        file = f"flight-{flight_id}.mcap"
        (data_dir / "recordings").mkdir(parents=True, exist_ok=True)
        shutil.copyfile(recording, data_dir / "recordings" / file)
        db.execute("UPDATE flights SET recording_files_json=? WHERE id=?", (json.dumps([file]), flight_id))
    finally:
        db.close()
    return flight_id


def wait_for(read: Callable[[], Any], done: Callable[[Any], bool], *, timeout_s: float, what: str) -> Any:
    """Read until ``done(value)``; the timeout is a generous upper bound, not a expected time."""
    deadline = time.monotonic() + timeout_s
    value = read()
    while not done(value):
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} not reached after {timeout_s:.0f} s: {value}")
        time.sleep(0.1)
        value = read()
    return value


class LiveEvents:
    """The service's live WebSocket read on a thread; :meth:`wait` blocks until a message matches.

    Connect before starting what is waited for, so no event can pass unseen.
    """

    def __init__(self, base_url: str, token: str) -> None:
        import threading

        from websockets.sync.client import connect

        url = base_url.replace("http://", "ws://") + f"/api/v1/live?token={token}"
        self._connection = connect(url, open_timeout=30)
        self._ws = self._connection.__enter__()
        self.error: BaseException | None = None
        self.messages: list[dict[str, Any]] = []
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._read, name="test-live-events", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        try:
            for text in self._ws:
                message = json.loads(text)
                with self._cond:
                    self.messages.append(message)
                    self._cond.notify_all()
        except Exception as exc:  # said in the failing wait's message
            self.error = exc
        with self._cond:
            self._cond.notify_all()

    def wait(self, match: Callable[[dict[str, Any]], bool], *, timeout_s: float, what: str) -> dict[str, Any]:
        """The first message (seen so far or coming) with ``match(message)``."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                for message in self.messages:
                    if match(message):
                        return message
                left = deadline - time.monotonic()
                if left <= 0 or not self._thread.is_alive():
                    kinds = sorted({m.get("type") for m in self.messages})
                    raise AssertionError(f"{what}: no such live message after {timeout_s:.0f} s (seen types {kinds}, "
                                         f"reader error {self.error!r})")
                self._cond.wait(min(left, 1.0))

    def close(self) -> None:
        self._connection.__exit__(None, None, None)
        self._thread.join(timeout=5)

    def __enter__(self) -> "LiveEvents":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def identification_done(job_id: int) -> Callable[[dict[str, Any]], bool]:
    """Matches the live message that says estimation ``job_id`` has finished."""
    return lambda m: (m.get("type") == "identification" and m["identification"]["id"] == job_id
                      and m["identification"]["state"] in TERMINAL)
