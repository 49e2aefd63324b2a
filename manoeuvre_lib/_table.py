"""Time-indexed tables: rendering a manoeuvre and the ``hapgs-table 1`` file format.

File format (docs/protocol.md, "Table file")::

    # hapgs-table 1
    # manoeuvre_id: stab-13211-long-down
    # content_hash: sha256:<64 hex of the catalogue definition>
    # table_sha256: <64 hex of the bytes from the line `t_s,...` to the end of file>
    # rate_hz: 100
    # rate_limit_deg_s: 30
    # samples: 801
    t_s,stabiliser_deg,aileron_deg,rudder_deg
    0.000000,0.000000,0.000000,0.000000
    ...

Numbers are written with six decimals, lines end with ``\\n``, the file is UTF-8.
"""

from __future__ import annotations

import hashlib
import io
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ._design import Manoeuvre, _frozen_array, design
from ._errors import ManoeuvreDefinitionError, TableFormatError
from ._spec import DEFAULT_TABLE_RATE_HZ, SURFACE_LIMITS_DEG, ManoeuvreSpec, Surface

__all__ = ["Table", "render_table", "TABLE_HEADER", "TABLE_FORMAT_LINE"]

TABLE_FORMAT_LINE = "# hapgs-table 1"
TABLE_HEADER = "t_s,stabiliser_deg,aileron_deg,rudder_deg"
_COLUMNS = ("stabiliser_deg", "aileron_deg", "rudder_deg")
_META_KEYS = ("manoeuvre_id", "content_hash", "table_sha256", "rate_hz", "rate_limit_deg_s", "samples")
_HASH_RE = re.compile(r"^sha256:[0-9a-f]{64}$")
_HEX_RE = re.compile(r"^[0-9a-f]{64}$")
#: Tolerance of the player's rate check per step (docs/protocol.md), deg.
RATE_TOLERANCE_DEG = 1e-6


