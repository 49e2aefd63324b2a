"""The one-command demo flight: SITL + service on loopback, a whole card through the real path.

:func:`run_demo` starts the ground-station service (uvicorn, in a thread) with its embedded
SITL, and flies a test card exactly as a test director would through the HTTP API: open a
flight (MCAP recording), then per entry create a run, upload over MAVLink FTP, let the
autopilot verify, arm, start once the pre-start checks pass, and follow it to its end under
the envelope watch. Afterwards it exports the per-manoeuvre slices, draws one figure per
manoeuvre in the style of the paper's Figures 5–8, writes a Rerun ``.rrd`` and returns the
summary (peaks against the Table 4 limits, the outcome of each run and the service's
quick-look verdict of it: adequate for identification, or repeat).
"""

from __future__ import annotations

import math
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["DemoResult", "ManoeuvreOutcome", "run_demo", "format_summary", "slice_plot_channels"]

G0_M_S2 = 9.80665
TERMINAL_STATES = frozenset({"completed", "aborted", "failed"})
Progress = Callable[[str], None]


@dataclass(frozen=True)
class ManoeuvreOutcome:
    """One flown card entry: run id and state, its peaks, the figure drawn of it, its quick-look verdict."""

    manoeuvre_id: str
    run_id: int
    state: str
    reason: str | None
    peaks: dict[str, Any] = field(default_factory=dict)
    plot: Path | None = None
    verdict: dict[str, Any] | None = None  # the run's quick-look verdict as the service stored it


@dataclass(frozen=True)
class DemoResult:
    """Where the demo put its files, and what happened to each manoeuvre."""

    out_dir: Path
    recording: Path
    rrd: Path | None
    export_dir: Path
    summary_csv: Path
    outcomes: tuple[ManoeuvreOutcome, ...]


class DemoError(RuntimeError):
    """The demo could not fly (service, link or API failure); the message says where."""


class _Service:
    """uvicorn serving ``app`` on 127.0.0.1 with an OS-chosen port, in a background thread."""

    def __init__(self, app: Any) -> None:
        import uvicorn

        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._sock.bind(("127.0.0.1", 0))
        self.port = self._sock.getsockname()[1]
        config = uvicorn.Config(app, log_level="warning", lifespan="on")
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._server.run, kwargs={"sockets": [self._sock]},
                                        name="hapgs-demo-service", daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def services(self) -> Any:
        """The running app's service container (built by ``create_app``'s lifespan)."""
        return self._server.config.app.state.services

    def start(self, *, timeout_s: float = 30.0) -> None:
        self._thread.start()
        deadline = time.monotonic() + timeout_s
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise DemoError("the ground-station service did not start")
            time.sleep(0.05)

    def stop(self) -> None:
        self._server.should_exit = True
        self._thread.join(timeout=15.0)
        self._sock.close()


class _Api:
    """Tiny typed wrapper over the service's HTTP API (docs/api.md)."""

    def __init__(self, base_url: str, token: str) -> None:
        import httpx

        self._client = httpx.Client(base_url=f"{base_url}/api/v1", timeout=60.0,
                                    headers={"Authorization": f"Bearer {token}"})

    def call(self, method: str, path: str, **kwargs: Any) -> tuple[int, Any]:
        response = self._client.request(method, path, **kwargs)
        try:
            body = response.json()
        except ValueError:
            body = response.text
        return response.status_code, body

    def ok(self, method: str, path: str, **kwargs: Any) -> Any:
        status, body = self.call(method, path, **kwargs)
        if status >= 400:
            raise DemoError(f"{method} {path} answered {status}: {body}")
        return body

    def close(self) -> None:
        self._client.close()


def _make_token(data_dir: Path, name: str, role: str) -> str:
    from groundstation.app.db import Database
    from groundstation.app.services.tokens import TokenStore

    db = Database(data_dir / "hapgs.sqlite3")
    try:
        return TokenStore(db).create(name, role)
    finally:
        db.close()


