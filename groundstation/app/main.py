"""The app factory: :func:`create_app` builds the FastAPI service from :class:`Settings`."""

from __future__ import annotations

import asyncio
import gc
import logging
import sys
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import APIRouter, Depends, FastAPI
from fastapi.middleware.cors import CORSMiddleware
from starlette.routing import Match, Mount

from .api.routes import aircraft, audit, cards, catalogue, flights, health, identification, live, rehearsal, runs
from .core.config import Settings, get_settings
from .core.handlers import install_handlers
from .core.openapi import ROLE_EXTENSION, install_openapi
from .core.query import refuse_unknown_query_parameters
from .core.middleware import AuditRequestsMiddleware
from .services.container import Services, build_services
from .services.live_sampler import live_sample

__all__ = ["create_app", "API_PREFIX"]

logger = logging.getLogger(__name__)

API_PREFIX = "/api/v1"

_DESCRIPTION = """Flight-test ground station for flexible high-altitude platforms.

Bearer tokens (`hapgs token create --role ROLE --name NAME`); roles viewer < engineer <
approver < director. Errors are `{"error", "detail", "field"}`. See docs/api.md."""


def _make_vehicle(settings: Settings) -> Any | None:
    if settings.vehicle_mode == "off":
        return None
    from .services.flight_control import FlightControl

    return FlightControl.from_settings(settings)


def _on_startup(services: Services) -> None:
    hub = services.live
    if services.vehicle is not None:
        services.vehicle.attach(services.control, services.audit, hub, services.flights)
    recovered = services.runs.recover_after_restart()
    if recovered and services.vehicle is not None:
        try:  # handed over, not waited for: the service answers at once (the vehicle may be silent)
            services.vehicle.send_abort(actor="system")
        except Exception:
            logger.exception("abort after restart failed")
    interrupted = services.identification.recover_after_restart()
    flight, repaired = services.flights.resume_after_restart()
    rules = getattr(services.vehicle, "rules", None) or services.settings.envelope_rules()
    services.audit.record("system", "service.start", result="ok",
                          recovered_runs=[r.id for r in recovered], open_flight=flight.id if flight else None,
                          repaired_recordings=repaired, interrupted_identifications=interrupted,
                          vehicle_mode=services.settings.vehicle_mode,
                          envelope_rules=rules.to_dict() if rules is not None else None)
    if rules is not None:
        logger.info("envelope rules: %s", rules.to_dict())
    services.runs.listeners.append(lambda run: hub.publish({"type": "run", "run": services.runs.public(run)}))
    services.runs.listeners.append(services.identification.on_run)  # the quick-look verdict of a completed run


#: The service's own threads (besides the event loop's) that run raised with it.
_SERVICE_THREADS = ("flight-control-events", "safety-events", "safety-supervisor", "db-retry", "AnyIO worker")


def _raise_loop_priority() -> None:
    """The service's threads at nice -5 where permitted (the safety process runs at -10).

    The operator's abort goes through the event loop's thread (the fast lane, :mod:`.fastlane`),
    and whatever else the laptop runs (a browser, a Rerun viewer, the service's own heavy workers
    at nice +10) must not make it wait for the CPU. The service's other threads go with it, so
    that none of them holds the interpreter lock while the machine keeps it off the CPU; threads
    they start later inherit it. Child processes are started at the ordinary priority (heavy
    workers: +10 of it; the safety process raises itself).
    """
    import os
    import threading

    ids = {threading.get_native_id()} | {t.native_id for t in threading.enumerate()
                                         if t.native_id is not None and t.name.startswith(_SERVICE_THREADS)}
    for native_id in ids:
        try:
            os.setpriority(os.PRIO_PROCESS, native_id, -5)
        except (OSError, AttributeError):
            return  # not permitted: the ordinary priority it is


