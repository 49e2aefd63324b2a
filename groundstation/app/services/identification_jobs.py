"""The identification work the service runs in worker processes (top-level, picklable functions).

Both jobs take plain values (paths, ids, option dicts) and return ``("ok", json_bytes)``: the
whole answer, encoded in the worker. A problem with the data (no manoeuvres, a missing
channel, NaNs, a slice too short: :class:`sysid.errors.SysidError`, a ``ValueError``) is an
answer too (``{"ok": false, "error": "<one line>"}``), never an exception out of the worker:
by the time the job runs, the request that started it has been answered long ago.

- :func:`verdict_job`: the quick-look verdict of one just-flown manoeuvre from the flight's
  recording segment. The segment is still being written (the recorder flushes it every 0.5 s
  but writes its index only at the end), so the job reads what was written since its last
  call, and writes a small indexed copy of the run's time window (every schema, channel and
  attachment, the messages from 10 s before the run's start on) once the file holds data from
  after the run ended.
- :func:`estimation_job`: the full maximum-likelihood estimation (filter error by default) of
  a closed flight's recording, with the Table 6 rows and the plots after the paper's Figures
  11 and 12 written to a folder.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

__all__ = ["verdict_job", "estimation_job", "DEFAULT_OPTIONS", "PLOT_NAMES"]

#: What an estimation uses when the request leaves a field out (as ``hapgs identify``).
DEFAULT_OPTIONS: dict[str, Any] = {"method": "fem", "free": ["table6"], "start": "linear", "manoeuvres": None,
                                   "amplitude_check": True, "level": "cg", "qbar_terms": []}
#: The plot files an estimation may write (served by name, nothing else).
PLOT_NAMES = ("fig11_longitudinal.png", "fig12_lateral.png")
_POLL_S = 0.25
_WINDOW_MARGIN_NS = 10_000_000_000


def _dumps(value: Any) -> bytes:
    return json.dumps(value, separators=(",", ":"), allow_nan=False).encode()


def _problem(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0]


class _SegmentScan:
    """What has been read of a segment being written: schemas, channels, top-level records, chunks.

    Kept per file in the worker process between verdicts, so each verdict reads only what the
    recorder wrote since the last one (a full re-read of a long flight's file takes tens of
    seconds: ``recover_mcap`` 0.5 s per MB here).
    """

    def __init__(self) -> None:
        self.offset = 0  # file position after the last complete record read
        self.schemas: dict[int, Any] = {}
        self.channels: dict[int, Any] = {}
        self.top_level: list[Any] = []  # metadata and attachments (the channel map)
        self.chunks: list[tuple[int, int, int]] = []  # (file offset, message start ns, message end ns)
        self.end_ns = 0

    def update(self, path: Path) -> None:
        """Read the records written since the last call (a cut record at the end waits for the next)."""
        from mcap.records import Attachment, Chunk, Footer, Metadata
        from mcap.stream_reader import StreamReader

        with open(path, "rb") as f:
            f.seek(self.offset)
            reader = StreamReader(f, skip_magic=self.offset > 0, emit_chunks=True)
            base = self.offset
            try:
                for record in reader.records:
                    start = base + _position(reader)
                    if isinstance(record, Chunk):
                        self._scan_chunk(record)
                        self.chunks.append((self.offset, record.message_start_time, record.message_end_time))
                        self.end_ns = max(self.end_ns, record.message_end_time)
                    elif isinstance(record, (Metadata, Attachment)):
                        self.top_level.append(record)
                    elif isinstance(record, Footer):
                        break
                    self.offset = start
            except Exception:  # noqa: BLE001 - the record being written: read it next time
                pass

    def _scan_chunk(self, chunk: Any) -> None:
        from mcap.records import Channel, Schema
        from mcap.stream_reader import get_chunk_data_stream

        from mcap.opcode import Opcode

        stream, length = get_chunk_data_stream(chunk, validate_crc=False)
        while stream.count < length:
            opcode, size = stream.read1(), stream.read8()
            if opcode == Opcode.SCHEMA:
                schema = Schema.read(stream)
                self.schemas[schema.id] = schema
            elif opcode == Opcode.CHANNEL:
                channel = Channel.read(stream)
                self.channels[channel.id] = channel
            else:
                stream.read(size)

    def write_window(self, path: Path, out: Path, lo_ns: int, hi_ns: int) -> None:
        """An indexed MCAP of every schema, channel, metadata and attachment and the messages in [lo, hi]."""
        from mcap.records import Attachment, Chunk, Message
        from mcap.stream_reader import StreamReader, breakup_chunk
        from mcap.writer import CompressionType, Writer

        with open(out, "wb") as sink, open(path, "rb") as f:
            writer = Writer(sink, compression=CompressionType.ZSTD)
            writer.start(profile="hapgs", library="hapgs verdict window")
            schema_ids = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in self.schemas.items()}
            channel_ids = {cid: writer.register_channel(c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0),
                                                        dict(c.metadata)) for cid, c in self.channels.items()}
            for record in self.top_level:
                if isinstance(record, Attachment):
                    writer.add_attachment(record.create_time, record.log_time, record.name, record.media_type,
                                          record.data)
                else:
                    writer.add_metadata(record.name, dict(record.metadata))
            for offset, start_ns, end_ns in self.chunks:
                if end_ns < lo_ns or start_ns > hi_ns:
                    continue
                f.seek(offset)
                chunk = next(StreamReader(f, skip_magic=offset > 0, emit_chunks=True).records)
                if not isinstance(chunk, Chunk):
                    continue
                for inner in breakup_chunk(chunk):
                    if isinstance(inner, Message) and lo_ns <= inner.log_time <= hi_ns \
                            and inner.channel_id in channel_ids:
                        writer.add_message(channel_ids[inner.channel_id], inner.log_time, inner.data,
                                           inner.publish_time, inner.sequence)
            writer.finish()


def _position(reader: Any) -> int:
    return reader._stream.count  # noqa: SLF001 - as telemetry.recording.recover: the end of the last record


_scans: dict[tuple[str, int, int], _SegmentScan] = {}


def _readable(path: Path, scratch: Path, lo_ns: int, hi_ns: int) -> tuple[Path, int]:
    """An indexed file with the messages of [lo, hi] ``path`` holds now, and its newest time (UTC ns)."""
    from telemetry.recording import Recording, RecordingError

    try:
        with Recording(path) as rec:  # a finished segment (the flight was closed meanwhile)
            return path, int(rec.end_ns)
    except RecordingError:
        pass
    stat = path.stat()
    key = (str(path), stat.st_dev, stat.st_ino)
    scan = _scans.get(key)
    if scan is None:
        if len(_scans) > 16:
            _scans.clear()
        scan = _scans[key] = _SegmentScan()
    scan.update(path)
    copy = scratch / f"{path.stem}.window.mcap"
    scan.write_window(path, copy, lo_ns, hi_ns)
    return copy, scan.end_ns


def verdict_job(segment: str, manoeuvre_id: str, not_before_ns: int, scratch_dir: str, started_ns: int = 0,
                wait_s: float = 10.0) -> tuple[Any, ...]:
    """The quick-look verdict of the last flight of ``manoeuvre_id`` in the recording ``segment``.

    Parameters
    ----------
    segment : str
        The flight's MCAP segment (possibly still being written).
    manoeuvre_id : str
        Catalogue id of the manoeuvre that just ended.
    not_before_ns : int
        UTC time the run ended, ns: the job waits (up to ``wait_s``) until the file holds a
        message from then on, so the manoeuvre's end event is in it.
    scratch_dir : str
        Where the readable copy goes (removed afterwards).
    started_ns : int
        UTC time the run started, ns (0: unknown); the copy holds the messages from 10 s
        before it on (the manoeuvre's start event among them).
    wait_s : float
        Longest wait for the recorder's flush, s.

    Returns
    -------
    tuple
        ``("ok", bytes)``: ``{"ok": true, "verdict": Verdict.to_dict(), "duration_s"}`` or
        ``{"ok": false, "error": "..."}``.
    """
    import tempfile

    from sysid.errors import SysidError
    from sysid.quicklook import assess
    from sysid.sources import slices_from_recording, to_manoeuvre_data

    path = Path(segment)
    t0 = time.monotonic()
    readable = path
    try:
        Path(scratch_dir).mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=scratch_dir) as tmp:
            deadline = time.monotonic() + wait_s
            while True:
                lo_ns = max(0, started_ns - _WINDOW_MARGIN_NS) if started_ns else 0
                readable, end_ns = _readable(path, Path(tmp), lo_ns, time.time_ns() + _WINDOW_MARGIN_NS)
                if end_ns >= not_before_ns or time.monotonic() >= deadline:
                    break
                time.sleep(_POLL_S)
            slices = slices_from_recording(readable, manoeuvre_ids=[manoeuvre_id])
            data = to_manoeuvre_data(slices[-1])
            verdict = assess(data)
    except (SysidError, ValueError, OSError) as exc:  # named after the segment, not the scratch copy
        problem = _problem(exc).replace(str(readable), path.name)
        return ("ok", _dumps({"ok": False, "error": f"{manoeuvre_id} in {path.name}: {problem}"}))
    return ("ok", _dumps({"ok": True, "verdict": verdict.to_dict(), "duration_s": float(data.t_s[-1] - data.t_s[0]),
                          "seconds": time.monotonic() - t0}))


def flown_against_embedded_sitl(sources: list[str]) -> bool:
    """Whether every segment's flight metadata says it was flown against the embedded SITL."""
    from mcap.reader import make_reader

    from groundstation.app.services.flights import EMBEDDED_SITL

    if not sources:
        return False
    for source in sources:
        try:
            with open(source, "rb") as stream:
                records = [dict(m.metadata) for m in make_reader(stream).iter_metadata()]
        except Exception:  # noqa: BLE001 - an unreadable segment claims nothing
            return False
        if not any(record.get("hapgs.flown_against") == EMBEDDED_SITL for record in records):
            return False
    return True


def estimation_job(sources: list[str], options: dict[str, Any], out_dir: str) -> tuple[Any, ...]:
    """Estimate the free elements from ``sources`` (closed MCAP segments); rows, fit, plots.

    Parameters
    ----------
    sources : list of str
        The flight's recording segments.
    options : dict
        :data:`DEFAULT_OPTIONS` keys: ``method`` (``fem``/``oe``), ``free`` (element names or
        ``table6``), ``start`` (``linear``/``initial``/``estimated``), ``manoeuvres`` (ids or
        None for all), ``amplitude_check`` (bool), ``level`` (``cg``/``sensor``), ``qbar_terms``
        (moment rows, ``p``/``r``, that get the dynamic-pressure terms of :mod:`sysid.qbar`).
    out_dir : str
        Folder for ``table.csv``, ``table.md`` and the plots (created).

    Returns
    -------
    tuple
        ``("ok", bytes)``: ``{"ok": true, "rows": [...], "estimate": Estimate.to_dict(),
        "plots": [...], "timings_s": {...}}`` or ``{"ok": false, "error": "..."}``.
    """
    from threadpoolctl import threadpool_limits

    from groundstation.cli.identify import start_values
    from sysid.amplitude import amplitude_check, apply_amplitude_check
    from sysid.errors import DataError, SysidError
    from sysid.estimate import EstimationOptions, estimate
    from sysid.reproduce import SITL_HOLD
    from sysid.report import plot_fits, sitl_truth, table6_rows, write_table
    from sysid.sources import load_manoeuvres
    from sysid.structure import TABLE6_SET, sitl_structure, table6_names

    opts = {**DEFAULT_OPTIONS, **options}
    timings: dict[str, float] = {}
    try:
        free: list[str] = []
        for name in opts["free"]:
            free += list(table6_names()) if name == TABLE6_SET else [name]
        free = list(dict.fromkeys(free))
        base = sitl_structure("sitl")
        for name in free:
            base.locate(name)
        start = base.with_values(start_values(opts["start"], free))
        t0 = time.monotonic()
        data = load_manoeuvres(sources, manoeuvre_ids=opts["manoeuvres"], level=opts["level"])
        if not data:
            raise DataError("the recording holds no manoeuvres")
        timings["read"] = time.monotonic() - t0
        if opts["qbar_terms"]:
            from sysid.qbar import sitl_terms, with_terms

            start, data, free = with_terms(start, data, free, sitl_terms(rows=tuple(dict.fromkeys(opts["qbar_terms"]))))
        estimation = EstimationOptions(hold=SITL_HOLD, method=opts["method"])
        with threadpool_limits(1):  # one core for this worker: the service and the other worker keep theirs
            t0 = time.monotonic()
            est = estimate(start, data, free, options=estimation)
            timings["estimate"] = time.monotonic() - t0
            if opts["amplitude_check"]:
                t0 = time.monotonic()
                est = apply_amplitude_check(est, amplitude_check(est.structure, data, free, options=estimation,
                                                                 full=est))
                timings["amplitude_check"] = time.monotonic() - t0
        t0 = time.monotonic()
        # the SITL's true values (its linearisation at trim) only beside a flight that the
        # recording says was flown against the embedded SITL, whatever this service flies now
        rows = table6_rows(est, truth=sitl_truth() if flown_against_embedded_sitl(sources) else None)
        out = Path(out_dir)
        write_table(rows, out, stem="table")
        plots = [p.name for p in plot_fits(est, out, title="hapgs identification")]
        timings["report"] = time.monotonic() - t0
    except (SysidError, ValueError, LookupError, OSError, ArithmeticError) as exc:
        return ("ok", _dumps({"ok": False, "error": _problem(exc)}))
    doc = {"ok": True, "rows": [{k: _finite(v) for k, v in r.items()} for r in rows], "estimate": est.to_dict(),
           "plots": plots, "timings_s": timings, "manoeuvres": [m.name for m in data],
           "level": opts["level"]}
    return ("ok", _dumps(doc))


def _finite(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
