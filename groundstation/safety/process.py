"""The service's handle on its safety process: :class:`SafetyProcess`.

The safety process (:mod:`groundstation.safety.child`) owns the vehicle link; this object,
in the service, talks to it over three pipes (:mod:`groundstation.safety.wire`):

- :meth:`SafetyProcess.abort` writes one small record to the abort pipe and returns an
  :class:`AbortTicket` at once (no lock shared with slower calls, no database, no validation);
- :meth:`SafetyProcess.call` sends a request on the command pipe and waits for its reply;
- a reader thread takes the event pipe: replies, abort reports, the status (every 0.1 s) and
  vehicle events, which go to ``on_event`` (called on that thread: it must only queue).

A supervisor thread watches the child. Its death is seen at once (the event pipe ends), a
stall after ``stall_s`` without a status record (it is then killed). Either way ``on_down``
is called, a new safety process is started at once with the same configuration (and the
vehicle identity pinned before, so a foreign sender cannot win the restart), aborts that were
not finished are sent again, and ``on_up`` is called when it reports ready.
"""

from __future__ import annotations

import itertools
import logging
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .config import SafetyConfig
from .wire import RecordReader, encode, write_all

__all__ = ["SafetyProcess", "AbortTicket", "SafetyUnavailable", "SafetyCallError"]

log = logging.getLogger(__name__)

_PIPE_BYTES = 1 << 20
#: Child processes ignore Ctrl-C from their first line on (it reaches the whole process group; the
#: service stops them in order), not only once their slow imports are done.
IGNORE_SIGINT_THEN_RUN = ("import signal, runpy; signal.signal(signal.SIGINT, signal.SIG_IGN); "
                          "runpy.run_module({module!r}, run_name='__main__', alter_sys=True)")


class SafetyUnavailable(RuntimeError):
    """The safety process is down (restarting) or did not answer in time."""


class SafetyCallError(RuntimeError):
    """The safety process answered a call with an error; ``kind`` and ``check`` say which."""

    def __init__(self, message: str, *, kind: str, check: str) -> None:
        super().__init__(message)
        self.kind = kind
        self.check = check


