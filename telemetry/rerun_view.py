"""Live (and replayed) flight view in Rerun 0.41.

Modes (``--rerun``): ``spawn`` (start a local viewer), ``serve [PORT]`` (a gRPC proxy viewers
connect to; bound to 127.0.0.1 — rerun's own ``serve_grpc`` binds 0.0.0.0, so we run the
``rerun --serve-grpc --bind`` server and connect to it; ``serve 0.0.0.0:PORT`` if you mean
it), ``save FILE.rrd`` and ``connect URL``.

Samples are buffered and sent every ``batch_interval_s`` with ``send_columns`` (one call per
channel), so the viewer keeps up with 100 Hz on dozens of channels. Entities:

- ``channels/<group>/<name>`` every engineering channel (``fhp.v_tas`` → ``channels/fhp/v_tas``)
- ``speed/v_tas`` with reference lines ``speed/V_S``, ``speed/V_O_min``, ``speed/V_O_max``,
  ``speed/V_NE`` (Table 4, or the aircraft's: ``speed_envelope_m_s``)
- ``surfaces/<surface>/cmd`` and ``/act``: commanded vs measured deflections, deg (engineering
  channels); ``surfaces/<surface>/servo``: the servo output (SERVO_OUTPUT_RAW through the
  aircraft's mapping). A channel the vehicle does not publish is not shown at all.
- ``aircraft``: attitude (Transform3D) with a wing whose tips bend with the measured
  structural response; ``events``: manoeuvre phases, commands and alerts as a TextLog

Errors::

    RerunModeError(ValueError)   a --rerun argument that is not one of the modes
"""

from __future__ import annotations

import importlib.util
import logging
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["RerunMode", "RerunModeError", "RerunView", "parse_rerun_mode", "SPEED_ENVELOPE_M_S"]

SPEED_ENVELOPE_M_S = {"V_S": 6.5, "V_O_min": 9.1, "V_O_max": 11.0, "V_NE": 14.5}  # paper Table 4
_SPEED_CHANNELS = ("air.v_tas", "fhp.v_tas", "hud.v_tas")  # true airspeed; hud.v_tas from an EAS VFR_HUD
_SURFACES = ("stabiliser", "aileron", "rudder")
_LEVELS = {"debug": "DEBUG", "info": "INFO", "warning": "WARN", "error": "ERROR", "fatal": "CRITICAL"}
_log = logging.getLogger(__name__)


class RerunModeError(ValueError):
    """The ``--rerun`` argument is not spawn, serve [PORT], save FILE.rrd or connect URL."""


@dataclass(frozen=True, slots=True)
class RerunMode:
    """Where the view goes: ``kind`` in spawn, serve, save, connect; ``target`` path/URL/port."""

    kind: str
    target: str = ""
    bind: str = "127.0.0.1"


def parse_rerun_mode(words: Sequence[str]) -> RerunMode:
    """Parse ``["save", "x.rrd"]``-style arguments.

    Examples
    --------
    >>> parse_rerun_mode(["save", "flight.rrd"])
    RerunMode(kind='save', target='flight.rrd', bind='127.0.0.1')
    >>> parse_rerun_mode(["serve", "0.0.0.0:9877"]).bind
    '0.0.0.0'
    """
    if not words:
        raise RerunModeError("--rerun needs a mode: spawn | serve [PORT] | save FILE.rrd | connect URL")
    kind, rest = words[0], list(words[1:])
    if kind == "spawn" and not rest:
        return RerunMode("spawn")
    if kind == "serve" and len(rest) <= 1:
        target = rest[0] if rest else "9876"
        host, _, port = target.rpartition(":")
        if not port.isdigit() or not 0 < int(port) < 65536:
            raise RerunModeError(f"--rerun serve takes a port (or HOST:PORT), got {target!r}")
        return RerunMode("serve", port, host or "127.0.0.1")
    if kind == "save" and len(rest) == 1:
        if not rest[0].endswith(".rrd"):
            raise RerunModeError(f"--rerun save wants a .rrd file, got {rest[0]!r}")
        return RerunMode("save", rest[0])
    if kind == "connect" and len(rest) == 1:
        if not rest[0].startswith(("rerun://", "rerun+http://", "rerun+https://")):
            raise RerunModeError(f"--rerun connect wants a rerun+http://HOST:PORT/proxy URL, got {rest[0]!r}")
        return RerunMode("connect", rest[0])
    raise RerunModeError(f"--rerun {' '.join(words)}: use spawn | serve [PORT] | save FILE.rrd | connect URL")