def _wait_vehicle(api: _Api, *, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        status, body = api.call("GET", "/health")
        if status == 200 and isinstance(body, dict) and body.get("vehicle_link"):
            return
        time.sleep(0.2)
    raise DemoError(f"no vehicle link after {timeout_s:.0f} s")


def _fly_entry(api: _Api, body: dict[str, Any], *, progress: Progress, start_timeout_s: float,
               settle_s: float) -> dict[str, Any]:
    run = api.ok("POST", "/runs", json=body)
    run_id = run["id"]
    label = run["manoeuvre_id"]
    progress(f"  {label}: run {run_id} planned; uploading over MAVLink FTP")
    status, run = api.call("POST", f"/runs/{run_id}/upload")
    if status >= 400:
        progress(f"  {label}: upload refused: {run}")
        return api.ok("GET", f"/runs/{run_id}")
    upload = run.get("upload") or {}
    progress(f"  {label}: verified by the autopilot (crc32 {upload.get('crc32')}, {upload.get('bytes')} bytes)")
    api.ok("POST", f"/runs/{run_id}/arm")
    if settle_s > 0:
        # as a test director would: let the recovery autopilot re-trim before the next input
        progress(f"  {label}: armed; {settle_s:g} s for the autopilot to settle the aircraft")
        time.sleep(settle_s)
    deadline = time.monotonic() + start_timeout_s
    reported: set[str] = set()
    while True:
        status, answer = api.call("POST", f"/runs/{run_id}/start")
        if status < 400:
            break
        if not (isinstance(answer, dict) and answer.get("error") == "prestart_failed"):
            raise DemoError(f"start of run {run_id} refused: {answer}")
        failing = ", ".join(sorted(c.get("check", "?") for c in answer.get("failed_checks", [])))
        if failing not in reported:
            progress(f"  {label}: waiting for pre-start checks ({failing})")
            reported.add(failing)
        if time.monotonic() > deadline:
            api.call("POST", "/abort", json={"reason": "demo: pre-start checks never passed"})
            raise DemoError(f"pre-start checks of run {run_id} still failing after {start_timeout_s:.0f} s: {failing}")
        time.sleep(0.5)
    progress(f"  {label}: running")
    while True:
        run = api.ok("GET", f"/runs/{run_id}")
        if run["state"] in TERMINAL_STATES:
            break
        time.sleep(0.2)
    progress(f"  {label}: {run['state']}" + (f" ({run['reason']})" if run.get("reason") else ""))
    return run


def slice_plot_channels(columns: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Map an export slice's u/z columns to the plot's channel names and units (deg, deg/s, –).

    Parameters
    ----------
    columns : mapping of export column → ndarray
        As in :class:`telemetry.export.SliceTable.columns` (``z_alpha_rad``, ``z_q_rad_s``,
        ``z_az_m_s2``, ...; all SI).

    Returns
    -------
    dict
        ``u_*_deg``, ``v_tas_m_s``, ``alpha_deg``, ``beta_deg``, ``p/q/r_deg_s``,
        ``phi_deg``, ``theta_deg``, ``nz`` and ``load_ratio`` where available.
    """
    out: dict[str, np.ndarray] = {}
    for name in ("u_stabiliser_deg", "u_aileron_deg", "u_rudder_deg"):
        if name in columns:
            out[name] = columns[name]
    if "z_v_tas_m_s" in columns:
        out["v_tas_m_s"] = columns["z_v_tas_m_s"]
    for angle in ("alpha", "beta"):  # the export carries them in rad (SI, as the model's outputs)
        if f"z_{angle}_rad" in columns:
            out[f"{angle}_deg"] = np.degrees(columns[f"z_{angle}_rad"])
        elif f"z_{angle}_deg" in columns:  # slices written before the export went SI
            out[f"{angle}_deg"] = columns[f"z_{angle}_deg"]
    for axis in ("p", "q", "r"):
        if f"z_{axis}_rad_s" in columns:
            out[f"{axis}_deg_s"] = np.degrees(columns[f"z_{axis}_rad_s"])
    for angle in ("phi", "theta"):
        if f"z_{angle}_rad" in columns:
            out[f"{angle}_deg"] = np.degrees(columns[f"z_{angle}_rad"])
    if "air.nz" in columns:
        out["nz"] = columns["air.nz"]
    elif "z_az_m_s2" in columns:
        out["nz"] = -columns["z_az_m_s2"] / G0_M_S2
    for candidate in ("loads.ratio_max", "load_ratio"):
        if candidate in columns:
            out["load_ratio"] = columns[candidate]
            break
    return out


def _surface_of(manoeuvre_id: str) -> str:
    prefix = manoeuvre_id.split("-", 1)[0]
    return {"stab": "stabiliser", "ail": "aileron", "rud": "rudder"}.get(prefix, "stabiliser")


def _finite(value: Any) -> float | None:
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    return number if math.isfinite(number) else None


def format_summary(outcomes: Sequence[ManoeuvreOutcome], rules: Any = None) -> str:
    """A fixed-width table: per manoeuvre the outcome and its peaks against the limits.

    Limits: V_TAS inside V_O (9.1–11.0 m/s, Table 4), |Φ| < 7°, n_z 0.75–1.25 (section 5),
    loads below 50 % of target (section 4.1); or, with ``rules`` (another aircraft's
    ``EnvelopeRules``), its V_O band, bank limit, n_z range and load limit. The last column is the
    service's quick-look verdict of the run (``adequate`` for identification or ``repeat``); the
    reasons follow the table.
    """
    if rules is None:
        limits = (">= 9.1", "<= 11.0", "< 7.0", ">= 0.75", "<= 1.25", "< 0.50")
    else:
        limits = (f">= {rules.v_o_min_m_s:g}", f"<= {rules.v_o_max_m_s:g}", f"< {rules.bank_limit_deg:g}",
                  f">= {rules.nz_min:g}", f"<= {rules.nz_max:g}", f"< {rules.load_ratio_limit:.2f}")
    header = (f"{'manoeuvre':26s} {'outcome':10s} {'V_TAS min':>9s} {'V_TAS max':>9s} {'|phi| max':>9s} {'n_z min':>7s} "
              f"{'n_z max':>7s} {'load max':>8s} {'quick look':10s}")
    lines = [header, f"{'limits':26s} {'':10s} {limits[0]:>9s} {limits[1]:>9s} {limits[2]:>9s} {limits[3]:>7s} "
                     f"{limits[4]:>7s} {limits[5]:>8s}"]
    reasons = []
    for item in outcomes:
        p = item.peaks

        def cell(key: str, width: int, fmt: str = ".2f") -> str:
            value = _finite(p.get(key))
            return f"{value:{width}{fmt}}" if value is not None else f"{'-':>{width}s}"

        lines.append(
            f"{item.manoeuvre_id:26s} {item.state:10s} {cell('v_tas_min_m_s', 9)} {cell('v_tas_max_m_s', 9)} "
            f"{cell('phi_max_deg', 9)} {cell('nz_min', 7)} {cell('nz_max', 7)} {cell('load_ratio_max', 8)} "
            f"{_verdict_word(item.verdict):10s}"
        )
        if item.verdict is not None and item.verdict.get("reason"):
            reasons.append(f"  {item.manoeuvre_id}: {_verdict_word(item.verdict)} — {item.verdict['reason']}")
    if reasons:
        lines += ["", "quick-look verdicts (is the run good enough for identification, or fly it again?):", *reasons]
    return "\n".join(lines)


def _verdict_word(verdict: dict[str, Any] | None) -> str:
    if verdict is None:
        return "-"
    if verdict.get("status") == "done":
        return str(verdict.get("verdict"))
    return str(verdict.get("status"))


def _peaks_from_slice(columns: dict[str, np.ndarray]) -> dict[str, float]:
    channels = slice_plot_channels(columns)
    peaks: dict[str, float] = {}

    def take(key: str, name: str, fn: Callable[[np.ndarray], float]) -> None:
        values = channels.get(name)
        if values is not None and np.isfinite(values).any():
            peaks[key] = float(fn(values[np.isfinite(values)]))

    take("v_tas_min_m_s", "v_tas_m_s", np.min)
    take("v_tas_max_m_s", "v_tas_m_s", np.max)
    take("phi_max_deg", "phi_deg", lambda v: np.max(np.abs(v)))
    take("nz_min", "nz", np.min)
    take("nz_max", "nz", np.max)
    take("load_ratio_max", "load_ratio", np.max)
    return peaks


def run_demo(
    out_dir: str | Path,
    *,
    card_id: str = "first-flight",
    manoeuvre_ids: Sequence[str] | None = None,
    rerun: Sequence[str] | None = None,
    progress: Progress = print,
    start_timeout_s: float = 90.0,
    free_response_s: float = 8.0,
    settle_s: float = 10.0,
    post_s: float = 2.0,
    aircraft: str | None = None,
    mavlink: str | None = None,
) -> DemoResult:
    """Fly a card against the SITL through the service and write every product of a test flight.

    Parameters
    ----------
    out_dir : path
        Everything goes below it: ``data/`` (SQLite, ``recordings/flight-1.mcap``),
        ``export/`` (slices, summary), ``plots/``, ``flight.rrd``.
    card_id : str
        The test card to fly (default: the first-flight card of section 6.2).
    manoeuvre_ids : sequence of str, optional
        Fly these catalogue ids instead of a card.
    rerun : sequence of str, optional
        A live Rerun view while flying (``["spawn"]``, ``["serve"]``, ``["save", "x.rrd"]``,
        ``["connect", URL]``); the demo always also writes ``flight.rrd`` after the flight.
    progress : callable
        Receives one line per step.
    start_timeout_s : float
        How long a run may wait for its pre-start checks, s.
    free_response_s : float
        Set on the autopilot as ``HPG_FREE_S`` (over MAVLink PARAM_SET): after each input the
        surfaces stay at trim, open loop, this long before the recovery autopilot takes over,
        so the figures show the free response as the paper's do, s.
    settle_s : float
        Time in HOLD after arming each entry but the first, before its start, so the
        recovery autopilot can re-trim the aircraft after the previous one, s.
    post_s : float
        Seconds kept after the end of each run in the slices and plots, s.
    aircraft : str, optional
        The aircraft profile (``hapgs demo --aircraft``; default ``hap-alpha`` on the embedded
        SITL). An aircraft of another autopilot (``arduplane-sitl``) is flown on the vehicle
        ``mavlink`` connects to, airborne in one of its start modes with the player installed
        and configured (docs/ardupilot.md); without a card or ids the demo flies every approved
        manoeuvre of its catalogue. ``HPG_FREE_S`` and ``settle_s`` are the project SITL's only
        (the profile's player settings stand; the pre-start checks wait for steady flight).
    mavlink : str, optional
        The vehicle connection instead of the embedded SITL (required for such an aircraft).
    """
    from groundstation.app.core.config import Settings
    from groundstation.app.main import create_app
    from groundstation.plots import RESPONSE_PANELS, plot_response
    from telemetry.export import export_recording
    from telemetry.replay import replay_recording
    from telemetry.rerun_view import RerunView, parse_rerun_mode

    from groundstation.aircraft import load_profile

    profile = load_profile(aircraft)  # AircraftProfileError (a ValueError) before anything starts
    own_sitl = profile.autopilot == "hapgs-sitl"
    if not own_sitl and mavlink is None:
        raise ValueError(f"--aircraft {profile.name}: the embedded SITL flies HAP-alpha; fly this {profile.autopilot} "
                         "aircraft on its own vehicle with --mavlink CONNECTION (docs/ardupilot.md)")
    catalogue = profile.catalogue()
    if manoeuvre_ids:
        for manoeuvre_id in manoeuvre_ids:
            catalogue.get_entry(manoeuvre_id)  # UnknownManoeuvreError (a LookupError) before anything starts
    elif not own_sitl:
        manoeuvre_ids = [i for i in catalogue if catalogue[i].approval is not None]
    elif card_id != "first-flight":
        raise LookupError(f"--card {card_id!r}: the demo's fresh service holds only the built-in card "
                          f"'first-flight'; fly other entries with --manoeuvre ID")
    out = Path(out_dir).resolve()
    data_dir = out / "data"
    if (data_dir / "hapgs.sqlite3").exists():
        raise ValueError(f"--out {out} already holds a demo flight (data/hapgs.sqlite3); choose an empty folder")
    data_dir.mkdir(parents=True, exist_ok=True)
    live_mode = parse_rerun_mode(list(rerun)) if rerun else None
    token = _make_token(data_dir, "demo-director", "director")
    settings = Settings(data_dir=data_dir, vehicle_mode="embedded" if mavlink is None else "connect", mavlink=mavlink,
                        aircraft=aircraft)
    service = _Service(create_app(settings))
    progress(f"starting the {'SITL and the ' if mavlink is None else ''}ground-station service on {service.url} "
             f"(aircraft {profile.name}{', vehicle ' + mavlink if mavlink else ''})")
    service.start()
    api = _Api(service.url, token)
    live_view = None
    outcomes: list[dict[str, Any]] = []
    try:
        _wait_vehicle(api, timeout_s=30.0)
        if own_sitl:
            _set_free_response(service, free_response_s, progress)
        else:
            # its autopilot takes the aircraft back after each input with a transient of its own
            # (docs/ardupilot.md); the pre-start checks can pass in a lull of it
            settle_s = min(settle_s, 5.0)
        if live_mode is not None:
            live_view = _attach_live_view(service, live_mode, RerunView, progress)
        if manoeuvre_ids:
            bodies = [{"manoeuvre_id": m} for m in manoeuvre_ids]
        else:
            card = api.ok("GET", f"/cards/{card_id}")
            bodies = [{"card_id": card_id, "card_index": e["index"]} for e in card["entries"]]
        flight = api.ok("POST", "/flights", json={"name": "hapgs demo", "notes": f"SITL rehearsal, {profile.name}",
                                                  "metadata": {"card": card_id if not manoeuvre_ids else "custom"}})
        progress(f"flight {flight['id']} open, recording {flight['recording']['file']}; {len(bodies)} manoeuvres to fly")
        for number, body in enumerate(bodies, start=1):
            progress(f"[{number}/{len(bodies)}]")
            outcomes.append(_fly_entry(api, body, progress=progress, start_timeout_s=start_timeout_s,
                                       settle_s=settle_s if number > 1 else 0.0))
        progress(f"holding {post_s:.0f} s more to record the end of the last response")
        time.sleep(post_s)
        flight = api.ok("POST", f"/flights/{flight['id']}/close")
        outcomes = _with_verdicts(api, outcomes, progress=progress)
    finally:
        if live_view is not None:
            live_view.close()
        api.close()
        service.stop()
    recording = data_dir / "recordings" / flight["recording"]["file"]
    progress(f"recording: {recording}")

    export_dir = out / "export"
    result = export_recording(recording, export_dir, fmt="csv", post_s=post_s,
                              progress=lambda done, total, what: progress(f"export {done}/{total} {what}"))
    plots_dir = out / "plots"
    slices = list(result.slices)
    final: list[ManoeuvreOutcome] = []
    for run in outcomes:
        match = next((s for s in slices if s.manoeuvre.manoeuvre_id == run["manoeuvre_id"]), None)
        plot = None
        peaks: dict[str, Any] = {}
        if match is not None:
            slices.remove(match)
            channels = slice_plot_channels(match.columns)
            peaks = _peaks_from_slice(match.columns)
            plot = plot_response(match.t_s, channels, RESPONSE_PANELS[_surface_of(run["manoeuvre_id"])],
                                 plots_dir / f"{run['id']:02d}_{run['manoeuvre_id']}.png",
                                 title=f"{run['manoeuvre_id']} — {run['state']} "
                                       f"({'SITL, calm air' if own_sitl else profile.name})")
        final.append(ManoeuvreOutcome(run["manoeuvre_id"], run["id"], run["state"], run.get("reason"), peaks, plot,
                                      run.get("verdict")))
    rrd = out / "flight.rrd"
    try:
        report = replay_recording(recording, view=RerunView(parse_rerun_mode(["save", str(rrd)])), speed=0)
        progress(f"rerun recording: {rrd} ({report.frames} frames)")
    except Exception as exc:  # the flight data are safe in the MCAP; the .rrd is a convenience
        progress(f"could not write {rrd}: {exc}")
        rrd = None
    return DemoResult(out, recording, rrd, export_dir, result.summary_path, tuple(final))


def _with_verdicts(api: _Api, runs: list[dict[str, Any]], *, progress: Progress,
                   timeout_s: float = 120.0) -> list[dict[str, Any]]:
    """The runs again once the service's quick look of every completed one has finished."""
    deadline = time.monotonic() + timeout_s
    out = []
    for run in runs:
        current = api.ok("GET", f"/runs/{run['id']}")
        while (current.get("verdict") or {}).get("status") == "pending" and time.monotonic() < deadline:
            time.sleep(0.2)
            current = api.ok("GET", f"/runs/{run['id']}")
        verdict = current.get("verdict")
        if verdict is not None:
            progress(f"  {current['manoeuvre_id']}: quick look {_verdict_word(verdict)}"
                     + (f" ({verdict['reason']})" if verdict.get("reason") else ""))
        out.append(current)
    return out


def _set_free_response(service: _Service, seconds: float, progress: Progress) -> None:
    """PARAM_SET ``HPG_FREE_S`` on the vehicle through the service's safety process, confirmed by PARAM_VALUE."""
    if not service.services.vehicle.set_param("HPG_FREE_S", float(seconds)):
        raise DemoError("the autopilot did not confirm HPG_FREE_S")
    progress(f"autopilot HPG_FREE_S = {seconds:g} s (free response after each input)")


def _attach_live_view(service: _Service, mode: Any, view_cls: Any, progress: Progress) -> Any:
    """Feed the embedded SITL's engineering channels into a Rerun view while flying.

    The service's vehicle link lives in its safety process, so the view listens on a link of
    its own to the SITL (loopback); it keeps itself a peer with TIMESYNC requests, never with
    a GCS heartbeat, so the vehicle's heartbeat-loss abort still watches the service alone.
    """
    from protocol.mavlink import mavlink
    from telemetry.channels import ChannelMap
    from telemetry.ftp import FtpClient
    from telemetry.link import open_link
    from telemetry.stream import EngineeringStream

    vehicle = service.services.vehicle
    sitl = getattr(vehicle, "sitl", None)
    if sitl is None:
        progress("live Rerun view unavailable: no embedded SITL")
        return None
    host, port = sitl.local_address
    link = open_link(f"udpout:{host}:{port}")
    stop = threading.Event()

    def keep_peer() -> None:
        while not stop.wait(1.0):
            try:
                link.send(mavlink.MAVLink_timesync_message(0, time.time_ns()))
            except Exception:  # noqa: BLE001 - the view is a convenience
                pass

    link.send(mavlink.MAVLink_timesync_message(0, time.time_ns()))
    threading.Thread(target=keep_peer, name="demo-view-peer", daemon=True).start()
    try:
        with FtpClient(link) as ftp:
            channel_map = ChannelMap.from_json(ftp.download("/hapgs/channel_map.json"))
    except Exception as exc:  # noqa: BLE001
        stop.set()
        link.close()
        progress(f"live Rerun view unavailable: no vehicle channel map ({exc})")
        return None
    view = view_cls(mode)
    stream = EngineeringStream(link, channel_map)
    stream.subscribe_channels(view.add_samples)
    progress(f"live Rerun view: {view.where}")

    class _Both:
        def close(self) -> None:
            stop.set()
            stream.close()
            view.close()
            link.close()

    return _Both()