class AbortTicket:
    """One abort handed to the safety process.

    ``sent`` is set when the ABORT is on the wire (``first_send_ns``), ``done`` when the vehicle
    acknowledged it or the safety process gave up (``acked``, ``sends``, ``latency_ms``).
    """

    def __init__(self, abort_id: int, actor: str, reason_code: int) -> None:
        self.abort_id = abort_id
        self.actor = actor
        self.reason_code = reason_code
        self.requested_ns = time.time_ns()
        self.sent = threading.Event()
        self.done = threading.Event()
        self.first_send_ns: int | None = None
        self.acked = False
        self.sends = 0
        self.latency_ms: float | None = None
        self.handed_over = False  # written to a live safety process's abort pipe
        self._callbacks: list[Callable[["AbortTicket"], None]] = []
        self._lock = threading.Lock()

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until done; True if the vehicle acknowledged."""
        self.done.wait(timeout_s)
        return self.acked

    def on_done(self, callback: Callable[["AbortTicket"], None]) -> None:
        """Call ``callback(ticket)`` once done (at once if it is already)."""
        with self._lock:
            if not self.done.is_set():
                self._callbacks.append(callback)
                return
        callback(self)

    def _finish(self, acked: bool, sends: int, latency_ms: float | None) -> None:
        self.acked, self.sends, self.latency_ms = bool(acked), int(sends), latency_ms
        with self._lock:
            self.done.set()
            callbacks, self._callbacks = self._callbacks, []
        for callback in callbacks:
            try:
                callback(self)
            except Exception:  # noqa: BLE001
                log.exception("abort ticket callback failed")


class _Child:
    """One generation of the safety process and its pipe ends in the service."""

    def __init__(self, generation: int, proc: subprocess.Popen, abort_w: int, command_w: int, event_r: int) -> None:
        self.generation = generation
        self.proc = proc
        self.abort_w = abort_w
        self.command_w = command_w
        self.event_r = event_r
        self.ready = threading.Event()
        self.ended = threading.Event()
        self.last_status_s = time.monotonic()
        self.started_s = time.monotonic()
        self.command_lock = threading.Lock()
        self.abort_lock = threading.Lock()
        self.info: dict[str, Any] = {}

    def close_fds(self) -> None:
        for fd in (self.abort_w, self.command_w, self.event_r):
            try:
                os.close(fd)
            except OSError:
                pass


class SafetyProcess:
    """Start and supervise the safety process; abort, call and listen to it.

    Parameters
    ----------
    config : SafetyConfig
        How the safety process connects (sent to every generation).
    on_event : callable(tuple), optional
        Vehicle events (``player``, ``envelope_abort``, ``alert``, ``foreign``, ``signature``, ``pinned``,
        ``recorder``, ``audit``, ``log``), called on the reader thread (must only queue).
    on_down : callable(reason: str), optional
        The safety process died or stalled (called before the restart, on the supervisor thread).
    on_up : callable(info: dict), optional
        A safety process reported ready; ``info["generation"]`` is 0 for the first one.
    stall_s : float
        Without a status record for this long the process counts as hung and is killed, s.
    restart : bool
        Start a new process when one dies (default).
    start_timeout_s : float
        A process that has not reported ready after this long is killed and restarted, s.
    """

    def __init__(self, config: SafetyConfig, *, on_event: Callable[[tuple[Any, ...]], None] | None = None,
                 on_down: Callable[[str], None] | None = None, on_up: Callable[[dict[str, Any]], None] | None = None,
                 stall_s: float = 3.0, restart: bool = True, start_timeout_s: float = 30.0) -> None:
        self.config = config
        self._on_event = on_event
        self._on_down = on_down
        self._on_up = on_up
        self.stall_s = stall_s
        self.restart = restart
        self.start_timeout_s = start_timeout_s
        self._child: _Child | None = None
        self._generations = itertools.count()
        self._ids = itertools.count(1)
        self._calls: dict[int, dict[str, Any]] = {}
        self._calls_lock = threading.Lock()
        self._tickets: dict[int, AbortTicket] = {}
        self._tickets_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._closing = False
        self._wake = threading.Event()
        self.status: dict[str, Any] | None = None
        self.status_at_s: float | None = None
        self.restarts = 0
        self.downs: list[dict[str, Any]] = []
        self._supervisor: threading.Thread | None = None

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Start the first safety process (returns at once; it connects in the background)."""
        self._spawn()
        self._supervisor = threading.Thread(target=self._supervise, name="safety-supervisor", daemon=True)
        self._supervisor.start()

    @property
    def alive(self) -> bool:
        """Whether a safety process runs, has reported ready and sends its status."""
        child = self._child
        return child is not None and child.ready.is_set() and not child.ended.is_set()

    @property
    def pid(self) -> int | None:
        """Process id of the current safety process."""
        child = self._child
        return None if child is None else child.proc.pid

    @property
    def info(self) -> dict[str, Any]:
        """What the current safety process reported when ready (``pid``, ``local_address``)."""
        child = self._child
        return {} if child is None else dict(child.info)

    @property
    def generation(self) -> int | None:
        """0 for the first safety process, +1 for each restart."""
        child = self._child
        return None if child is None else child.generation

    def wait_ready(self, timeout_s: float) -> bool:
        """Block until a safety process has reported ready."""
        deadline = time.monotonic() + timeout_s
        while True:
            child = self._child
            if child is not None and child.ready.wait(0.05) and not child.ended.is_set():
                return True
            if time.monotonic() >= deadline:
                return False

    def close(self, timeout_s: float = 20.0) -> None:
        """Stop the safety process in order (it finishes the recording) and the supervisor."""
        with self._state_lock:
            self._closing = True
            child = self._child
        self._wake.set()
        if child is not None:
            try:
                with child.command_lock:
                    write_all(child.command_w, encode(("stop",)))
            except OSError:
                pass
            try:
                child.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                child.proc.kill()
                child.proc.wait()
            child.ended.wait(5.0)
            child.close_fds()
        if self._supervisor is not None:
            self._supervisor.join(timeout=5.0)
        self._fail_calls("the safety process was stopped")

    # ------------------------------------------------------------------ the abort fast path
    def abort(self, actor: str, reason_code: int = 20) -> AbortTicket:
        """Hand an ABORT to the safety process now; never blocks on anything slower than a pipe write."""
        ticket = AbortTicket(next(self._ids), actor, reason_code)
        with self._tickets_lock:
            self._tickets[ticket.abort_id] = ticket
            if len(self._tickets) > 256:  # keep the open ones and the newest finished ones
                for old in [k for k, t in self._tickets.items() if t.done.is_set()][:-64]:
                    del self._tickets[old]
        self._send_abort(ticket, self._child)
        return ticket

    def _send_abort(self, ticket: AbortTicket, child: _Child | None) -> None:
        if child is None or child.ended.is_set():
            return  # the next generation sends it (see _restart)
        try:
            with child.abort_lock:
                write_all(child.abort_w, encode(("abort", ticket.abort_id, ticket.actor, ticket.reason_code)))
            ticket.handed_over = True
        except OSError:
            pass  # the process just died: the restart re-sends every open ticket

    def open_tickets(self) -> list[AbortTicket]:
        """Aborts handed over but not finished yet."""
        with self._tickets_lock:
            return [t for t in self._tickets.values() if not t.done.is_set()]

    # ------------------------------------------------------------------ calls
    def call(self, method: str, *, timeout_s: float = 30.0, **kwargs: Any) -> Any:
        """Run ``method(**kwargs)`` of the safety core and return its result.

        Raises
        ------
        SafetyUnavailable
            No safety process runs, it died during the call, or no reply in ``timeout_s``.
        SafetyCallError
            It answered with an error (``check`` names what failed).
        """
        child = self._child
        if child is None or child.ended.is_set() or not child.ready.is_set():
            raise SafetyUnavailable("the safety process is not running (starting or restarting)")
        call_id = next(self._ids)
        slot: dict[str, Any] = {"event": threading.Event(), "generation": child.generation}
        with self._calls_lock:
            self._calls[call_id] = slot
        try:
            try:
                with child.command_lock:
                    write_all(child.command_w, encode(("call", call_id, method, kwargs)))
            except OSError as exc:
                raise SafetyUnavailable(f"the safety process is gone ({exc})") from exc
            if not slot["event"].wait(timeout_s):
                raise SafetyUnavailable(f"the safety process did not answer {method} within {timeout_s:g} s")
        finally:
            with self._calls_lock:
                self._calls.pop(call_id, None)
        if "unavailable" in slot:
            raise SafetyUnavailable(slot["unavailable"])
        if slot["ok"]:
            return slot["value"]
        error = slot["value"]
        raise SafetyCallError(error.get("message", "error"), kind=error.get("type", "Error"),
                              check=error.get("check", method))

    def _fail_calls(self, reason: str, generation: int | None = None) -> None:
        with self._calls_lock:
            slots = [s for s in self._calls.values() if generation is None or s["generation"] == generation]
        for slot in slots:
            slot["unavailable"] = reason
            slot["event"].set()

    # ------------------------------------------------------------------ children
    def _spawn(self) -> _Child:
        generation = next(self._generations)
        abort_r, abort_w = os.pipe()
        command_r, command_w = os.pipe()
        event_r, event_w = os.pipe()
        for fd in (abort_w, command_w, event_w):
            _grow_pipe(fd)
        fds = (abort_r, command_r, event_w)
        try:
            proc = subprocess.Popen([sys.executable, "-c", IGNORE_SIGINT_THEN_RUN.format(module="groundstation.safety.child"),
                                     *map(str, fds)],
                                    pass_fds=fds, stdin=subprocess.DEVNULL, close_fds=True, env=_child_env())
        finally:
            for fd in fds:
                os.close(fd)
        child = _Child(generation, proc, abort_w, command_w, event_r)
        config = self.config
        write_all(command_w, encode(("config", config.to_dict())))
        self._child = child
        threading.Thread(target=self._read_events, args=(child,), name=f"safety-events-{generation}",
                         daemon=True).start()
        for ticket in self.open_tickets():  # aborts the previous process could not finish
            self._send_abort(ticket, child)
        return child

    def _read_events(self, child: _Child) -> None:
        reader = RecordReader(child.event_r)
        while True:
            try:
                record = reader.read()
            except Exception:  # noqa: BLE001
                log.exception("bad record from the safety process")
                record = None
            if record is None:
                break
            try:
                self._dispatch(child, record)
            except Exception:  # noqa: BLE001 - the reader must survive a bad callback
                log.exception("safety event %s failed", record[0])
        child.ended.set()
        self._wake.set()

    def _dispatch(self, child: _Child, record: tuple[Any, ...]) -> None:
        kind = record[0]
        if kind == "status":
            child.last_status_s = time.monotonic()
            self.status = record[1]
            self.status_at_s = child.last_status_s
            return
        if kind == "reply":
            _, call_id, ok, value = record
            with self._calls_lock:
                slot = self._calls.get(call_id)
            if slot is not None:
                slot["ok"], slot["value"] = ok, value
                slot["event"].set()
            return
        if kind == "abort_sent":
            ticket = self._ticket(record[1])
            if ticket is not None:
                if ticket.first_send_ns is None:
                    ticket.first_send_ns = record[2]
                ticket.sent.set()
            return
        if kind == "abort_done":
            _, abort_id, acked, sends, latency_ms = record
            ticket = self._ticket(abort_id)
            if ticket is not None:
                ticket._finish(acked, sends, latency_ms)
            return
        if kind == "ready":
            child.info = dict(record[1])
            child.last_status_s = time.monotonic()
            child.ready.set()
            if self._on_up is not None:
                self._on_up({**child.info, "generation": child.generation})
            return
        if kind == "pinned":
            self.config = self.config.with_identity(int(record[1]), int(record[2]))
        if self._on_event is not None:
            self._on_event(record)

    def _ticket(self, abort_id: int) -> AbortTicket | None:
        with self._tickets_lock:
            return self._tickets.get(abort_id)

    def _supervise(self) -> None:
        failed_starts = 0  # processes in a row that ended before they were up
        while True:
            self._wake.wait(0.1)
            self._wake.clear()
            with self._state_lock:
                if self._closing:
                    return
                child = self._child
            if child is None:
                continue
            now = time.monotonic()
            reason = None
            if child.ended.is_set() or child.proc.poll() is not None:
                code = child.proc.poll()
                if code is None:
                    try:
                        code = child.proc.wait(timeout=2.0)
                    except subprocess.TimeoutExpired:
                        child.proc.kill()
                        code = child.proc.wait()
                reason = f"safety process {child.proc.pid} ended (exit code {code})"
            elif child.ready.is_set() and now - child.last_status_s > self.stall_s:
                reason = (f"safety process {child.proc.pid} sent no status for {now - child.last_status_s:.1f} s "
                          f"(limit {self.stall_s:g} s); killed")
            elif not child.ready.is_set() and now - child.started_s > self.start_timeout_s:
                reason = f"safety process {child.proc.pid} did not come up within {self.start_timeout_s:g} s; killed"
            if reason is None:
                continue
            if child.proc.poll() is None:
                child.proc.kill()
                child.proc.wait()
            child.ended.wait(2.0)
            child.close_fds()
            self._fail_calls(reason, child.generation)
            self.downs.append({"t_ns": time.time_ns(), "reason": reason, "pid": child.proc.pid})
            never_up = not child.ready.is_set()
            failed_starts = failed_starts + 1 if never_up else 0
            log.error("%s", reason)
            with self._state_lock:
                if self._closing:
                    return
            if self._on_down is not None and failed_starts <= 1:  # a process that cannot start: said once
                try:
                    self._on_down(reason)
                except Exception:  # noqa: BLE001
                    log.exception("on_down callback failed")
            if not self.restart:
                self._child = None
                return
            if failed_starts:  # it died before it was up (a port in use, ...): do not spin
                self._wake.wait(min(5.0, 0.5 * 2 ** (failed_starts - 1)))
                self._wake.clear()
                with self._state_lock:
                    if self._closing:
                        return
            self.restarts += 1
            self._spawn()


def _grow_pipe(fd: int) -> None:
    try:
        import fcntl

        fcntl.fcntl(fd, 1031, _PIPE_BYTES)  # F_SETPIPE_SZ
    except (ImportError, OSError):
        pass


def _child_env() -> dict[str, str]:
    root = str(Path(__file__).resolve().parents[2])
    path = os.environ.get("PYTHONPATH", "")
    return dict(os.environ, MAVLINK20="1", PYTHONPATH=root + (os.pathsep + path if path else ""))
