"""The identification work the service runs in worker processes (top-level, picklable functions).

Both jobs take plain values (paths, ids, option dicts) and return ``("ok", json_bytes)``: the
whole answer, encoded in the worker. A problem with the data (no manoeuvres, a missing
channel, NaNs, a slice too short: :class:`sysid.errors.SysidError`, a ``ValueError``) is an
answer too (``{"ok": false, "error": "<one line>"}``), never an exception out of the worker:
by the time the job runs, the request that started it has been answered long ago.

- :func:`verdict_job`: the quick-look verdict of one just-flown manoeuvre from the flight's
  recording segment. The segment is still being written (the recorder flushes it every 0.5 s
  but writes its index only at the end), so the job reads an indexed copy of every intact
  record (``telemetry.recording.recover``) once the file holds data from after the run ended.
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
                                   "amplitude_check": True, "level": "cg"}
#: The plot files an estimation may write (served by name, nothing else).
PLOT_NAMES = ("fig11_longitudinal.png", "fig12_lateral.png")
_POLL_S = 0.25


def _dumps(value: Any) -> bytes:
    return json.dumps(value, separators=(",", ":"), allow_nan=False).encode()


def _problem(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0]


def _readable(path: Path, scratch: Path) -> tuple[Path, int]:
    """An indexed file with everything ``path`` holds now, and the time of its last message (UTC ns)."""
    from telemetry.recording import Recording, RecordingError
    from telemetry.recording.recover import recover_mcap

    try:
        with Recording(path) as rec:  # a finished segment (the flight was closed meanwhile)
            return path, int(rec.end_ns)
    except RecordingError:
        pass
    copy = scratch / f"{path.stem}.readable.mcap"
    recover_mcap(path, copy)
    with Recording(copy) as rec:
        return copy, int(rec.end_ns)


def verdict_job(segment: str, manoeuvre_id: str, not_before_ns: int, scratch_dir: str,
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
    try:
        Path(scratch_dir).mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=scratch_dir) as tmp:
            deadline = time.monotonic() + wait_s
            while True:
                readable, end_ns = _readable(path, Path(tmp))
                if end_ns >= not_before_ns or time.monotonic() >= deadline:
                    break
                time.sleep(_POLL_S)
            slices = slices_from_recording(readable, manoeuvre_ids=[manoeuvre_id])
            data = to_manoeuvre_data(slices[-1])
            verdict = assess(data)
    except (SysidError, ValueError, OSError) as exc:
        return ("ok", _dumps({"ok": False, "error": _problem(exc)}))
    return ("ok", _dumps({"ok": True, "verdict": verdict.to_dict(), "duration_s": float(data.t_s[-1] - data.t_s[0]),
                          "seconds": time.monotonic() - t0}))


def estimation_job(sources: list[str], options: dict[str, Any], out_dir: str, with_truth: bool) -> tuple[Any, ...]:
    """Estimate the free elements from ``sources`` (closed MCAP segments); rows, fit, plots.

    Parameters
    ----------
    sources : list of str
        The flight's recording segments.
    options : dict
        :data:`DEFAULT_OPTIONS` keys: ``method`` (``fem``/``oe``), ``free`` (element names or
        ``table6``), ``start`` (``linear``/``initial``/``estimated``), ``manoeuvres`` (ids or
        None for all), ``amplitude_check`` (bool), ``level`` (``cg``/``sensor``).
    out_dir : str
        Folder for ``table.csv``, ``table.md`` and the plots (created).
    with_truth : bool
        Add the SITL's true values (its linearisation at trim) to the rows.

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
        rows = table6_rows(est, truth=sitl_truth() if with_truth else None)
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