def _quaternion_xyzw(phi: float, theta: float, psi: float) -> tuple[float, float, float, float]:
    """Body-to-NED rotation (ZYX Euler angles, rad) as a quaternion (x, y, z, w)."""
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


class RerunView:
    """Buffers channel samples and events and streams them to Rerun in batches.

    Parameters
    ----------
    mode : RerunMode
        Where to send the data.
    application_id : str
        Rerun application id (blueprints are stored per application).
    batch_interval_s : float
        How often buffered samples are sent, s.
    units : mapping, optional
        Channel name → unit, shown in the series names.
    speed_envelope_m_s : mapping, optional
        ``V_S``, ``V_O_min``, ``V_O_max``, ``V_NE`` reference lines, m/s (default Table 4;
        an aircraft profile's envelope for another aircraft).
    """

    def __init__(self, mode: RerunMode, *, application_id: str = "hapgs", batch_interval_s: float = 0.1,
                 units: Mapping[str, str] | None = None, speed_envelope_m_s: Mapping[str, float] | None = None) -> None:
        import rerun as rr

        self._rr = rr
        self.mode = mode
        self.units = dict(units or {})
        self.speed_envelope_m_s = dict(speed_envelope_m_s or SPEED_ENVELOPE_M_S)
        self._rec = rr.RecordingStream(application_id, recording_id=f"hapgs-{time.time_ns()}")
        self._server: subprocess.Popen[bytes] | None = None
        self.where = self._connect(mode)
        self._lock = threading.Lock()
        self._times: dict[str, list[int]] = defaultdict(list)
        self._values: dict[str, list[float]] = defaultdict(list)
        self._attitude: list[tuple[int, float, float, float]] = []
        self._wing_bend = 0.0
        self._named: set[str] = set()
        self.samples_sent = 0
        self._stop = threading.Event()
        self._interval = batch_interval_s
        self._rec.send_blueprint(self._blueprint())
        self._log_static_scene()
        self._thread = threading.Thread(target=self._run, name="rerun-batcher", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ sinks
    def _connect(self, mode: RerunMode) -> str:
        if mode.kind == "save":
            Path(mode.target).parent.mkdir(parents=True, exist_ok=True)
            self._rec.save(mode.target)
            return str(Path(mode.target).resolve())
        if mode.kind == "spawn":
            self._rec.spawn(port=_free_port(), connect=True)
            return "spawned viewer"
        if mode.kind == "connect":
            self._rec.connect_grpc(mode.target)
            return mode.target
        # Its own session: close() stops the server with every process it started, and a Ctrl-C
        # meant for hapgs does not reach it before hapgs has sent what it buffered.
        self._server = subprocess.Popen([_rerun_server_executable(), "--serve-grpc", "--bind", mode.bind, "--port", mode.target],
                                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        host = "127.0.0.1" if mode.bind in ("0.0.0.0", "::") else mode.bind
        _wait_for_port(host, int(mode.target), timeout_s=15.0)
        url = f"rerun+http://{host}:{mode.target}/proxy"
        self._rec.connect_grpc(url)
        return url

    def _blueprint(self) -> Any:
        rrb = self._rr.blueprint
        return rrb.Blueprint(
            rrb.Horizontal(
                rrb.Vertical(
                    rrb.TimeSeriesView(origin="/speed", name="V_TAS and envelope (m/s)"),
                    rrb.TimeSeriesView(origin="/surfaces", name="Surfaces: commanded vs measured (deg)"),
                    rrb.TimeSeriesView(origin="/channels/att", name="Attitude and rates"),
                    rrb.TimeSeriesView(origin="/channels", name="All channels"),
                    row_shares=[2, 2, 2, 1],
                ),
                rrb.Vertical(
                    rrb.Spatial3DView(origin="/aircraft", name="Aircraft attitude and wing"),
                    rrb.TextLogView(origin="/events", name="Manoeuvres, commands, alerts"),
                    row_shares=[3, 2],
                ),
                column_shares=[3, 2],
            ),
            collapse_panels=True,
        )

    def _log_static_scene(self) -> None:
        rr = self._rr
        colors = {"V_S": [220, 40, 40], "V_O_min": [240, 170, 0], "V_O_max": [240, 170, 0], "V_NE": [220, 40, 40]}
        for name, color in colors.items():
            rr.log(f"speed/{name}", rr.SeriesLines(colors=[color], names=[f"{name} {SPEED_ENVELOPE_M_S[name]} m/s"], widths=[1.0]),
                   static=True, recording=self._rec)
        rr.log("speed/v_tas", rr.SeriesLines(colors=[30, 110, 220], names=["V_TAS (m/s)"], widths=[2.0]), static=True, recording=self._rec)
        for surface in _SURFACES:
            rr.log(f"surfaces/{surface}/cmd", rr.SeriesLines(colors=[150, 150, 150], names=[f"{surface} commanded"]), static=True, recording=self._rec)
            rr.log(f"surfaces/{surface}/act", rr.SeriesLines(colors=[30, 160, 60], names=[f"{surface} measured"]), static=True, recording=self._rec)
        # aircraft body in body axes (x forward, y right, z down), metres
        rr.log("aircraft/body", rr.LineStrips3D([[[2.5, 0, 0], [-4.0, 0, 0]], [[-3.5, -1.2, 0], [-3.5, 1.2, 0]], [[-3.5, 0, 0], [-4.0, 0, -1.0]]],
                                                colors=[[200, 200, 200]]), static=True, recording=self._rec)

    # ------------------------------------------------------------------ inputs
    def attach(self, stream: Any, link: Any = None) -> None:
        """Take samples from an EngineeringStream (and STATUSTEXT from the link) from now on."""
        stream.subscribe_channels(self.add_samples)
        if link is not None:
            link.subscribe(lambda r: self.log_event("info", "vehicle.statustext", str(r.msg.text), time_ns=r.recv_time_ns),
                           types=["STATUSTEXT"])

    def add_samples(self, time_ns: int, values: Mapping[str, float]) -> None:
        """Buffer one sample ``{channel: value}`` at UTC ``time_ns`` (cheap; any thread)."""
        with self._lock:
            for name, value in values.items():
                self._times[name].append(time_ns)
                self._values[name].append(value)
            if "att.phi" in values:
                self._attitude.append((time_ns, values["att.phi"], values.get("att.theta", 0.0), values.get("att.psi", 0.0)))

    def log_event(self, level: str, name: str, message: str = "", *, time_ns: int | None = None, **fields: Any) -> None:
        """Show an event (manoeuvre phase, command, alert) in the text log at once."""
        rr = self._rr
        t = time.time_ns() if time_ns is None else time_ns
        extra = " ".join(f"{k}={v}" for k, v in fields.items())
        self._rec.set_time("time", timestamp=np.datetime64(t, "ns"))
        rr.log("events", rr.TextLog(f"{name}: {message} {extra}".strip(), level=_LEVELS.get(level, "INFO")), recording=self._rec)

    # ------------------------------------------------------------------ batching
    def flush(self) -> int:
        """Send everything buffered now; returns the number of samples sent."""
        with self._lock:
            times, values, attitude = self._times, self._values, self._attitude
            self._times, self._values, self._attitude = defaultdict(list), defaultdict(list), []
        rr, rec = self._rr, self._rec
        sent = 0
        for name, tlist in times.items():
            t = np.asarray(tlist, dtype=np.int64).astype("datetime64[ns]")
            v = np.asarray(values[name], dtype=np.float64)
            index = [rr.TimeColumn("time", timestamp=t)]
            group, _, leaf = name.partition(".")
            entity = f"channels/{group}/{leaf or group}"
            if entity not in self._named:
                self._named.add(entity)
                unit = self.units.get(name, "")
                rr.log(entity, rr.SeriesLines(names=[f"{name} ({unit})" if unit else name]), static=True, recording=rec)
            rr.send_columns(entity, indexes=index, columns=rr.Scalars.columns(scalars=v), recording=rec)
            sent += v.size
            if name in _SPEED_CHANNELS and _SPEED_CHANNELS.index(name) == min(
                    _SPEED_CHANNELS.index(c) for c in _SPEED_CHANNELS if c in times):
                rr.send_columns("speed/v_tas", indexes=index, columns=rr.Scalars.columns(scalars=v), recording=rec)
                for line, value in self.speed_envelope_m_s.items():
                    rr.send_columns(f"speed/{line}", indexes=index, columns=rr.Scalars.columns(scalars=np.full(v.size, value)), recording=rec)
            if name.startswith("surf.cmd_") or name.startswith("surf.act_"):
                rr.send_columns(f"surfaces/{name[9:]}/{name[5:8]}", indexes=index, columns=rr.Scalars.columns(scalars=v), recording=rec)
            elif name.startswith("servo.") and name[6:] in _SURFACES:
                rr.send_columns(f"surfaces/{name[6:]}/servo", indexes=index, columns=rr.Scalars.columns(scalars=v), recording=rec)
            if name.startswith("struct.") and v.size:
                self._wing_bend = float(np.clip(np.nanmean(v) * 1e-3, -3.0, 3.0))
        if attitude:
            a = np.asarray(attitude[:: max(1, len(attitude) // 20)], dtype=np.float64)  # ~20 poses per batch are plenty
            quats = np.array([_quaternion_xyzw(phi, theta, psi) for _t, phi, theta, psi in a])
            tcol = rr.TimeColumn("time", timestamp=a[:, 0].astype(np.int64).astype("datetime64[ns]"))
            rr.send_columns("aircraft", indexes=[tcol], columns=rr.Transform3D.columns(quaternion=quats), recording=rec)
            bend = self._wing_bend
            self._rec.set_time("time", timestamp=np.datetime64(int(a[-1, 0]), "ns"))
            rr.log("aircraft/wing", rr.LineStrips3D([[[0, -12.5, -bend], [0, -6, -bend / 4], [0, 0, 0], [0, 6, -bend / 4], [0, 12.5, -bend]]],
                                                    colors=[[30, 110, 220]]), recording=rec)
        self.samples_sent += sent
        return sent

    def _run(self) -> None:
        while not self._stop.wait(self._interval):
            try:
                self.flush()
            except Exception:  # noqa: BLE001 - the view must never take the recorder down
                _log.exception("Rerun batch not sent")

    def close(self) -> None:
        """Send what is left and close the sink (a served viewer keeps running until then)."""
        self._stop.set()
        self._thread.join()
        self.flush()
        self._rec.flush()
        self._rec.disconnect()
        if self._server is not None:
            _stop_process_group(self._server, timeout_s=10.0)


def _rerun_server_executable() -> str:
    """Path of the native ``rerun`` binary of the installed rerun-sdk.

    The ``rerun`` on PATH is a Python wrapper that runs the binary as its child and does not
    pass a SIGTERM on: terminating the wrapper left the server running (and holding its port)
    after every ``--rerun serve``. Falls back to the wrapper where the binary is not found.
    """
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin is not None:
        native = Path(spec.origin).with_name("rerun")
        if native.is_file() and os.access(native, os.X_OK):
            return str(native)
    return shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))


def _stop_process_group(proc: subprocess.Popen[bytes], *, timeout_s: float) -> None:
    """SIGTERM the session ``proc`` leads, SIGKILL what is left after ``timeout_s``; reap ``proc``."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(timeout=timeout_s)
            if sig == signal.SIGTERM:  # the leader is gone; make sure nothing it started stays
                os.killpg(proc.pid, signal.SIGKILL)
            break
        except ProcessLookupError:
            break
        except subprocess.TimeoutExpired:
            continue
    proc.wait()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_for_port(host: str, port: int, *, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.1)
    raise TimeoutError(f"rerun server did not listen on {host}:{port} within {timeout_s:g} s")
