"""Post-flight export: one time-aligned slice per flown manoeuvre, plus a peaks table.

Each slice spans the manoeuvre (start event to end/abort event) with ``pre_s`` before and
``post_s`` after, is read through the MCAP index (only the chunks that overlap it), and is
resampled by linear interpolation onto a common time base ``t_s`` (0 at the manoeuvre start)
at ``rate_hz``. Columns follow the paper's section 6 (Eq. 9):

- inputs **u** = [i_HTP, ξ, ζ]: ``u_stabiliser_deg``, ``u_aileron_deg``, ``u_rudder_deg``
  (actual surface positions relative to trim; commanded ones as ``cmd_*``)
- measurements **z**, all SI as the model's outputs: ``z_v_tas_m_s``, ``z_alpha_rad``,
  ``z_beta_rad``, ``z_p_rad_s``, ``z_q_rad_s``, ``z_r_rad_s``, ``z_phi_rad``, ``z_theta_rad``,
  ``z_ax_m_s2``, ``z_ay_m_s2``, ``z_az_m_s2`` (specific force, accelerometer convention; the
  air-data angles arrive in degrees and are converted; the flexible-mode states η are not
  measured directly; the wing accelerometers and strain gauges follow as extra columns named
  after their channels, in their own units).

The summary table has one row per manoeuvre: status, duration, peak |u| per surface, V_TAS
range and its margins to the Table 4 envelope (V_S 6.5, V_O,min 9.1, V_O,max 11.0, V_NE 14.5
m/s; or the aircraft's, when the recording's ``aircraft`` metadata names its speeds), time
outside the operating envelope, peak |p|, |q|, |r|, |Φ|, α, β and load factor.

A column whose every candidate channel the recording's channel map cannot produce (an
autopilot that publishes no air-data angles, no engineering arrays) is left out of the slices,
not filled with empty values: only what the vehicle measured is exported.
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from telemetry.recording.reading import ChannelSeries, FlownManoeuvre, Recording
from telemetry.recording.errors import ManoeuvreNotFound, RecordingError

__all__ = ["export_recording", "ExportResult", "SliceTable", "U_COLUMNS", "Z_COLUMNS", "SPEED_ENVELOPE_M_S", "resample",
           "speed_envelope"]

SPEED_ENVELOPE_M_S = {"V_S": 6.5, "V_O_min": 9.1, "V_O_max": 11.0, "V_NE": 14.5}  # paper Table 4
# column -> candidate channels, best first
U_COLUMNS = {
    "u_stabiliser_deg": ("surf.act_stabiliser", "servo.stabiliser", "surf.cmd_stabiliser"),
    "u_aileron_deg": ("surf.act_aileron", "servo.aileron", "surf.cmd_aileron"),
    "u_rudder_deg": ("surf.act_rudder", "servo.rudder", "surf.cmd_rudder"),
}
Z_COLUMNS = {
    "z_v_tas_m_s": ("air.v_tas", "fhp.v_tas", "hud.v_tas", "hud.airspeed"),
    "z_alpha_rad": ("air.alpha", "fhp.alpha"),
    "z_beta_rad": ("air.beta", "fhp.beta"),
    "z_p_rad_s": ("att.p", "imu.p"),
    "z_q_rad_s": ("att.q", "imu.q"),
    "z_r_rad_s": ("att.r", "imu.r"),
    "z_phi_rad": ("att.phi",),
    "z_theta_rad": ("att.theta",),
    "z_ax_m_s2": ("air.ax", "imu.ax", "imu1.ax"),
    "z_ay_m_s2": ("air.ay", "imu.ay", "imu1.ay"),
    "z_az_m_s2": ("air.az", "imu.az", "imu1.az"),
}
# a z column's channel in one of these units is converted to SI: unit -> (SI unit, factor)
_Z_TO_SI = {"deg": ("rad", np.pi / 180.0), "deg/s": ("rad/s", np.pi / 180.0)}
_CMD_COLUMNS = {"cmd_stabiliser_deg": "surf.cmd_stabiliser", "cmd_aileron_deg": "surf.cmd_aileron", "cmd_rudder_deg": "surf.cmd_rudder"}
Progress = Callable[[int, int, str], None]


@dataclass(frozen=True)
class SliceTable:
    """One resampled manoeuvre slice: ``columns`` name → array, all of length ``len(t_s)``."""

    manoeuvre: FlownManoeuvre
    t_s: np.ndarray
    columns: dict[str, np.ndarray]
    units: dict[str, str]
    sources: dict[str, str]  # column -> channel it came from


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_recording` wrote."""

    slices: tuple[SliceTable, ...]
    files: tuple[Path, ...]
    summary_path: Path
    summary: tuple[dict[str, object], ...]


