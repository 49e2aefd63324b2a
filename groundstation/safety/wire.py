"""The pipes between the service and its safety process (:mod:`groundstation.safety`).

Three one-way pipes; every record is ``u32 length | pickle of a tuple`` whose first item names
it. Only plain values travel (str, int, float, bool, None, bytes, lists, dicts).

**abort pipe** (service → safety process), read by a thread that does nothing else:

==============================================  ==================================================
``("abort", abort_id, actor, reason_code)``     send ABORT now (``MAV_CMD_USER_4``, resent until acked)
==============================================  ==================================================

**command pipe** (service → safety process):

==============================================  ==================================================
``("config", SafetyConfig fields)``             first record: how to connect (see :class:`~.config.SafetyConfig`)
``("call", call_id, method, kwargs)``           a request; answered by ``reply`` (methods: ``upload``,
                                                ``arm``, ``start``, ``prestart``, ``arm_watch``,
                                                ``disarm_watch``, ``start_recording``, ``stop_recording``,
                                                ``log_event``, ``set_param``, ``ping``)
``("stop",)``                                   close the recording and the link, exit
==============================================  ==================================================

**event pipe** (safety process → service):

=================================================  ===============================================
``("ready", info)``                                the link is open (``info``: local address, pid)
``("status", status)``                             every 0.1 s: link, identity, telemetry, envelope,
                                                   vehicle, recorder (the liveness signal too)
``("reply", call_id, ok, value)``                  ``value`` is the result, or ``{"type", "message",
                                                   "check"}`` when ``ok`` is false
``("abort_sent", abort_id, first_send_ns)``        the ABORT is on the wire
``("abort_done", abort_id, acked, sends, ms)``     acknowledged (or given up after the timeout)
``("player", state, abort_code)``                  the player's ``PLY_STATE`` changed
``("envelope_abort", status)``                     the envelope watch aborted (already sent)
``("alert", alert)``                               a new envelope alert (``Alert.to_dict()``)
``("foreign", sender)``                            a new foreign sender (``ForeignSender.to_dict()``)
``("signature", source, verdict)``                 a sender's frames refused for their signature (once
                                                   per sender and verdict: ``unsigned``, ...)
``("pinned", system_id, component_id)``            the vehicle identity was pinned from its heartbeat
``("recorder", error)``                            the flight recorder failed (disk, or its process died)
``("audit", actor, event, fields)``                a vehicle command event for the audit log
``("log", level, text)``                           a log line worth the service's log
=================================================  ===============================================

The end of a pipe is the end of its writer: the service sees a dead safety process as the end
of the event pipe, the safety process sees a dead service as the end of the command pipe.
"""

from __future__ import annotations

import os
import pickle
import struct
from typing import Any

__all__ = ["HEAD", "encode", "write_all", "RecordReader", "MAX_RECORD_BYTES"]

HEAD = struct.Struct("<I")
#: A record larger than this is refused on reading (a table file is at most a few MB).
MAX_RECORD_BYTES = 64 << 20


def encode(record: tuple[Any, ...]) -> bytes:
    """One framed record."""
    body = pickle.dumps(record, protocol=pickle.HIGHEST_PROTOCOL)
    return HEAD.pack(len(body)) + body


def write_all(fd: int, data: bytes) -> None:
    """Write every byte of ``data`` to the blocking file descriptor ``fd`` (``OSError`` if closed)."""
    view = memoryview(data)
    while view:
        written = os.write(fd, view)
        view = view[written:]


class RecordReader:
    """Whole records from a pipe; :meth:`read` returns ``None`` at the end of the stream."""

    def __init__(self, fd: int) -> None:
        self._fd = fd
        self._data = bytearray()

    def _fill(self) -> bool:
        try:
            chunk = os.read(self._fd, 1 << 20)
        except OSError:
            return False
        if not chunk:
            return False
        self._data += chunk
        return True

    def read(self) -> tuple[Any, ...] | None:
        """The next record, or ``None`` when the writer has gone."""
        while len(self._data) < HEAD.size:
            if not self._fill():
                return None
        (length,) = HEAD.unpack_from(self._data)
        if length > MAX_RECORD_BYTES:
            raise ValueError(f"safety pipe record of {length} bytes exceeds {MAX_RECORD_BYTES}")
        while len(self._data) < HEAD.size + length:
            if not self._fill():
                return None
        body = bytes(self._data[HEAD.size:HEAD.size + length])
        del self._data[:HEAD.size + length]
        return pickle.loads(body)
