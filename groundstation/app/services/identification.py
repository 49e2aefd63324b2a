"""Identification in the service (issue 14 part 4): the quick-look verdict of every completed run,
and full estimations of a flight's recording in the background.

**Verdicts.** :meth:`IdentificationService.on_run` is a run listener: when a run reaches
``completed`` its ``verdict`` is set to ``{"status": "pending"}`` and
:func:`~.identification_jobs.verdict_job` runs in a worker process on the flight's recording
segment; the answer replaces it (``{"status": "done", "verdict": "adequate"|"repeat", ...}``
or ``{"status": "error", "reason": ...}``) and goes out on the live WebSocket
(``{"type": "verdict", "run_id", "verdict"}``).

**Estimations.** :meth:`IdentificationService.request` starts one estimation of a closed
flight (``identifications`` table: ``queued → running → completed | failed``). At most one is
queued or running per flight (a partial unique index says so in SQLite too): a second request
while one is active answers with that one. All flights together hold at most
``Settings.identification_queue`` active jobs; one more is ``503 busy``. The estimations run
one at a time (``Settings.identification_workers``) in worker processes at a lower CPU
priority, off the event loop; the loop only awaits them and writes the outcome. A job found
``queued`` or ``running`` when the service starts was cut off by a crash: it is marked
``failed`` with ``interrupted: true``.
"""

from __future__ import annotations

import asyncio
import json
import logging
import shutil
import sqlite3
import time
from pathlib import Path
from typing import Any

from ..core.errors import Conflict, NotFound, ServiceError
from ..db import Database, dumps, utc_now
from ..models import Operator, RunRow
from .heavy import Busy
from .identification_jobs import DEFAULT_OPTIONS, PLOT_NAMES, estimation_job, verdict_job

__all__ = ["IdentificationService", "IdentificationBusy", "RESTART_REASON", "STOP_REASON", "ACTIVE_STATES"]

logger = logging.getLogger(__name__)

RESTART_REASON = "interrupted: the service stopped while this estimation ran (found at restart)"
STOP_REASON = "interrupted: the service was stopped while this estimation ran"
ACTIVE_STATES = ("queued", "running")
_VERDICT_RESTART = "interrupted by service restart before the quick look finished; " \
                   "`hapgs identify --verdicts` on the recording gives it"


class IdentificationBusy(Busy):
    """Too many estimations queued or running (``503 busy``); try again after ``retry_after_s``."""


