"""The safety process: ``python -m groundstation.safety.child ABORT_FD COMMAND_FD EVENT_FD``.

It reads its :class:`~.config.SafetyConfig` from the command pipe, opens the vehicle link and
builds a :class:`~.core.SafetyCore`. Then four threads of its own:

- the **abort thread** reads the abort pipe and nothing else; each record puts an ABORT on the
  wire before anything is written back,
- the **command thread** reads the command pipe; quick calls run right there, vehicle steps
  (upload, arm, start, set_param) on one worker thread, in order,
- the **event thread** writes the event pipe from a queue (the link's receive thread only
  queues; a slow service cannot make it wait),
- the main thread sends a status record every ``1 / status_rate_hz`` s.

No HTTP handler, JSON encoding of API answers, SQLite write or preview rendering shares this
interpreter. A service that dies (the command pipe ends) is handled here: if the player is
armed or running the vehicle gets an ABORT (nobody watches for it any more), the recording is
finished, the link closed. SIGINT is ignored (Ctrl-C reaches the whole process group; the
service stops us in order); SIGTERM stops in order too.
"""

from __future__ import annotations

import logging
import os
import queue
import signal
import sys
import threading
import time
from typing import Any

from .config import SafetyConfig
from .wire import RecordReader, encode, write_all

__all__ = ["main"]

log = logging.getLogger("groundstation.safety")

_SLOW = frozenset({"upload", "arm", "start", "set_param"})
_QUICK = frozenset({"prestart", "arm_watch", "disarm_watch", "start_recording", "stop_recording", "log_event",
                    "ping", "status"})
_MAX_QUEUED_STATUS = 50  # status records waiting for a slow service; more are dropped (the next one follows)
_URGENT_NICE = -10  # above the service's threads (-5) and the link's UDP pump (-5)
# The receive path and the abort: real-time (SCHED_FIFO) where permitted, so that a packet is
# decided on within a wake-up whatever time-shared work the laptop carries (a nice value only
# weighs the CPU share: at a load of 4 the decision still waited up to 17 ms for its turn).
# Low in the real-time range (the kernel's own threads sit at 50); these threads sleep on their
# sockets and pipes, and the kernel's real-time throttling keeps 5 % of every core for others
# even under a packet flood.
_REALTIME_PRIORITY = 10
_REALTIME_THREADS = frozenset({"mavlink-reader", "mavlink-decoder", "safety-abort", "envelope-monitor"})


class EventSender:
    """Queue records for the event pipe; one thread writes them (never the caller)."""

    def __init__(self, fd: int) -> None:
        self._fd = fd
        self._queue: queue.SimpleQueue[bytes | None] = queue.SimpleQueue()
        self.dropped_status = 0
        self.broken = threading.Event()
        self._thread = threading.Thread(target=self._run, name="safety-events", daemon=True)
        self._thread.start()

    def emit(self, record: tuple[Any, ...]) -> None:
        """Queue one record (thread-safe, returns at once)."""
        if record[0] == "status" and self._queue.qsize() > _MAX_QUEUED_STATUS:
            self.dropped_status += 1
            return
        self._queue.put(encode(record))

    def _run(self) -> None:
        while True:
            data = self._queue.get()
            if data is None:
                return
            try:
                write_all(self._fd, data)
            except OSError:
                self.broken.set()  # the service is gone
                return

    def close(self, timeout_s: float = 2.0) -> None:
        """Write what is queued, then stop."""
        self._queue.put(None)
        self._thread.join(timeout_s)