def _document_roles(router: APIRouter) -> None:
    """Append the role each endpoint needs to its OpenAPI description (read from its dependencies).

    Idempotent: the topic routers are module globals shared by every app built in a process.
    """
    from fastapi.routing import APIRoute

    def roles(dependant: Any) -> list[str]:
        found = []
        for dep in dependant.dependencies:
            name = getattr(dep.call, "__name__", "")
            if name.startswith("require_"):
                found.append(name.removeprefix("require_"))
            found += roles(dep)
        return found

    for route in router.routes:
        if isinstance(route, APIRoute) and "Role: " not in (route.description or "") \
                and "No token needed." not in (route.description or ""):
            needed = roles(route.dependant)
            note = f"Role: **{needed[0]}** or higher." if needed else "No token needed."
            route.description = f"{route.description or ''}\n\n{note}".strip()
            if needed:  # read by core.openapi: a viewer endpoint cannot answer 403
                route.openapi_extra = {**(route.openapi_extra or {}), ROLE_EXTENSION: needed[0]}


def create_app(settings: Settings | None = None, *, vehicle: Any | None = None) -> FastAPI:
    """Build the service.

    Parameters
    ----------
    settings : Settings, optional
        Defaults to :func:`get_settings` (environment).
    vehicle : FlightControl, optional
        A ready vehicle object (tests build one against a SITL); by default one is made from
        ``settings.vehicle_mode``.
    """
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # threads (large reads, the vehicle-event worker) hand the interpreter back to the event
        # loop within 1 ms instead of 5 ms: requests, above all the abort, wait less behind them
        sys.setswitchinterval(min(sys.getswitchinterval(), 0.001))
        services = build_services(settings, vehicle=vehicle if vehicle is not None else _make_vehicle(settings))
        app.state.services = services
        services.live.bind(asyncio.get_running_loop())
        services.identification.bind(asyncio.get_running_loop())
        _on_startup(services)
        services.live.start_sampler(settings.live_rate_hz, lambda slow: live_sample(services, slow))
        # everything built so far lives as long as the service: out of the collector's sight, so
        # its full collections (which stop every thread) stay short under load
        gc.freeze()
        # last: threads and processes started from this thread inherit its priority, and the
        # vehicle side (SITL, safety process) has been started already
        _raise_loop_priority()
        try:
            yield
        finally:
            await services.live.stop()
            await services.identification.stop()
            services.audit.record("system", "service.stop")
            services.close()

    app = FastAPI(
        title="hapgs ground station",
        version="1",
        description=_DESCRIPTION,
        lifespan=lifespan,
        openapi_url=f"{API_PREFIX}/openapi.json",
        docs_url=f"{API_PREFIX}/docs",
        redoc_url=None,
    )
    install_handlers(app)
    install_openapi(app)

    api = APIRouter(prefix=API_PREFIX, dependencies=[Depends(refuse_unknown_query_parameters)])
    for module in (health, aircraft, catalogue, cards, flights, identification, runs, audit, rehearsal, live):
        _document_roles(module.router)
        api.include_router(module.router)
    app.include_router(api)

    app.add_middleware(AuditRequestsMiddleware, record=lambda *a, **k: app.state.services.audit.record(*a, **k))
    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=list(settings.cors_origins),
                           allow_methods=["GET", "POST"], allow_headers=["Authorization", "Content-Type"])
    try:
        from ..web import WEB_ROOT
    except ImportError:  # the console is optional
        WEB_ROOT = None
    if WEB_ROOT is not None and (Path(WEB_ROOT) / "index.html").exists():
        from fastapi.staticfiles import StaticFiles

        app.router.routes.append(_ConsoleMount("/", app=StaticFiles(directory=WEB_ROOT, html=True), name="console"))
    return app


class _ConsoleMount(Mount):
    """The console at ``/``, but never for ``/api/...``: an API path with a method it does not
    take must answer the route's own ``405`` with its ``Allow`` header (not the static files'
    ``GET, HEAD``), an unknown API path the API's JSON ``404``."""

    def matches(self, scope: Any) -> tuple[Match, Any]:
        path = scope.get("path", "")
        if path == API_PREFIX or path.startswith(API_PREFIX + "/"):
            return Match.NONE, {}
        return super().matches(scope)