class IdentificationService:
    """Verdicts after each run and background estimations of flights, persisted in SQLite.

    Parameters
    ----------
    db : Database
    flights : FlightService
        Where the recordings are (``recordings_dir``, ``recording_files``).
    runs : RunService
        The runs whose verdicts are stored.
    work_dir : Path
        ``<data>/identification``: one folder per estimation (table and plots), scratch copies.
    pool : HeavyWork
        Runs the estimations (:class:`~.heavy.HeavyWork`: niced worker processes; its own instance,
        so a minute of estimation does not hold up previews and rehearsals).
    quick_pool : HeavyWork
        Runs the verdicts (about a second each): the previews' and rehearsals' workers.
    queue : int
        Estimations queued or running at once, all flights together.
    workers : int
        Estimations running at once.
    quick_look : bool
        Give completed runs a quick-look verdict; off for an aircraft other than HAP-alpha (the
        quick look identifies the HAP-alpha model: on another aircraft it would mean nothing).
    """

    def __init__(self, db: Database, flights: Any, runs: Any, work_dir: Path, *, pool: Any, quick_pool: Any,
                 queue: int = 4, workers: int = 1, hub: Any = None,
                 quick_look: bool = True) -> None:
        self.quick_look = quick_look
        self._db = db
        self._flights = flights
        self._runs = runs
        self.work_dir = Path(work_dir)
        self._pool = pool
        self._quick = quick_pool
        self.queue = queue
        self._hub = hub
        self._slots = asyncio.Semaphore(workers)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._tasks: set[asyncio.Task[Any]] = set()

    # -- lifecycle ------------------------------------------------------------------------------
    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        """The event loop the jobs are awaited on (run listeners hop onto it)."""
        self._loop = loop

    def recover_after_restart(self) -> dict[str, list[int]]:
        """Mark estimations and verdicts a killed service left unfinished as failed/interrupted."""
        now = utc_now()
        with self._db.transaction() as conn:
            jobs = [int(r[0]) for r in conn.execute(
                "SELECT id FROM identifications WHERE state IN ('queued','running') ORDER BY id").fetchall()]
            conn.execute("UPDATE identifications SET state='failed', interrupted=1, error=?, finished_at=? "
                         "WHERE state IN ('queued','running')", (RESTART_REASON, now))
            runs = [int(r[0]) for r in conn.execute(
                "SELECT id FROM runs WHERE json_extract(verdict_json, '$.status') = 'pending'").fetchall()]
            for run_id in runs:
                conn.execute("UPDATE runs SET verdict_json=? WHERE id=?",
                             (dumps({"status": "error", "reason": _VERDICT_RESTART}), run_id))
        return {"identifications": jobs, "verdicts": runs}

    async def stop(self) -> None:
        """Cancel what runs (each job is marked failed/interrupted) and wait for the records."""
        tasks = list(self._tasks)
        for task in tasks:
            task.cancel()
        if tasks:
            await asyncio.gather(*tasks, return_exceptions=True)

    def _spawn(self, coro: Any) -> None:
        task = asyncio.ensure_future(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    def _publish(self, message: dict[str, Any]) -> None:
        if self._hub is not None:
            try:
                self._hub.publish(message)
            except Exception:
                logger.exception("live publish failed")

    # -- verdicts -------------------------------------------------------------------------------
    def on_run(self, run: RunRow) -> None:
        """Run listener (any thread): a run that just completed gets its quick-look verdict."""
        if run.state != "completed" or run.verdict is not None or run.flight_id is None or self._loop is None:
            return
        if not self.quick_look:
            return  # the quick look identifies the HAP-alpha model: no verdict for another aircraft
        flight = self._flights.get(run.flight_id)
        if not flight.recording_files:
            return  # the service runs without a vehicle: nothing was recorded
        segment = str(self._flights.recordings_dir / flight.recording_files[-1])
        ended_ns = time.time_ns()
        try:
            claimed = self._db.execute("UPDATE runs SET verdict_json=? WHERE id=? AND verdict_json IS NULL",
                                       (dumps({"status": "pending"}), run.id)).rowcount
        except sqlite3.OperationalError as exc:  # a full disk: the run is saved later and notified again
            logger.warning("quick look of run %s not started now (%s); it starts once the run is saved", run.id, exc)
            return
        if not claimed:
            return  # another notification of the same run got there first
        started = [h["at"] for h in self._runs.history(run.id) if h["state"] == "running"]
        started_ns = _iso_ns(started[-1]) if started else 0
        self._loop.call_soon_threadsafe(self._spawn, self._verdict(run.id, run.manoeuvre_id, segment, ended_ns,
                                                                   started_ns))

    async def _verdict(self, run_id: int, manoeuvre_id: str, segment: str, ended_ns: int, started_ns: int) -> None:
        answer: dict[str, Any]
        try:
            data = await self._run_retrying(self._quick, verdict_job, segment, manoeuvre_id, ended_ns,
                                            str(self.work_dir / "scratch"), started_ns)
            doc = json.loads(data)
            if doc["ok"]:
                answer = {"status": "done", **doc["verdict"], "duration_s": doc["duration_s"],
                          "computed_in_s": round(doc["seconds"], 3)}
            else:
                answer = {"status": "error", "reason": doc["error"]}
        except asyncio.CancelledError:
            self._store_verdict(run_id, {"status": "error", "reason": "interrupted: the service was stopped"})
            raise
        except Exception as exc:  # a dead worker, a full pool: said in the run, never a silent pending
            logger.exception("quick look of run %s failed", run_id)
            answer = {"status": "error", "reason": f"quick look failed: {exc}"}
        self._store_verdict(run_id, answer)

    def _store_verdict(self, run_id: int, answer: dict[str, Any]) -> None:
        try:
            self._db.execute("UPDATE runs SET verdict_json=? WHERE id=?", (dumps(answer), run_id))
        except sqlite3.OperationalError:  # it stays pending in the database; the live message still tells
            logger.exception("verdict of run %s not stored", run_id)
        self._publish({"type": "verdict", "run_id": run_id, "verdict": answer})

    @staticmethod
    async def _run_retrying(pool: Any, job: Any, *args: Any, attempts: int = 30) -> bytes:
        """``pool.run`` that waits while the pool is full (a verdict must not be lost to a busy moment)."""
        for attempt in range(attempts):
            try:
                return await pool.run(None, job, *args)
            except ServiceError as exc:
                if exc.status_code != 503 or attempt == attempts - 1:
                    raise
                await asyncio.sleep(float(exc.extra.get("retry_after_s") or 1.0))
        raise RuntimeError("unreachable")

    # -- estimations: reading -------------------------------------------------------------------
    def get(self, job_id: int) -> dict[str, Any]:
        row = self._db.query_one("SELECT * FROM identifications WHERE id=?", (job_id,))
        if row is None:
            raise NotFound(f"no identification with id {job_id}", field="path.identification_id")
        return dict(row)

    def latest(self, flight_id: int) -> dict[str, Any]:
        """The newest estimation of a flight (:class:`NotFound` if none was asked for)."""
        self._flights.get(flight_id)
        row = self._db.query_one("SELECT * FROM identifications WHERE flight_id=? ORDER BY id DESC LIMIT 1",
                                 (flight_id,))
        if row is None:
            raise NotFound(f"flight {flight_id} has no identification yet; start one with "
                           f"POST /api/v1/flights/{flight_id}/identification", field="path.flight_id")
        return dict(row)

    def list(self, flight_id: int) -> list[dict[str, Any]]:
        self._flights.get(flight_id)
        return [dict(r) for r in self._db.query(
            "SELECT * FROM identifications WHERE flight_id=? ORDER BY id DESC", (flight_id,))]

    def public(self, row: dict[str, Any], *, result: bool = True) -> dict[str, Any]:
        doc = json.loads(row["result_json"]) if row.get("result_json") else None
        out = {"id": row["id"], "flight_id": row["flight_id"], "state": row["state"],
               "options": json.loads(row["options_json"]), "requested_by": row["requested_by"],
               "created_at": row["created_at"], "started_at": row["started_at"], "finished_at": row["finished_at"],
               "interrupted": bool(row["interrupted"]), "error": row["error"],
               "plots": [f"/api/v1/flights/{row['flight_id']}/identification/{row['id']}/plots/{name}"
                         for name in (doc or {}).get("plots", [])]}
        if result:
            out["result"] = None if doc is None else {k: v for k, v in doc.items() if k not in ("ok", "plots")}
        return out

    def plot_path(self, flight_id: int, job_id: int, name: str) -> Path:
        """The PNG ``name`` of estimation ``job_id`` of flight ``flight_id`` (only the names it wrote)."""
        row = self.get(job_id)
        if row["flight_id"] != flight_id:
            raise NotFound(f"identification {job_id} is not of flight {flight_id}", field="path.identification_id")
        plots = json.loads(row["result_json"]).get("plots", []) if row["result_json"] else []
        if name not in PLOT_NAMES or name not in plots:
            raise NotFound(f"identification {job_id} has no plot {name!r} (has: {', '.join(plots) or 'none'})",
                           field="path.name")
        path = self._job_dir(job_id) / name
        if not path.is_file():
            raise NotFound(f"plot {name} of identification {job_id} is missing on disk", field="path.name")
        return path

    def _job_dir(self, job_id: int) -> Path:
        return self.work_dir / f"job-{job_id}"

    # -- estimations: starting ------------------------------------------------------------------
    def request(self, operator: Operator, flight_id: int, options: dict[str, Any]) -> tuple[dict[str, Any], bool]:
        """Start an estimation of closed flight ``flight_id``, or return the one already active.

        Called on the event loop (no await between the checks and the insert). Returns the
        job row and whether it is new.

        Raises
        ------
        NotFound
            Unknown flight, or a flight without a recording.
        Conflict
            The flight is still open (``wrong_state``, ``allowed: ["closed"]``).
        IdentificationBusy
            ``queue`` estimations are queued or running already.
        """
        flight = self._flights.get(flight_id)
        if flight.state != "closed":
            raise Conflict(f"flight {flight_id} is still open; close it to identify its recording (the verdict "
                           "of each run comes meanwhile)", allowed=["closed"], state=flight.state)
        sources = [self._flights.recordings_dir / name for name in flight.recording_files]
        sources = [p for p in sources if p.exists()]
        if not sources:
            raise NotFound(f"flight {flight_id} has no recording (the service ran without a vehicle)",
                           field="path.flight_id")
        active = self._db.query_one("SELECT * FROM identifications WHERE flight_id=? AND state IN ('queued','running')",
                                    (flight_id,))
        if active is not None:
            return dict(active), False
        busy = int(self._db.query_value("SELECT COUNT(*) FROM identifications WHERE state IN ('queued','running')"))
        if busy >= self.queue:
            raise IdentificationBusy(f"{busy} estimations are queued or running, the limit is {self.queue}; "
                                     "try again when one has finished", retry_after_s=30.0)
        opts = {**DEFAULT_OPTIONS, **options}
        cursor = self._db.execute(
            "INSERT INTO identifications (flight_id, state, options_json, requested_by, requested_by_id, created_at) "
            "VALUES (?,?,?,?,?,?)", (flight_id, "queued", dumps(opts), operator.name, operator.person_id, utc_now()))
        job_id = int(cursor.lastrowid)
        self._spawn(self._estimate(job_id, [str(p) for p in sources], opts))
        row = self.get(job_id)
        self._publish({"type": "identification", "identification": self.public(row, result=False)})
        return row, True

    async def _estimate(self, job_id: int, sources: list[str], options: dict[str, Any]) -> None:
        out_dir = self._job_dir(job_id)
        try:
            async with self._slots:
                self._set(job_id, state="running", started_at=utc_now())
                if out_dir.exists():
                    shutil.rmtree(out_dir)  # a job id reused after a database reset must not show old plots
                data = await self._pool.run(None, estimation_job, sources, options, str(out_dir))
            doc = json.loads(data)
            if doc["ok"]:
                self._set(job_id, state="completed", finished_at=utc_now(), result_json=json.dumps(doc, allow_nan=False))
            else:
                self._set(job_id, state="failed", finished_at=utc_now(), error=doc["error"])
        except asyncio.CancelledError:
            self._set(job_id, state="failed", finished_at=utc_now(), error=STOP_REASON, interrupted=1)
            raise
        except Exception as exc:
            logger.exception("identification %s failed", job_id)
            self._set(job_id, state="failed", finished_at=utc_now(), error=f"estimation failed: {exc}")

    def _set(self, job_id: int, **values: Any) -> None:
        sets = ", ".join(f"{k}=?" for k in values)
        self._db.execute(f"UPDATE identifications SET {sets} WHERE id=?", (*values.values(), job_id))
        self._publish({"type": "identification", "identification": self.public(self.get(job_id), result=False)})



def _iso_ns(text: str) -> int:
    """UTC ns of one of the database's ISO times (``2026-12-17T16:50:32.123456Z``)."""
    from datetime import datetime, timezone

    moment = datetime.strptime(text.rstrip("Z"), "%Y-%m-%dT%H:%M:%S.%f").replace(tzinfo=timezone.utc)
    return int(moment.timestamp()) * 1_000_000_000 + moment.microsecond * 1000
