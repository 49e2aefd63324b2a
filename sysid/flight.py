"""Fly a card on the lockstep SITL through the real link and record it to MCAP (a shell).

This is how section 6.2's data are produced: the SITL autopilot (:class:`SitlVehicle`,
lockstep, on a TCP loopback socket), the ground station's MAVLink link, the vehicle client
(MAVLink FTP upload, autopilot CRC check, VERIFY, ARM, START, exactly as the service does)
and the project's MCAP recorder (:class:`telemetry.recording.McapRecorder`) with
``manoeuvre.start`` / ``manoeuvre.end`` events. Only the clock differs from a flight in real
time: in lockstep the simulation runs as fast as the machine allows, so every message is
stamped with the simulation time (a fixed epoch plus the vehicle's own timestamp) instead of
the wall clock, and so are the events. A reader of the file cannot tell the difference
(``telemetry.recording.Recording`` maps the vehicle clock to UTC with a constant offset).

Example
-------
>>> from sysid.flight import fly_card  # doctest: +SKIP
>>> report = fly_card(["stab-13211-long-up"], "flight.mcap", turbulence=True, seed=1)  # doctest: +SKIP
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["FlightReport", "FlownEntry", "fly_card", "FIRST_FLIGHT_CARD", "SWEEP_ENTRIES", "EPOCH_NS"]

#: section 6.2 / the demo's first-flight card (same order as the service's built-in card)
FIRST_FLIGHT_CARD = (
    "stab-13211-long-up", "stab-13211-long-down", "stab-13211-short-up", "stab-13211-short-down",
    "ail-121-left", "ail-121-right",
    "rud-doublet-long-left", "rud-doublet-long-right", "rud-doublet-short-left", "rud-doublet-short-right",
)
#: the frequency sweeps the paper leaves out of its first flight (section 6.2)
SWEEP_ENTRIES = ("stab-sweep-up", "stab-sweep-down", "ail-sweep-left", "ail-sweep-right",
                 "rud-sweep-left", "rud-sweep-right")
#: UTC time the simulation clock starts at in a lockstep recording (2026-12-01T00:00:00Z)
EPOCH_NS = 1_795_996_800_000_000_000
_FINAL_STATES = {4: "COMPLETED", 5: "ABORTED", 6: "FAILED"}  # PLY_STATE values (docs/protocol.md)
_CHUNK_S = 0.5  # simulated seconds per lockstep step batch; a GCS heartbeat goes out between batches
Progress = Callable[[str], None]


@dataclass(frozen=True)
class FlownEntry:
    """One card entry as flown: id, end state, start/end in simulation time (s)."""

    manoeuvre_id: str
    state: str
    start_s: float
    end_s: float


@dataclass(frozen=True)
class FlightReport:
    """What :func:`fly_card` did: the recording, the entries, link statistics, wall time."""

    recording: Path
    entries: tuple[FlownEntry, ...]
    simulated_s: float
    wall_s: float
    frames: int
    link_errors: int


class _SimClockRecorder:
    """Feeds every received message to the recorder, stamped with the simulation clock."""

    def __init__(self, recorder: Any) -> None:
        self._recorder = recorder
        self._lock = threading.Lock()
        self.last_vehicle_ns = 0
        self.frames = 0

    def __call__(self, received: Any) -> None:
        from telemetry.link import ReceivedMessage

        with self._lock:
            vehicle_ns = received.vehicle_time_ns
            if vehicle_ns is not None and vehicle_ns > self.last_vehicle_ns:
                self.last_vehicle_ns = vehicle_ns
            stamp = EPOCH_NS + (vehicle_ns if vehicle_ns is not None else self.last_vehicle_ns)
            self.frames += 1
        self._recorder.record(ReceivedMessage(received.msg, stamp, received.raw, vehicle_ns, received.duplicate))


def fly_card(
    manoeuvre_ids: Sequence[str],
    recording: str | Path,
    *,
    turbulence: bool = True,
    seed: int = 0,
    free_response_s: float = 8.0,
    settle_s: float = 10.0,
    post_s: float = 2.0,
    progress: Progress | None = None,
    catalogue_path: str | None = None,
) -> FlightReport:
    """Fly catalogue entries one after another on the lockstep SITL and record the flight.

    Parameters
    ----------
    manoeuvre_ids : sequence of str
        Approved catalogue ids, flown in this order (each looked up before the first).
    recording : path
        The ``.mcap`` file to write (must not exist).
    turbulence : bool
        Light Dryden turbulence (σ_w 0.3 m/s, the paper's "slight wind turbulence").
    seed : int
        Seed of turbulence and sensor noise.
    free_response_s : float
        Open-loop free response after each input (autopilot ``HPG_FREE_S``), s.
    settle_s : float
        HOLD before each entry (the recovery autopilot re-trims), s.
    post_s : float
        HOLD recorded after the last entry, s.
    progress : callable, optional
        Receives one line per step.
    catalogue_path : str, optional
        Catalogue TOML (default: the packaged one).

    Returns
    -------
    FlightReport

    Raises
    ------
    FileExistsError
        ``recording`` exists already.
    RuntimeError
        The vehicle refused a step (the message says which and why).
    """
    from groundstation.vehicle.client import VehicleClient
    from manoeuvre_lib import load_catalogue, render_table
    from sim_bridge.autopilot import SitlVehicle
    from sim_bridge.model import FlexibleHapSim
    from telemetry.ftp import load_channel_map
    from telemetry.link import open_link
    from protocol.mavlink import mavlink
    from telemetry.recording import McapRecorder

    say = progress or (lambda _line: None)
    path = Path(recording)
    if path.exists():
        raise FileExistsError(f"{path} exists already; choose a new recording file")
    catalogue = load_catalogue(catalogue_path)
    entries = [catalogue.get_entry(m) for m in manoeuvre_ids]
    unapproved = [e.spec.id for e in entries if not e.is_approved]
    if unapproved:
        raise ValueError(f"not approved, will not fly: {', '.join(unapproved)}")
    wall0 = time.monotonic()
    sim = FlexibleHapSim(dt_s=0.01, seed=seed, turbulence=turbulence)
    vehicle = SitlVehicle(sim, "tcpin:127.0.0.1:0", lockstep=True)
    vehicle.start()
    link = None
    recorder = None
    client = None
    flown: list[FlownEntry] = []
    try:
        host, port = vehicle.local_address
        link = open_link(f"tcp:{host}:{port}")
        heartbeat = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
        heard = threading.Event()
        unsubscribe = link.subscribe(lambda _r: heard.set(), types=("HEARTBEAT",))
        deadline = time.monotonic() + 10.0
        while not heard.is_set():  # the vehicle sends only while it steps; step until we hear it
            if time.monotonic() > deadline:
                raise RuntimeError("no HEARTBEAT from the lockstep SITL within 10 s")
            link.send(heartbeat)
            vehicle.run_for(0.1)
            heard.wait(0.1)
        unsubscribe()
        cmap = load_channel_map(link)
        recorder = McapRecorder(path, channel_map=cmap, metadata={"flight": {
            "flight_id": f"sitl-lockstep-seed{seed}", "aircraft": "HAP-alpha (SITL, lockstep)",
            "turbulence": "light Dryden, sigma_w 0.3 m/s" if turbulence else "calm air",
            "seed": str(seed), "clock": "simulation time (lockstep)"}})
        stamper = _SimClockRecorder(recorder)
        link.subscribe(stamper)
        player_states: list[tuple[float, int]] = []  # (vehicle time s, PLY_STATE) as reported
        link.subscribe(lambda r: player_states.append((r.msg.time_boot_ms / 1000.0, int(r.msg.value)))
                       if r.msg.name == "PLY_STATE" else None, types=("NAMED_VALUE_INT",))
        client = VehicleClient(link)

        def run(seconds: float) -> None:
            remaining = seconds
            while remaining > 1e-9:
                chunk = min(_CHUNK_S, remaining)
                link.send(heartbeat)
                vehicle.run_for(chunk)
                remaining -= chunk
            link.flush()

        _set_free_response(link, vehicle, free_response_s)
        dt = sim.dt_s
        for number, entry in enumerate(entries, start=1):
            mid = entry.spec.id
            run(settle_s if number > 1 else 2.0)
            table = render_table(entry.spec, rate_hz=100.0)
            report = client.upload_table(table)
            client.verify(report)
            client.arm()
            client.start()
            start_s = vehicle.core.tick * dt
            recorder.log_event("info", "manoeuvre.start", f"start {mid}", time_ns=EPOCH_NS + round(start_s * 1e9),
                               manoeuvre_id=mid, card_index=number - 1)
            say(f"[{number}/{len(entries)}] {mid}: verified (crc32 {report.crc32:08x}), started at t = {start_s:.2f} s")
            budget = len(table.stabiliser_deg) * dt + free_response_s + 5.0
            flown_s = 0.0
            ended = None
            while ended is None and flown_s < budget:
                run(_CHUNK_S)
                flown_s += _CHUNK_S
                ended = next(((t, v) for t, v in list(player_states) if t > start_s and v in _FINAL_STATES), None)
            if ended is None:
                client.abort()
                raise RuntimeError(f"{mid} still running after {budget:.0f} s of simulated time; aborted")
            end_s, code = ended
            state = _FINAL_STATES[code]
            name = "manoeuvre.end" if state == "COMPLETED" else "manoeuvre.abort"
            recorder.log_event("info" if state == "COMPLETED" else "warning", name, f"{state.lower()} {mid}",
                               time_ns=EPOCH_NS + round(end_s * 1e9), manoeuvre_id=mid, card_index=number - 1)
            flown.append(FlownEntry(mid, state.lower(), start_s, end_s))
            say(f"[{number}/{len(entries)}] {mid}: {state.lower()} at t = {end_s:.2f} s")
        run(post_s)
    finally:
        if client is not None:
            client.close()
        if link is not None:
            try:
                link.flush()
            except Exception:  # noqa: BLE001 - closing anyway
                pass
        if recorder is not None:
            recorder.close()
        if link is not None:
            stats = link.stats()
            link.close()
        vehicle.close()
    errors = stats.bad_crc + stats.malformed + stats.seq_lost if link is not None else 0
    return FlightReport(path, tuple(flown), vehicle.core.tick * sim.dt_s, time.monotonic() - wall0,
                        stamper.frames if recorder is not None else 0, int(errors))


def _set_free_response(link: Any, vehicle: Any, seconds: float) -> None:
    """PARAM_SET ``HPG_FREE_S`` and wait for the PARAM_VALUE that confirms it."""
    from protocol.mavlink import mavlink

    for _attempt in range(3):
        # listen before sending: the vehicle's I/O thread answers at once, and a wait started after
        # the send missed that answer whenever the sender lost the CPU in between (under a CPU hog,
        # all three attempts in a row)
        with link.expect("PARAM_VALUE", condition=lambda m: m.param_id == "HPG_FREE_S"
                         and abs(m.param_value - seconds) < 1e-6) as confirmed:
            link.send(mavlink.MAVLink_param_set_message(1, 1, b"HPG_FREE_S", float(seconds),
                                                        mavlink.MAV_PARAM_TYPE_REAL32))
        try:
            confirmed.result(timeout_s=2.0)
            return
        except TimeoutError:
            continue
    raise RuntimeError("the autopilot did not confirm HPG_FREE_S")