def main(abort_fd: int, command_fd: int, event_fd: int) -> int:
    """Run the safety process until the service says stop or goes away."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    sys.setswitchinterval(0.0005)  # a woken thread (abort pipe, receive) gets the interpreter sooner
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s safety %(name)s: %(message)s")
    commands = RecordReader(command_fd)
    first = commands.read()
    if first is None or first[0] != "config":
        return 2
    config = SafetyConfig.from_dict(first[1])
    sender = EventSender(event_fd)
    from .core import CommandFailed, SafetyCore

    try:
        core = SafetyCore(config, sender.emit)
    except Exception as exc:  # a bad connection string, a port in use: say why, exit
        sender.emit(("log", "error", f"safety process could not open the vehicle link {config.connection!r}: {exc}"))
        sender.close()
        return 3
    sender.emit(("ready", {"pid": os.getpid(), "local_address": _address(core.link)}))
    orphaned = threading.Event()

    def abort_loop() -> None:
        _raise_priority(threading.get_native_id())
        reader = RecordReader(abort_fd)
        while True:
            record = reader.read()
            if record is None:
                orphaned.set()
                stop.set()
                return
            if record[0] == "abort":
                try:
                    core.abort(int(record[1]), str(record[2]), int(record[3]))
                except Exception:  # noqa: BLE001 - the abort thread must survive anything
                    log.exception("abort failed")

    work: queue.SimpleQueue[tuple[Any, ...] | None] = queue.SimpleQueue()

    def run_call(record: tuple[Any, ...]) -> None:
        _, call_id, method, kwargs = record
        try:
            value = getattr(core, method)(**kwargs)
            reply = ("reply", call_id, True, value)
        except CommandFailed as exc:
            reply = ("reply", call_id, False, {"type": "CommandFailed", "message": str(exc), "check": exc.check})
        except Exception as exc:  # noqa: BLE001 - every call gets an answer
            log.exception("safety call %s failed", method)
            reply = ("reply", call_id, False, {"type": type(exc).__name__, "message": str(exc), "check": method})
        sender.emit(reply)

    def worker_loop() -> None:
        while True:
            record = work.get()
            if record is None:
                return
            run_call(record)

    def command_loop() -> None:
        while True:
            try:
                record = commands.read()
            except Exception:  # noqa: BLE001 - a broken record ends the service's control of us
                log.exception("bad command record")
                record = None
            if record is None:
                orphaned.set()
                stop.set()
                return
            if record[0] == "stop":
                stop.set()
                return
            if record[0] != "call":
                continue
            method = record[2]
            if method in _SLOW:
                work.put(record)
            elif method in _QUICK:
                run_call(record)
            else:
                sender.emit(("reply", record[1], False, {"type": "ValueError", "message": f"no method {method!r}",
                                                         "check": "method"}))

    for target, name in ((abort_loop, "safety-abort"), (command_loop, "safety-commands"),
                         (worker_loop, "safety-worker")):
        threading.Thread(target=target, name=name, daemon=True).start()
    for thread in threading.enumerate():  # every thread: one left ordinary could hold the interpreter lock
        if thread.native_id is not None:   # while the machine keeps it off the CPU (a priority inversion)
            # a --forward link's receive threads serve another ground station, not the vehicle: not real time
            realtime = thread.name in _REALTIME_THREADS and thread.native_id not in core.forward_thread_ids
            _raise_priority(thread.native_id, realtime=realtime)
    pump = getattr(getattr(core.link, "_transport", None), "_pump", None)  # the link's UDP pump process:
    if pump is not None:                                                   # the first step of the receive path
        _raise_priority(pump.pid, realtime=True)
    period = 1.0 / config.status_rate_hz
    next_t = time.monotonic()
    while not stop.is_set() and not sender.broken.is_set():
        try:
            sender.emit(("status", core.status()))
        except Exception:  # noqa: BLE001 - a status that cannot be built is skipped, not fatal
            log.exception("status failed")
        next_t += period
        delay = next_t - time.monotonic()
        if delay < 0:
            next_t = time.monotonic()
            delay = 0.0
        stop.wait(delay)
    if orphaned.is_set() or sender.broken.is_set():
        _abort_if_flying(core)
    work.put(None)
    try:
        core.close()
    finally:
        sender.close()
    return 0


def _raise_priority(native_id: int, *, realtime: bool = False) -> str:
    """Let this thread preempt ordinary work on a busy machine, where permitted; returns how.

    All threads of the safety process run at nice -10 (threads started later inherit it); the
    receive path and the abort thread (``realtime``) at ``SCHED_FIFO`` priority 10 (the resend
    thread an abort starts inherits it). The recorder process is started at the ordinary
    priority (``SafetyConfig.ordinary_nice``). Without the permission (not root, no
    CAP_SYS_NICE, no ``rtprio`` limit) the ordinary priority it is: ``"ordinary"``.
    """
    if realtime:
        try:
            os.sched_setscheduler(native_id, os.SCHED_FIFO, os.sched_param(_REALTIME_PRIORITY))
            return "realtime"
        except (OSError, AttributeError):
            pass
    try:
        os.setpriority(os.PRIO_PROCESS, native_id, _URGENT_NICE)
        return "nice"
    except (OSError, AttributeError):
        return "ordinary"  # not permitted: the ordinary priority it is


def _abort_if_flying(core: Any) -> None:
    """The service is gone: a manoeuvre that is armed or running is aborted (nobody watches it)."""
    if core.player_state in ("ARMED", "RUNNING"):
        log.error("the ground-station service is gone while the player is %s: aborting", core.player_state)
        core.abort(0, "system")
        handle = core.client._abort
        if handle is not None:
            handle.wait(core.config.abort_timeout_s + 0.5)


def _address(link: Any) -> Any:
    try:
        return link.local_address
    except Exception:  # noqa: BLE001
        return None


if __name__ == "__main__":
    sys.exit(main(*(int(a) for a in sys.argv[1:4])))
