"""All services of one app instance, built from the settings."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import os

from ..core.config import Settings
from ..db import Database
from ..models import RunRow
from .audit import AuditLog
from .cards import CardService
from .catalogue import CatalogueService
from .flights import EMBEDDED_SITL, FlightService
from .heavy import HeavyWork
from .identification import IdentificationService
from .live import LiveHub
from .run_control import RunControl
from .runs import RunService
from .tokens import TokenStore

__all__ = ["Services", "build_services"]


@dataclass
class Services:
    settings: Settings
    db: Database
    audit: AuditLog
    tokens: TokenStore
    catalogue: CatalogueService
    cards: CardService
    flights: FlightService
    runs: RunService
    control: RunControl
    live: LiveHub
    vehicle: Any | None  # FlightControl, when a vehicle is attached
    heavy: HeavyWork
    identification: IdentificationService | None = None
    pools: tuple[Any, ...] = ()  # more worker pools to end with the service (the estimations')

    def close(self) -> None:
        self.heavy.close()
        for pool in self.pools:
            pool.close(terminate=True)  # an estimation of a minute must not hold up the stop
        if self.vehicle is not None:
            self.vehicle.close()
        self.db.close()


def build_services(settings: Settings, *, vehicle: Any | None = None) -> Services:
    """Open the database, load the catalogue, seed cards and wire the services together.

    ``vehicle`` is a :class:`~.flight_control.FlightControl` (or anything with its methods);
    ``None`` runs without a vehicle.
    """
    db = Database(settings.db_path)
    audit = AuditLog(db)
    # the aircraft's catalogue (HAP-alpha's is the packaged Table 5, loaded as before)
    catalogue = CatalogueService(db, None if settings.aircraft is None else settings.aircraft_profile().catalogue())
    cards = CardService(db, catalogue)
    cards.seed()
    runs = RunService(db, catalogue, cards, audit)
    flights = FlightService(db, settings.recordings_dir, vehicle, runs=runs,
                            flown_against=EMBEDDED_SITL if settings.vehicle_mode == "embedded" else (settings.mavlink or "none"))
    runs.recording_problem = flights.recording_problem
    control = RunControl(runs, catalogue, audit, vehicle)
    runs.recording_error = flights.recording_error
    flights.runs_ended_in_memory = runs.ended_unsaved
    control.service_checks = lambda run: disk_space_failures(settings, run)
    hub = LiveHub()
    heavy = HeavyWork(workers=settings.heavy_workers, queue=settings.heavy_queue)
    # the estimations have worker processes of their own (the same design): a minute of
    # estimation must not make previews and rehearsals wait; the verdicts (a second each) share
    # the previews' workers
    estimations = HeavyWork(workers=settings.identification_workers, queue=settings.identification_queue)
    identification = IdentificationService(
        db, flights, runs, settings.identification_dir, pool=estimations, quick_pool=heavy,
        queue=settings.identification_queue, workers=settings.identification_workers,
        hub=hub, quick_look=settings.aircraft_profile().name == "hap-alpha")
    services = Services(settings, db, audit, TokenStore(db), catalogue, cards, flights, runs, control,
                        hub, vehicle, heavy, identification, (estimations,))
    return services


#: Seconds recorded beyond the manoeuvre itself (free response, recovery) in the disk estimate.
RECORDING_MARGIN_S = 60.0


def disk_space_failures(settings: Settings, run: RunRow) -> list[dict[str, Any]]:
    """The ``disk_space`` pre-start check: refuse a run the recordings disk cannot hold.

    Needed: the run's recording (manoeuvre duration + :data:`RECORDING_MARGIN_S` at
    ``Settings.recording_rate_bytes_s``) plus ``Settings.disk_reserve_bytes`` for the database.
    """
    duration_s = float((run.upload or {}).get("duration_s") or 120.0)
    rate = float(settings.recording_rate_bytes_s)
    needed = settings.disk_reserve_bytes + rate * (duration_s + RECORDING_MARGIN_S)
    try:
        st = os.statvfs(settings.recordings_dir)
    except OSError as exc:
        return [{"check": "disk_space", "detail": f"cannot read the free space of {settings.recordings_dir}: {exc}"}]
    free = st.f_bavail * st.f_frsize
    if free >= needed:
        return []
    return [{"check": "disk_space", "free_bytes": int(free), "needed_bytes": int(needed),
             "detail": f"{free / 1e6:.1f} MB free on {settings.recordings_dir}, this run needs {needed / 1e6:.1f} MB "
                       f"({duration_s:.0f} s + {RECORDING_MARGIN_S:.0f} s of recording at {rate / 1e3:.0f} kB/s, "
                       f"plus the {settings.disk_reserve_bytes / 1e6:.0f} MB reserve)"}]