def _number(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else repr(float(value))


@dataclass(frozen=True, eq=False)
class Table:
    """Time-indexed command table of one manoeuvre, deflections about trim in degrees.

    Attributes
    ----------
    t_s : ndarray, shape (n_samples,)
        ``i / rate_hz``, s.
    stabiliser_deg, aileron_deg, rudder_deg : ndarray, shape (n_samples,)
        Deflections about trim, deg, rounded to the six decimals of the file.
    rate_hz : float
        Row rate, Hz.
    manoeuvre_id : str
        Catalogue id.
    content_hash : str
        ``sha256:...`` of the catalogue definition the table was rendered from.
    rate_limit_deg_s : float
        Rate limit the table was designed for, deg/s.
    """

    t_s: NDArray[np.float64]
    stabiliser_deg: NDArray[np.float64]
    aileron_deg: NDArray[np.float64]
    rudder_deg: NDArray[np.float64]
    rate_hz: float
    manoeuvre_id: str
    content_hash: str
    rate_limit_deg_s: float

    def __post_init__(self) -> None:
        for name in ("t_s", *_COLUMNS):
            object.__setattr__(self, name, _frozen_array(getattr(self, name)))
        n = self.t_s.shape
        for name in _COLUMNS:
            if getattr(self, name).shape != n:
                raise TableFormatError(f"column {name} has shape {getattr(self, name).shape}, t_s has {n}", field=name)

    @property
    def n_samples(self) -> int:
        """Number of data rows."""
        return int(self.t_s.size)

    def column(self, surface: Surface | str) -> NDArray[np.float64]:
        """The deflection column of ``surface``, deg."""
        return getattr(self, f"{Surface(surface).value}_deg")  # type: ignore[no-any-return]

    def to_csv(self) -> str:
        """The table as CSV: header ``t_s,stabiliser_deg,aileron_deg,rudder_deg`` and rows."""
        data = np.column_stack([self.t_s, self.stabiliser_deg, self.aileron_deg, self.rudder_deg])
        data = np.round(data, 6) + 0.0  # + 0.0 turns -0.0 into 0.0
        row_format = "%.6f,%.6f,%.6f,%.6f"
        rows = "\n".join(row_format % tuple(row) for row in data.tolist())
        return f"{TABLE_HEADER}\n{rows}\n"

    def to_file_bytes(self) -> bytes:
        """The table file of docs/protocol.md: ``# hapgs-table 1`` header, then the CSV."""
        body = self.to_csv().encode("utf-8")
        header = "\n".join(
            [
                TABLE_FORMAT_LINE,
                f"# manoeuvre_id: {self.manoeuvre_id}",
                f"# content_hash: {self.content_hash}",
                f"# table_sha256: {hashlib.sha256(body).hexdigest()}",
                f"# rate_hz: {_number(self.rate_hz)}",
                f"# rate_limit_deg_s: {_number(self.rate_limit_deg_s)}",
                f"# samples: {self.n_samples}",
            ]
        )
        return header.encode("utf-8") + b"\n" + body

    @classmethod
    def from_file_bytes(cls, data: bytes) -> Table:
        """Parse a table file and check its format and ``table_sha256``.

        Parameters
        ----------
        data : bytes
            The complete file, as produced by :meth:`to_file_bytes`.

        Raises
        ------
        TableFormatError
            Naming the field: ``format``, a header key, ``table_sha256``, ``samples``,
            ``t_s`` or a column.
        """
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise TableFormatError(f"table file is not UTF-8 (byte {exc.start})", field="encoding") from exc
        lines = text.split("\n")
        if not lines or lines[0].rstrip("\r") != TABLE_FORMAT_LINE:
            raise TableFormatError(
                f"format: first line is {lines[0][:40]!r}, expected {TABLE_FORMAT_LINE!r}", field="format"
            )
        meta: dict[str, str] = {}
        index = 1
        while index < len(lines) and lines[index].startswith("#"):
            key, sep, value = lines[index][1:].partition(":")
            if sep:
                meta[key.strip()] = value.strip()
            index += 1
        for key in _META_KEYS:
            if key not in meta:
                raise TableFormatError(f"header key {key!r} is missing", field=key)
        if index >= len(lines) or lines[index] != TABLE_HEADER:
            found = lines[index][:60] if index < len(lines) else "end of file"
            raise TableFormatError(f"column header is {found!r}, expected {TABLE_HEADER!r}", field="header")
        body_start = len("\n".join(lines[:index]).encode("utf-8")) + 1
        digest = hashlib.sha256(data[body_start:]).hexdigest()
        if not _HEX_RE.match(meta["table_sha256"]):
            raise TableFormatError(f"table_sha256 = {meta['table_sha256']!r} is not 64 hex digits", field="table_sha256")
        if digest != meta["table_sha256"]:
            raise TableFormatError(
                f"table_sha256 = {meta['table_sha256'][:16]}... does not match the table bytes "
                f"({digest[:16]}...)", field="table_sha256",
            )
        if not _HASH_RE.match(meta["content_hash"]):
            raise TableFormatError(f"content_hash = {meta['content_hash']!r} is not 'sha256:<64 hex>'", field="content_hash")
        rate_hz = _positive_float(meta, "rate_hz")
        rate_limit = _positive_float(meta, "rate_limit_deg_s")
        try:
            samples = int(meta["samples"])
        except ValueError as exc:
            raise TableFormatError(f"samples = {meta['samples']!r} is not a whole number", field="samples") from exc
        rows = [line for line in lines[index + 1 :] if line != ""]
        if len(rows) != samples:
            raise TableFormatError(f"samples = {samples} but the table has {len(rows)} rows", field="samples")
        values = _parse_rows(rows)
        if not np.all(np.isfinite(values)):
            raise TableFormatError("a value is not finite", field="row")
        expected_t = np.arange(len(rows)) / rate_hz
        if len(rows) and float(np.max(np.abs(values[:, 0] - expected_t))) > 1e-6 + 1e-9:
            bad = int(np.argmax(np.abs(values[:, 0] - expected_t)))
            raise TableFormatError(
                f"t_s[{bad}] = {values[bad, 0]:.6f} s but rows must be spaced 1/rate_hz: "
                f"expected {expected_t[bad]:.6f} s", field="t_s",
            )
        return cls(
            t_s=values[:, 0], stabiliser_deg=values[:, 1], aileron_deg=values[:, 2],
            rudder_deg=values[:, 3], rate_hz=rate_hz, manoeuvre_id=meta["manoeuvre_id"],
            content_hash=meta["content_hash"], rate_limit_deg_s=rate_limit,
        )

    def check_limits(
        self,
        *,
        rate_limit_deg_s: float | None = None,
        position_limits_deg: Mapping[Surface, float] = SURFACE_LIMITS_DEG,
    ) -> None:
        """Check what the onboard player verifies: first/last row at trim, rate and position limits.

        Parameters
        ----------
        rate_limit_deg_s : float, optional
            Rate limit, deg/s; default the table's own ``rate_limit_deg_s``. Every step must be
            within ``rate_limit / rate_hz + 1e-6`` deg.
        position_limits_deg : mapping of Surface to float
            Position limit about trim per surface, deg.

        Raises
        ------
        ManoeuvreDefinitionError
            Naming the column, the sample, the value and the limit.
        """
        limit_rate = self.rate_limit_deg_s if rate_limit_deg_s is None else rate_limit_deg_s
        max_step = limit_rate / self.rate_hz + RATE_TOLERANCE_DEG
        for surface in Surface:
            name = f"{surface.value}_deg"
            u = self.column(surface)
            if u.size == 0:
                raise ManoeuvreDefinitionError("table has no rows", field="samples")
            if u[0] != 0.0 or u[-1] != 0.0:
                raise ManoeuvreDefinitionError(
                    f"{name}: first and last rows must be trim (0), found {u[0]:g} and {u[-1]:g}", field=name
                )
            position = float(position_limits_deg[surface])
            worst = int(np.argmax(np.abs(u)))
            if abs(u[worst]) > position + 1e-9:
                raise ManoeuvreDefinitionError(
                    f"{name}[{worst}] = {u[worst]:.6f} deg exceeds the position limit of {position:g} deg",
                    field=name,
                )
            if u.size > 1:
                steps = np.abs(np.diff(u))
                worst = int(np.argmax(steps))
                if steps[worst] > max_step:
                    raise ManoeuvreDefinitionError(
                        f"{name}: step {worst}->{worst + 1} of {steps[worst]:.6f} deg is "
                        f"{steps[worst] * self.rate_hz:.6g} deg/s, beyond rate_limit_deg_s = {limit_rate:g}",
                        field=name,
                    )


def _parse_rows(rows: list[str]) -> NDArray[np.float64]:
    """Rows of four numbers; on any problem, find and name the first bad row."""
    if not rows:
        return np.empty((0, 4))
    try:
        values = np.loadtxt(io.StringIO("\n".join(rows)), delimiter=",", dtype=np.float64, ndmin=2, comments=None)
        if values.shape == (len(rows), 4):
            return values
    except ValueError:
        pass
    cells = [row.split(",") for row in rows]
    for i, (row, parts) in enumerate(zip(rows, cells)):
        if len(parts) != 4:
            raise TableFormatError(f"row {i} has {len(parts)} columns, expected 4", field="row")
        try:
            [float(c) for c in parts]
        except ValueError as exc:
            raise TableFormatError(f"row {i} has a value that is not a number: {row[:60]!r}", field="row") from exc
    return np.empty((0, 4))


def _positive_float(meta: Mapping[str, str], key: str) -> float:
    try:
        value = float(meta[key])
    except ValueError as exc:
        raise TableFormatError(f"{key} = {meta[key]!r} is not a number", field=key) from exc
    if not (math.isfinite(value) and value > 0.0):
        raise TableFormatError(f"{key} = {meta[key]!r} must be > 0", field=key)
    return value


def render_table(
    spec_or_manoeuvre: ManoeuvreSpec | Manoeuvre,
    *,
    rate_hz: float = DEFAULT_TABLE_RATE_HZ,
    ideal: bool = False,
) -> Table:
    """Render a manoeuvre as a time-indexed table at ``rate_hz``.

    ``t = 0`` is the start of the input; the first and last rows are trim (all zero); the
    two surfaces the manoeuvre does not move stay at zero. Values are rounded to the file's
    six decimals.

    Parameters
    ----------
    spec_or_manoeuvre : ManoeuvreSpec or Manoeuvre
        A designed manoeuvre at another rate is redesigned from its spec.
    rate_hz : float
        Row rate, Hz; must exceed twice the highest frequency (Nyquist).
    ideal : bool
        Render the ideal signal instead of the executed (rate-limited) one. The ideal table
        of a multistep has jumps and is not flyable.

    Returns
    -------
    Table

    Raises
    ------
    ManoeuvreDefinitionError
        For a bad spec or rate (see :func:`design`).
    """
    if isinstance(spec_or_manoeuvre, Manoeuvre):
        manoeuvre = spec_or_manoeuvre
        if manoeuvre.rate_hz != float(rate_hz):
            manoeuvre = design(manoeuvre.spec, rate_hz=rate_hz)
    elif isinstance(spec_or_manoeuvre, ManoeuvreSpec):
        manoeuvre = design(spec_or_manoeuvre, rate_hz=rate_hz)
    else:
        raise TypeError(f"render_table needs a ManoeuvreSpec or Manoeuvre, not {type(spec_or_manoeuvre).__name__}")
    signal = manoeuvre.ideal if ideal else manoeuvre.executed
    u = np.round(signal.deflection_deg, 6) + 0.0
    zeros = np.zeros_like(u)
    columns = {name: zeros for name in _COLUMNS}
    columns[f"{manoeuvre.surface.value}_deg"] = u
    spec = manoeuvre.spec
    table = Table(
        t_s=signal.t_s, rate_hz=signal.rate_hz, manoeuvre_id=spec.id, content_hash=spec.content_hash,
        rate_limit_deg_s=spec.rate_limit_deg_s, **columns,
    )
    if not ideal:
        table.check_limits()
    return table