def resample(series: ChannelSeries, t_ns: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``series`` onto ``t_ns`` (NaN outside its time span)."""
    if series.time_ns.size == 0:
        return np.full(t_ns.shape, np.nan)
    t, keep = np.unique(series.time_ns, return_index=True)  # drops duplicated timestamps
    v = series.values[keep]
    return np.interp(t_ns.astype(np.float64), t.astype(np.float64), v, left=np.nan, right=np.nan)


def export_recording(
    recording: str | Path,
    out_dir: str | Path,
    *,
    manoeuvre_id: str | None = None,
    fmt: str = "csv",
    rate_hz: float = 100.0,
    pre_s: float = 1.0,
    post_s: float = 3.0,
    progress: Progress | None = None,
) -> ExportResult:
    """Cut ``recording`` into per-manoeuvre slices in ``out_dir``.

    Parameters
    ----------
    recording : path
        An indexed hapgs MCAP recording.
    out_dir : path
        Created if missing.
    manoeuvre_id : str, optional
        Only slices of this manoeuvre (raises :class:`ManoeuvreNotFound` if never flown).
    fmt : {"csv", "parquet", "mcap"}
        Slice format. ``mcap`` copies every message of the window (all topics) into a new
        indexed MCAP file; ``csv``/``parquet`` hold the resampled u/z table.
    rate_hz : float
        Common resampling rate, Hz.
    pre_s, post_s : float
        Margin before the start and after the end event, s.
    progress : callable, optional
        ``progress(done, total, what)``.
    """
    if fmt not in ("csv", "parquet", "mcap"):
        raise ValueError(f"export format must be csv, parquet or mcap, got {fmt!r}")
    if not rate_hz > 0:
        raise ValueError(f"rate_hz must be positive, got {rate_hz}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with Recording(recording) as rec:
        flown = rec.manoeuvres()
        if not flown:
            raise RecordingError(f"{recording} has no manoeuvre.start events: nothing to export")
        if manoeuvre_id is not None:
            selected = [m for m in flown if m.manoeuvre_id == manoeuvre_id]
            if not selected:
                known = sorted({m.manoeuvre_id for m in flown})
                raise ManoeuvreNotFound(f"manoeuvre {manoeuvre_id!r} was not flown in {recording}; flown: {', '.join(known)}")
            flown = selected
        slices, files, rows = [], [], []
        envelope = speed_envelope(rec)
        for done, man in enumerate(flown):
            if progress is not None:
                progress(done, len(flown), f"{man.manoeuvre_id} ({man.status}, {man.duration_s:.1f} s)")
            start = man.start_ns - int(pre_s * 1e9)
            end = man.end_ns + int(post_s * 1e9)
            table = _slice_table(rec, man, start, end, rate_hz)
            slices.append(table)
            rows.append(_peaks(table, envelope))
            stem = f"{man.index:02d}_{_safe(man.manoeuvre_id)}"
            if fmt == "csv":
                files.append(_write_csv(out / f"{stem}.csv", table))
            elif fmt == "parquet":
                files.append(_write_parquet(out / f"{stem}.parquet", table))
            else:
                files.append(_write_mcap_slice(rec, out / f"{stem}.mcap", start, end))
        if progress is not None:
            progress(len(flown), len(flown), "summary")
    summary_path = _write_summary(out, rows, fmt)
    return ExportResult(tuple(slices), tuple(files), summary_path, tuple(rows))


def speed_envelope(rec: Recording) -> dict[str, float]:
    """The recording's aircraft speeds (``aircraft`` metadata: v_s_m_s ... v_ne_m_s), else Table 4."""
    aircraft = rec.metadata().get("aircraft", {})
    keys = {"V_S": "v_s_m_s", "V_O_min": "v_o_min_m_s", "V_O_max": "v_o_max_m_s", "V_NE": "v_ne_m_s"}
    try:
        speeds = {name: float(aircraft[key]) for name, key in keys.items()}
    except (KeyError, TypeError, ValueError):
        return dict(SPEED_ENVELOPE_M_S)
    return speeds


def _slice_table(rec: Recording, man: FlownManoeuvre, start_ns: int, end_ns: int, rate_hz: float) -> SliceTable:
    margin_ns = 500_000_000  # read a little beyond the window so interpolation has neighbours at both edges
    series = rec.read_channels(start_ns - margin_ns, end_ns + margin_ns)
    step_ns = 1e9 / rate_hz
    n = int((end_ns - start_ns) // step_ns) + 1
    t_ns = (start_ns + np.arange(n) * step_ns).astype(np.int64)
    columns: dict[str, np.ndarray] = {}
    units: dict[str, str] = {}
    sources: dict[str, str] = {}
    used = set()
    producible = set(rec.channel_map.units)
    for column, candidates in {**U_COLUMNS, **Z_COLUMNS}.items():
        if not producible.intersection(candidates):
            continue  # the vehicle cannot publish it: absent, not an empty column
        for channel in candidates:
            if channel in series and series[channel].time_ns.size:
                columns[column] = resample(series[channel], t_ns)
                units[column] = series[channel].unit
                sources[column] = channel
                if column in Z_COLUMNS and units[column] in _Z_TO_SI:
                    units[column], factor = _Z_TO_SI[units[column]]
                    columns[column] = columns[column] * factor
                used.add(channel)
                break
        else:
            columns[column] = np.full(n, np.nan)
            units[column] = ""
            sources[column] = ""
    for column, channel in _CMD_COLUMNS.items():
        if channel in series:
            columns[column] = resample(series[channel], t_ns)
            units[column], sources[column] = series[channel].unit, channel
            used.add(channel)
    for name in sorted(series):
        if name not in used and series[name].time_ns.size:
            columns[name] = resample(series[name], t_ns)
            units[name], sources[name] = series[name].unit, name
    t_s = (t_ns - man.start_ns) / 1e9
    return SliceTable(man, t_s, columns, units, sources)


def _peaks(table: SliceTable, envelope: dict[str, float] | None = None) -> dict[str, object]:
    man = table.manoeuvre
    nan = np.full(table.t_s.shape, np.nan)
    inside = (table.t_s >= 0) & (table.t_s <= man.duration_s)

    def peak_abs(column: str) -> float:
        values = table.columns.get(column, nan)[inside]
        return float(np.nanmax(np.abs(values))) if np.any(np.isfinite(values)) else float("nan")

    def extreme(column: str, fn: Callable[..., float]) -> float:
        values = table.columns.get(column, nan)[inside]
        return float(fn(values)) if np.any(np.isfinite(values)) else float("nan")

    v = table.columns.get("z_v_tas_m_s", nan)[inside]
    dt = float(table.t_s[1] - table.t_s[0]) if table.t_s.size > 1 else 0.0
    env = envelope or SPEED_ENVELOPE_M_S
    outside = np.isfinite(v) & ((v < env["V_O_min"]) | (v > env["V_O_max"]))
    v_min, v_max = extreme("z_v_tas_m_s", np.nanmin), extreme("z_v_tas_m_s", np.nanmax)
    row: dict[str, object] = {
        "index": man.index, "manoeuvre_id": man.manoeuvre_id, "status": man.status,
        "start_utc_ns": man.start_ns, "duration_s": round(man.duration_s, 3),
        "u_stabiliser_peak_deg": peak_abs("u_stabiliser_deg"), "u_aileron_peak_deg": peak_abs("u_aileron_deg"),
        "u_rudder_peak_deg": peak_abs("u_rudder_deg"),
        "v_tas_min_m_s": v_min, "v_tas_max_m_s": v_max,
        "margin_to_v_s_m_s": v_min - env["V_S"], "margin_to_v_ne_m_s": env["V_NE"] - v_max,
        "time_outside_operating_envelope_s": round(float(np.count_nonzero(outside)) * dt, 3),
        "alpha_min_deg": float(np.degrees(extreme("z_alpha_rad", np.nanmin))),
        "alpha_max_deg": float(np.degrees(extreme("z_alpha_rad", np.nanmax))),
        "beta_peak_deg": float(np.degrees(peak_abs("z_beta_rad"))),
        "p_peak_rad_s": peak_abs("z_p_rad_s"), "q_peak_rad_s": peak_abs("z_q_rad_s"), "r_peak_rad_s": peak_abs("z_r_rad_s"),
        "phi_peak_rad": peak_abs("z_phi_rad"), "theta_peak_rad": peak_abs("z_theta_rad"),
        "az_peak_m_s2": peak_abs("z_az_m_s2"),
    }
    if "air.nz" in table.columns:
        row["n_z_min"] = extreme("air.nz", np.nanmin)
        row["n_z_max"] = extreme("air.nz", np.nanmax)
    return row


def _safe(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in text) or "manoeuvre"


def _write_csv(path: Path, table: SliceTable) -> Path:
    names = list(table.columns)
    with open(path, "w", newline="") as f:
        f.write(f"# manoeuvre_id: {table.manoeuvre.manoeuvre_id}\n# status: {table.manoeuvre.status}\n"
                f"# start_utc_ns: {table.manoeuvre.start_ns}\n# duration_s: {table.manoeuvre.duration_s:.3f}\n"
                "# units: t_s=s, "
                + ", ".join(f"{n}={table.units[n] or '-'}" for n in names) + "\n")
        writer = csv.writer(f)
        writer.writerow(["t_s", *names])
        stacked = np.column_stack([table.t_s] + [table.columns[n] for n in names])
        for row in stacked:
            writer.writerow([f"{row[0]:.4f}"] + ["" if np.isnan(x) else f"{x:.7g}" for x in row[1:]])
    return path


def _write_parquet(path: Path, table: SliceTable) -> Path:
    import pyarrow as pa
    import pyarrow.parquet as pq

    fields = [pa.field("t_s", pa.float64(), metadata={"unit": "s"})]
    fields += [pa.field(n, pa.float64(), metadata={"unit": table.units[n], "source": table.sources[n]}) for n in table.columns]
    schema = pa.schema(fields, metadata={"manoeuvre_id": table.manoeuvre.manoeuvre_id, "status": table.manoeuvre.status,
                                         "start_utc_ns": str(table.manoeuvre.start_ns)})
    arrays = [pa.array(table.t_s)] + [pa.array(table.columns[n]) for n in table.columns]
    pq.write_table(pa.Table.from_arrays(arrays, schema=schema), path)
    return path


def _write_mcap_slice(rec: Recording, path: Path, start_ns: int, end_ns: int) -> Path:
    from mcap.writer import CompressionType, Writer

    with open(path, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(profile="hapgs", library="hapgs export")
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        for name, data in rec.metadata().items():
            writer.add_metadata(name, data)
        for schema, channel, message in rec.iter_all(start_ns, end_ns):
            if channel.id not in channel_ids:
                sid = 0
                if schema is not None:
                    if schema.id not in schema_ids:
                        schema_ids[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
                    sid = schema_ids[schema.id]
                channel_ids[channel.id] = writer.register_channel(channel.topic, channel.message_encoding, sid, dict(channel.metadata))
            writer.add_message(channel_ids[channel.id], message.log_time, message.data, message.publish_time, message.sequence)
        writer.add_attachment(start_ns, start_ns, "channel_map.json", "application/json", rec.channel_map.to_json())
        writer.finish()
    return path


def _write_summary(out: Path, rows: Sequence[dict[str, object]], fmt: str) -> Path:
    names: list[str] = []
    for row in rows:
        names += [k for k in row if k not in names]
    if fmt == "parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        path = out / "summary.parquet"
        pq.write_table(pa.Table.from_pylist([{k: row.get(k) for k in names} for row in rows]), path)
        return path
    path = out / "summary.csv"
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=names)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    return path
